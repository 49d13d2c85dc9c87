<!-- A dense mesh ball: an icosphere of 5120 faces (PLY, diffuse) between the glossy floor and a rectangle light, as ball_over_floor with a mesh for the sphere. -->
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
    <shape type="ply">
        <string name="filename" value="meshes/icosphere5120.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.35"/>
            <translate x="0" y="0.7" z="0.55"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf>
    </shape>
</scene>
