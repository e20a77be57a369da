<!-- Geometry, lights and camera of the Fig. 10 still life; included by fig10_still_life.xml
     (BTF materials) and fig10_diffuse.xml (diffuse + bitmap materials, the baseline).
     Expects the BSDFs torus_mat, vase_mat and cylinder_mat to be defined by the includer. -->
<scene version="3.0.0">
    <!-- Each camera sample's luminance is clamped (mitsuba-btf's clamp integrator): light that
         reaches the floor and the walls through the glass or off the gold is found only by rare
         BSDF-sampled paths, the isolated bright pixels a denoiser keeps.  -D clamp=1e9 turns it off. -->
    <default name="clamp" value="4"/>
    <integrator type="clamp">
        <float name="max_value" value="$clamp"/>
        <integrator type="path"><integer name="max_depth" value="5"/></integrator>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="42"/>
        <transform name="to_world"><lookat origin="0.3, -6.2, 2.4" target="0, 0, 0.55" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="gaussian"/>
        </film>
    </sensor>

    <!-- a spot light for sharp large-scale shadows, a soft area light, a dim sky -->
    <emitter type="spot">
        <transform name="to_world"><lookat origin="4.5, -3.5, 5" target="0, 0, 0.3" up="0, 0, 1"/></transform>
        <rgb name="intensity" value="90"/>
        <float name="cutoff_angle" value="35"/>
    </emitter>
    <shape type="rectangle">
        <transform name="to_world"><scale x="0.8" y="0.8"/><rotate x="1" angle="180"/><translate x="-2.5" y="-1.5" z="4.5"/></transform>
        <emitter type="area"><rgb name="radiance" value="6"/></emitter>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.04"/></emitter>

    <!-- bump-mapped floor -->
    <shape type="rectangle">
        <transform name="to_world"><scale value="5"/></transform>
        <bsdf type="bumpmap">
            <texture name="arbitrary" type="bitmap">
                <string name="filename" value="$assets/floor_height.exr"/>
                <boolean name="raw" value="true"/>
                <transform name="to_uv"><scale x="5" y="5"/></transform>
            </texture>
            <float name="scale" value="0.012"/>
            <bsdf type="diffuse"><rgb name="reflectance" value="0.45, 0.42, 0.38"/></bsdf>
        </bsdf>
    </shape>
    <!-- textured walls -->
    <shape type="rectangle">
        <transform name="to_world"><scale x="5" y="2.5"/><rotate x="1" angle="90"/><translate y="3" z="2.5"/></transform>
        <bsdf type="diffuse">
            <texture name="reflectance" type="bitmap">
                <string name="filename" value="$assets/wall.png"/>
                <transform name="to_uv"><scale x="3" y="1.5"/></transform>
            </texture>
        </bsdf>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><scale x="3" y="2.5"/><rotate x="1" angle="90"/><rotate z="1" angle="90"/><translate x="-3.5" z="2.5"/></transform>
        <bsdf type="diffuse">
            <texture name="reflectance" type="bitmap">
                <string name="filename" value="$assets/wall.png"/>
                <transform name="to_uv"><scale x="2" y="1.5"/></transform>
            </texture>
        </bsdf>
    </shape>

    <!-- BTF-mapped objects -->
    <shape type="ply">
        <string name="filename" value="$assets/torus.ply"/>
        <transform name="to_world"><scale value="0.75"/><translate x="-0.3" y="-1.3" z="0.3"/></transform>
        <ref id="torus_mat"/>
    </shape>
    <shape type="ply">
        <string name="filename" value="$assets/vase.ply"/>
        <transform name="to_world"><scale value="1.15"/><translate x="-1.6" y="0.6" z="0"/></transform>
        <ref id="vase_mat"/>
    </shape>
    <shape type="cylinder">
        <point name="p0" x="1.6" y="0.8" z="0"/><point name="p1" x="1.6" y="0.8" z="1.5"/>
        <float name="radius" value="0.55"/>
        <ref id="cylinder_mat"/>
    </shape>
    <shape type="disk">
        <transform name="to_world"><scale value="0.55"/><translate x="1.6" y="0.8" z="1.5"/></transform>
        <ref id="cylinder_mat"/>
    </shape>

    <!-- a metallic object and a half-transparent sphere (a thin glass shell: it does not focus the
         lights into caustics, which a path tracer renders as fireflies) -->
    <shape type="sphere">
        <point name="center" x="1.2" y="-1.4" z="0.45"/><float name="radius" value="0.45"/>
        <bsdf type="roughconductor"><string name="material" value="Au"/><float name="alpha" value="0.08"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="0.2" y="0.9" z="0.5"/><float name="radius" value="0.5"/>
        <bsdf type="mask">
            <float name="opacity" value="0.5"/>
            <bsdf type="thindielectric"><float name="int_ior" value="1.5"/></bsdf>
        </bsdf>
    </shape>
</scene>
