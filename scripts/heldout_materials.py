"""Held-out materials for the scene evaluation: relief, creases, strong colour and gloss.

They are *not* in :mod:`mitsuba_btf.materials` on purpose: no default of the
package was chosen on them (``scripts/eval_scene.py`` reports on them and
says so).  Each generator returns a periodic :class:`mitsuba_btf.materials.Material`
(the capture simulator extends height fields periodically), heights in
pixel-spacing units with mean 0, albedo linear RGB.

=================  ==========================================================
``glazed_tiles``   square tiles with bevelled edges in grout grooves (stepped
                   relief, creases), each tile tilted a little, four glaze
                   colours; glossy ``roughplastic`` (GGX α = 0.08)
``woven_ribbon``   a plain weave of two thread colours (ridged relief, the
                   threads pass over and under), with slow wrinkles;
                   satin-like ``roughplastic`` (GGX α = 0.22)
``lacquered_cobbles``  rounded cobbles of five stone colours set in dark mortar
                   (domed relief, deep creases between the stones), under a
                   lacquer; ``roughplastic`` (GGX α = 0.12).  Written after
                   the gloss fit's bound was chosen, to be scored only once
                   with those defaults fixed.
``slate_shingles``  overlapping rows of slate shingles (each a wedge whose
                   lower edge steps down onto the next row: one-sided cast
                   shadows), blue-grey to purple; ``roughplastic`` α = 0.15
``quilted_satin``  diamond quilting: pillowed cells between stitched grooves,
                   two pastel tones and a sheen; ``roughplastic`` α = 0.30
``enamel_studs``   hemispherical studs of red and ivory enamel on a dark
                   ground (tall, isolated relief); ``roughplastic`` α = 0.06
=================  ==========================================================

:data:`FRESH` (the last three) were written together with the evaluation
against the true material and are scored once with the defaults fixed; no
default is chosen on them.
"""

from __future__ import annotations

import numpy as np

from mitsuba_btf.materials import Material, smooth_noise

FRESH = ("slate_shingles", "quilted_satin", "enamel_studs")
HELDOUT = ("glazed_tiles", "woven_ribbon", "lacquered_cobbles") + FRESH


def glazed_tiles(size: int, rng: np.random.Generator) -> Material:
    """Glazed ceramic tiles: bevelled squares of four colours in grout (see the module doc)."""
    n = max(2, round(size / 32))  # tiles per side: a whole number, so the patch is periodic
    pitch = size / n
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / pitch
    iy, ix = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = y - iy, x - ix
    # Distance to the tile edge, in pixels: the bevel rises over 3 px from the 2-px grout.
    edge = np.minimum(np.minimum(fy, 1 - fy), np.minimum(fx, 1 - fx)) * pitch
    bevel = np.clip((edge - 1.0) / 3.0, 0.0, 1.0)
    tilt = rng.normal(0.0, 0.03, (n, n, 2))  # per-tile slope, px of height per px
    plane = tilt[iy % n, ix % n, 0] * (fy - 0.5) * pitch + tilt[iy % n, ix % n, 1] * (fx - 0.5) * pitch
    h = 4.0 * np.sin(0.5 * np.pi * bevel) + bevel * plane + 0.15 * smooth_noise((size, size), rng, 1.5)
    palette = np.array([[0.08, 0.22, 0.55], [0.62, 0.42, 0.08], [0.10, 0.42, 0.20], [0.55, 0.12, 0.10]])
    pick = rng.integers(len(palette), size=(n, n))
    tone = rng.uniform(0.85, 1.1, (n, n))
    albedo = palette[pick[iy % n, ix % n]] * tone[iy % n, ix % n, None]
    albedo = np.where((bevel > 0)[..., None], albedo, np.array([0.55, 0.52, 0.47]))
    albedo = albedo * (1.0 + 0.05 * smooth_noise((size, size), rng, 2.0))[..., None]
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.08, "int_ior": 1.5}
    return _material("glazed_tiles", h, albedo, bsdf, "diffuse_reflectance")


