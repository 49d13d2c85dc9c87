<!-- Several coloured lights (two rectangles and an L-shaped mesh) over a glossy plane, all facing
     down. The L-shaped light hangs lower (z = 0.9) than the rectangles (z = 1.4), so it shadows
     parts of the floor from them and, seen from the floor, hides part of the green one. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, -5, 3.5" target="0, 0, 0" up="0, 0, 1"/>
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
            <rgb name="diffuse_reflectance" value="0.4, 0.4, 0.4"/>
            <float name="specular_reflectance" value="0.3"/>
            <float name="exponent" value="80"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.4" y="0.3"/>
            <rotate x="1" angle="180"/>
            <translate x="-1.2" y="0.5" z="1.4"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="8, 1, 1"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.3" y="0.5"/>
            <rotate x="1" angle="180"/>
            <translate x="1.2" y="0.8" z="1.4"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="1, 6, 1"/></emitter>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/lshape.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.3"/>
            <rotate x="1" angle="180"/>
            <translate x="0.5" y="1.0" z="0.9"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="1, 1, 7"/></emitter>
    </shape>
</scene>
