"""Benchmark of geometry recovery (paper Sec. 4): ``hfs`` vs ``hfs-basic`` vs ``ps``.

Prints every figure it measures:

1. Ground-truth captures (``mitsuba_btf.render.capture``: Mitsuba, cast
   shadows, interreflection, GGX highlights for rough plastic) of four
   materials, 200² patches, under the 205 CUReT conditions (rectified).
   The same 4 auto-picked images go to every method.  Mean normal angular
   error (3-pixel border left out) and height RMSE after removing the best
   least-squares scale and plane.  The parameters of ``hfs`` were tuned on
   seeds 0 and 3 only (the smallest worst ratio over the eight captures);
   seeds 1 and 2 (default) are the report.  Two reference rows
   separate what the energy does from what re-registration does:
   ``hfs-noplx`` (hfs without the height-aware parallax correction) and
   ``ps+plx`` (Woodham with the same parallax correction, iterated).
2. Real photographs (/work/shared/data/psm): the gray sphere (true normals
   from the fitted circle of its mask) and a 200² patch of the rock, with a
   shaded relief of the recovered height and the albedo next to an input.
   With ``--sphere-ablation`` (2c): the sphere recovered by hfs with each of its
   extensions over hfs-basic switched off alone, its error by ring of the radius.
3. Time: median of 3 recoveries of a 200² patch from 4 images.
4. Held-out surface families (``scripts/heldout_surfaces.py``: creased sheets, ridged rock,
   woven fabric, brushed metal, stepped relief; albedo variation and gloss) rendered by the
   independent numpy renderer (:mod:`mitsuba_btf.render.independent`, not Mitsuba, not
   ``materials``), 12 lights, frontal view; seed 0 of each family is for tuning, seeds 1 and 2
   are the report.  Normal errors against the renderer's own surface normals; per set, hfs's error
   by pixel class (shadow, highlight, crease, flat), its slope RMS and lobe against the truth, and
   an error map ``OUT/heldout/error_FAMILY_sSEED.png`` (error | classes).

Usage::

    .venv/bin/python scripts/bench_recover.py [OUT] [--seeds 1,2] [--tune-seeds 0,3] [--spp 16]
        [--skip captures,photos,time,heldout] [--sphere-ablation]

OUT (default /tmp/bench_recover) holds the captures (cached between runs)
and the PNGs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_erosion, gaussian_filter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mitsuba_btf.directions import angles_to_vector, curet_conditions  # noqa: E402
from mitsuba_btf.io.images import read_image, to_gray, write_png  # noqa: E402
from mitsuba_btf.io.samples import import_light_list, load_sample_set  # noqa: E402
from mitsuba_btf.recovery import HFSParams, choose_images, recover  # noqa: E402
from mitsuba_btf.recovery.integrate import integrate_normals, remove_plane  # noqa: E402
from mitsuba_btf.recovery.photometric_stereo import woodham  # noqa: E402
from mitsuba_btf.recovery.registration import parallax_offsets, undo_parallax  # noqa: E402
from mitsuba_btf.recovery.select import lights_of  # noqa: E402
from mitsuba_btf.surface import angular_error_deg, normals_from_height  # noqa: E402

MATERIALS = ("pebbles", "roughplastic", "plaster", "terrycloth")
PSM = ROOT.parent / "shared" / "data" / "psm"
BORDER = 3


def height_rmse(truth: np.ndarray, rec: np.ndarray, mask=None) -> float:
    """RMSE of ``truth`` against ``s · rec + a x + b y + c`` (best s, a, b, c), pixel units."""
    H, W = truth.shape
    y, x = np.mgrid[0:H, 0:W].astype(float)
    sel = np.ones((H, W), bool) if mask is None else mask
    A = np.stack([rec[sel], x[sel], y[sel], np.ones(sel.sum())], 1).astype(float)
    c = np.linalg.lstsq(A, truth[sel].astype(float), rcond=None)[0]
    return float(np.sqrt(np.mean((truth[sel] - A @ c) ** 2)))


def ps_with_parallax(s, idx, rounds: int = 3) -> np.ndarray:
    """Reference: Woodham normals with the hfs method's height-aware re-registration, iterated."""
    I = np.stack([to_gray(s.image(i)) for i in idx]).astype(float)
    L = lights_of(s.settings[idx])
    t = parallax_offsets(s.settings[idx, :2])
    n, _ = woodham(I, L)
    for _ in range(rounds):
        n, _ = woodham(undo_parallax(I, remove_plane(integrate_normals(n)), t), L)
    return n


