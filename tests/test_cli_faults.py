"""Command-line fault harness: every sub-command against bad values, paths and files.

Each case must give exactly one line on stderr that names the argument or
file, exit status 2, and write nothing: no new file anywhere under the
test's folder, and no change to an existing one.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile

import numpy as np
import pytest

from mitsuba_btf import cli
from mitsuba_btf.directions import curet_conditions, regular_grid
from mitsuba_btf.io.images import write_image
from mitsuba_btf.render.capture import capture, capture_btf


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """Good and bad inputs side by side (built once: the cases only read them)."""
    d = tmp_path_factory.mktemp("faults")
    capture("pebbles", d / "samples", curet_conditions()[::20], size=16, seed=0, spp=1, progress=False)
    capture_btf("pebbles", d / "small.btf", regular_grid(2, 4), size=8, spp=1)
    rng = np.random.default_rng(0)
    write_image(d / "h.exr", rng.normal(size=(16, 16)).astype(np.float32))
    write_image(d / "a.exr", rng.uniform(0.2, 0.8, (16, 16, 3)).astype(np.float32))
    good = (d / "h.exr").read_bytes()
    (d / "truncated.exr").write_bytes(good[: len(good) // 2])
    (d / "garbage.exr").write_bytes(b"not an image " * 40)
    import imageio.v3 as iio
    iio.imwrite(d / "ok.png", (rng.uniform(0, 1, (16, 16, 3)) * 255).astype(np.uint8))
    (d / "truncated.png").write_bytes((d / "ok.png").read_bytes()[:60])
    (d / "badjson.btf").mkdir()
    (d / "badjson.btf" / "btf.json").write_text("{")
    (d / "fields.btf").mkdir()
    (d / "fields.btf" / "btf.json").write_text(json.dumps(
        {"format": "mitsuba-btf", "version": 1, "settings": [[0, 0, 0]], "shape": [4, 4, 3]}))
    (d / "notzip.zip").write_bytes(b"PK\x03\x04 broken " * 20)
    with zipfile.ZipFile(d / "badmember.zip", "w") as z:
        z.writestr("tv000_pv000/tl000_pl000.png", b"not a png")
    (d / "afile.txt").write_text("a file, not a folder\n")
    (d / "adir").mkdir()
    (d / "broken.xml").write_text("<scene version='3.0.0'><shape type=")
    (d / "settings_bad.txt").write_text("0 0 30\n")
    (d / "curet_like").mkdir()
    (d / "lightlist").mkdir()  # photos named as a light-list set, without samples.json
    shutil.copy(d / "ok.png", d / "lightlist" / "stone.00.png")
    (d / "curet_folder").mkdir()
    shutil.copy(d / "ok.png", d / "curet_folder" / "08-001.png")
    return d


def _tree(root):
    """Every path under ``root`` with its size and modification time."""
    out = {}
    for dp, dns, fns in os.walk(root):
        for n in dns + fns:
            p = os.path.join(dp, n)
            st = os.lstat(p)
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns)
    return out


# (id, arguments with {d} for the inputs' folder, text the error line must contain)
CASES = [
    # numbers: negative, zero, NaN, inf, huge, wrong type
    ("render-spp-negative", "render {d}/broken.xml -o {d}/o.exr --spp -4", "--spp"),
    ("render-spp-nan", "render {d}/broken.xml -o {d}/o.exr --spp nan", "--spp"),
    ("capture-size-huge", "capture pebbles {d}/cap --size 1000000000", "--size"),
    ("capture-size-zero", "capture pebbles {d}/cap --size 0", "--size"),
    ("capture-spp-text", "capture pebbles {d}/cap --spp many", "--spp"),
    ("capture-seed-negative", "capture pebbles {d}/cap --seed -1", "--seed"),
    ("validate-min-images-negative", "validate {d}/samples --min-images -3", "--min-images"),
    ("recover-size-negative", "recover {d}/samples {d}/rec --size -16", "--size"),
    ("recover-footprint-inf", "recover {d}/samples {d}/rec --footprint inf", "--footprint"),
    ("recover-footprint-huge", "recover {d}/samples {d}/rec --footprint 3", "--footprint"),
    ("recover-images-text", "recover {d}/samples {d}/rec --images 1,x", "--images"),
    ("recover-crop-short", "recover {d}/samples {d}/rec --crop 1,2,3", "--crop"),
    ("synth-height-size-zero", "synth-height {d}/h.exr {d}/o.exr --size 0", "--size"),
    ("synth-height-detrend-negative", "synth-height {d}/h.exr {d}/o.exr --detrend -1", "--detrend"),
    ("synthesize-refs-zero", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --refs 0", "--refs"),
    ("synthesize-workers-huge", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --workers 100000", "--workers"),
    ("synthesize-calibration-nan", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --calibration nan",
     "--calibration"),
    ("synthesize-calibration-above-1", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --calibration 2",
     "--calibration"),
    ("synthesize-calibration-level-unknown",
     "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --calibration-level mean", "--calibration-level"),
    ("synthesize-gain-max-below-1", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --gain-max 0.5",
     "--gain-max"),
    ("synthesize-part-level-unknown", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --part-level mean",
     "--part-level"),
    ("synthesize-coherence-negative", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --coherence -1",
     "--coherence"),
    ("synthesize-size-text", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --size big", "--size"),
    ("synthesize-grid-bad", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --grid 0x-3", "0x-3"),
    ("synthesize-relief-negative", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --template-relief -1",
     "--template-relief"),
    ("synthesize-relief-text", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --template-relief flat",
     "--template-relief"),
    ("synthesize-layout-unknown", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --layout-copy maybe",
     "--layout-copy"),
    ("demo-workers-zero", "demo {d}/demo --workers 0", "--workers"),
    ("demo-grid-text", "demo {d}/demo --grid lots", "lots"),
    ("demo-detrend-huge", "demo {d}/demo --detrend 99", "--detrend"),
    ("run-size-small", "run {d}/samples {d}/run --size 4", "--size"),
    ("compress-components-zero", "compress {d}/small.btf {d}/c.btf --components 0", "--components"),
    ("compress-components-negative", "compress {d}/small.btf {d}/c.btf --components -5", "--components"),
    ("scene-assets-size-negative", "scene-assets {d}/assets --size -64", "--size"),
    # choices
    ("capture-material-unknown", "capture marble {d}/cap", "marble"),
    ("demo-material-unknown", "demo {d}/demo --material marble", "marble"),
    ("recover-method-unknown", "recover {d}/samples {d}/rec --method magic", "--method"),
    ("import-layout-unknown", "import zip {d}/samples", "layout"),
    ("render-variant-unknown", "render {d}/broken.xml -o {d}/o.exr --variant cuda_nonsense", "cuda_nonsense"),
    ("render-variant-spectral", "render {d}/broken.xml -o {d}/o.exr --variant scalar_spectral", "scalar_spectral"),
    ("render-variant-polarized", "render {d}/broken.xml -o {d}/o.exr --variant llvm_ad_spectral_polarized",
     "llvm_ad_spectral_polarized"),
    ("run-grid-negative-separate", "run {d}/samples {d}/run --grid -3x8", "-3x8"),
    ("calibrate-brdf-unknown", "calibrate {d}/small.btf --brdf curet:999 {d}/cal.btf", "999"),
    # missing files, a folder as a file, a file as a folder
    ("info-missing", "info {d}/nothing.btf", "nothing.btf"),
    ("info-file-as-btf", "info {d}/afile.txt", "afile.txt"),
    ("validate-missing", "validate {d}/nothing", "nothing"),
    ("validate-file-as-folder", "validate {d}/afile.txt", "afile.txt"),
    ("import-curet-empty", "import curet {d}/curet_like --out {d}/imp", "curet_like"),
    ("import-lights-missing-list", "import lights {d}/adir --out {d}/imp", "adir"),
    ("capture-height-missing", "capture pebbles {d}/cap --height {d}/nothing.exr", "nothing.exr"),
    ("capture-height-folder", "capture pebbles {d}/cap --height {d}/adir", "adir"),
    ("capture-conditions-bad-file", "capture pebbles {d}/cap --conditions {d}/settings_bad.txt",
     "settings_bad.txt"),
    ("recover-light-list-folder", "recover {d}/lightlist {d}/rec", "mitsuba-btf import lights"),
    ("synthesize-curet-folder", "synthesize {d}/curet_folder --height {d}/h.exr {d}/o.btf", "mitsuba-btf import curet"),
    ("recover-samples-missing", "recover {d}/nothing {d}/rec", "nothing"),
    ("recover-samples-file", "recover {d}/afile.txt {d}/rec", "afile.txt"),
    ("synth-height-missing", "synth-height {d}/nothing.exr {d}/o.exr", "nothing.exr"),
    ("synth-height-folder-as-file", "synth-height {d}/adir {d}/o.exr", "adir"),
    ("synth-height-out-folder", "synth-height {d}/h.exr {d}/adir", "adir"),
    ("synthesize-samples-missing", "synthesize {d}/nothing --height {d}/h.exr {d}/o.btf", "nothing"),
    ("synthesize-height-missing", "synthesize {d}/samples --height {d}/nothing.exr {d}/o.btf", "nothing.exr"),
    ("synthesize-height-folder", "synthesize {d}/samples --height {d}/adir {d}/o.btf", "adir"),
    ("synthesize-settings-bad", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --settings {d}/settings_bad.txt",
     "settings_bad.txt"),
    ("synthesize-settings-missing", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --settings {d}/none.txt",
     "none.txt"),
    ("synthesize-coords-missing", "synthesize {d}/samples --height {d}/h.exr {d}/o.btf --coords {d}/none.exr",
     "none.exr"),
    ("run-samples-missing", "run {d}/nothing {d}/run", "nothing"),
    ("run-samples-file", "run {d}/afile.txt {d}/run", "afile.txt"),
    ("compress-src-missing", "compress {d}/nothing.btf {d}/c.btf", "nothing.btf"),
    ("calibrate-brdf-missing", "calibrate {d}/small.btf --brdf {d}/none.dat {d}/cal.btf", "none.dat"),
    ("render-scene-missing", "render {d}/none.xml -o {d}/o.exr", "none.xml"),
    ("render-scene-folder", "render {d}/adir -o {d}/o.exr", "adir"),
    ("render-out-not-exr", "render {d}/broken.xml -o {d}/o.png", "o.png"),
    ("render-define-bad", "render {d}/broken.xml -o {d}/o.exr -D novalue", "novalue"),
    ("scene-assets-btf-missing", "scene-assets {d}/assets --btf pebbles={d}/nothing.btf", "nothing.btf"),
    ("scene-assets-btf-form", "scene-assets {d}/assets --btf pebbles", "--btf"),
    ("scene-assets-btf-name", "scene-assets {d}/assets --btf .hidden={d}/small.btf", "argument --btf: .hidden"),
    ("ubo-import-missing", "ubo import {d}/nothing.zip {d}/u.btf", "nothing.zip"),
    ("ubo-export-missing", "ubo export {d}/nothing.btf {d}/u.zip", "nothing.btf"),
    ("pack-missing", "pack {d}/nothing.btf", "nothing.btf"),
    ("pack-bad-json", "pack {d}/badjson.btf", "btf.json"),
    # unreadable or corrupt inputs
    ("synth-height-truncated-exr", "synth-height {d}/truncated.exr {d}/o.exr", "truncated.exr"),
    ("synth-height-garbage-exr", "synth-height {d}/garbage.exr {d}/o.exr", "garbage.exr"),
    ("capture-albedo-truncated-png", "capture pebbles {d}/cap --height {d}/h.exr --albedo {d}/truncated.png",
     "truncated.png"),
    ("synthesize-height-truncated", "synthesize {d}/samples --height {d}/truncated.exr {d}/o.btf", "truncated.exr"),
    ("synthesize-albedo-truncated", "synthesize {d}/samples --height {d}/h.exr --albedo {d}/truncated.exr {d}/o.btf",
     "truncated.exr"),
    ("info-bad-json", "info {d}/badjson.btf", "btf.json"),
    ("info-wrong-fields", "info {d}/fields.btf", "btf.json"),
    ("compress-wrong-fields", "compress {d}/fields.btf {d}/c.btf", "btf.json"),
    ("ubo-export-bad-json", "ubo export {d}/badjson.btf {d}/u.zip", "btf.json"),
    ("ubo-import-not-zip", "ubo import {d}/notzip.zip {d}/u.btf", "notzip.zip"),
    ("ubo-import-bad-member", "ubo import {d}/badmember.zip {d}/u.btf", "badmember.zip"),
    ("render-broken-xml", "render {d}/broken.xml -o {d}/o.exr", "broken.xml"),
    # outputs: existing, unwritable (a file as a parent), inside the input
    ("capture-out-exists", "capture pebbles {d}/samples", "samples"),
    ("capture-out-under-file", "capture pebbles {d}/afile.txt/cap", "afile.txt"),
    ("recover-out-under-file", "recover {d}/samples {d}/afile.txt/rec", "afile.txt"),
    ("recover-out-inside-input", "recover {d}/samples {d}/samples/rec", "samples"),
    ("synth-height-out-under-file", "synth-height {d}/h.exr {d}/afile.txt/o.exr", "afile.txt"),
    ("synthesize-out-exists", "synthesize {d}/samples --height {d}/h.exr {d}/small.btf", "small.btf"),
    ("synthesize-out-under-file", "synthesize {d}/samples --height {d}/h.exr {d}/afile.txt/o.btf", "afile.txt"),
    ("synthesize-out-inside-input", "synthesize {d}/samples --height {d}/h.exr {d}/samples/o.btf", "samples"),
    ("demo-out-file", "demo {d}/afile.txt", "afile.txt"),
    ("run-out-file", "run {d}/samples {d}/afile.txt", "afile.txt"),
    ("run-out-inside-input", "run {d}/samples {d}/samples/run", "samples"),
    ("compress-dst-exists", "compress {d}/small.btf {d}/adir", "adir"),
    ("compress-dst-inside-src", "compress {d}/small.btf {d}/small.btf/c.btf", "small.btf"),
    ("calibrate-dst-exists", "calibrate {d}/small.btf --brdf curet:1 {d}/adir", "adir"),
    ("render-out-under-file", "render {d}/broken.xml -o {d}/afile.txt/o.exr", "afile.txt"),
    ("scene-assets-folder-is-file", "scene-assets {d}/afile.txt", "afile.txt"),
    ("ubo-export-dst-exists", "ubo export {d}/small.btf {d}/afile.txt", "afile.txt"),
    ("ubo-import-dst-exists", "ubo import {d}/badmember.zip {d}/small.btf", "small.btf"),
    ("import-out-under-file", "import curet {d}/curet_like --out {d}/afile.txt/x", "afile.txt"),
]


@pytest.mark.parametrize("case, argv, names", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_exit_2_and_writes_nothing(box, capfd, case, argv, names):
    before = _tree(box)
    args = argv.format(d=box).split()
    try:
        rc = cli.main(args)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    out, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, f"{case}: exit {rc}; stderr: {err!r}"
    assert len(lines) == 1, f"{case}: {len(lines)} lines on stderr: {err!r}"
    assert names in lines[0], f"{case}: {lines[0]!r} does not name {names!r}"
    assert "Traceback" not in err and out == "", f"{case}: stdout {out!r}"
    assert _tree(box) == before, f"{case}: wrote or changed files"


def test_every_sub_command_is_in_the_harness():
    sub = next(a for a in cli.build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    covered = {c[1].split()[0] for c in CASES}
    assert set(sub.choices) <= covered, set(sub.choices) - covered


def test_a_resume_refusal_names_each_differing_option_with_both_values(tmp_path, capfd):
    from mitsuba_btf.io.btf import BTF
    from mitsuba_btf.pipeline import Pipeline, PipelineConfig
    p = Pipeline(tmp_path / "demo", PipelineConfig(demo=True, grid=(3, 8), detrend=2), progress=False)
    p._save()
    assert cli.main(["demo", str(tmp_path / "demo"), "--grid", "2x4", "--detrend", "1", "--quiet"]) == 2
    err = capfd.readouterr().err.strip()
    assert "grid: [3, 8] there, [2, 4] now" in err and "detrend: 2 there, 1 now" in err, err
    assert "workers" not in err  # the worker count changes speed, not results
    BTF.create(tmp_path / "a.btf", regular_grid(2, 4), (4, 4, 3))
    with pytest.raises(Exception, match=r"image shape \[4, 4, 3\] there, \[8, 8, 3\] now"):
        BTF.create(tmp_path / "a.btf", regular_grid(2, 4), (8, 8, 3), resume=True)
    with pytest.raises(Exception, match=r"settings differ \(64 there, 16 now"):
        BTF.create(tmp_path / "a.btf", regular_grid(1, 4), (4, 4, 3), resume=True)


HOLDER = """
import sys, time
from mitsuba_btf.synthesis import synthesize_btf
if __name__ == "__main__":
    d = sys.argv[1]
    synthesize_btf(d + "/samples", d + "/h.exr", sys.argv[2], settings="grid:2x4", workers=1, progress=False,
                   resume=True, callback=lambda i: (print("wrote", i, flush=True), time.sleep(0.3)))
