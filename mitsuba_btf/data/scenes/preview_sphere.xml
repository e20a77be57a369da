<!-- Material preview: a BTF-mapped sphere on a dark ground under a key light and a sky.
     Render:  mitsuba-btf render preview_sphere.xml -D assets=ASSETS -D material=plaster -o plaster.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="320"/>
    <default name="height" value="320"/>
    <default name="assets" value="assets"/>
    <!-- stochastic BTF filtering: same converged image, one texel gather per lookup -->
    <default name="stochastic" value="true"/>
    <default name="material" value="pebbles"/>
    <!-- sphere uv: u around (2*pi), v pole to pole (pi): 6 x 3 tiles keeps texels square at the equator;
         the poles, where uv pinches, turned to the silhouette's left and right -->
    <default name="tiles_u" value="6"/>
    <default name="tiles_v" value="3"/>

    <integrator type="path"><integer name="max_depth" value="4"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <transform name="to_world"><lookat origin="0, -5, 1.6" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/></film>
    </sensor>
    <emitter type="directional">
        <vector name="direction" x="-0.6" y="0.5" z="-0.62"/>
        <rgb name="irradiance" value="3"/>
    </emitter>
    <emitter type="constant"><rgb name="radiance" value="0.15"/></emitter>
    <shape type="sphere">
        <float name="radius" value="1"/>
        <transform name="to_world"><rotate y="1" angle="90"/></transform>
        <bsdf type="btf">
            <string name="filename" value="$assets/$material.btf"/>
            <boolean name="stochastic" value="$stochastic"/>
            <transform name="to_uv"><scale x="$tiles_u" y="$tiles_v"/></transform>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale value="6"/><translate z="-1"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.12"/></bsdf>
    </shape>
</scene>
