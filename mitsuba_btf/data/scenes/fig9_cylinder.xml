<!-- The paper's Fig. 9: one cylinder bump-mapped (left) beside one BTF-mapped (right),
     under a point light from the right.  Both use the same height field: the bump map reads
     $assets/$material_height.exr (heights in units of the patch width, so a scale of one
     tile's world width gives true relief), the BTF reads $assets/$material.btf.
     Render:  mitsuba-btf render fig9_cylinder.xml -D assets=ASSETS -o fig9.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="512"/>
    <default name="height" value="320"/>
    <default name="assets" value="assets"/>
    <!-- stochastic BTF filtering: same converged image, one texel gather per lookup -->
    <default name="stochastic" value="true"/>
    <default name="material" value="pebbles"/>
    <!-- 5 x 2 tiles on a cylinder of radius 0.8 and length 2: square texels; 2*pi*0.8/5 = 1.005 per tile -->
    <default name="tiles_u" value="5"/>
    <default name="tiles_v" value="2"/>
    <default name="bump_scale" value="1.005"/>

    <integrator type="path"><integer name="max_depth" value="4"/></integrator>

    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world"><lookat origin="0, -6.5, 0.6" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="gaussian"/>
        </film>
    </sensor>

    <emitter type="point">
        <point name="position" x="4" y="-7" z="1.5"/>
        <rgb name="intensity" value="120"/>
    </emitter>
    <emitter type="constant"><rgb name="radiance" value="0.03"/></emitter>

    <!-- left: bump mapping -->
    <shape type="cylinder">
        <point name="p0" x="-1.1" y="0" z="-1"/><point name="p1" x="-1.1" y="0" z="1"/>
        <float name="radius" value="0.8"/>
        <bsdf type="bumpmap">
            <texture name="arbitrary" type="bitmap">
                <string name="filename" value="$assets/$material_height.exr"/>
                <boolean name="raw" value="true"/>
                <transform name="to_uv"><scale x="$tiles_u" y="$tiles_v"/></transform>
            </texture>
            <float name="scale" value="$bump_scale"/>
            <bsdf type="diffuse">
                <texture name="reflectance" type="bitmap">
                    <string name="filename" value="$assets/$material_diffuse.exr"/>
                    <boolean name="raw" value="true"/>
                    <transform name="to_uv"><scale x="$tiles_u" y="$tiles_v"/></transform>
                </texture>
            </bsdf>
        </bsdf>
    </shape>

    <!-- right: BTF mapping -->
    <shape type="cylinder">
        <point name="p0" x="1.1" y="0" z="-1"/><point name="p1" x="1.1" y="0" z="1"/>
        <float name="radius" value="0.8"/>
        <bsdf type="btf">
            <string name="filename" value="$assets/$material.btf"/>
            <boolean name="stochastic" value="$stochastic"/>
            <transform name="to_uv"><scale x="$tiles_u" y="$tiles_v"/></transform>
        </bsdf>
    </shape>
</scene>