def ensure_capture(out: Path, material: str, seed: int, spp: int) -> Path:
    folder = out / "captures" / f"{material}_s{seed}"
    if not (folder / "samples.json").is_file():
        from mitsuba_btf.render.capture import capture
        t = time.perf_counter()
        capture(material, folder, curet_conditions(), size=200, seed=seed, spp=spp, progress=False, overwrite=True)
        print(f"  (captured {material} seed {seed}: 205 images, {time.perf_counter() - t:.0f} s)", flush=True)
    return folder


def bench_captures(out: Path, seeds, tune_seeds, spp: int) -> dict:
    print("\n== 1. Ground-truth captures: 200² patches, 205 CUReT conditions, rectified, "
          f"spp {spp}; 4 auto-picked images, the same for every method ==")
    print(f"   hfs parameters were tuned on seeds {list(tune_seeds)} only; seeds {list(seeds)} are held out.")
    inner = np.s_[BORDER:-BORDER, BORDER:-BORDER]
    rows = {}
    hdr = f"{'seed':>4} {'material':12s} {'method':10s} {'normal err °':>12s} {'height RMSE':>11s} {'÷ ps':>6s}"
    for seed in list(tune_seeds) + [s for s in seeds if s not in tune_seeds]:
        tag = "tuning" if seed in tune_seeds else "held out"
        print(f"\n-- seed {seed} ({tag}) --\n{hdr}")
        for m in MATERIALS:
            folder = ensure_capture(out, m, seed, spp)
            s = load_sample_set(folder)
            nt = read_image(folder / "truth" / "normals.exr")
            ht = read_image(folder / "truth" / "height.exr")
            idx = choose_images(s, "auto")
            res = {}
            for name, meth, params in (("ps", "ps", None), ("ps-robust", "ps-robust", None),
                                       ("hfs-basic", "hfs-basic", None), ("hfs", "hfs", None),
                                       ("hfs-noplx", "hfs", HFSParams(parallax=False))):
                r = recover(s, images=idx, method=meth, params=params)
                res[name] = (angular_error_deg(r.normals[inner], nt[inner]), height_rmse(ht[inner], r.height[inner]))
            n = ps_with_parallax(s, idx)
            res["ps+plx"] = (angular_error_deg(n[inner], nt[inner]),
                             height_rmse(ht[inner], integrate_normals(n)[inner]))
            for name, (e, h) in res.items():
                print(f"{seed:>4} {m:12s} {name:10s} {e:12.2f} {h:11.3f} {e / res['ps'][0]:6.2f}")
            # What losing sub-pixel relief costs: the true heights blurred by a 1-pixel Gaussian.
            blur = normals_from_height(gaussian_filter(ht.astype(float), 1.0, mode="wrap"))
            print(f"{'':>4} {'':12s} (truth blurred σ=1 px: {angular_error_deg(blur[inner], nt[inner]):.2f}°)")
            print(f"{'':>4} {'':12s} images {idx}: " + ", ".join(
                f"v({c[0]:.0f},{c[1]:.0f}) l({c[2]:.0f},{c[3]:.0f})" for c in s.settings[idx]), flush=True)
            rows[(seed, m)] = res
    held = [k for k in rows if k[0] not in tune_seeds]
    print("\n-- summary over held-out seeds: mean normal error (°) and hfs / ps --")
    for m in MATERIALS:
        ks = [k for k in held if k[1] == m]
        if not ks:
            continue
        mean = {n: np.mean([rows[k][n][0] for k in ks]) for n in rows[ks[0]]}
        rms = {n: np.mean([rows[k][n][1] for k in ks]) for n in rows[ks[0]]}
        worst = max(rows[k]["hfs"][0] / rows[k]["ps"][0] for k in ks)
        print(f"   {m:12s} ps {mean['ps']:5.2f}  ps-robust {mean['ps-robust']:5.2f}  hfs-basic {mean['hfs-basic']:5.2f}  "
              f"hfs {mean['hfs']:5.2f}  "
              f"(ratio mean {mean['hfs'] / mean['ps']:.2f}, worst seed {worst:.2f}; target ≤ 0.70)   "
              f"height RMSE ps {rms['ps']:.3f} hfs-basic {rms['hfs-basic']:.3f} hfs {rms['hfs']:.3f}")
    return rows


