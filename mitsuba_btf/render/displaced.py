"""A height field as real geometry on a scene's shape: the relief a BTF or a bump map stands for.

A material on a scene object is a tiled texture: the object's uv, scaled by
``to_uv = scale(tiles_u, tiles_v)``, picks a texel of a ``W × H`` patch.
:class:`Surface` describes such an object (a rectangle or a cylinder, as
Mitsuba builds them) by the number of texels across it, so that a patch of
any size keeps the same texel size in world units.  :func:`displaced_mesh`
then builds the object with the patch's relief as geometry: one vertex per
texel centre, moved along the object's normal by the texel's height (pixel
units × the texel's world size), shaded with the height field's own normals
(:func:`mitsuba_btf.surface.normals_from_height`, as the capture simulator
shades) carried into the object's frame, and with the object's own uv, so a
``bitmap`` with the same ``to_uv`` lines up texel for texel.

Frames agree with the ``btf`` plugin's: the material frame's x runs along
``dp_du`` and its y against ``dp_dv`` (rows run down the patch), so a light
that the BTF sees from a direction sees the displaced relief from the same
one.  Rendered with a material's true BSDF and albedo, the mesh is the
material itself in the scene: no angular grid, no recovery, no synthesis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..surface import normals_from_height

#: Shapes a :class:`Surface` can be.
SURFACE_KINDS = ("rectangle", "cylinder")


@dataclass(frozen=True)
class Surface:
    """A scene object that carries a tiled material, sized in texels.

    Parameters
    ----------
    kind : str
        ``"rectangle"`` (Mitsuba's, scaled by ``size`` in x and y: it covers
        ``[-size, size]²`` of the plane z = 0) or ``"cylinder"`` (Mitsuba's,
        axis along z from ``z0`` to ``z1``, radius ``size``).
    texels_u, texels_v : int
        Texels across the object along u and v: a ``W × H`` patch is tiled
        ``texels_u / W`` times along u.
    size : float
        Half side (rectangle) or radius (cylinder), world units.
    z0, z1 : float
        The cylinder's ends, world units.
    """

    kind: str
    texels_u: int
    texels_v: int
    size: float
    z0: float = -1.0
    z1: float = 1.0

    def __post_init__(self):
        if self.kind not in SURFACE_KINDS:
            raise ValueError(f"kind must be one of {', '.join(SURFACE_KINDS)}, got {self.kind!r}")
        if self.texels_u < 2 or self.texels_v < 2 or self.size <= 0 or self.z1 <= self.z0:
            raise ValueError(f"surface needs at least 2x2 texels and a positive extent, got {self}")

    @property
    def length_u(self) -> float:
        """World length of the object along u."""
        return 2 * self.size if self.kind == "rectangle" else 2 * np.pi * self.size

    @property
    def length_v(self) -> float:
        """World length of the object along v."""
        return 2 * self.size if self.kind == "rectangle" else self.z1 - self.z0

    def tiles(self, patch_shape) -> tuple[float, float]:
        """``(tiles_u, tiles_v)``: the ``to_uv`` scale that keeps this object's texel count for a patch."""
        H, W = patch_shape[:2]
        return self.texels_u / W, self.texels_v / H

    def tile_world(self, patch_shape) -> float:
        """World width of one tile along u (a bump map's ``scale``: heights in patch widths)."""
        return self.length_u / self.tiles(patch_shape)[0]

    def texel_world(self) -> float:
        """World size of one texel along u (heights in pixel units times this are world units)."""
        return self.length_u / self.texels_u

    def shape_dict(self, bsdf: dict) -> dict:
        """The plain object as a Mitsuba shape dict with ``bsdf``."""
        import mitsuba as mi
        if self.kind == "rectangle":
            return {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([self.size, self.size, 1.0]),
                    "bsdf": bsdf}
        return {"type": "cylinder", "p0": [0, 0, self.z0], "p1": [0, 0, self.z1], "radius": self.size,
                "bsdf": bsdf}

    def frame(self, u: np.ndarray, v: np.ndarray):
        """Points, unit ``dp_du``, unit ``dp_dv`` and normals of the plain object at ``(u, v)`` (arrays ``(..., 3)``)."""
        u, v = np.asarray(u, np.float64), np.asarray(v, np.float64)
        one, zero = np.ones_like(u), np.zeros_like(u)
        if self.kind == "rectangle":
            p = np.stack([self.size * (2 * u - 1), self.size * (2 * v - 1), zero], -1)
            return p, np.stack([one, zero, zero], -1), np.stack([zero, one, zero], -1), np.stack([zero, zero, one], -1)
        phi = 2 * np.pi * u
        radial = np.stack([np.cos(phi), np.sin(phi), zero], -1)
        p = self.size * radial + np.stack([zero, zero, self.z0 + (self.z1 - self.z0) * v], -1)
        return p, np.stack([-np.sin(phi), np.cos(phi), zero], -1), np.stack([zero, zero, one], -1), radial


