"""The static HTML report and its BTF viewer (mitsuba_btf.report).

The browser checks load the page in headless Chromium (``/usr/bin/chromium``)
with ``--dump-dom``: a copy of ``index.html`` gets a small hook script that
records errors, waits for the viewer, moves a slider through the DOM, and
writes what it saw (weights, canvas pixels) into a ``<pre>`` of the dumped DOM.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

from mitsuba_btf.directions import eq8_weights, regular_grid
from mitsuba_btf.io.btf import BTF
from mitsuba_btf.io.images import read_image, srgb_to_linear, write_png
from mitsuba_btf.report import build_atlas, write_atlas, write_report
from mitsuba_btf.report.atlas import tile_shape
from mitsuba_btf.report.html import format_cell

CHROMIUM = Path("/usr/bin/chromium")
SHAPE = (16, 16, 3)
MOVED_LIGHT_THETA = 61.5  # the hook moves the light-θ slider here


def _setting_image(s: np.ndarray, yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
    """A linear image that differs clearly per setting: brightness from light θ, hue from light φ,
    a stripe pattern from the view."""
    vt, vp, lt, lp = np.radians(s)
    stripes = 0.5 + 0.5 * np.cos(2 * np.pi * (xx * np.cos(vp) + yy * np.sin(vp)) / (4 + 8 * vt))
    bright = 0.05 + 0.9 * np.cos(lt) ** 2
    hue = 0.5 + 0.5 * np.array([np.cos(lp), np.cos(lp - 2.1), np.cos(lp + 2.1)])
    return (bright * (0.3 + 0.7 * stripes)[..., None] * hue).astype(np.float32)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A tiny BTF (regular 2x4 grid: 64 settings, 16x16 RGB) and a report built from it."""
    root = tmp_path_factory.mktemp("report")
    settings = regular_grid(2, 4)
    btf = BTF.create(root / "tiny.btf", settings, SHAPE, {"material": "synthetic test"}, pixel_type="float")
    yy, xx = np.mgrid[0:SHAPE[0], 0:SHAPE[1]].astype(np.float64)
    for i, s in enumerate(settings):
        btf.write(i, _setting_image(s, yy, xx))
    out = root / "out"
    write_png(out / "figs" / "inside.png", _setting_image(settings[5], yy, xx))
    outside = root / "elsewhere" / "outside.png"
    write_png(outside, _setting_image(settings[40], yy, xx))
    sections = [
        {"title": "Fig. 3 — inputs and recovered height", "text": "First paragraph.\n\nSecond <b>one</b>.",
         "images": [{"path": "figs/inside.png", "caption": "inside OUT"},
                    {"path": str(outside), "caption": "copied from outside"},
                    {"path": "figs/nope.png", "caption": "this one is missing"}]},
        {"title": "Measurements", "text": "Timings.",
         "table": {"columns": ["method", "RMSE", "time (s)", "n"],
                   "rows": [["ours", 0.0123456, 12.5, 64], ["baseline", float("nan"), None, 3]]}},
    ]
    index = write_report(out, sections, btf_path=root / "tiny.btf", viewer_m=4, viewer_gamma=8.0,
                         title="Tiny report")
    return {"root": root, "out": out, "index": index, "settings": settings, "btf": root / "tiny.btf"}


def test_files_and_page(report):
    out, index = report["out"], report["index"]
    assert index == out / "index.html" and index.is_file()
    for f in ("viewer/viewer.js", "viewer/btf-data.js", "viewer/atlas-000.png"):
        assert (out / f).is_file(), f
    page = index.read_text(encoding="utf-8")
    assert "<title>Tiny report</title>" in page
    assert 'src="figs/inside.png"' in page
    copied = list((out / "assets").glob("outside-*.png"))
    assert len(copied) == 1 and f'src="assets/{copied[0].name}"' in page
    assert "Image not found: figs/nope.png" in page and 'class="missing"' in page
    assert "Second &lt;b&gt;one&lt;/b&gt;." in page                      # text is escaped
    assert "0.012346" in page and "—" in page                             # table cells formatted
    assert page.count("<figure") == 3 and 'id="figure-list"' in page
    for n in ("1. Fig. 3", "2. Measurements", "3. BTF viewer"):
        assert n in page
    # nothing external: every src/href is relative, a fragment or a data: URI
    for url in re.findall(r'(?:src|href)="([^"]*)"', page):
        assert not re.match(r"[a-z]+:|//", url), url