def woven_ribbon(size: int, rng: np.random.Generator) -> Material:
    """A plain weave of two thread colours with wrinkles (see the module doc)."""
    n = max(4, 2 * round(size / 16))  # threads per side, even: the over/under checker is periodic
    pitch = size / n
    y, x = (np.mgrid[0:size, 0:size] + 0.5) / pitch
    iy, ix = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = y - iy, x - ix
    top_warp = (ix + iy) % 2 == 0  # the warp thread lies on top, checkerwise
    # Across a thread its cross-section is round; along it the thread dips where it goes under.
    across = np.where(top_warp, np.sin(np.pi * fx), np.sin(np.pi * fy))
    along = np.where(top_warp, np.sin(np.pi * fy), np.sin(np.pi * fx))
    h = 2.5 * across * (0.7 + 0.3 * along) + 2.0 * smooth_noise((size, size), rng, 10.0)
    red, gold = np.array([0.60, 0.08, 0.10]), np.array([0.70, 0.52, 0.12])
    albedo = np.where(top_warp[..., None], red, gold)
    albedo = albedo * (1.0 + 0.08 * smooth_noise((size, size), rng, 1.0))[..., None]
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.22, "int_ior": 1.46}
    return _material("woven_ribbon", h, albedo, bsdf, "diffuse_reflectance")


def lacquered_cobbles(size: int, rng: np.random.Generator) -> Material:
    """Rounded, lacquered cobbles in mortar (see the module doc)."""
    n = max(4, round((size / 20) ** 2))  # stones in the patch, about 20 px across
    centres = rng.uniform(0, size, (n, 2))
    y, x = np.mgrid[0:size, 0:size] + 0.5
    # Periodic distances to every centre (the patch tiles), the two nearest per pixel.
    dy = np.abs(y[..., None] - centres[:, 0])
    dx = np.abs(x[..., None] - centres[:, 1])
    d = np.hypot(np.minimum(dy, size - dy), np.minimum(dx, size - dx))
    order = np.argsort(d, axis=-1)
    near = order[..., 0]
    d1 = np.take_along_axis(d, order[..., :1], -1)[..., 0]
    d2 = np.take_along_axis(d, order[..., 1:2], -1)[..., 0]
    border = 0.5 * (d2 - d1)  # distance to the cell's edge, px
    dome = np.sqrt(np.clip(1.0 - np.exp(-border / 2.5), 0.0, 1.0))
    stone_h = rng.uniform(3.0, 5.0, n)
    h = stone_h[near] * dome + 0.3 * smooth_noise((size, size), rng, 2.0)
    palette = np.array([[0.45, 0.40, 0.34], [0.30, 0.32, 0.36], [0.55, 0.30, 0.18],
                        [0.20, 0.28, 0.20], [0.62, 0.58, 0.50]])
    colour = palette[rng.integers(len(palette), size=n)] * rng.uniform(0.8, 1.15, (n, 1))
    albedo = colour[near] * (1.0 + 0.12 * smooth_noise((size, size), rng, 1.5))[..., None]
    mortar = border < 1.2
    albedo = np.where(mortar[..., None], np.array([0.12, 0.11, 0.10]), albedo)
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.12, "int_ior": 1.5}
    return _material("lacquered_cobbles", h, albedo, bsdf, "diffuse_reflectance")


def slate_shingles(size: int, rng: np.random.Generator) -> Material:
    """Overlapping slate shingles in staggered rows (see the module doc)."""
    rows = max(2, round(size / 24))  # rows per patch: a whole number, so the patch is periodic
    pitch = size / rows
    y, x = np.mgrid[0:size, 0:size] + 0.5
    r = np.floor(y / pitch).astype(int)
    fy = y / pitch - r  # 0 at a row's top edge, 1 at its bottom
    per_row = max(2, round(size / 28))
    width = size / per_row
    shift = (r % 2) * 0.5 * width  # staggered joints
    c = np.floor((x + shift) / width).astype(int) % per_row
    fx = ((x + shift) / width) % 1.0
    # Each shingle rises toward its bottom edge, where it steps down onto the next row.
    wedge = 5.0 * fy
    joint = np.clip(np.minimum(fx, 1 - fx) * width / 1.5, 0.0, 1.0)  # a 1.5-px gap between shingles
    tilt = rng.normal(0.0, 0.6, (rows, per_row))
    h = wedge * joint + tilt[r % rows, c] * fy + 0.25 * smooth_noise((size, size), rng, 1.2)
    palette = np.array([[0.20, 0.24, 0.30], [0.26, 0.22, 0.30], [0.18, 0.22, 0.22], [0.30, 0.30, 0.34]])
    pick = rng.integers(len(palette), size=(rows, per_row))
    albedo = palette[pick[r % rows, c]] * (1.0 + 0.10 * smooth_noise((size, size), rng, 2.5))[..., None]
    albedo = np.where((joint < 0.5)[..., None], np.array([0.06, 0.06, 0.07]), albedo)
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.15, "int_ior": 1.5}
    return _material("slate_shingles", h, albedo, bsdf, "diffuse_reflectance")


