"""Scene assets: generated meshes (torus, lathed vase), textures and the BTFs the scenes use.

The XML scenes ship in ``mitsuba_btf/data/scenes`` (``scenes/`` at the
repository top level points there).  They read every file from the folder
``$assets`` (a scene parameter), which :func:`prepare_assets` fills:

=========================  ===================================================
file                       what
=========================  ===================================================
``torus.ply``              torus with uv tiled for square texels
``vase.ply``               vase by lathe (revolved profile), uv by arc length
``wall.png``               procedural wall texture (linear sRGB bitmap)
``floor_height.exr``       plaster height field for the bump-mapped floor
``<name>.btf``             BTFs: ``roughplastic``, ``plaster``, ``terrycloth``,
                           ``pebbles`` (ground-truth captures unless given)
``<name>_height.exr``      the height field behind each BTF (for bump maps)
``<name>_diffuse.exr``     the BTF's frontal apparent albedo (diffuse baseline)
=========================  ===================================================

Meshes are written as binary PLY with normals and uv, which Mitsuba loads directly.
"""

from __future__ import annotations

import importlib.resources
import math
import os
import shutil
from pathlib import Path

import numpy as np

from .io.btf import BTF
from .io.images import write_image, write_png

BTF_MATERIALS = ("roughplastic", "plaster", "terrycloth", "pebbles")


def scenes_dir() -> Path:
    """Folder of the shipped XML scenes."""
    return Path(str(importlib.resources.files("mitsuba_btf") / "data" / "scenes"))