def sphere_truth(mask: np.ndarray):
    """Circle fitted (algebraic least squares) to the mask's boundary; normals of that sphere."""
    ys, xs = np.nonzero(mask ^ binary_erosion(mask))
    px, py = xs + 0.5, ys + 0.5
    A = np.stack([px, py, np.ones_like(px)], 1)
    c = np.linalg.lstsq(A, px ** 2 + py ** 2, rcond=None)[0]
    cx, cy = c[0] / 2, c[1] / 2
    r = float(np.sqrt(c[2] + cx ** 2 + cy ** 2))
    return cx, cy, r


def sphere_set(out: Path, enc: str):
    """The gray sphere's sample set, its crop ``(x, y, w, h)`` around the ball and the true normals and
    radius coordinates ``X, Y`` (units of the radius) on that crop."""
    folder = import_light_list(PSM / "gray", out=out / f"psm_gray_{enc}", encoding=enc)
    s = load_sample_set(folder)
    cx, cy, r = sphere_truth(s.mask())
    x0, y0, w = int(cx - r - 10), int(cy - r - 10), int(2 * r + 20)
    rr, cc = np.mgrid[0:w, 0:w]
    X = (cc + x0 + 0.5 - cx) / r
    Y = (cy - (rr + y0 + 0.5)) / r
    nt = np.dstack([X, Y, np.sqrt(np.clip(1 - X ** 2 - Y ** 2, 0, 1))])
    return s, (x0, y0, w, w), nt, X, Y, (cx, cy, r)


def bench_sphere(out: Path) -> None:
    print("\n== 2a. Real photographs: matte gray sphere (psm/gray), 4 auto-picked images ==")
    for enc in ("linear", "srgb"):
        s, crop, nt, X, Y, (cx, cy, r) = sphere_set(out, enc)
        idx = choose_images(s, "auto")
        print(f"   encoding {enc}: circle centre ({cx:.1f}, {cy:.1f}) radius {r:.1f} px; images {idx}")
        for m in ("ps", "ps-robust", "hfs-basic", "hfs"):
            res = recover(s, images=idx, method=m, crop=crop)
            inside = res.mask & (X ** 2 + Y ** 2 < 1)
            core = inside & (X ** 2 + Y ** 2 < 0.9 ** 2)
            print(f"      {m:10s} mean angular error {angular_error_deg(res.normals, nt, inside):6.2f}°  "
                  f"(inner 90% radius {angular_error_deg(res.normals, nt, core):6.2f}°)  {res.info['time_s']:.1f} s")
    print("   (The photos fit a Lambertian sphere far better read as linear values than sRGB-decoded;\n"
          "    import_light_list's default is srgb, so the linear rows are the calibrated ones.)")


