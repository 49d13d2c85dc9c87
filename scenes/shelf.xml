<!-- A shelf (a thin diffuse box) on a glossy back wall, lit from above by a ttarea rectangle: it shadows the wall below it and the diffuse floor. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0.6, -4.5, 1.6" target="0, 0.5, 0.7" up="0, 0, 1"/>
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
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.5, 0.5"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="3" y="1.5"/>
            <rotate x="1" angle="90"/>
            <translate x="0" y="1" z="1.5"/>
        </transform>
        <bsdf type="ttphong">
            <rgb name="diffuse_reflectance" value="0.45, 0.4, 0.35"/>
            <float name="specular_reflectance" value="0.3"/>
            <float name="exponent" value="40"/>
        </bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world">
            <scale x="0.7" y="0.25" z="0.03"/>
            <translate x="0" y="0.75" z="0.9"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.45, 0.3"/></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.5" y="0.3"/>
            <rotate x="1" angle="180"/>
            <translate x="0.2" y="0.3" z="2.0"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="8, 8, 8"/></emitter>
    </shape>
</scene>