def write_ply(path, positions: np.ndarray, normals: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY with per-vertex position, normal and uv, triangle faces."""
    path = Path(path)
    n, f = len(positions), len(faces)
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float nx\nproperty float ny\nproperty float nz\nproperty float u\nproperty float v\n"
              f"element face {f}\nproperty list uchar int vertex_indices\nend_header\n")
    vert = np.concatenate([positions, normals, uvs], axis=1).astype("<f4")
    face = np.zeros(f, dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"] = 3
    face["i"] = faces
    tmp = path.with_suffix(".ply.tmp")
    with open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())
    tmp.replace(path)


def _grid_faces(nu: int, nv: int) -> np.ndarray:
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def torus_mesh(major: float = 1.0, minor: float = 0.4, nu: int = 192, nv: int = 96, tiles_v: float = 2.0):
    """Torus about z: returns positions, normals, uvs, faces.  ``u`` runs around the
    major circle, ``v`` around the tube, tiled so texels are square on the tube's middle
    circle (radius ``major``): ``1 + minor / major`` times wider on the outer rim and
    ``major / (major - minor)`` times narrower on the inner one (1.4 and 1.7 for the
    defaults), where square texels on the outer rim would be 2.3 times narrower on the inner."""
    u = np.linspace(0, 1, nu + 1)[:, None]
    v = np.linspace(0, 1, nv + 1)[None, :]
    a, b = 2 * np.pi * u, 2 * np.pi * v
    ring = major + minor * np.cos(b)
    pos = np.stack(np.broadcast_arrays(ring * np.cos(a), ring * np.sin(a), minor * np.sin(b)), -1)
    nrm = np.stack(np.broadcast_arrays(np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)), -1)
    tiles_u = round(tiles_v * major / minor)
    uv = np.stack(np.broadcast_arrays(u * tiles_u, v * tiles_v), -1)
    return pos.reshape(-1, 3), nrm.reshape(-1, 3), uv.reshape(-1, 2), _grid_faces(nu, nv)


def vase_profile(t: np.ndarray) -> np.ndarray:
    """Radius of the vase at relative height t in [0, 1] (foot, belly, neck, lip)."""
    return (0.32 + 0.28 * np.sin(np.pi * np.clip(t * 1.15, 0, 1)) ** 1.5
            - 0.1 * np.exp(-((t - 0.82) / 0.08) ** 2) + 0.06 * np.exp(-((t - 0.98) / 0.03) ** 2))


def lathe_mesh(profile=vase_profile, height: float = 1.6, nu: int = 160, nv: int = 120, tiles_u: float = 4.0):
    """Surface of revolution about z of ``radius = profile(t)``, ``z = height * t``.

    uv: ``u`` around (``tiles_u`` repeats), ``v`` by arc length along the
    profile, scaled so texels are square at the mean radius.
    """
    t = np.linspace(0, 1, nv + 1)
    r = profile(t)
    z = height * t
    dr_, dz = np.gradient(r), np.gradient(z)
    seg = np.r_[0, np.cumsum(np.hypot(np.diff(r), np.diff(z)))]
    mean_circ = 2 * np.pi * r.mean()
    v = seg / (mean_circ / tiles_u)
    u = np.linspace(0, 1, nu + 1)
    a = 2 * np.pi * u[:, None]
    pos = np.stack(np.broadcast_arrays(r[None] * np.cos(a), r[None] * np.sin(a), z[None] + 0 * a), -1)
    # Outward normal of the profile (dz, -dr) revolved.
    ln = np.hypot(dr_, dz)
    nr, nz = dz / ln, -dr_ / ln
    nrm = np.stack(np.broadcast_arrays(nr[None] * np.cos(a), nr[None] * np.sin(a), nz[None] + 0 * a), -1)
    uv = np.stack(np.broadcast_arrays(u[:, None] * tiles_u, v[None, :]), -1)
    return pos.reshape(-1, 3), nrm.reshape(-1, 3), uv.reshape(-1, 2), _grid_faces(nu, nv)


def wall_texture(size: int = 256, seed: int = 0) -> np.ndarray:
    """Procedural plastered-brick wall, linear RGB ``(size, size, 3)`` in [0, 1], periodic."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size] / size
    rows = 8
    rowi = np.floor(y * rows)
    xs = (x * 4 + 0.5 * (rowi % 2)) % 1.0
    mortar = (np.abs((y * rows) % 1.0 - 0.5) > 0.45) | (np.abs(xs - 0.5) > 0.47)
    brick_id = (rowi * 13 + np.floor(x * 4 + 0.5 * (rowi % 2))).astype(int) % 29
    tint = rng.uniform(0.8, 1.15, 29)[brick_id]
    base = np.array([0.42, 0.18, 0.12])[None, None] * tint[..., None]
    grain = rng.normal(0, 0.03, (size, size))[..., None]
    img = np.where(mortar[..., None], np.array([0.55, 0.53, 0.5])[None, None], base) * (1 + grain)
    return np.clip(img, 0, 1).astype(np.float32)


def bump_height(height_px: np.ndarray) -> np.ndarray:
    """Heights in pixel units → units of the patch width, so a bump ``scale`` of one tile's
    world width gives the true relief whatever the patch resolution."""
    h = np.asarray(height_px, dtype=np.float32)
    h = h[..., 0] if h.ndim == 3 else h
    return h / h.shape[1]


def frontal_albedo(btf: BTF) -> np.ndarray:
    """Apparent albedo of a BTF seen and lit from nearly overhead: pi * value / cos(light)."""
    i = btf.nearest([0, 0], [0, 0])
    s = btf.settings[i]
    img = btf.image_at(i) * math.pi / math.cos(math.radians(s[2]))
    return np.clip(img if img.shape[2] == 3 else np.repeat(img, 3, 2), 0, 1).astype(np.float32)


def prepare_assets(folder, btfs: dict | None = None, size: int = 64, grid: tuple = (3, 8), spp: int = 8,
                   progress: bool = True, materials=BTF_MATERIALS) -> dict:
    """Fill ``folder`` with everything the shipped scenes read (see the module doc).

    Parameters
    ----------
    btfs : dict, optional
        ``{name: path to a BTF}`` to use (e.g. synthesized ones), linked in as
        ``name.btf`` (a relative symbolic link); names need not be built-in materials.
    materials : sequence of str
        Built-in materials whose BTF is made here (a ground-truth capture on
        a ``grid`` of settings at ``size``², its height field written beside
        it) unless given in ``btfs`` or already present.
    """
    from .directions import regular_grid
    from .errors import InputError
    from .io.atomic import check_output
    from .io.btf import BTF
    from .materials import MATERIALS, generate
    from .render.capture import capture_btf
    folder = Path(folder)
    if int(size) < 8:
        raise InputError(None, f"must be >= 8 pixels, got {size}", param="size")
    for name, path in (btfs or {}).items():
        if not name or "/" in name or name.startswith("."):
            raise InputError(None, f"{name}={path}: the name must be a plain file stem", param="btfs")
        b = BTF.open(path)  # raises naming the file: a missing or broken BTF is refused before any writing
        missing = b.missing() if b.layout == "images" else []
        if missing:
            raise InputError(path, f"{len(missing)} of {len(b)} images missing or corrupt")
    for name in materials:
        if name not in MATERIALS and name not in (btfs or {}):
            raise InputError(None, f"unknown material {name!r}; choose one of {', '.join(sorted(MATERIALS))}")
    check_output(folder, overwrite=True, folder=True)
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    if not (folder / "torus.ply").exists():
        write_ply(folder / "torus.ply", *torus_mesh())
    if not (folder / "vase.ply").exists():
        write_ply(folder / "vase.ply", *lathe_mesh())
    if not (folder / "wall.png").exists():
        write_png(folder / "wall.png", wall_texture(), linear=False)
    if not (folder / "floor_height.exr").exists():
        write_image(folder / "floor_height.exr", generate("plaster", 128, 7).height)
    btfs = dict(btfs or {})
    for name in list(dict.fromkeys(list(materials) + list(btfs))):
        target = folder / f"{name}.btf"
        if name in btfs:
            src = Path(btfs[name])
            if src.resolve() != target.resolve():
                if target.is_symlink():
                    target.unlink()
                elif target.exists():
                    shutil.rmtree(target)
                # A relative link, not a copy: a BTF is large, and a folder holding both moves as one.
                os.symlink(os.path.relpath(src.resolve(), folder.resolve()), target, target_is_directory=True)
        elif not target.exists():
            m = generate(name, size, 11)
            capture_btf(m, target, regular_grid(*grid), spp=spp, progress=progress)
            write_image(folder / f"{name}_height.exr", bump_height(m.height))
        b = BTF.open(target)
        hp = folder / f"{name}_height.exr"
        if name in btfs:
            # A given BTF brings its own heights; an older NAME_height.exr belongs to another BTF.
            hp.unlink(missing_ok=True)
            if b.meta.get("height_file") and Path(b.meta["height_file"]).is_file():
                from .io.images import read_image
                write_image(hp, bump_height(read_image(b.meta["height_file"])))
        write_image(folder / f"{name}_diffuse.exr", frontal_albedo(b))
        out[name] = target
    return out
