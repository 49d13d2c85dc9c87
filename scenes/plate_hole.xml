<!-- A soft light pool: a rectangle light above an open plate with a star-shaped hole (a PLY mesh, both sides diffuse); the glossy floor is lit through the hole. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -4.5, 3.4" target="0, 0.2, 0" up="0, 0, 1"/>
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
            <float name="specular_reflectance" value="0.4"/>
            <float name="exponent" value="40"/>
        </bsdf>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/star_hole_plate.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="1.1"/>
            <translate x="0" y="0.3" z="1.0"/>
        </transform>
        <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.45, 0.4"/></bsdf></bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.7" y="0.5"/>
            <rotate x="1" angle="180"/>
            <translate x="0.15" y="0.4" z="2.0"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="7, 6.5, 6"/></emitter>
    </shape>
</scene>
