<!-- The paper's Fig. 10: a still life with BTF-mapped torus (rough plastic), vase (plaster) and
     cylinder (terrycloth), textured walls, a bump-mapped floor, a metallic and a half-transparent
     sphere; small-scale BTF shadows beside large-scale ray-traced ones.
     Render:  mitsuba-btf render fig10_still_life.xml -D assets=ASSETS -o fig10.exr -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="width" value="512"/>
    <default name="height" value="384"/>
    <default name="assets" value="assets"/>
    <!-- stochastic BTF filtering: same converged image, one texel gather per lookup -->
    <default name="stochastic" value="true"/>
    <default name="torus_btf" value="$assets/roughplastic.btf"/>
    <default name="vase_btf" value="$assets/plaster.btf"/>
    <default name="cylinder_btf" value="$assets/terrycloth.btf"/>

    <bsdf type="btf" id="torus_mat">
        <string name="filename" value="$torus_btf"/>
        <boolean name="stochastic" value="$stochastic"/>
        <transform name="to_uv"><scale x="1" y="1"/></transform>
    </bsdf>
    <bsdf type="btf" id="vase_mat">
        <string name="filename" value="$vase_btf"/>
        <boolean name="stochastic" value="$stochastic"/>
    </bsdf>
    <bsdf type="btf" id="cylinder_mat">
        <string name="filename" value="$cylinder_btf"/>
        <boolean name="stochastic" value="$stochastic"/>
        <transform name="to_uv"><scale x="6" y="2.5"/></transform>
    </bsdf>
    <include filename="fig10_geometry.xml"/>
</scene>