#: hfs's extensions over hfs-basic, each switched off alone (``--sphere-ablation``): HFSParams changes.
SPHERE_ABLATION = {
    "robust weights off (outlier weight 1)": {"outlier_weight": 1.0},
    "edge-adaptive λ off": {"edge_scale": 1e9},
    "pixel footprint off": {"footprint": 0.0},
    "parallax off": {"parallax": False},
    "no re-classification rounds": {"rounds": 0},
    "one pyramid level": {"levels": 1},
}


def bench_sphere_ablation(out: Path) -> None:
    """Where hfs loses to hfs-basic on the gray sphere: its error by ring of the radius, with each
    extension switched off alone (the gloss choice kept as the default's)."""
    from dataclasses import replace

    from mitsuba_btf.recovery import HFSParams
    print("\n== 2c. The gray sphere (linear): hfs with one extension off at a time, error by ring of the radius ==")
    s, crop, nt, X, Y, _ = sphere_set(out, "linear")
    idx = choose_images(s, "auto")
    R2 = X ** 2 + Y ** 2
    rings = ((0, 0.5), (0.5, 0.8), (0.8, 0.9), (0.9, 1.0))
    runs = [("hfs-basic", "hfs-basic", None), ("hfs (default)", "hfs", {})]
    runs += [(name, "hfs", kw) for name, kw in SPHERE_ABLATION.items()]
    print(f"   {'':40s} all    " + "  ".join(f"{a:.1f}-{b:.1f}" for a, b in rings))
    for name, method, kw in runs:
        params = None if kw is None else replace(HFSParams(), **kw)
        res = recover(s, images=idx, method=method, crop=crop, params=params)
        inside = res.mask & (R2 < 1)
        ring = [angular_error_deg(res.normals, nt, inside & (R2 >= a * a) & (R2 < b * b)) for a, b in rings]
        print(f"   {name:40s} {angular_error_deg(res.normals, nt, inside):5.2f}° " + "  ".join(f"{e:6.2f}°" for e in ring),
              flush=True)


def shaded_relief(h: np.ndarray) -> np.ndarray:
    """Lambertian shading of the height minus its best plane, light from the upper left (45°, 135°)."""
    n = normals_from_height(remove_plane(h), periodic=False)
    return np.clip(n @ angles_to_vector(45.0, 135.0), 0, 1)


def best_window(mask: np.ndarray, size: int):
    """Top-left (x, y) of the size² window with the most mask pixels."""
    c = np.pad(np.cumsum(np.cumsum(mask.astype(np.int64), 0), 1), ((1, 0), (1, 0)))
    cover = c[size:, size:] - c[:-size, size:] - c[size:, :-size] + c[:-size, :-size]
    y, x = np.unravel_index(np.argmax(cover), cover.shape)
    return int(x), int(y), float(cover[y, x]) / size ** 2


def bench_rock(out: Path) -> None:
    print("\n== 2b. Real photographs: rock (psm/rock), 200² patch ==")
    folder = import_light_list(PSM / "rock", out=out / "psm_rock", encoding="linear")
    s = load_sample_set(folder)
    x, y, cover = best_window(binary_erosion(s.mask(), iterations=3), 200)
    res = recover(s, images="auto", method="hfs", crop=(x, y, 200, 200))
    idx = res.info["images"]
    inp = s.image(idx[0])[y:y + 200, x:x + 200]
    g = lambda a: np.repeat(np.asarray(a, float)[..., None], 3, 2) if a.ndim == 2 else np.asarray(a, float)
    rel = shaded_relief(res.height)
    alb = res.albedo / max(float(np.percentile(res.albedo, 99)), 1e-9)
    inp_n = inp / max(float(np.percentile(inp, 99)), 1e-9)
    sheet = np.concatenate([g(inp_n), g(rel), g(alb)], 1)
    write_png(out / "rock_input_relief_albedo.png", np.clip(sheet, 0, 1), linear=False)
    write_png(out / "rock_relief.png", rel, linear=False)
    write_png(out / "rock_albedo.png", np.clip(alb, 0, 1), linear=False)
    print(f"   crop x={x} y={y} 200x200 ({100 * cover:.0f}% inside the eroded mask), images {idx}, "
          f"height range {np.ptp(res.height[res.mask]):.1f} px, {res.info['time_s']:.1f} s")
    print(f"   wrote {out / 'rock_input_relief_albedo.png'} (input | shaded relief of the height minus its best plane | albedo), "
          f"{out / 'rock_relief.png'}, {out / 'rock_albedo.png'}")


