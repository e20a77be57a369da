"""Procedural materials after the paper's (Sec. 7): height + albedo + BSDF generators.

Each generator is seedable and statistically stationary, and its output is
**periodic** (it wraps at the borders), so patches tile without seams and
the renderer's periodic border is a continuation of the same surface.
Feature sizes are fixed in pixels: a larger ``size`` shows more of the same
material, not a magnified one.  Heights are in pixel-spacing units, albedo is
linear RGB in [0, 1].

=================  =========================================================
name               what it models
=================  =========================================================
``roughplastic``   smooth random bumps, glossy GGX rough plastic (highlights)
``plaster``        fractal (1/f^3 spectrum) relief, matte, near-white
``pebbles``        packed rounded stones of varied colour, deep crevices
``terrycloth``     dense yarn loops on a woven base, matte dyed cloth
=================  =========================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Material", "generate", "MATERIALS", "material_bsdf"]


@dataclass
class Material:
    """One generated material patch.

    Attributes
    ----------
    name : str
    height : ndarray ``(H, W)`` float32, pixel-spacing units, mean 0.
    albedo : ndarray ``(H, W, 3)`` float32, linear.
    bsdf : dict
        Mitsuba BSDF dict without the albedo; see :attr:`albedo_key`.
    albedo_key : str
        The BSDF parameter that takes the albedo texture.
    """

    name: str
    height: np.ndarray
    albedo: np.ndarray
    bsdf: dict
    albedo_key: str
    params: dict = field(default_factory=dict)


def _freq_radius(shape):
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.fftfreq(shape[1])[None, :]
    return np.sqrt(fx ** 2 + fy ** 2)


def spectral_noise(shape, rng, exponent: float = 3.0, fmin: float = 1.0 / 128, fmax: float = 0.5) -> np.ndarray:
    """Periodic Gaussian noise with power spectrum ~ 1/f^exponent between fmin and fmax (cycles/px); unit std."""
    f = _freq_radius(shape)
    amp = np.where((f >= fmin) & (f <= fmax), np.maximum(f, 1e-9) ** (-exponent / 2.0), 0.0)
    spec = amp * np.fft.fft2(rng.normal(size=shape))
    n = np.real(np.fft.ifft2(spec))
    s = n.std()
    return n / s if s > 0 else n


def smooth_noise(shape, rng, sigma_px: float) -> np.ndarray:
    """Periodic white noise blurred by a Gaussian of ``sigma_px`` pixels; unit std."""
    f = _freq_radius(shape)
    g = np.exp(-2.0 * (np.pi * f * sigma_px) ** 2)
    n = np.real(np.fft.ifft2(g * np.fft.fft2(rng.normal(size=shape))))
    s = n.std()
    return n / s if s > 0 else n


def _wrapped_window(shape, cx, cy, r):
    """Indices (rows, cols) of a periodic window of half-size r around (cx, cy) and offsets."""
    H, W = shape
    x0, y0 = int(np.floor(cx - r)), int(np.floor(cy - r))
    cols = np.arange(x0, x0 + 2 * int(np.ceil(r)) + 2)
    rows = np.arange(y0, y0 + 2 * int(np.ceil(r)) + 2)
    dx = cols + 0.5 - cx
    dy = rows + 0.5 - cy
    return np.mod(rows, H), np.mod(cols, W), dx[None, :], dy[:, None]


def _poisson_centres(size, rng, min_dist, max_tries=30000, target=None):
    """Dart-throwing on the torus: points at least ``min_dist`` apart (periodic)."""
    pts = []
    tries = 0
    target = target or int(size * size / (min_dist ** 2) * 1.2)
    while tries < max_tries and len(pts) < target:
        tries += 1
        p = rng.uniform(0, size, 2)
        if pts:
            d = np.abs(np.asarray(pts) - p)
            d = np.minimum(d, size - d)
            if np.min(np.hypot(d[:, 0], d[:, 1])) < min_dist:
                continue
        pts.append(p)
    return np.asarray(pts)


def _roughplastic(size, rng):
    h = 2.6 * smooth_noise((size, size), rng, 5.0) + 0.5 * smooth_noise((size, size), rng, 1.5)
    base = np.array([0.42, 0.47, 0.55])
    var = 0.04 * smooth_noise((size, size), rng, 3.0)
    albedo = np.clip(base[None, None, :] * (1.0 + var[..., None]), 0, 1)
    bsdf = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.12, "int_ior": 1.49}
    return h, albedo, bsdf, "diffuse_reflectance"


def _plaster(size, rng):
    h = 2.2 * spectral_noise((size, size), rng, exponent=3.0, fmin=1.0 / 96, fmax=0.45)
    grain = smooth_noise((size, size), rng, 1.0)
    albedo = np.clip(0.82 + 0.03 * grain, 0, 1)[..., None] * np.array([1.0, 0.985, 0.95])[None, None, :]
    return h, albedo, {"type": "diffuse"}, "reflectance"


def _pebbles(size, rng):
    H = W = size
    h = 0.4 * smooth_noise((H, W), rng, 2.0)
    albedo = np.empty((H, W, 3))
    albedo[:] = np.array([0.12, 0.10, 0.08])  # dark grit in the crevices
    centres = _poisson_centres(size, rng, min_dist=15.0)
    palette = np.array([[0.55, 0.48, 0.40], [0.42, 0.40, 0.38], [0.62, 0.58, 0.52],
                        [0.45, 0.33, 0.25], [0.30, 0.30, 0.32], [0.58, 0.45, 0.35]])
    for cx, cy in centres:
        a = rng.uniform(7.0, 11.0)
        b = a * rng.uniform(0.65, 1.0)
        ang = rng.uniform(0, np.pi)
        top = rng.uniform(0.55, 0.8) * a
        rows, cols, dx, dy = _wrapped_window((H, W), cx, cy, a + 1)
        ca, sa = np.cos(ang), np.sin(ang)
        u = (dx * ca + dy * sa) / a
        v = (-dx * sa + dy * ca) / b
        d2 = u ** 2 + v ** 2
        prof = np.where(d2 < 1.0, top * np.sqrt(np.clip(1.0 - d2, 0, 1)) ** 0.8, -np.inf)
        sub = h[np.ix_(rows, cols)]
        inside = prof > sub
        sub = np.where(inside, prof, sub)
        h[np.ix_(rows, cols)] = sub
        col = palette[rng.integers(len(palette))] * rng.uniform(0.85, 1.15)
        asub = albedo[np.ix_(rows, cols)]
        asub[inside] = col
        albedo[np.ix_(rows, cols)] = asub
    speck = 0.06 * smooth_noise((H, W), rng, 0.8)
    albedo = np.clip(albedo * (1.0 + speck[..., None]), 0, 1)
    return h, albedo, {"type": "diffuse"}, "reflectance"


def _terrycloth(size, rng):
    H = W = size
    x = np.arange(W) + 0.5
    # Woven base: a fine periodic weave, plus slow undulation.
    k = 2 * np.pi * max(1, round(W / 6.0)) / W
    weave = 0.35 * np.sin(k * x)[None, :] * np.sin(k * x)[:, None]
    h = weave + 0.4 * smooth_noise((H, W), rng, 6.0)
    fib = np.zeros((H, W))
    n_loops = int(size * size / 14.0)
    for _ in range(n_loops):
        cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        R = rng.uniform(2.0, 3.6)
        t = rng.uniform(0.9, 1.3)
        lift = rng.uniform(1.5, 4.0)
        tilt = rng.uniform(0, 2 * np.pi)
        rows, cols, dx, dy = _wrapped_window((H, W), cx, cy, R + t + 1)
        d = np.abs(np.hypot(dx, dy) - R)
        # The loop leans: one side of the ring stands higher than the other.
        lean = 1.0 + 0.35 * (dx * np.cos(tilt) + dy * np.sin(tilt)) / R
        prof = np.where(d < t, lift * lean + np.sqrt(np.clip(t * t - d * d, 0, None)), -np.inf)
        sub = h[np.ix_(rows, cols)]
        inside = prof > sub
        h[np.ix_(rows, cols)] = np.where(inside, prof, sub)
        fsub = fib[np.ix_(rows, cols)]
        fsub[inside] = rng.uniform(-1, 1)
        fib[np.ix_(rows, cols)] = fsub
    dye = np.array([0.62, 0.22, 0.16])
    albedo = np.clip(dye[None, None, :] * (1.0 + 0.12 * fib[..., None]), 0, 1)
    return h, albedo, {"type": "diffuse"}, "reflectance"


MATERIALS = {
    "roughplastic": _roughplastic,
    "plaster": _plaster,
    "pebbles": _pebbles,
    "terrycloth": _terrycloth,
}

DEFAULT_MATERIAL = "pebbles"


def material_bsdf(name: str) -> tuple[dict, str]:
    """The BSDF dict and albedo key of a named material (for rendering other height fields with it)."""
    m = generate(name, 8, seed=0)
    return dict(m.bsdf), m.albedo_key


def generate(name: str, size: int = 256, seed: int = 0) -> Material:
    """Generate a patch of a built-in material.

    Parameters
    ----------
    name : str
        One of :data:`MATERIALS`.
    size : int
        Patch side in pixels (square).
    seed : int
        Seed; the same (name, size, seed) gives the same patch.
    """
    if name not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; choose one of {sorted(MATERIALS)}")
    if size < 8:
        raise ValueError("size must be >= 8 pixels")
    rng = np.random.default_rng([int(seed), sum(map(ord, name))])
    h, albedo, bsdf, key = MATERIALS[name](int(size), rng)
    h = np.asarray(h, dtype=np.float64)
    h -= h.mean()
    return Material(name=name, height=h.astype(np.float32), albedo=np.asarray(albedo, dtype=np.float32),
                    bsdf=bsdf, albedo_key=key, params={"size": int(size), "seed": int(seed)})