def displaced_arrays(surface: Surface, height: np.ndarray):
    """Vertices, normals, uv and faces of ``surface`` displaced by the tiled ``height`` (numpy).

    Parameters
    ----------
    surface : Surface
    height : ndarray ``(H, W)``
        Heights, pixel-spacing units; tiled periodically over the object.

    Returns
    -------
    positions, normals : ndarray ``(V, 3)`` float32, world units / unit vectors
    texcoords : ndarray ``(V, 2)`` float32, the object's own uv
    faces : ndarray ``(F, 3)`` uint32, counter-clockwise seen from outside
    """
    h = np.asarray(height, np.float64)
    if h.ndim != 2 or min(h.shape) < 2:
        raise ValueError(f"height must be a 2-D array of at least 2x2, got shape {h.shape}")
    H, W = h.shape
    nu, nv = surface.texels_u, surface.texels_v
    wrap_u = surface.kind == "cylinder"
    # The rectangle gets one texel more on every side, so its mesh covers the whole plain object.
    cols = np.arange(nu) if wrap_u else np.arange(-1, nu + 1)
    rows = np.arange(-1, nv + 1)
    cc, rr = np.meshgrid(cols, rows)
    u, v = (cc + 0.5) / nu, (rr + 0.5) / nv
    hh = h[rr % H, cc % W]
    n_mat = normals_from_height(h, periodic=True)[rr % H, cc % W]
    p, du, dv, n = surface.frame(u, v)
    pos = p + (hh * surface.texel_world())[..., None] * n
    # The material frame's y points up the patch, against the rows and so against dp_dv.
    nrm = n_mat[..., :1] * du - n_mat[..., 1:2] * dv + n_mat[..., 2:] * n
    faces = _faces(len(rows), len(cols), wrap_u)
    return (pos.reshape(-1, 3).astype(np.float32), nrm.reshape(-1, 3).astype(np.float32),
            np.stack([u, v], -1).reshape(-1, 2).astype(np.float32), faces)


def _faces(rows: int, cols: int, wrap_cols: bool) -> np.ndarray:
    """Two triangles per grid cell, counter-clockwise seen along ``dp_du × dp_dv`` (outside)."""
    idx = np.arange(rows * cols, dtype=np.uint32).reshape(rows, cols)
    if wrap_cols:
        idx = np.concatenate([idx, idx[:, :1]], axis=1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)


def displaced_mesh(surface: Surface, height: np.ndarray, bsdf: dict, name: str = "displaced"):
    """An ``mi.Mesh`` of ``surface`` with ``height`` as real relief and ``bsdf`` (see the module doc).

    Parameters
    ----------
    surface : Surface
    height : ndarray ``(H, W)``
        Heights, pixel-spacing units.
    bsdf : dict
        A Mitsuba BSDF dict; its textures use the object's uv (give them the ``to_uv`` of
        :meth:`Surface.tiles`).
    """
    from .heightfield import mesh_from_arrays
    return mesh_from_arrays(name, *displaced_arrays(surface, height), bsdf)
