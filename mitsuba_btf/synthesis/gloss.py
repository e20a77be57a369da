"""A specular lobe fitted to the sample images, for templates that show where highlights fall.

The paper's templates are Lambertian renderings of the height field.  On a
glossy material they misplace the brightness: at a near-mirror setting the
sample is brighter than any Lambertian rendering says, and the template's
brightness ratio between two settings (the block copy's relighting gain)
moves the wrong way.  This module fits one GGX lobe for the whole material to
the samples, on the geometry recovered from them, so that the templates can be
rendered with the albedo plus that lobe.

Model
-----
Mitsuba's ``roughplastic`` (GGX, ``int_ior`` 1.49): a diffuse base with the
albedo map times ``diffuse_scale`` and a specular coat of weight
``specular`` and roughness ``alpha``.  Direct light only, so that a sample
image is linear in the two weights::

    I(p) ≈ diffuse_scale · D(p) + specular · S_alpha(p)

with ``D`` the rendering with the specular weight 0 and ``S_alpha`` the one
with the diffuse albedo 0 (one bounce of interreflection, as the templates
have, makes this nearly but not exactly linear).  The images are compared by
their means (over the valid pixels, or over ``block``-pixel squares): the
recovered relief is smoother and steeper in places than the real one, so a
highlight need not fall on the same pixel, but the brightness of a setting
tells how glossy the material is.  For each ``alpha`` of a grid the two
weights minimize the ``loss`` over the chosen samples (by default squared
log ratios, :data:`LOSSES`), with ``specular`` within :data:`SPECULAR_RANGE`
and ``diffuse_scale`` within :data:`DIFFUSE_RANGE`; the ``alpha`` with the
smallest residual wins.  A lobe that improves on the diffuse-only fit by
less than ``min_gain`` (:data:`MIN_GAIN`) is not kept: the material is matte,
and its templates stay Lambertian.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..io.images import to_gray

__all__ = ["GlossLobe", "fit_gloss", "fit_gloss_to_recovery", "lobe_bsdf", "DEFAULT_ALPHAS", "DIFFUSE_RANGE",
           "SPECULAR_RANGE", "INT_IOR", "LOSSES", "DEFAULT_LOSS", "MIN_GAIN"]

#: GGX roughness values tried by :func:`fit_gloss` (Mitsuba's ``alpha``).
DEFAULT_ALPHAS = (0.04, 0.07, 0.1, 0.14, 0.2, 0.28, 0.4)

#: Bounds of the fitted ``diffuse_scale``: fixed at 1.  The recovered albedo is already in
#: reflectance units, fitted by the recovery to the same samples, and the templates must keep its
#: level (the block copy's calibration moves each copy toward the template's brightness).  A free
#: scale trades against the recovered relief's own errors instead: log fits took 1.09 (rough
#: plastic) to 1.2, and templates that much brighter than the albedo made BTFs 10-15 % too bright
#: at every setting (``scripts/eval_scene.py``: plaster and terrycloth lost 4-7 dB with a level
#: correction that undid it, so the scale is fixed instead).
DIFFUSE_RANGE = (1.0, 1.0)

#: Bounds of the fitted ``specular`` weight.  1 is a clear dielectric coat, the most a
#: ``roughplastic`` coat reflects physically.  Unbounded, the fit on a material whose real facets
#: flash at the mirror settings (flat glazed tops) while the recovered, smoother relief cannot,
#: explains the flash by a broad lobe many times too strong (weights of 2.5 to 18 were fitted),
#: and the templates then put highlights at every near-mirror setting.
SPECULAR_RANGE = (0.0, 1.0)

#: How :func:`fit_gloss` compares a sample's predicted and observed means.  ``squared``: squared
#: differences, where the few brightest samples (grazing mirror flashes, tens of times the median)
#: outweigh all the others, and a recovered relief that cannot make those flashes makes every lobe
#: look useless.  ``log``: squared log ratios, so that the error of a sample counts relative to its
#: own brightness, as it does in a displayed image; a lobe is then judged on how it follows the
#: rise of the mirror settings' brightness with angle, not on one flash.
LOSSES = ("log", "squared")
DEFAULT_LOSS = "log"

#: Smallest :attr:`GlossLobe.gain` for which :func:`fit_gloss` keeps a lobe, per loss.  Chosen on the
#: tuning materials (``scripts/eval_scene.py``; ``scripts/gloss_fits.py`` prints these figures).
#: ``log``: the diffuse-only fit (its scale free) misses the means by an RMS log ratio of 0.15
#: (pebbles) and 0.11 (plaster), both matte, and the best lobe over the albedo at scale 1 lowers it
#: by 0.007 and 0.022; rough plastic's 0.86 drops by 0.50 (α 0.07), hence 0.2.  ``squared`` (with
#: the scale free in [0.5, 2], as it was chosen): drops of 0.04, 0.26 and 0.70, hence 0.4.
MIN_GAIN = {"log": 0.2, "squared": 0.4}

#: Interior index of refraction of the coat (a typical dielectric; F0 = 0.039).
INT_IOR = 1.49


@dataclass(frozen=True)
class GlossLobe:
    """One fitted specular lobe (``roughplastic`` parameters) and how well it fits.

    Attributes
    ----------
    alpha : float
        GGX roughness.
    specular : float
        Weight of the specular coat (Mitsuba's ``specular_reflectance``; 1 is a clear coat).
    diffuse_scale : float
        Factor of the albedo map in the diffuse base.
    gain : float
        How much the lobe improves on the best diffuse-only fit (:func:`_gain`):
        for the ``log`` loss, the drop of the root-mean-square log ratio of
        predicted to observed means (nepers: 0.2 is about 22 %); for
        ``squared``, the relative drop of the residual (0 to 1).
    """

    alpha: float
    specular: float
    diffuse_scale: float
    gain: float

    def as_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}


def lobe_bsdf(lobe: GlossLobe | dict) -> dict:
    """The Mitsuba BSDF dict of ``lobe`` (its albedo texture goes to ``diffuse_reflectance``)."""
    lb = lobe if isinstance(lobe, GlossLobe) else GlossLobe(**lobe)
    return {"type": "roughplastic", "distribution": "ggx", "alpha": float(lb.alpha), "int_ior": INT_IOR,
            "specular_reflectance": float(lb.specular), "nonlinear": False}


def _pick(settings: np.ndarray, count: int) -> np.ndarray:
    """``count`` sample indices spread over the settings: every near-mirror one, then a regular stride."""
    from ..directions import angles_to_vector
    n = len(settings)
    if n <= count:
        return np.arange(n)
    v = angles_to_vector(settings[:, 0], settings[:, 1])
    lt = angles_to_vector(settings[:, 2], settings[:, 3])
    half = v + lt
    half /= np.linalg.norm(half, axis=-1, keepdims=True)
    mirror = np.argsort(-half[:, 2])[: count // 3]  # highlights are where the half vector is near the normal
    rest = np.setdiff1d(np.arange(n), mirror)
    stride = rest[np.linspace(0, len(rest) - 1, count - len(mirror)).round().astype(int)]
    return np.unique(np.concatenate([mirror, stride]))


def fit_gloss(images, settings, height: np.ndarray, albedo: np.ndarray, valid: np.ndarray | None = None,
              alphas=DEFAULT_ALPHAS, count: int = 40, spp: int = 4, margin: int = 4, min_gain: float | None = None,
              block: int = 0, diffuse_range=DIFFUSE_RANGE, specular_range=SPECULAR_RANGE,
              seed: int = 0, loss: str = DEFAULT_LOSS) -> GlossLobe | None:
    """Fit one GGX lobe to sample images on the geometry recovered from them.

    Parameters
    ----------
    images : sequence of ndarray ``(H, W[, 3])`` or callable
        Rectified, linear sample images on the height field's grid (module
        :mod:`mitsuba_btf.render.renderer` convention), or ``images(i)``
        returning image ``i``.
    settings : ndarray ``(N, 4)``
        Their settings, degrees.
    height : ndarray ``(H, W)``
        Heights registered with the images, pixel-spacing units.
    albedo : ndarray ``(H, W[, 3])``
        Linear albedo registered with the images (its luminance is used).
    valid : ndarray ``(H, W)`` of bool, optional
        Pixels to fit (e.g. the sample set's mask).
    alphas : sequence of float
        GGX roughness values to try.
    count : int
        Samples used (near-mirror settings first, then spread).
    spp : int
        Samples per pixel of the fitting renders.
    margin : int
        Border pixels left out (the renders extend the relief periodically there).
    min_gain : float, optional
        Smallest :attr:`GlossLobe.gain` for which the lobe is kept; default
        :data:`MIN_GAIN` of ``loss``.
    block : int
        Side of the squares whose means are compared, pixels; 0 = whole images.
    diffuse_range : (float, float)
        Bounds of ``diffuse_scale`` (:data:`DIFFUSE_RANGE`).
    specular_range : (float, float)
        Bounds of ``specular`` (:data:`SPECULAR_RANGE`).
    seed : int
        Sampler seed of the fitting renders.
    loss : ``"log"`` | ``"squared"``
        How a sample's predicted mean is compared with its observed one
        (:data:`LOSSES`; default :data:`DEFAULT_LOSS`).

    Returns
    -------
    GlossLobe or None
        None when the material is matte (no lobe lowers the residual by ``min_gain``).
    """
    from ..render import HeightFieldRenderer
    if loss not in LOSSES:
        raise ValueError(f"loss must be one of {sorted(LOSSES)}, got {loss!r}")
    settings = np.asarray(settings, np.float64)
    h = np.asarray(height, np.float32)
    g = np.clip(to_gray(np.asarray(albedo, np.float32)), 0.0, 1.0)
    if g.shape != h.shape:
        raise ValueError(f"albedo {g.shape} and height {h.shape} differ in size")
    get = images if callable(images) else (lambda i: images[i])
    keep = np.zeros(h.shape, bool)
    keep[margin:h.shape[0] - margin, margin:h.shape[1] - margin] = True
    if valid is not None:
        keep &= np.asarray(valid, bool)
    idx = _pick(settings, int(count))
    feat = _features(keep, block)
    obs = np.stack([feat(to_gray(np.asarray(get(int(i)), np.float32))) for i in idx])
    maxt = float(np.max(settings[idx][:, [0, 2]]))
    base = {"type": "roughplastic", "distribution": "ggx", "int_ior": INT_IOR, "nonlinear": False}
    common = dict(spp=spp, max_theta_deg=max(maxt, 1.0))
    diffuse = HeightFieldRenderer(h, g, dict(base, alpha=0.1, specular_reflectance=0.0),
                                  albedo_key="diffuse_reflectance", **common)
    D = np.stack([feat(diffuse.render(settings[i], channels="gray", seed=seed)) for i in idx])
    _, _, r0 = _fit_weights(D, np.zeros_like(D), obs, loss, (0.0, np.inf), (0.0, 0.0))  # best diffuse-only fit
    best = None
    for a in alphas:
        spec = HeightFieldRenderer(h, np.zeros_like(g), dict(base, alpha=float(a), specular_reflectance=1.0),
                                   albedo_key="diffuse_reflectance", **common)
        S = np.stack([feat(spec.render(settings[i], channels="gray", seed=seed)) for i in idx])
        kd, ks, r = _fit_weights(D, S, obs, loss, diffuse_range, specular_range)
        if best is None or r < best[0]:
            best = (r, float(a), ks, kd)
    r, a, ks, kd = best
    gain = _gain(r0, r, obs.size, loss)
    if gain < (MIN_GAIN[loss] if min_gain is None else min_gain) or ks <= 0:
        return None
    return GlossLobe(alpha=a, specular=ks, diffuse_scale=kd, gain=float(gain))


def _features(keep: np.ndarray, block: int):
    """Map an image to the means of its valid pixels over ``block``-pixel squares (0: the whole image).

    Block means compare renders of the recovered relief with the photographs
    without asking their highlights to fall on the same pixels, which a
    smoothed recovered height cannot promise.
    """
    H, W = keep.shape
    b = max(H, W) if block <= 0 else int(block)
    lab = (np.arange(H)[:, None] // b) * ((W + b - 1) // b) + np.arange(W)[None, :] // b
    lab = lab[keep]
    cnt = np.bincount(lab)
    used = cnt > 0

    def feat(img: np.ndarray) -> np.ndarray:
        return (np.bincount(lab, weights=img[keep].astype(np.float64), minlength=len(cnt))[used] / cnt[used])
    return feat


def _gain(r0: float, r: float, n: int, loss: str) -> float:
    """:attr:`GlossLobe.gain` of a lobe of residual ``r`` over ``n`` means, the diffuse-only one's being ``r0``."""
    if loss == "log":
        return float(np.sqrt(r0 / n) - np.sqrt(r / n))
    return float(1.0 - r / r0) if r0 > 0 else 0.0


def _log_residual(pred: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Sum over the last axis of squared log ratios (a floor of 1e-3 of the mean keeps black samples finite)."""
    eps = 1e-3 * max(float(np.mean(obs)), 1e-12)
    return np.sum((np.log(np.maximum(pred, 0.0) + eps) - np.log(obs + eps)) ** 2, axis=-1)


def _fit_weights(D: np.ndarray, S: np.ndarray, obs: np.ndarray, loss: str, diffuse_range,
                 specular_range) -> tuple[float, float, float]:
    """``(diffuse_scale, specular, residual)`` of ``obs ≈ kd D + ks S`` within the bounds, under ``loss``.

    ``squared`` is solved in closed form (:func:`_box_ls2`).  ``log`` is not
    linear in the weights; the residual of two weights is cheap, so it is
    minimized over a grid of both, refined five times around the best node.
    """
    D, S, obs = (np.ravel(np.asarray(v, np.float64)) for v in (D, S, obs))
    if loss == "squared":
        kd, ks = _box_ls2(D, S, obs, diffuse_range, specular_range)
        return kd, ks, float(np.sum((kd * D + ks * S - obs) ** 2))
    lo_d, hi_d = diffuse_range
    if not np.isfinite(hi_d):  # an unbounded scale: around the log-space optimum of the diffuse term alone
        pos = (D > 0) & (obs > 0)
        k = float(np.exp(np.mean(np.log(obs[pos] / D[pos])))) if pos.any() else 1.0
        lo_d, hi_d = max(lo_d, k / 8), max(k * 8, lo_d)
    lo_s, hi_s = (float(v) for v in specular_range)
    low_s = max(lo_s, 1e-4 * hi_s, 1e-9)
    if not np.isfinite(hi_s):  # an unbounded coat: the weights that explain single samples span it
        pos = S > 0
        need = obs[pos] / S[pos] if pos.any() else np.array([max(lo_s, 1.0)])
        hi_s = max(lo_s, float(np.max(need)))
        low_s = max(lo_s, 1e-3 * float(np.min(need)), 1e-9)
    # Geometric nodes (and 0 for the coat) cover weights of every scale; each pass then grids the
    # interval between the best node's neighbours, about tenfold finer.
    kd_grid = np.geomspace(max(lo_d, 1e-6), max(hi_d, lo_d, 1e-6), 33)
    ks_grid = np.unique(np.concatenate([[lo_s], np.geomspace(min(low_s, max(hi_s, 1e-9)), max(hi_s, 1e-9), 48)]))
    ks_grid = np.clip(ks_grid, lo_s, hi_s)
    for _ in range(6):
        r = _log_residual(kd_grid[:, None, None] * D + ks_grid[None, :, None] * S, obs)
        i, j = np.unravel_index(int(np.argmin(r)), r.shape)
        kd, ks, best = float(kd_grid[i]), float(ks_grid[j]), float(r[i, j])
        kd_grid = np.linspace(kd_grid[max(i - 1, 0)], kd_grid[min(i + 1, len(kd_grid) - 1)], 21)
        ks_grid = np.linspace(ks_grid[max(j - 1, 0)], ks_grid[min(j + 1, len(ks_grid) - 1)], 21)
    return kd, ks, best


def _box_ls2(D: np.ndarray, S: np.ndarray, y: np.ndarray, a_range=(0.0, np.inf),
             b_range=(0.0, np.inf)) -> tuple[float, float]:
    """Least squares of ``y ≈ a D + b S`` with ``a`` and ``b`` in closed intervals (in closed form).

    The residual is a convex quadratic in ``(a, b)``: its minimum over the box
    is the unconstrained one when that lies inside, else on an edge, where
    it is the one-variable minimum clipped to the edge's interval.
    """
    dd, ss, ds = float(np.sum(D * D)), float(np.sum(S * S)), float(np.sum(D * S))
    dy, sy = float(np.sum(D * y)), float(np.sum(S * y))

    def cost(a, b):
        return a * a * dd + b * b * ss + 2 * a * b * ds - 2 * a * dy - 2 * b * sy

    def inside(v, r):
        return r[0] <= v <= r[1]

    det = dd * ss - ds * ds
    if det > 1e-12 * max(dd * ss, 1e-30):
        a, b = (ss * dy - ds * sy) / det, (dd * sy - ds * dy) / det
        if inside(a, a_range) and inside(b, b_range):
            return a, b
    cands = []
    for a in a_range:  # edges a = const: best b on them
        if np.isfinite(a):
            b = (sy - a * ds) / ss if ss > 0 else 0.0
            cands.append((a, float(np.clip(b, *b_range))))
    for b in b_range:  # edges b = const: best a on them
        if np.isfinite(b):
            a = (dy - b * ds) / dd if dd > 0 else 0.0
            cands.append((float(np.clip(a, *a_range)), b))
    return min(cands, key=lambda c: cost(*c))


def fit_gloss_to_recovery(samples, recovered, **kw) -> GlossLobe | None:
    """:func:`fit_gloss` on a recovery folder's height and albedo and the samples it came from.

    Parameters
    ----------
    samples : SampleSet
        The sample set (rectified).
    recovered : path-like
        Folder written by :func:`mitsuba_btf.recovery.recover_to_folder`
        (``height.exr``, ``albedo.exr``, ``recover.json`` with the crop of the
        sample images and the working size).
    **kw
        Passed to :func:`fit_gloss`.

    Returns
    -------
    GlossLobe or None
        None for a matte material, and for view-plane samples (not on the
        recovered height's grid).
    """
    import json
    from pathlib import Path

    from skimage.transform import resize

    from ..errors import InputError
    from ..io.images import read_image
    from ..recovery.from_samples import working_shape
    if not samples.rectified:
        return None
    root = Path(recovered)
    try:
        info = json.loads((root / "recover.json").read_text())
        size = working_shape(info)
        h = read_image(root / "height.exr")
        a = read_image(root / "albedo.exr")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise InputError(root, f"cannot read the recovered height, albedo and size ({e})") from None
    h = h[..., 0] if h.ndim == 3 else h
    ref = samples.image(0)
    x0, y0, w, hh = (int(v) for v in (info.get("crop") or (0, 0, ref.shape[1], ref.shape[0])))
    if h.shape != size or a.shape[:2] != size:
        raise InputError(root, f"height {h.shape} and albedo {a.shape[:2]} differ from the recorded size {size}")

    def on_grid(img: np.ndarray) -> np.ndarray:
        c = np.asarray(img, np.float32)[y0:y0 + hh, x0:x0 + w]
        return c if c.shape[:2] == size else resize(c, size + c.shape[2:], order=1, anti_aliasing=True)

    m = samples.mask()
    valid = None if m is None else on_grid(m.astype(np.float32)) > 0.99
    return fit_gloss(lambda i: on_grid(samples.image(i)), samples.settings, h, a, valid=valid, **kw)