def bench_time(out: Path, seed: int, spp: int) -> None:
    print("\n== 3. Time: 200² from 4 images (this machine: 2 cores, shared), median of 3 ==")
    folder = ensure_capture(out, "pebbles", seed, spp)
    s = load_sample_set(folder)
    idx = choose_images(s, "auto")
    recover(s, images=idx, method="hfs", gloss=True)  # loads (or compiles) the kernels: timed below
    for m, gloss in (("hfs", "auto"), ("hfs", False), ("hfs", True), ("hfs-basic", "auto"), ("ps", "auto")):
        wall, cpu = [], []
        for _ in range(3):
            t, c = time.perf_counter(), time.process_time()
            recover(s, images=idx, method=m, gloss=gloss)
            wall.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        label = m if m != "hfs" else f"hfs gloss {'auto' if gloss == 'auto' else ('on' if gloss else 'off')}"
        print(f"   {label:15s} wall median {statistics.median(wall):5.2f} s  (runs {', '.join(f'{w:.2f}' for w in wall)}; "
              f"cpu median {statistics.median(cpu):.2f} s)  target ≤ 5 s{'  (the default)' if gloss == 'auto' and m == 'hfs' else ''}")
    t = time.perf_counter()
    choose_images(s, "auto")
    print(f"   (auto-pick over all 205 images, not included above: {time.perf_counter() - t:.2f} s)")
    # The first recovery after an install compiles the energy kernels (numba); later processes load
    # them from numba's cache.  Both measured in fresh processes, the first with an empty cache.
    import os
    import subprocess
    import tempfile
    code = ("import time, sys; t = time.perf_counter(); from mitsuba_btf.recovery import recover; "
            f"recover({str(folder)!r}, images={list(map(int, idx))}); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        first, second = (float(subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True,
                                              text=True).stdout.split()[-1]) for _ in range(2))
    print(f"   a fresh process (import + load + recover, gloss auto): empty kernel cache {first:.1f} s "
          f"(compiles once per install), then {second:.1f} s")


#: Lights of the held-out renders: frontal view, three rings of four (θ 30°, 45°, 60°).
HELDOUT_SETTINGS = np.array([[0.0, 0.0, t, p] for t in (30.0, 45.0, 60.0) for p in (20.0, 110.0, 200.0, 290.0)])


