<!-- A U-shaped block (a closed, non-convex PLY mesh, ttphong) on the glossy floor, lit from the side: it shadows itself inside its notch and the floor around it. -->
<scene version="3.0.0">
    <integrator type="hintegral"/>
    <default name="res" value="128"/>
    <default name="spp" value="64"/>
    <default name="sampler" value="multijitter"/>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="1.5, -4.5, 3.2" target="0, 0, 0.3" up="0, 0, 1"/>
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
        <string name="filename" value="meshes/u_block.ply"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale x="0.45" y="0.45" z="0.6"/>
            <rotate z="1" angle="-25"/>
            <translate x="0" y="0.2" z="0.3"/>
        </transform>
        <bsdf type="ttphong">
            <rgb name="diffuse_reflectance" value="0.55, 0.45, 0.35"/>
            <float name="specular_reflectance" value="0.2"/>
            <float name="exponent" value="20"/>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.5" y="0.4"/>
            <rotate y="1" angle="145"/>
            <translate x="-1.3" y="0.4" z="1.7"/>
        </transform>
        <emitter type="ttarea"><rgb name="radiance" value="8, 7.5, 7"/></emitter>
    </shape>
</scene>
