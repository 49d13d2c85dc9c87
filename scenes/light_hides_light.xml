<!-- One light partly hiding another: an L-shaped mesh light with a stock area emitter hangs below a larger ttarea rectangle, both facing down over a glossy floor; the lower light shadows part of the upper one. -->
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
            <rgb name="diffuse_reflectance" value="0.35, 0.35, 0.4"/>
            <float name="specular_reflectance" value="0.4"/>
            <float name="exponent" value="40"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.9" y="0.5"/>
            <rotate x="1" angle="180"/>
            <translate x="0" y="0.9" z="1.8"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="4, 4, 5"/></emitter>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/lshape.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.35"/>
            <rotate x="1" angle="180"/>
            <translate x="-0.1" y="0.7" z="1.1"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="7, 4, 2"/></emitter>
    </shape>
</scene>
