<!-- A box between two lights: a ttarea rectangle on the left and a stock area rectangle on the right, both tilted towards the centre, over a glossy floor; the box (ttphong) casts a shadow from each. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -5, 3" target="0, 0.2, 0.2" up="0, 0, 1"/>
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
            <rgb name="diffuse_reflectance" value="0.4, 0.35, 0.3"/>
            <float name="specular_reflectance" value="0.4"/>
            <float name="exponent" value="30"/>
        </bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.2" y="0.2" z="0.5"/>
            <rotate z="1" angle="20"/>
            <translate x="0" y="0.3" z="0.5"/>
        </transform>
        <bsdf type="ttphong">
            <rgb name="diffuse_reflectance" value="0.3, 0.5, 0.3"/>
            <float name="specular_reflectance" value="0.2"/>
            <float name="exponent" value="20"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.2" y="0.3"/>
            <rotate x="1" angle="180"/>
            <rotate y="1" angle="-50"/>
            <translate x="-1.3" y="0.3" z="1.1"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="12, 8, 6"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.2" y="0.3"/>
            <rotate x="1" angle="180"/>
            <rotate y="1" angle="50"/>
            <translate x="1.3" y="0.3" z="1.1"/>
        </transform>
        <emitter type="area"><rgb name="radiance" value="6, 8, 12"/></emitter>
    </shape>
</scene>
