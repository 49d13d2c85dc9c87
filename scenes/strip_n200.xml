<!-- Tanaka-Takahashi's linear light: a long thin strip over a sharp glossy plane (n = 200). -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -5, 2.5" target="0, 0, 0" up="0, 0, 1"/>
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
            <float name="diffuse_reflectance" value="0.1"/>
            <float name="specular_reflectance" value="0.8"/>
            <float name="exponent" value="200"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="1.6" y="0.03"/>
            <rotate x="1" angle="180"/>
            <rotate z="1" angle="20"/>
            <translate x="0" y="0.8" z="1.2"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="40, 40, 40"/></emitter>
    </shape>
</scene>
