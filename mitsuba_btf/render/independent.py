"""An independent reference renderer of height fields, in numpy: no Mitsuba, no :mod:`~mitsuba_btf.materials`.

It exists so that tests and benchmarks of the geometry recovery can be fed
images that the project's own renderer (and its normal function) did not
make.  It follows the conventions of :mod:`mitsuba_btf.render.renderer`, so
its images can stand in a sample set beside Mitsuba's:

- **geometry**: texel ``(col, row)`` is the surface point
  ``(col + 0.5, H - row - 0.5, h[row, col])`` (heights in pixel spacings), the
  field extended periodically; between texel centres the surface is the
  *bilinear* interpolation of the heights (Mitsuba's mesh is triangles), and
  the shading normal is the bilinear interpolation of the heights' central
  differences, computed here;
- **image plane**: rectified (``surface``): pixel ``(col, row)`` is the
  radiance along the orthographic view ray that meets the mean plane ``z = 0``
  at the texel's point, so the relief's parallax shows;
- **radiometry**: outgoing radiance toward the view under a directional light
  of unit irradiance (a flat Lambertian plane of albedo ρ gives ρ cos θ_l / π);
- **shading**: Lambert plus an optional GGX lobe (Smith shadowing-masking,
  Schlick Fresnel from ``f0``, or a perfect mirror's F = 1), cast shadows by
  ray marching toward the light; no interreflection.

Every pixel averages ``samples × samples`` stratified sub-pixel rays
(deterministic: the same call gives the same image).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..directions import angles_to_vector

#: Horizontal step of the ray marching, texels (the bilinear surface varies on the texel scale).
STEP_TEXELS = 0.25


@dataclass(frozen=True)
class GGXLobe:
    """A specular GGX lobe over the Lambertian base.

    Attributes
    ----------
    alpha : float
        GGX roughness (> 0).
    weight : float
        Factor on the lobe (1: all the Fresnel-reflected light).
    f0 : float or None
        Schlick's reflectance at normal incidence; None: a perfect mirror (F = 1).
    """

    alpha: float
    weight: float = 1.0
    f0: float | None = 0.04


class _Surface:
    """The periodic bilinear height field and its interpolated central-difference gradient."""

    def __init__(self, height: np.ndarray):
        self.h = np.asarray(height, np.float64)
        self.H, self.W = self.h.shape
        # Central differences along +x (columns) and +y (against rows), periodic.
        self.gx = 0.5 * (np.roll(self.h, -1, axis=1) - np.roll(self.h, 1, axis=1))
        self.gy = 0.5 * (np.roll(self.h, 1, axis=0) - np.roll(self.h, -1, axis=0))
        self.zmax = float(self.h.max())

    def _bilinear(self, field: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # Texel centres sit at (col + 0.5, H - row - 0.5).
        c = x - 0.5
        r = (self.H - 0.5) - y
        c0, r0 = np.floor(c), np.floor(r)
        fc, fr = c - c0, r - r0
        c0 = c0.astype(np.int64) % self.W
        r0 = r0.astype(np.int64) % self.H
        c1, r1 = (c0 + 1) % self.W, (r0 + 1) % self.H
        return ((1 - fr) * ((1 - fc) * field[r0, c0] + fc * field[r0, c1])
                + fr * ((1 - fc) * field[r1, c0] + fc * field[r1, c1]))

    def height(self, x, y):
        return self._bilinear(self.h, x, y)

    def normal(self, x, y) -> np.ndarray:
        gx, gy = self._bilinear(self.gx, x, y), self._bilinear(self.gy, x, y)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def lookup(self, image: np.ndarray, x, y) -> np.ndarray:
        """Bilinear, periodic lookup of a per-texel map ``(H, W[, C])`` at surface points."""
        if image.ndim == 2:
            return self._bilinear(image, x, y)
        return np.stack([self._bilinear(image[..., k], x, y) for k in range(image.shape[2])], axis=-1)


def _first_hit(surf: _Surface, origin: np.ndarray, direction: np.ndarray, t_end: np.ndarray) -> np.ndarray:
    """Smallest ``t`` in ``[0, t_end]`` where ``origin + t d`` goes below the surface (inf: none).

    Steps of :data:`STEP_TEXELS` horizontally find the first step that ends
    below the surface; bisection then narrows the crossing within it.
    """
    d = np.asarray(direction, np.float64)
    horiz = float(np.hypot(d[0], d[1]))
    t_max = float(np.max(t_end))
    n_steps = max(1, int(np.ceil(t_max * horiz / STEP_TEXELS))) if horiz > 1e-9 else 1
    dt = t_max / n_steps

    def above(t):
        q = origin + t[..., None] * d
        return q[..., 2] - surf.height(q[..., 0], q[..., 1]) > 0

    lo = np.zeros(origin.shape[:-1])
    hi = np.full(origin.shape[:-1], np.inf)
    searching = above(lo)
    for k in range(1, n_steps + 1):
        t = np.minimum(k * dt, t_end)
        cross = searching & ~above(t)
        hi[cross] = t[cross]
        searching &= ~cross
        lo[searching] = t[searching]
        if not searching.any():
            break
    found = np.isfinite(hi)
    lo_f, hi_f = lo[found], hi[found]
    o_f = origin[found]

    def above_f(t):
        q = o_f + t[..., None] * d
        return q[..., 2] - surf.height(q[..., 0], q[..., 1]) > 0
    for _ in range(30):
        mid = 0.5 * (lo_f + hi_f)
        up = above_f(mid)
        lo_f = np.where(up, mid, lo_f)
        hi_f = np.where(up, hi_f, mid)
    hi[found] = hi_f
    return hi


def _seen_point(surf: _Surface, base: np.ndarray, v: np.ndarray, h_min: float) -> np.ndarray:
    """The first surface point along the view ray through each mean-plane point ``base`` ``(..., 3)``.

    The ray is marched down from above the relief to below its lowest point.
    """
    origin = base + ((surf.zmax + 1.0) / v[2]) * v
    span = (surf.zmax - h_min + 2.0) / v[2]
    t = _first_hit(surf, origin, -v, np.full(base.shape[:-1], span))
    t = np.where(np.isfinite(t), t, span)
    p = origin - t[..., None] * v
    p[..., 2] = surf.height(p[..., 0], p[..., 1])
    return p


def _shadowed(surf: _Surface, points: np.ndarray, light: np.ndarray) -> np.ndarray:
    """True where the ray from a surface point toward the light meets the relief."""
    if light[2] >= 1.0 - 1e-9:
        return np.zeros(points.shape[:-1], bool)
    rise = surf.zmax - points[..., 2] + 1e-6
    t_end = np.maximum(rise, 0.0) / max(light[2], 1e-9)
    start = points + 1e-4 * light  # off the surface it starts on
    t = _first_hit(surf, start, light, t_end)
    return np.isfinite(t) & (t > 1e-6)


def _ggx(n: np.ndarray, v: np.ndarray, l: np.ndarray, lobe: GGXLobe) -> np.ndarray:
    """GGX BRDF value (Smith G, Schlick or unit F) for per-point normals ``n`` ``(..., 3)``."""
    a2 = lobe.alpha ** 2
    nv = np.clip(np.sum(n * v, -1), 1e-6, 1.0)
    nl = np.clip(np.sum(n * l, -1), 1e-6, 1.0)
    hv = v + l
    hv = hv / np.linalg.norm(hv, axis=-1, keepdims=True)
    nh = np.clip(np.sum(n * hv, -1), 0.0, 1.0)
    d = a2 / (np.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)

    def g1(c):
        return 2.0 * c / (c + np.sqrt(a2 + (1.0 - a2) * c * c))
    vh = np.clip(np.sum(v * hv, -1), 0.0, 1.0)
    f = 1.0 if lobe.f0 is None else lobe.f0 + (1.0 - lobe.f0) * (1.0 - vh) ** 5
    return lobe.weight * d * g1(nv) * g1(nl) * f / (4.0 * nv * nl)


def normals(height: np.ndarray) -> np.ndarray:
    """Unit normals ``(H, W, 3)`` of the surface at the texel centres, as this renderer shades them."""
    h = np.asarray(height, np.float64)
    surf = _Surface(h)
    cols, rows = np.meshgrid(np.arange(h.shape[1]), np.arange(h.shape[0]))
    return surf.normal(cols + 0.5, h.shape[0] - rows - 0.5).astype(np.float32)


def render(height: np.ndarray, albedo, setting, lobe: GGXLobe | None = None, shadows: bool = True,
           samples: int = 3) -> np.ndarray:
    """One rectified image of a height field under one setting.

    Parameters
    ----------
    height : ndarray ``(H, W)``
        Heights, pixel spacings.
    albedo : float or ndarray ``(H, W)`` or ``(H, W, C)``
        Lambertian albedo (linear), per texel.
    setting : array_like ``(4,)``
        View θ, φ and light θ, φ in degrees (:mod:`mitsuba_btf.directions`).
    lobe : GGXLobe, optional
        A specular lobe over the base (its colour is white).
    shadows : bool
        Cast shadows (ray marched toward the light).
    samples : int
        Sub-pixel rays per side (``samples²`` per pixel, stratified).

    Returns
    -------
    ndarray ``(H, W)`` or ``(H, W, C)``, float32
        Outgoing radiance under a unit-irradiance directional light.
    """
    h = np.asarray(height, np.float64)
    if h.ndim != 2 or min(h.shape) < 2:
        raise ValueError(f"height must be a 2-D array of at least 2x2, got shape {h.shape}")
    H, W = h.shape
    a = np.asarray(albedo, np.float64)
    if a.ndim == 0:
        a = np.full((H, W), float(a))
    if a.shape[:2] != (H, W):
        raise ValueError(f"albedo {a.shape} differs from the height field {h.shape}")
    s = np.asarray(setting, np.float64).ravel()
    v = np.asarray(angles_to_vector(s[0], s[1]), np.float64)
    l = np.asarray(angles_to_vector(s[2], s[3]), np.float64)
    surf = _Surface(h)
    k = max(1, int(samples))
    off = (np.arange(k) + 0.5) / k
    cols, rows = np.meshgrid(np.arange(W), np.arange(H))
    # Film point of each sub-pixel ray on the mean plane: x right, y up (rows run down).
    x = cols[..., None, None] + off[None, None, :, None]
    y = (H - rows)[..., None, None] - off[None, None, None, :]
    x, y = np.broadcast_arrays(x, y)
    base = np.stack([x, y, np.zeros_like(x)], -1)
    p = _seen_point(surf, base, v, float(h.min()))
    n = surf.normal(p[..., 0], p[..., 1])
    cos_l = np.clip(np.sum(n * l, -1), 0.0, None)
    cos_v = np.sum(n * v, -1)
    lit = (cos_l > 0) & (cos_v > 0)
    if shadows:
        lit &= ~_shadowed(surf, p, l)
    rho = surf.lookup(a, p[..., 0], p[..., 1])
    shade = np.where(lit, cos_l, 0.0) / np.pi
    value = rho * (shade[..., None] if rho.ndim == shade.ndim + 1 else shade)
    if lobe is not None:
        spec = np.where(lit, _ggx(n, np.broadcast_to(v, n.shape), np.broadcast_to(l, n.shape), lobe) * cos_l, 0.0)
        value = value + (spec[..., None] if value.ndim == spec.ndim + 1 else spec)
    out = value.mean(axis=(2, 3))
    return out.astype(np.float32)



def seen_points(height: np.ndarray, setting) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What each pixel of a rectified image shows: the uv of its surface point, and whether it is lit.

    A pixel of a rectified image (:func:`render`) shows the first surface point
    along its view ray through the mean plane: with parallax and occlusion, not
    in general its own texel's.  It is lit where that point faces the light and
    is not in the relief's cast shadow.  A model without shadows, masking or
    parallax (a bump-mapped BSDF) describes a pixel when it is evaluated at the
    point seen, and only where that point is lit.

    Parameters
    ----------
    height : ndarray ``(H, W)``
        Heights, pixel spacings (periodic).
    setting : array_like ``(4,)``
        View θ, φ and light θ, φ in degrees.

    Returns
    -------
    u, v : ndarray ``(H, W)``
        Texture coordinates of the point seen (Mitsuba's bitmap convention, not wrapped into [0, 1)).
    lit : ndarray ``(H, W)`` bool
    """
    h = np.asarray(height, np.float64)
    if h.ndim != 2 or min(h.shape) < 2:
        raise ValueError(f"height must be a 2-D array of at least 2x2, got shape {h.shape}")
    H, W = h.shape
    s = np.asarray(setting, np.float64).ravel()
    v = np.asarray(angles_to_vector(s[0], s[1]), np.float64)
    l = np.asarray(angles_to_vector(s[2], s[3]), np.float64)
    surf = _Surface(h)
    cols, rows = np.meshgrid(np.arange(W), np.arange(H))
    base = np.stack([cols + 0.5, H - rows - 0.5, np.zeros((H, W))], -1)
    p = _seen_point(surf, base, v, float(h.min()))
    n = surf.normal(p[..., 0], p[..., 1])
    lit = (np.sum(n * l, -1) > 0) & ~_shadowed(surf, p, l)
    return p[..., 0] / W, (H - p[..., 1]) / H, lit
