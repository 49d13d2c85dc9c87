<!-- A grazing view of a very sharp lobe (n = 2000): the highlight of a far, low light. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="0, -6, 0.6" target="0, 0, 0" up="0, 0, 1"/>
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
        <transform name="to_world"><scale value="4"/></transform>
        <bsdf type="ttphong">
            <float name="diffuse_reflectance" value="0.1"/>
            <float name="specular_reflectance" value="0.8"/>
            <float name="exponent" value="2000"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="1.2" y="0.4"/>
            <rotate x="1" angle="100"/>
            <translate x="0" y="3.5" z="0.7"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="10, 10, 10"/></emitter>
    </shape>
</scene>
