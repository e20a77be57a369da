<!-- Fig. 10 with plain diffuse + bitmap materials in place of the BTFs (each BTF's frontal
     apparent albedo): the render-time baseline of scripts/bench_render.py. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="512"/>
    <default name="height" value="384"/>
    <default name="assets" value="assets"/>

    <bsdf type="diffuse" id="torus_mat">
        <texture name="reflectance" type="bitmap">
            <string name="filename" value="$assets/roughplastic_diffuse.exr"/><boolean name="raw" value="true"/>
            <transform name="to_uv"><scale x="1" y="1"/></transform>
        </texture>
    </bsdf>
    <bsdf type="diffuse" id="vase_mat">
        <texture name="reflectance" type="bitmap">
            <string name="filename" value="$assets/plaster_diffuse.exr"/><boolean name="raw" value="true"/>
        </texture>
    </bsdf>
    <bsdf type="diffuse" id="cylinder_mat">
        <texture name="reflectance" type="bitmap">
            <string name="filename" value="$assets/terrycloth_diffuse.exr"/><boolean name="raw" value="true"/>
            <transform name="to_uv"><scale x="6" y="2.5"/></transform>
        </texture>
    </bsdf>
    <include filename="fig10_geometry.xml"/>
</scene>