def quilted_satin(size: int, rng: np.random.Generator) -> Material:
    """Diamond-quilted satin (see the module doc)."""
    n = max(2, round(size / 32))  # diamonds per side, whole: periodic
    y, x = (np.mgrid[0:size, 0:size] + 0.5) * (n / size)
    a, b = (x + y) % 1.0, (x - y) % 1.0  # coordinates along the two stitch directions
    da, db = np.minimum(a, 1 - a), np.minimum(b, 1 - b)  # distance to the nearest stitch line, cells
    pillow = np.sin(np.pi * np.clip(2 * da, 0, 1)) ** 0.6 * np.sin(np.pi * np.clip(2 * db, 0, 1)) ** 0.6
    h = 4.0 * pillow + 0.6 * smooth_noise((size, size), rng, 6.0)
    cell = (np.floor(x + y).astype(int) + np.floor(x - y).astype(int)) % 2
    rose, sage = np.array([0.78, 0.52, 0.56]), np.array([0.56, 0.66, 0.52])
    albedo = np.where((cell == 0)[..., None], rose, sage)
    albedo = albedo * (0.75 + 0.25 * pillow)[..., None] * (1.0 + 0.04 * smooth_noise((size, size), rng, 1.0))[..., None]
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.30, "int_ior": 1.5}
    return _material("quilted_satin", h, albedo, bsdf, "diffuse_reflectance")


def enamel_studs(size: int, rng: np.random.Generator) -> Material:
    """Enamel studs on a dark ground (see the module doc)."""
    n = max(2, round(size / 22))  # studs per side on a jittered lattice, whole: periodic
    pitch = size / n
    y, x = np.mgrid[0:size, 0:size] + 0.5
    jit = rng.uniform(-0.12, 0.12, (n, n, 2)) * pitch
    iy, ix = np.floor(y / pitch).astype(int), np.floor(x / pitch).astype(int)
    cy = (iy + 0.5) * pitch + jit[iy % n, ix % n, 0]
    cx = (ix + 0.5) * pitch + jit[iy % n, ix % n, 1]
    radius = rng.uniform(0.28, 0.36, (n, n))[iy % n, ix % n] * pitch
    d = np.hypot(y - cy, x - cx)
    dome = np.sqrt(np.clip(1.0 - (d / radius) ** 2, 0.0, 1.0))
    h = radius * 0.8 * dome + 0.2 * smooth_noise((size, size), rng, 1.5)
    red, ivory = np.array([0.62, 0.06, 0.05]), np.array([0.80, 0.76, 0.64])
    pick = rng.integers(2, size=(n, n))[iy % n, ix % n]
    stud = np.where((pick == 0)[..., None], red, ivory)
    ground = np.array([0.05, 0.05, 0.06]) * (1.0 + 0.3 * smooth_noise((size, size), rng, 3.0))[..., None]
    albedo = np.where((dome > 0)[..., None], stud, ground)
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.06, "int_ior": 1.5}
    return _material("enamel_studs", h, albedo, bsdf, "diffuse_reflectance")


def _material(name, h, albedo, bsdf, key) -> Material:
    h = np.asarray(h, np.float64)
    return Material(name=name, height=(h - h.mean()).astype(np.float32),
                    albedo=np.clip(albedo, 0, 1).astype(np.float32), bsdf=bsdf, albedo_key=key,
                    params={"size": int(h.shape[0]), "heldout": True})


def generate_heldout(name: str, size: int = 128, seed: int = 0) -> Material:
    """One patch of a held-out material, reproducible from ``(name, size, seed)``."""
    if name not in HELDOUT:
        raise ValueError(f"unknown held-out material {name!r}; choose one of {', '.join(HELDOUT)}")
    rng = np.random.default_rng([int(seed), sum(map(ord, name)), 77])
    return globals()[name](int(size), rng)