"""


def test_a_second_writer_is_refused_while_the_first_runs_and_a_killed_one_leaves_no_stale_lock(box, tmp_path):
    import signal
    import subprocess
    import sys
    from mitsuba_btf.io.atomic import exclusive_writer
    from mitsuba_btf.io.btf import BTF
    from conftest import run_cli
    out = tmp_path / "o.btf"
    script = tmp_path / "holder.py"
    script.write_text(HOLDER)
    first = subprocess.Popen([sys.executable, str(script), str(box), str(out)], stdout=subprocess.PIPE, text=True,
                             start_new_session=True)
    assert first.stdout.readline().startswith("wrote"), "the first writer did not start"
    args = ("synthesize", box / "samples", "--height", box / "h.exr", out, "--grid", "2x4", "--resume", "--quiet")
    r = run_cli(*args)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and f"process {first.pid}" in lines[0], r.stderr
    os.killpg(first.pid, signal.SIGKILL)
    first.wait()
    assert (out / ".lock").exists()  # left by the kill, and not in the way:
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    assert BTF.open(out).missing() == [] and not (out / ".lock").exists()
    # A run into a folder another process writes is refused the same way, before it writes anything.
    run_out = tmp_path / "run"
    run_out.mkdir()
    with exclusive_writer(run_out):
        r = run_cli("run", box / "samples", run_out, "--quiet")
        assert r.returncode == 2 and f"process {os.getpid()}" in r.stderr, r.stderr
        assert sorted(p.name for p in run_out.iterdir()) == [".lock"]


def test_the_readme_example_outputs_are_git_ignored():
    """What the README's commands write into the checkout stays out of `git status`."""
    import shutil
    import subprocess
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    names = ["demo_out/index.html", "demo_coh/material.btf/btf.json", "rock_out/index.html", "assets/a.exr",
             "fig10.exr", "fig10.png", "out/x", "eval_scene_out/results.json", "pebbles.btf/btf.json"]
    r = subprocess.run(["git", "check-ignore", "--no-index", *names], cwd=root, capture_output=True, text=True)
    assert sorted(r.stdout.split()) == sorted(names), r.stdout


def test_library_errors_name_parameters_and_the_command_line_names_flags(box, tmp_path, capfd):
    from mitsuba_btf.errors import InputError
    from mitsuba_btf.render.capture import capture
    with pytest.raises(InputError, match=r"^spp: must be >= 1, got 0$") as e:
        capture("pebbles", tmp_path / "c", curet_conditions()[:2], size=8, spp=0, progress=False)
    assert e.value.param == "spp" and "--" not in str(e.value)
    assert cli.flag("spp") == "--spp" and cli.flag("btfs") == "--btf" and cli.flag("min_images") == "--min-images"
    assert cli.main(["run", str(box / "samples"), str(tmp_path / "d"), "--size", "16", "--detrend", "8", "--quiet"]) == 2
    err = capfd.readouterr().err.strip()
    assert err.startswith("mitsuba-btf: error: argument --detrend: detrend order 8 needs at least"), err
    assert not (tmp_path / "d").exists()