def test_atlas_matches_btf(report):
    atlas = build_atlas(report["btf"])
    assert len(atlas) == 64 and atlas.tile == (16, 16) and not atlas.skipped
    btf = BTF.open(report["btf"])
    from mitsuba_btf.io.images import tonemap
    for k in (0, 17, 63):
        assert np.array_equal(atlas.tile_image(k), tonemap(btf.image_at(k), atlas.exposure))
    sheet = read_image(report["out"] / "viewer" / "atlas-000.png")
    assert sheet.shape == atlas.sheets[0].shape
    text = (report["out"] / "viewer" / "btf-data.js").read_text()
    data = json.loads(text[text.index("{"):text.rindex("}") + 1])
    assert np.array_equal(np.array(data["settings"]), report["settings"])
    assert data["m"] == 4 and data["gamma"] == 8.0 and data["sheets"][0]["src"].startswith("data:image/png")


def test_tile_shape_and_downscale(report):
    assert tile_shape((16, 16), 64) == (16, 16)                  # never upscaled
    assert tile_shape((512, 256), 10) == (128, 64)               # longest side <= 128
    h, w = tile_shape((256, 256), 3600)                          # 3600 tiles within the pixel budget
    assert h == w and 3600 * h * w <= (1 << 23) + 3600 * (2 * h + 1)
    atlas = build_atlas(report["btf"], max_px=8)
    assert atlas.tile == (8, 8) and atlas.sheets[0].shape == (64, 64, 3)
    btf = BTF.open(report["btf"])
    mean_src = btf.image_at(3).mean(axis=(0, 1)) * atlas.exposure
    mean_tile = srgb_to_linear(atlas.tile_image(3) / 255.0).mean(axis=(0, 1))
    assert np.allclose(mean_tile, np.clip(mean_src, 0, 1), atol=0.02)   # downscaled in linear light


def test_missing_btf_is_a_note(tmp_path):
    index = write_report(tmp_path, [{"title": "Only", "images": ["gone.png"]}], btf_path=tmp_path / "no.btf")
    page = index.read_text()
    assert "BTF viewer unavailable" in page and "viewer.js" not in page


def test_format_cell():
    assert format_cell(3) == ("3", True)
    assert format_cell(0.5) == ("0.5", True)
    assert format_cell(None) == ("—", False)
    assert format_cell(np.float32(2.0))[1]
    assert format_cell("x") == ("x", False)


# -- in the browser ------------------------------------------------------------------

HOOK_HEAD = """<script>
window.__errors = [];
window.addEventListener("error", function (e) { window.__errors.push(String(e.message || e)); });
window.addEventListener("unhandledrejection", function (e) { window.__errors.push("rejection: " + e.reason); });
(function () { var ce = console.error; console.error = function () {
  window.__errors.push("console.error: " + Array.prototype.join.call(arguments, " ")); ce.apply(console, arguments); }; })();
</script>
"""

HOOK_BODY = """<script>
(async function () {
  var out = {};
  function snapshot() {
    var cv = document.getElementById("btf-canvas");
    var px = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
    var sum = 0, hash = 0;
    for (var i = 0; i < px.length; i++) { sum += px[i]; hash = (hash * 31 + px[i]) >>> 0; }
    return { w: cv.width, h: cv.height, sum: sum, hash: hash, pixels: Array.from(px),
             state: JSON.parse(document.getElementById("btf-viewer").getAttribute("data-state")) };
  }
  try {
    await window.btfViewer.ready;
    out.before = snapshot();
    var s = document.getElementById("btf-lt");
    s.value = "%(lt)s";
    s.dispatchEvent(new Event("input", { bubbles: true }));
    out.after = snapshot();
    out.rows = document.querySelectorAll("#btf-weights tbody tr").length;
    out.status = document.querySelector(".btf-status").textContent;
  } catch (e) { out.hookError = String(e && e.stack || e); }
  out.errors = window.__errors;
  var pre = document.createElement("pre");
  pre.id = "test-result";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
})();
</script>
"""


