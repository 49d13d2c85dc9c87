<!-- A checkerboard-textured diffuse reflectance under a rectangle light. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -5, 3" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="$sampler">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><scale value="3"/></transform>
        <bsdf type="ttphong">
            <texture type="checkerboard" name="diffuse_reflectance">
                <rgb name="color0" value="0.1, 0.1, 0.1"/>
                <rgb name="color1" value="0.6, 0.5, 0.3"/>
                <transform name="to_uv"><scale x="6" y="6"/></transform>
            </texture>
            <float name="specular_reflectance" value="0.3"/>
            <float name="exponent" value="30"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.7" y="0.5"/>
            <rotate x="1" angle="180"/>
            <translate x="0" y="0.9" z="1.5"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="6, 6, 6"/></emitter>
    </shape>
</scene>
