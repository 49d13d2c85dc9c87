<!-- Small distant lights (docs/design.md §10): a glossy floor under a 0.02-wide ttarea square
     100 above it and a 0.006-wide one 58 away (30 up) in the mirror direction of the view, whose
     highlight the camera sees. Each subtends ~1e-4 rad, where the edge sum cancels ~1e4-fold. -->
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
            <rgb name="diffuse_reflectance" value="0.5, 0.45, 0.4"/>
            <float name="specular_reflectance" value="0.3"/>
            <float name="exponent" value="50"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.01"/>
            <lookat origin="0, 0, 100" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="1e8, 1e8, 1e8"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.003"/>
            <lookat origin="0, 50, 30" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="2e8, 2e8, 2e8"/></emitter>
    </shape>
</scene>
