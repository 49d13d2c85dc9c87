<!-- A star light (the 10-triangle star mesh, ttarea) seen through a slot between two diffuse boards: the floor (ttphong) is lit only through the opening. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -5, 3.2" target="0, 0, 0" up="0, 0, 1"/>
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
            <float name="specular_reflectance" value="0.4"/>
            <float name="exponent" value="60"/>
        </bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.0" y="0.45" z="0.02"/>
            <translate x="0" y="1.25" z="1.2"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.4, 0.3"/></bsdf>
    </shape>
    <shape type="cube">
        <transform name="to_world">
            <scale x="1.0" y="0.45" z="0.02"/>
            <translate x="0" y="0.15" z="1.2"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.4, 0.3"/></bsdf>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/star.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate x="1" angle="180"/>
            <translate x="0" y="0.7" z="2.0"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="8, 7, 5"/></emitter>
    </shape>
</scene>
