"""The scene evaluation's own helpers (``scripts/eval_scene.py``)."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

import eval_scene  # noqa: E402


def _methods():
    spec = lambda i: {"kind": "bump", "id": i}  # noqa: E731
    return {"reference": spec("a/reference"), "ours": spec("a/ours"), "bump": spec("a/bump"),
            "oracle": spec("a/oracle"), "shared": spec("b/ours")}


def test_scores_are_taken_on_the_display_exposed_to_the_reference():
    # The reference's 99th percentile over the object is shown at 0.8 (linear, then sRGB): a render
    # twice as bright clips at 1 there, one equal to the reference scores infinitely well.
    mask = np.zeros((16, 16), bool)
    mask[4:12, 4:12] = True
    ref = np.full((16, 16, 3), 0.25, np.float32)
    ref[~mask] = 9.0  # outside the object: ignored by the exposure and the scores
    methods = {"reference": {"id": "t/reference"}, "same": {"id": "t/same"}, "bright": {"id": "t/bright"}}
    imgs = {"t/reference/ref": ref}
    for k in range(eval_scene.SEEDS):
        imgs.update({f"t/reference/floor{k}": ref.copy(), f"t/same/{k}": ref.copy(), f"t/bright/{k}": 2 * ref})
    s, shown = eval_scene.score_table(imgs, methods, mask)
    assert set(s) == {"floor", "same", "bright"} and set(shown) == {"reference", "floor", "same", "bright"}
    assert s["same"]["psnr"] == [float("inf")] * eval_scene.SEEDS and s["same"]["flip"] == [0.0] * eval_scene.SEEDS
    srgb = eval_scene.linear_to_srgb(np.array([0.8, 1.0]))
    assert s["bright"]["psnr"][0] == pytest.approx(-10 * np.log10((srgb[1] - srgb[0]) ** 2), abs=0.006)
    assert s["bright"]["flip"][0] > 0


def test_every_render_of_a_table_has_its_own_seed_and_the_reference_more_samples():
    plan = eval_scene.table_renders(_methods())
    # The reference once at REF_SPP_FACTOR x spp; the floor and each method once per seed.
    assert plan["a/reference/ref"] == ("reference", eval_scene.REF_SPP_FACTOR)
    n = eval_scene.SEEDS
    assert eval_scene.SEEDS >= 3 and len(plan) == 1 + n * len(_methods())
    assert sum(1 for m, _ in plan.values() if m == "ours") == n
    assert "b/ours/0" in plan  # a spec shared with another table keeps its renders
    for scene in eval_scene.SCENES:
        seeds = [eval_scene.render_seed(scene, k) for k in plan]
        assert len(set(seeds)) == len(seeds)
        eval_scene.check_seeds(scene, plan)
    assert eval_scene.render_seed("cylinder", "a/ours/0") != eval_scene.render_seed("plane", "a/ours/0")
    assert eval_scene.render_seed("plane", "a/ours/0") == eval_scene.render_seed("plane", "a/ours/0")  # stable


def test_a_table_whose_renders_share_a_seed_is_refused(monkeypatch):
    monkeypatch.setattr(eval_scene, "render_seed", lambda scene, label: 0)
    with pytest.raises(RuntimeError, match="share a seed"):
        eval_scene.check_seeds("plane", eval_scene.table_renders(_methods()))
    with pytest.raises(RuntimeError, match="share a seed"):
        eval_scene.render_table(Path("/nonexistent"), "plane", _methods(), 8, 1)


def test_the_render_key_follows_the_seed_the_files_and_the_code(monkeypatch, tmp_path):
    f = tmp_path / "h.exr"
    f.write_bytes(b"one")
    spec = {"kind": "bump", "bump": str(f)}
    a = eval_scene.render_key(spec, "plane", 64, 16, 1)
    assert a == eval_scene.render_key(spec, "plane", 64, 16, 1)
    assert a != eval_scene.render_key(spec, "plane", 64, 16, 2)
    f.write_bytes(b"two")
    assert a != eval_scene.render_key(spec, "plane", 64, 16, 1)
    b = eval_scene.render_key(spec, "plane", 64, 16, 1)
    import mitsuba_btf.runtime as rt
    monkeypatch.setattr(rt, "code_version", lambda extra=(): "other code")
    assert b != eval_scene.render_key(spec, "plane", 64, 16, 1)


def test_targets_compare_ours_with_every_baseline():
    row = lambda v: {"psnr": [v] * 3, "flip": [0.1 / v] * 3}  # noqa: E731
    s = {"floor": row(40), "ours": row(30), "bump": row(26.9), "principled": row(27), "oracle": row(32.5)}
    t = eval_scene.targets("a", s)
    assert t == {"bump+3dB": True, "principled+3dB": True, "flip": True, "oracle-3dB": True}
    s["principled"] = row(27.5)
    s["oracle"] = row(33.5)
    t = eval_scene.targets("a", s)
    assert not t["principled+3dB"] and not t["oracle-3dB"] and t["bump+3dB"]
    assert eval_scene.targets("b", {"ours": row(30), "bump": row(29), "principled": row(31)}) == \
        {"above bump": True, "above principled": False}


def test_gather_reads_through_the_coordinate_map_and_wraps():
    a = np.arange(12.0).reshape(3, 4)
    c = np.array([[[0, 0], [2.4, 3.0]], [[3.0, 4.0], [-1.0, 1.0]]])
    assert eval_scene.gather(a, c).tolist() == [[0.0, 11.0], [0.0, 9.0]]


def test_code_version_is_stable_and_follows_the_extra_sources(tmp_path):
    from mitsuba_btf.runtime import code_version
    v = code_version()
    assert len(v) == 40 and v == code_version()
    extra = tmp_path / "s.py"
    extra.write_text("x = 1\n")
    w = code_version(extra=[extra])
    extra.write_text("x = 2\n")
    assert w != v and code_version(extra=[extra]) != w


def test_a_btf_spec_names_its_interpolation_and_the_grid_evaluation_refuses_bad_arguments(tmp_path, capsys):
    """``eval_scene.build_object`` passes a spec's interpolation to the plugin (the grid evaluation
    compares them), and ``scripts/eval_grid.py`` refuses a bad argument with one line and status 2."""
    import eval_grid
    from mitsuba_btf.directions import regular_grid
    from mitsuba_btf.io.btf import BTF
    b = BTF.create(tmp_path / "g.btf", regular_grid(1, 4), (4, 4, 3), {}, pixel_type="float")
    for i in range(len(b.settings)):
        b.write(i, np.full((4, 4, 3), 0.2, np.float32))
    surf = eval_scene.SURFACES["plane"]
    for spec, want in (({}, None), ({"interpolation": "nearest"}, "nearest")):
        obj = eval_scene.build_object({"kind": "btf", "filename": str(b.path), **spec}, surf)
        assert obj["bsdf"].get("interpolation") == want
    for args, what in ((["--materials", "granite"], "--materials: unknown granite"),
                       (["--grids", "5by12"], "--grids:"), (["--modes", "cubic"], "--modes:"),
                       (["--spp", "0"], "--spp must be at least 1")):
        assert eval_grid.main(args) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("eval_grid: ") and what in err and "\n" not in err, err


def test_the_grid_table_shows_each_row_and_the_floor_first():
    import eval_grid
    row = lambda v: {"psnr": [v, v + 0.2, v - 0.2], "flip": [0.1, 0.1, 0.1]}  # noqa: E731
    doc = {"materials": {"pebbles": {"set": "tune", "tables": {
        "plane": {"floor": row(30.0), "3x8 eq8": row(25.0), "3x8 quadrilinear": row(26.5)}}}}}
    t = eval_grid.format_table(doc).splitlines()
    assert t[0] == "| material | set | scene | floor | 3x8 eq8 | 3x8 quadrilinear |"
    assert t[2] == "| pebbles | tune | plane | 30.00 ± 0.16 / 0.100 | 25.00 ± 0.16 / 0.100 | 26.50 ± 0.16 / 0.100 |"