def _run_chromium(page: Path) -> dict:
    """Load ``page`` headless, return the hook's JSON from the dumped DOM."""
    profile = tempfile.mkdtemp(prefix="chromium-profile-")
    try:
        cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
               "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-dev-shm-usage", f"--user-data-dir={profile}",
               "--virtual-time-budget=5000", "--dump-dom", page.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    m = re.search(r'<pre id="test-result">(.*?)</pre>', proc.stdout, re.S)
    assert m, f"no hook result in the DOM (rc {proc.returncode}); stderr:\n{proc.stderr[-3000:]}"
    return json.loads(html.unescape(m.group(1)))


def _blend_like_page(atlas, tiles, w) -> np.ndarray:
    """What the page should show: sRGB tiles decoded, weighted in linear light, re-encoded."""
    from mitsuba_btf.io.images import linear_to_srgb
    acc = sum(wk * srgb_to_linear(atlas.tile_image(int(k)) / 255.0).astype(np.float64)
              for k, wk in zip(tiles, w))
    return np.round(linear_to_srgb(acc) * 255.0)


def _need_chromium() -> None:
    if not CHROMIUM.exists():
        reason = f"{CHROMIUM} not found: browser checks of the report skipped (apt-get install chromium)"
        warnings.warn(reason)
        pytest.skip(reason)


def _probe(out: Path) -> dict:
    """Load ``out/index.html`` with the hooks (errors, slider move) in Chromium."""
    page = (out / "index.html").read_text(encoding="utf-8")
    page = page.replace("<head>", "<head>\n" + HOOK_HEAD, 1)
    page = page.replace("</body>", HOOK_BODY % {"lt": MOVED_LIGHT_THETA} + "</body>", 1)
    probe = out / "index_probe.html"
    probe.write_text(page, encoding="utf-8")
    try:
        res = _run_chromium(probe)
    finally:
        probe.unlink()
    assert "hookError" not in res, res.get("hookError")
    assert res["errors"] == [], res["errors"]
    return res


def _assert_canvas_is_blend(snap: dict, atlas) -> None:
    want = _blend_like_page(atlas, snap["state"]["tiles"], snap["state"]["w"])
    got = np.array(snap["pixels"]).reshape(snap["h"], snap["w"], 4)[..., :3]
    assert np.abs(got - want).max() <= 1


def test_viewer_in_chromium(report):
    _need_chromium()
    res = _probe(report["out"])
    before, after = res["before"], res["after"]
    assert (before["w"], before["h"]) == (16, 16)
    px = np.array(before["pixels"]).reshape(16, 16, 4)
    assert np.all(px[..., 3] == 255) and px[..., :3].max() > 32 and px[..., :3].std() > 2  # non-empty
    assert after["hash"] != before["hash"] and after["sum"] != before["sum"]  # the slider moved the image
    assert res["rows"] == 4 and "4 nearest of 64" in res["status"]

    # the page's Eq. 6 / Eq. 8 agree with directions.eq8_weights
    settings = report["settings"]
    target = np.array(after["state"]["target"])
    assert np.allclose(target, [settings[0][0], settings[0][1], MOVED_LIGHT_THETA, settings[0][3]])
    idx, w, dist = eq8_weights(target, settings, m=4, beta=1.0, gamma=8.0)
    assert after["state"]["index"] == idx[0].tolist()
    np.testing.assert_allclose(after["state"]["w"], w[0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(after["state"]["dist"], dist[0], atol=1e-9, rtol=0)
    idx0, w0, _ = eq8_weights(before["state"]["target"], settings, m=4)
    assert before["state"]["index"] == idx0[0].tolist()
    np.testing.assert_allclose(before["state"]["w"], w0[0], atol=1e-6, rtol=0)

    # the canvas is the linear-light blend of the atlas tiles (to one 8-bit level)
    atlas = build_atlas(report["btf"])
    _assert_canvas_is_blend(before, atlas)
    _assert_canvas_is_blend(after, atlas)


def test_viewer_multi_sheet_in_chromium(report, tmp_path):
    """Tiles spread over many sheets (2 x 2 tiles each) land where the page looks for them."""
    _need_chromium()
    out = tmp_path / "out"
    shutil.copytree(report["out"], out)
    atlas = build_atlas(report["btf"], max_sheet_px=40)
    assert len(atlas.sheets) == 16 and atlas.cols == 2
    write_atlas(atlas, out / "viewer")
    res = _probe(out)
    assert res["after"]["hash"] != res["before"]["hash"]
    _assert_canvas_is_blend(res["before"], atlas)
    _assert_canvas_is_blend(res["after"], atlas)