def heldout_set(out: Path, family: str, seed: int, size: int) -> tuple[Path, np.ndarray]:
    """A sample set of one held-out surface rendered by the independent numpy renderer, and its normals."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from heldout_surfaces import HeldoutRender, surface
    from mitsuba_btf.execution import Executor, default_workers
    from mitsuba_btf.io.samples import write_sample_set
    from mitsuba_btf.render import independent
    folder = out / "heldout" / f"{family}_s{seed}_{size}"
    h, a, lobe = surface(family, size, seed)
    if not (folder / "samples.json").is_file():
        with Executor(workers=default_workers()) as ex:  # the renders on every core
            got = dict(ex.map(HeldoutRender(family, seed, size, HELDOUT_SETTINGS), range(len(HELDOUT_SETTINGS))))
        write_sample_set(folder, [got[i] for i in range(len(HELDOUT_SETTINGS))], HELDOUT_SETTINGS, rectified=True,
                         material=f"heldout-{family}", overwrite=True,
                         extra={"renderer": "mitsuba_btf.render.independent", "lobe": lobe})
    return folder, independent.normals(h)


#: Pixel classes of the error breakdown, and their colours in the class maps.
PIXEL_CLASSES = {"shadow": (0.2, 0.3, 0.9), "highlight": (1.0, 0.85, 0.1), "crease": (0.9, 0.2, 0.2), "flat": (0.6, 0.6, 0.6)}


def pixel_classes(labels: np.ndarray, height: np.ndarray) -> dict:
    """Each pixel's class, ``{name: (H, W) bool}``: shadow or highlight outlier in any recovery image
    (``recover``'s labels; shadow wins), else crease (the 15 % largest |Laplacian of Gaussian| of the
    true height, σ 1 px), else flat."""
    from scipy.ndimage import gaussian_laplace
    shadow = (labels == 1).any(0)
    high = (labels == 2).any(0) & ~shadow
    curv = np.abs(gaussian_laplace(np.asarray(height, np.float64), 1.0, mode="wrap"))
    crease = (curv > np.percentile(curv, 85)) & ~shadow & ~high
    return {"shadow": shadow, "highlight": high, "crease": crease, "flat": ~(shadow | high | crease)}


def class_errors(err: np.ndarray, classes: dict, inner) -> str:
    """``"shadow 3.1° (5 %)  …"``: the mean error and the share of each class inside ``inner``."""
    parts = []
    for name, m in classes.items():
        m = m[inner]
        if m.any():
            parts.append(f"{name} {err[inner][m].mean():5.2f}° ({100 * m.mean():2.0f} %)")
    return "  ".join(parts)


def write_error_map(path: Path, err: np.ndarray, classes: dict, max_deg: float = 20.0) -> None:
    """PNG: the angular error (black 0°, white ``max_deg``) | the pixel classes (colours above)."""
    e = np.repeat(np.clip(err / max_deg, 0, 1)[..., None], 3, -1)
    c = np.zeros(err.shape + (3,))
    for name, m in classes.items():
        c[m] = PIXEL_CLASSES[name]
    write_png(path, np.concatenate([e, np.ones((err.shape[0], 2, 3)), c], axis=1), linear=False)


def slope_rms(normals: np.ndarray, inner) -> float:
    """RMS of the surface slope ``|(n_x, n_y)| / n_z`` inside ``inner``."""
    n = np.asarray(normals, np.float64)[inner]
    return float(np.sqrt(np.mean((n[..., 0] ** 2 + n[..., 1] ** 2) / np.maximum(n[..., 2], 1e-6) ** 2)))


def bench_heldout(out: Path, size: int) -> dict:
    print(f"\n== 4. Held-out surface families ({size}², numpy renderer: Lambert + GGX, cast shadows, no "
          "interreflection; frontal view, 12 lights at θ 30/45/60°), 4 auto-picked images ==")
    sys.path.insert(0, str(ROOT / "scripts"))
    from heldout_surfaces import FAMILIES, REPORT_SEEDS, TUNING_SEEDS, surface
    print(f"   tuning seeds {list(TUNING_SEEDS)} (printed, not summarized), report seeds {list(REPORT_SEEDS)}; "
          "the glossy refit at the mild outlier weight and the ratio at which it runs (LOCKED_IN_RATIO) "
          "were designed on the tuning seeds (stepped terraces, woven fabric); nothing else was tuned "
          "on these families")
    inner = np.s_[BORDER:-BORDER, BORDER:-BORDER]
    rows = {}
    for seed in list(TUNING_SEEDS) + list(REPORT_SEEDS):
        tag = "tuning" if seed in TUNING_SEEDS else "report"
        for fam in FAMILIES:
            t = time.perf_counter()
            folder, nt = heldout_set(out, fam, seed, size)
            s = load_sample_set(folder)
            idx = choose_images(s, "auto")
            res = {}
            for m in ("ps", "ps-robust", "hfs-basic", "hfs"):
                r = recover(s, images=idx, method=m)
                res[m] = angular_error_deg(r.normals[inner], nt[inner])
            rows[(seed, fam)] = res
            print(f"   seed {seed} ({tag:6s}) {fam:9s} ps {res['ps']:6.2f}°  ps-robust {res['ps-robust']:6.2f}°  "
                  f"hfs-basic {res['hfs-basic']:6.2f}°  hfs {res['hfs']:6.2f}°  hfs/ps {res['hfs'] / res['ps']:.2f}  "
                  f"hfs/ps-robust {res['hfs'] / res['ps-robust']:.2f}  images {idx}  "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)
            # Where hfs's error lies: by pixel class, the slopes' scale, the lobe; and a map.
            err = np.degrees(np.arccos(np.clip(np.sum(r.normals * nt, -1), -1.0, 1.0)))
            h_true, _, lobe_true = surface(fam, size, seed)
            classes = pixel_classes(r.labels, h_true)
            g = r.info["gloss"] or {}
            lobe = f"lobe α {g['alpha']:.2f} (true {lobe_true['alpha']:.2f})" if g.get("used") else "no lobe"
            print(f"{'':29s}hfs by class: {class_errors(err, classes, inner)};  slope RMS {slope_rms(r.normals, inner):.2f} "
                  f"(true {slope_rms(nt, inner):.2f}); {lobe}", flush=True)
            write_error_map(out / "heldout" / f"error_{fam}_s{seed}.png", err, classes)
    print("   -- report seeds: mean normal error (°); targets hfs ≤ 0.70 × ps and hfs ≤ hfs-basic "
          "(ps-robust, per-pixel outlier rejection, the second baseline) --")
    for fam in FAMILIES:
        ks = [(sd, fam) for sd in REPORT_SEEDS]
        mean = {m: float(np.mean([rows[k][m] for k in ks])) for m in ("ps", "ps-robust", "hfs-basic", "hfs")}
        ok = mean["hfs"] <= 0.7 * mean["ps"] and mean["hfs"] <= mean["hfs-basic"]
        print(f"   {fam:9s} ps {mean['ps']:6.2f}  ps-robust {mean['ps-robust']:6.2f}  hfs-basic {mean['hfs-basic']:6.2f}  "
              f"hfs {mean['hfs']:6.2f}  hfs/ps {mean['hfs'] / mean['ps']:.2f}  hfs/ps-robust "
              f"{mean['hfs'] / mean['ps-robust']:.2f}  {'met' if ok else 'MISSED'}")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", nargs="?", default="/tmp/bench_recover")
    ap.add_argument("--seeds", default="1,2", help="held-out capture seeds (default 1,2)")
    ap.add_argument("--tune-seeds", default="0,3", help="the seeds the parameters were tuned on (printed first)")
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--skip", default="", help="comma list of sections to skip: captures,photos,time,heldout")
    ap.add_argument("--heldout-size", type=int, default=128, help="side of the held-out surfaces (default 128)")
    ap.add_argument("--sphere-ablation", action="store_true",
                    help="add section 2c: the gray sphere with each of hfs's extensions off alone (about 1 min)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    skip = set(filter(None, a.skip.split(",")))
    seeds = [int(v) for v in a.seeds.split(",") if v]
    tune_seeds = [int(v) for v in a.tune_seeds.split(",") if v]
    t0 = time.perf_counter()
    if "captures" not in skip:
        bench_captures(out, seeds, tune_seeds, a.spp)
    if "photos" not in skip:
        bench_sphere(out)
        if a.sphere_ablation:
            bench_sphere_ablation(out)
        bench_rock(out)
    if "time" not in skip:
        bench_time(out, seeds[0] if seeds else tune_seeds[0], a.spp)
    if "heldout" not in skip:
        bench_heldout(out, a.heldout_size)
    print(f"\n(total {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
