<!-- ball_over_floor with BSDFs hintegral has no analytic form for (shaded by its Monte Carlo fallback, docs/design.md §8.5): the ball is a rough gold conductor (GGX, alpha 0.2), a small glass ball (smooth dielectric) and a plastic box stand on the glossy floor; all three shadow it. -->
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
            <rgb name="diffuse_reflectance" value="0.35, 0.3, 0.25"/>
            <float name="specular_reflectance" value="0.5"/>
            <float name="exponent" value="50"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.8" y="0.4"/>
            <rotate x="1" angle="180"/>
            <translate x="0" y="1.2" z="1.6"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="6, 6, 6"/></emitter>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="0.7" z="0.55"/>
        <float name="radius" value="0.35"/>
        <bsdf type="roughconductor">
            <string name="material" value="Au"/>
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.2"/>
        </bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-0.75" y="0.1" z="0.2"/>
        <float name="radius" value="0.2"/>
        <bsdf type="dielectric">
            <float name="int_ior" value="1.5"/>
        </bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world">
            <scale value="0.18"/>
            <rotate z="1" angle="30"/>
            <translate x="0.8" y="0.2" z="0.18"/>
        </transform>
        <bsdf type="plastic">
            <rgb name="diffuse_reflectance" value="0.1, 0.3, 0.6"/>
        </bsdf>
    </shape>
</scene>
