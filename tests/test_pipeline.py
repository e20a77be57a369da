import json

import pytest

from conftest import run_cli


def test_run_on_view_plane_capture_end_to_end_and_resume(tmp_path):
    cap = tmp_path / "cap"
    r = run_cli("capture", "plaster", cap, "--size", "64", "--conditions", "curet92", "--spp", "2",
                "--unrectified", "--quiet")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    r = run_cli("run", cap, out, "--grid", "2x4", "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    # The summary reaches stdout after the scenes stage read the BTF on Mitsuba's loader threads.
    assert f"report: {out / 'index.html'}" in r.stdout, r.stdout[-2000:]
    state = json.loads((out / "pipeline.json").read_text())
    assert all(state["stages"][k]["done"] for k in ("samples", "recover", "heightsynth", "btf", "scenes", "report"))
    assert state["stages"]["samples"]["rectified_input"] is False
    for f in ("index.html", "scenes/fig9.png", "scenes/fig10.png", "figures/fig5_stages.png",
              "figures/fig8_plate.png", "material.btf/btf.json", "viewer/viewer.js",
              "figures/fig3d_exemplar_relief.png", "heightsynth/exemplar.exr"):
        assert (out / f).is_file(), f
    html = (out / "index.html").read_text()
    assert "Fig. 10" in html and "btf-viewer" in html
    # Content, not just files: the BTF holds the samples' colour (plaster's albedo is yellowish white,
    # blue/red = 0.95; a template is gray, 1.0) and texture, and the figures are pictures.
    import numpy as np
    from mitsuba_btf.io.btf import BTF
    from mitsuba_btf.io.images import read_image
    b = BTF.open(out / "material.btf")
    img = b.image_at(b.nearest([15, 0], [45, 90]))
    ratio = img[..., 2].mean() / img[..., 0].mean()
    assert 0.9 < ratio < 0.985, ratio
    assert img.mean(-1).std() > 0.05 * img.mean()
    for f in ("scenes/fig9.png", "scenes/fig10.png", "figures/fig5_stages.png"):
        pic = read_image(out / f, srgb=True)
        assert pic.std() > 0.03 and 0.02 < pic.mean() < 0.98, f
    assert state["config"]["workers"] >= 1
    # A second run, with another worker count (speed only), finds every stage done and redoes nothing.
    before = {p: p.stat().st_mtime_ns for p in (out / "material.btf" / "images").iterdir()}
    r = run_cli("run", cap, out, "--grid", "2x4", "--workers", "1", "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in (out / "material.btf" / "images").iterdir()} == before
    # Other options on the same folder are refused, not mixed in.
    r = run_cli("run", cap, out, "--grid", "3x4", "--quiet")
    assert r.returncode == 2 and "other options" in r.stderr


def test_run_with_the_coherent_method(tmp_path):
    cap = tmp_path / "cap"
    r = run_cli("capture", "pebbles", cap, "--size", "48", "--conditions", "curet92", "--spp", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    r = run_cli("run", cap, out, "--grid", "2x4", "--size", "32", "--method", "coherent", "--quiet")
    assert r.returncode == 0, r.stderr[-3000:]
    meta = json.loads((out / "material.btf" / "btf.json").read_text())["meta"]
    assert meta["params"]["method"] == "coherent" and meta["isotropic"] is False
    assert (out / "heightsynth" / "coords.exr").is_file() and (out / "index.html").is_file()


def test_run_bad_input(tmp_path):
    r = run_cli("run", tmp_path / "nope", tmp_path / "out", "--quiet")
    assert r.returncode == 2 and "nope" in r.stderr and not (tmp_path / "out").exists()
    (tmp_path / "empty").mkdir()
    r = run_cli("run", tmp_path / "empty", tmp_path / "out2", "--quiet")
    assert r.returncode == 2 and "no samples.json" in r.stderr and not (tmp_path / "out2").exists()
    (tmp_path / "empty" / "x").mkdir()
    for extra in (("--detrend", "-1"), ("--detrend", "30"), ("--size", "16", "--detrend", "8")):
        r = run_cli("run", tmp_path / "empty", tmp_path / "out3", *extra, "--quiet")
        assert r.returncode == 2 and "--detrend" in r.stderr and not (tmp_path / "out3").exists(), r.stderr


def test_a_run_from_before_detrending_resumes_until_its_heightsynth_stage(tmp_path):
    from mitsuba_btf.errors import InputError
    from mitsuba_btf.pipeline import Pipeline, PipelineConfig
    src = tmp_path / "src"
    src.mkdir()
    cfg = PipelineConfig()
    old = dict(Pipeline(tmp_path / "now", cfg, source=src, progress=False).state["config"])
    del old["detrend"]
    out = tmp_path / "out"
    out.mkdir()
    (out / "pipeline.json").write_text(json.dumps({"config": old, "stages": {"samples": {"done": True}}}))
    assert Pipeline(out, cfg, source=src, progress=False).state["stages"] == {"samples": {"done": True}}
    (out / "pipeline.json").write_text(json.dumps({"config": old, "stages": {"heightsynth": {"done": True}}}))
    with pytest.raises(InputError, match="other options"):  # its height field was synthesized without
        Pipeline(out, cfg, source=src, progress=False)


def test_a_non_stationary_recovered_relief_is_reported(tmp_path):
    import numpy as np

    from mitsuba_btf.heightsynth import most_uniform_square, polynomial_trend
    from mitsuba_btf.io.images import write_image
    from mitsuba_btf.materials import generate
    from mitsuba_btf.pipeline import Pipeline, PipelineConfig
    src = tmp_path / "src"
    src.mkdir()
    cfg = PipelineConfig(work_size=64, synth_size=64)
    rough, smooth = generate("terrycloth", 64, 3).height, generate("plaster", 64, 3).height
    smooth = 0.1 * smooth  # much smoother than the terrycloth
    banded = np.concatenate([smooth[:, :16], rough[:, 16:]], axis=1)  # uniform but for a band on the left
    halves = np.concatenate([smooth[:, :32], rough[:, 32:]], axis=1)
    for name, h in (("uniform", rough), ("banded", banded), ("halves", halves)):
        p = Pipeline(tmp_path / name, cfg, source=src, progress=False)
        p.state["stages"]["samples"] = {"done": True, "crop": [10, 20, 128, 128]}  # 2 image px per height px
        rec = p.out / "recovered"
        rec.mkdir()
        write_image(rec / "height.exr", h.astype(np.float32))
        write_image(rec / "albedo.exr", np.full((64, 64, 3), 0.5, np.float32))
        info = p.stage_heightsynth()
        assert ("warnings" in info) == (name != "uniform"), info
        if name == "uniform":
            continue
        w = info["warnings"][0]
        assert info["figures"]["detail_spread"] > 0.3 and "--crop" in w
        if name == "banded":  # the hint: the 48² square right of the band, in image pixels (2 per height px)
            r, c, _ = most_uniform_square(h - polynomial_trend(h, cfg.detrend), 48)
            assert c >= 16 and f"is --crop {10 + 2 * c},{20 + 2 * r},96,96 " in w, w
        else:
            assert "no square of 3/4 its side is uniform" in w
        p.state["stages"]["heightsynth"] = {**info, "done": True}
        assert p.summary()["warnings"] == ["heightsynth: " + w]


def test_the_crop_hint_stays_inside_a_non_square_crop_box(tmp_path):
    import numpy as np

    from mitsuba_btf.materials import generate
    from mitsuba_btf.pipeline import Pipeline, PipelineConfig
    (tmp_path / "src").mkdir()
    p = Pipeline(tmp_path / "out", PipelineConfig(), source=tmp_path / "src", progress=False)
    rough = generate("terrycloth", 64, 2).height
    for box, shape in (([0, 0, 244, 359], (64, 43)), ([5, 7, 359, 244], (43, 64)), ([3, 3, 101, 101], (64, 64))):
        p.state["stages"]["samples"] = {"done": True, "crop": box}
        for corner in ((0, 0), (-1, -1)):  # the uniform part at either end: the hint may touch the box's edges
            h = 0.01 * rough[:shape[0], :shape[1]].copy()
            rows = slice(0, 3 * min(shape) // 4) if corner[0] == 0 else slice(shape[0] - 3 * min(shape) // 4, None)
            cols = slice(0, 3 * min(shape) // 4) if corner[1] == 0 else slice(shape[1] - 3 * min(shape) // 4, None)
            h[rows, cols] = rough[:shape[0], :shape[1]][rows, cols]
            hint = p._uniform_crop_hint(h.astype(np.float32))
            x, y, w, w2 = (int(v) for v in hint.split("--crop ")[1].split(" ")[0].split(","))
            assert w == w2 and box[0] <= x and x + w <= box[0] + box[2] and box[1] <= y and y + w <= box[1] + box[3], \
                (box, corner, hint)


RUNNER = """
import sys
from mitsuba_btf.pipeline import Pipeline, PipelineConfig
if __name__ == "__main__":
    cfg = PipelineConfig(grid=(2, 4), work_size=32, synth_size=48, scene_width=96, scene_spp=4, workers=2)
    Pipeline(sys.argv[2], cfg, source=sys.argv[1], progress=False).run()
"""


def _outputs(out):
    """What a run leaves, comparable between two folders: file set, and contents where deterministic."""
    import numpy as np
    from mitsuba_btf.io.images import read_image
    files, exr, data = set(), {}, {}
    for p in sorted(out.rglob("*")):
        if not p.is_file():
            continue
        rel = str(p.relative_to(out))
        files.add(rel)
        if p.suffix == ".json" or p.name == "index.html":
            continue  # times and the folder's own path
        if p.name == "index.jsonl":
            data[rel] = {json.loads(ln)["i"]: json.loads(ln)["sha1"] for ln in p.read_text().splitlines()}
        elif p.suffix in (".exr", ".png") and "scenes" in p.parts:
            exr[rel] = read_image(p)  # parallel Monte Carlo sums differ in the last float bits (PNG: 1/255)
        else:
            data[rel] = p.read_bytes()
    return files, exr, data


def _assert_same_outputs(a, b):
    import numpy as np
    fa, ea, da = a
    fb, eb, db = b
    assert fa == fb, (sorted(fa ^ fb))
    assert da.keys() == db.keys() and all(da[k] == db[k] for k in da), [k for k in da if da[k] != db.get(k)]
    for k in ea:
        assert np.allclose(ea[k], eb[k], rtol=1e-4, atol=1.5 / 255 if k.endswith(".png") else 1e-5), k


@pytest.fixture(scope="module")
def runner_inputs(tmp_path_factory):
    """A small capture and a script that runs the whole pipeline on it into ``argv[2]``."""
    d = tmp_path_factory.mktemp("runner")
    cap = d / "cap"
    r = run_cli("capture", "pebbles", cap, "--size", "48", "--conditions", "curet92", "--spp", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    script = d / "runner.py"
    script.write_text(RUNNER)
    return cap, script


def test_kill_9_in_any_stage_then_a_rerun_gives_the_uninterrupted_outputs(tmp_path, runner_inputs):
    """``kill -9`` during recover, btf and scenes; each re-run's outputs equal an uninterrupted run's."""
    import os
    import signal
    import subprocess
    import sys
    import time
    cap, script = runner_inputs

    def run(out):
        return subprocess.Popen([sys.executable, str(script), str(cap), str(out)], start_new_session=True,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    ref = run(tmp_path / "ref")
    assert ref.wait(600) == 0, ref.stderr.read()[-2000:]
    want = _outputs(tmp_path / "ref")

    def stages(out):
        try:
            return json.loads((out / "pipeline.json").read_text())["stages"]
        except (OSError, ValueError):
            return {}

    def btf_images(out):
        try:
            return len((out / "material.btf" / "index.jsonl").read_text().splitlines())
        except OSError:
            return 0

    inside = {  # the stage is running: the one before is done, it is not, and it has begun writing
        "recover": lambda out, st: "samples" in st and "recover" not in st,
        "btf": lambda out, st: "heightsynth" in st and "btf" not in st and btf_images(out) >= 3,
        "scenes": lambda out, st: "btf" in st and "scenes" not in st and (out / "assets").is_dir(),
    }
    for stage, now in inside.items():
        out = tmp_path / f"kill_{stage}"
        p = run(out)
        t0 = time.time()
        while p.poll() is None and not now(out, stages(out)) and time.time() - t0 < 300:
            time.sleep(0.01)
        assert p.poll() is None, f"{stage}: the run ended before it was killed: {p.stderr.read()[-2000:]}"
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        assert stage not in stages(out), f"{stage}: finished before the kill"
        again = run(out)
        assert again.wait(600) == 0, again.stderr.read()[-2000:]
        _assert_same_outputs(_outputs(out), want)


def test_a_rerun_redoes_a_damaged_stage(tmp_path, runner_inputs):
    """A truncated file of a finished stage: the re-run redoes that stage and the later ones, not earlier ones."""
    import subprocess
    import sys
    cap, script = runner_inputs
    out = tmp_path / "out"
    run = [sys.executable, str(script), str(cap), str(out)]
    assert subprocess.run(run, capture_output=True).returncode == 0
    want = _outputs(out)
    rec = (out / "recovered" / "height.exr").stat().st_mtime_ns
    img = out / "material.btf" / "images" / "00011.exr"
    img.write_bytes(img.read_bytes()[:100])
    r = subprocess.run(run, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "stage btf is redone" in r.stderr and "setting 11" in r.stderr
    _assert_same_outputs(_outputs(out), want)
    assert (out / "recovered" / "height.exr").stat().st_mtime_ns == rec  # earlier stages are kept


def test_run_demo_and_synthesize_share_the_default_reference_count():
    """``run``/``demo`` (PipelineConfig), ``synthesize_btf`` and the ``synthesize`` CLI: one default M."""
    import inspect

    from mitsuba_btf.cli import build_parser
    from mitsuba_btf.pipeline import PipelineConfig
    from mitsuba_btf.synthesis import DEFAULT_REFS, SynthesisOptions, synthesize_btf
    assert PipelineConfig().refs == DEFAULT_REFS
    assert SynthesisOptions().refs == DEFAULT_REFS  # synthesize_btf's options, unless given
    assert "refs" not in inspect.signature(synthesize_btf).parameters  # one declaration: the options'
    assert "options" in inspect.signature(synthesize_btf).parameters
    args = build_parser().parse_args(["synthesize", "s", "--height", "h.exr", "o.btf"])
    assert args.refs is None  # synthesize_btf's default applies


def test_synthesize_flags_set_their_options_and_leave_the_rest_to_the_options_defaults():
    """No flag: the options are ``SynthesisOptions()``'s defaults; each flag moves exactly its option."""
    from dataclasses import fields

    from mitsuba_btf.cli import _SYNTHESIS_FLAGS, build_parser, synthesis_options
    from mitsuba_btf.synthesis import SynthesisOptions
    base = ["synthesize", "s", "--height", "h.exr", "o.btf"]
    assert {f.name for f in fields(SynthesisOptions)} >= {opt for _, opt, _ in _SYNTHESIS_FLAGS}
    default = SynthesisOptions()
    assert SynthesisOptions(**synthesis_options(build_parser().parse_args(base))) == default
    flags = {"--size": "64", "--refs": "2", "--seed": "5", "--anisotropic": None, "--no-template-albedo": None,
             "--method": "coherent", "--coords": "c.exr", "--recovered": "rec", "--no-relight": None,
             "--no-template-gloss": None, "--coherence": "0.5", "--calibration": "0.25",
             "--calibration-level": "absolute", "--gain-max": "3", "--part-level": "copied", "--layout-copy": "off",
             "--template-relief": "0.5", "--registered": None}
    moved = set()
    for flag, value in flags.items():
        got = synthesis_options(build_parser().parse_args(base + [flag] + ([] if value is None else [value])))
        changed = {k for k, v in got.items() if v != getattr(default, k)}
        assert len(changed) == 1, (flag, changed)
        moved |= changed
    assert moved == {opt for _, opt, _ in _SYNTHESIS_FLAGS}
