"""Held-out surface families for the geometry-recovery benchmark, in numpy only.

Unlike the built-in materials (:mod:`mitsuba_btf.materials`), and written without them: each
family gives a periodic height field (pixel spacings), an RGB albedo and a GGX lobe for
:mod:`mitsuba_btf.render.independent`, which renders them.  Five families:

==============  ==================================================================
``creased``     a sheet folded along a few random straight creases, small dents,
                blotchy two-tone albedo, mild gloss
``ridged``      ridged multifractal rock (sharp crests, smooth valleys), mineral
                speckle, low gloss
``woven``       over-under threads of two colours, rounded, satin gloss
``brushed``     brushed metal: fine parallel grooves along one direction and a
                few deeper scratches, dark base, strong narrow gloss
``stepped``     terraces: a smooth field quantized into steps with rounded risers,
                plus a sinusoidal ripple, one colour per terrace, moderate gloss
==============  ==================================================================

Tuning and report split (chosen before any recovery was run on them): seed 0 of every family
is for tuning; seeds 1 and 2 are the report.  One recovery choice was designed on the tuning seeds
(the second glossy fit at a mild outlier weight, :data:`mitsuba_btf.recovery.from_samples.MILD_OUTLIER_WEIGHT`,
on the stepped terraces); nothing was tuned on the report seeds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FAMILIES = ("creased", "ridged", "woven", "brushed", "stepped")
TUNING_SEEDS = (0,)
REPORT_SEEDS = (1, 2)


def _noise(shape, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Periodic Gaussian-filtered white noise with unit standard deviation (``scale`` in pixels)."""
    H, W = shape
    ky = np.fft.fftfreq(H)[:, None]
    kx = np.fft.fftfreq(W)[None, :]
    f = np.exp(-2 * (np.pi * scale) ** 2 * (kx ** 2 + ky ** 2))
    n = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal(shape)) * f))
    return (n - n.mean()) / max(n.std(), 1e-12)


def _grid(size: int):
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    return x, y


def _creased(size, rng):
    x, y = _grid(size)
    h = np.zeros((size, size))
    for _ in range(4):
        # Directions whose period divides the patch keep the crease pattern periodic.
        kx, ky = rng.integers(-2, 3, 2)
        if kx == 0 and ky == 0:
            kx = 1
        phase = rng.uniform(0, 1)
        u = (kx * x + ky * y) / size + phase
        tri = np.abs(2 * (u - np.floor(u + 0.5)))  # a tent: a sharp crease at every integer
        h += rng.uniform(3, 6) * tri
    h += 0.6 * _noise((size, size), rng, 3.0)
    blot = _noise((size, size), rng, 8.0) > 0.3
    c0, c1 = np.array([0.62, 0.58, 0.50]), np.array([0.35, 0.40, 0.48])
    albedo = np.where(blot[..., None], c1, c0) * (1 + 0.08 * _noise((size, size), rng, 2.0))[..., None]
    return h, albedo, {"alpha": 0.3, "weight": 0.5, "f0": 0.04}


def _ridged(size, rng):
    h = np.zeros((size, size))
    amp, scale = 6.0, 12.0
    for _ in range(4):
        h += amp * (1.0 - np.abs(_noise((size, size), rng, scale)))
        amp, scale = amp * 0.45, scale / 2.2
    speck = 0.1 * _noise((size, size), rng, 1.0) + 0.15 * _noise((size, size), rng, 6.0)
    base = np.array([0.45, 0.42, 0.38])
    albedo = base * (1 + speck)[..., None]
    return h, albedo, {"alpha": 0.4, "weight": 0.4, "f0": 0.04}


def _woven(size, rng):
    x, y = _grid(size)
    p = size / int(rng.choice([8, 12, 16]))  # thread pitch, pixels (divides the patch)
    wx = np.abs(np.cos(np.pi * x / p))  # warp thread profile across x
    wy = np.abs(np.cos(np.pi * y / p))
    over = np.sign(np.sin(np.pi * x / p) * np.sin(np.pi * y / p))  # which thread is on top
    warp_h = 2.2 * np.sqrt(wy) * (1 + 0.4 * over)
    weft_h = 2.2 * np.sqrt(wx) * (1 - 0.4 * over)
    h = np.maximum(warp_h, weft_h)
    on_warp = warp_h >= weft_h
    c0, c1 = np.array([0.70, 0.18, 0.15]), np.array([0.85, 0.80, 0.65])
    albedo = np.where(on_warp[..., None], c0, c1) * (1 + 0.06 * _noise((size, size), rng, 1.5))[..., None]
    return h, albedo, {"alpha": 0.25, "weight": 0.6, "f0": 0.05}


def _brushed(size, rng):
    x, y = _grid(size)
    rows = _noise((size, 1), rng, 0.7)[:, 0]  # grooves along x: one profile across rows
    h = 0.5 * np.repeat(rows[:, None], size, axis=1)
    for _ in range(5):  # deeper scratches at small angles to the brushing
        k = rng.integers(-1, 2)
        u = (y + k * x * 0.25) % size
        c = rng.uniform(0, size)
        d = np.minimum(np.abs(u - c), size - np.abs(u - c))
        h -= rng.uniform(1.0, 2.5) * np.exp(-(d / rng.uniform(0.6, 1.2)) ** 2)
    albedo = np.full((size, size, 3), 0.08) * np.array([1.0, 0.98, 0.95])
    return h, albedo, {"alpha": 0.08, "weight": 1.0, "f0": 0.6}


def _stepped(size, rng):
    x, y = _grid(size)
    field = 6.0 * _noise((size, size), rng, 14.0)
    steps = np.floor(field / 2.0)
    frac = field / 2.0 - steps
    riser = 1.0 / (1.0 + np.exp(-(frac - 0.5) * 12.0))  # rounded risers
    h = 2.0 * (steps + riser)
    h += 0.4 * np.sin(2 * np.pi * x / (size / 4)) * np.sin(2 * np.pi * y / (size / 2))
    palette = np.array([[0.55, 0.35, 0.25], [0.70, 0.62, 0.45], [0.40, 0.45, 0.50], [0.60, 0.55, 0.58]])
    albedo = palette[steps.astype(int) % len(palette)]
    return h, albedo, {"alpha": 0.18, "weight": 0.7, "f0": 0.04}


_MAKERS = {"creased": _creased, "ridged": _ridged, "woven": _woven, "brushed": _brushed, "stepped": _stepped}


def surface(family: str, size: int = 128, seed: int = 1) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(height, albedo, lobe)`` of one family member: heights in pixels, albedo RGB in [0, 1]."""
    if family not in _MAKERS:
        raise ValueError(f"unknown family {family!r}; choose one of {', '.join(FAMILIES)}")
    rng = np.random.default_rng(1000 * (FAMILIES.index(family) + 1) + int(seed))
    h, a, lobe = _MAKERS[family](int(size), rng)
    return (h - h.mean()).astype(np.float32), np.clip(a, 0.0, 1.0).astype(np.float32), lobe


@dataclass(frozen=True)
class HeldoutRender:
    """Task factory (:class:`mitsuba_btf.execution.Executor`): task ``i`` renders ``settings[i]`` of one surface."""

    family: str
    seed: int
    size: int
    settings: np.ndarray

    def __call__(self):
        from mitsuba_btf.render import independent
        h, a, lobe = surface(self.family, self.size, self.seed)
        g = independent.GGXLobe(**lobe)
        return lambda i: independent.render(h, a, self.settings[i], lobe=g)
