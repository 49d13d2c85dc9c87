<!-- Horizon clipping: a glossy sphere under a tilted rectangle that crosses its tangent planes. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -6, 1.5" target="0, 0, 0.2" up="0, 0, 1"/>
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
    <shape type="sphere">
        <point name="center" x="0" y="0" z="0"/>
        <float name="radius" value="1"/>
        <bsdf type="ttphong">
            <rgb name="diffuse_reflectance" value="0.2, 0.35, 0.5"/>
            <float name="specular_reflectance" value="0.4"/>
            <float name="exponent" value="40"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="1.5" y="0.6"/>
            <rotate x="1" angle="120"/>
            <translate x="0.3" y="0.8" z="1.1"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="4, 4, 4"/></emitter>
    </shape>
</scene>
