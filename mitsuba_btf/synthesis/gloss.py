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
weights are the least-squares solution over the chosen samples, with
``specular`` within :data:`SPECULAR_RANGE` and ``diffuse_scale`` within
:data:`DIFFUSE_RANGE`; the
``alpha`` with the smallest residual wins.  A lobe that lowers
the residual of the diffuse-only fit by less than ``min_gain`` is not kept:
the material is matte, and its templates stay Lambertian.  The recovered
relief's own errors (too steep, so too dark at grazing settings) also let a
broad lobe explain part of a matte material's samples: on the tuning
materials the drop is 0.04 (pebbles) and 0.26 (plaster), both matte, against
0.70 for rough plastic, hence the default threshold of 0.4.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..io.images import to_gray

__all__ = ["GlossLobe", "fit_gloss", "fit_gloss_to_recovery", "lobe_bsdf", "DEFAULT_ALPHAS", "DIFFUSE_RANGE",
           "SPECULAR_RANGE", "INT_IOR"]

#: GGX roughness values tried by :func:`fit_gloss` (Mitsuba's ``alpha``).
DEFAULT_ALPHAS = (0.04, 0.07, 0.1, 0.14, 0.2, 0.28, 0.4)

#: Bounds of the fitted ``diffuse_scale``.  The recovered albedo is already in reflectance units,
#: fitted by the recovery to the same samples: a lobe may take over part of the diffuse base, but
#: not replace it (unbounded, a glossy material's fit can put all of its brightness in a broad lobe
#: with diffuse_scale 0, and templates without the albedo's shading).
DIFFUSE_RANGE = (0.5, 2.0)

#: Bounds of the fitted ``specular`` weight.  1 is a clear dielectric coat, the most a
#: ``roughplastic`` coat reflects physically.  Unbounded, the fit on a material whose real facets
#: flash at the mirror settings (flat glazed tops) while the recovered, smoother relief cannot,
#: explains the flash by a broad lobe many times too strong (weights of 2.5 to 18 were fitted),
#: and the templates then put highlights at every near-mirror setting.
SPECULAR_RANGE = (0.0, 1.0)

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
        Relative drop of the residual against the best diffuse-only fit (0 to 1).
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
              alphas=DEFAULT_ALPHAS, count: int = 40, spp: int = 4, margin: int = 4, min_gain: float = 0.4,
              block: int = 0, diffuse_range=DIFFUSE_RANGE, specular_range=SPECULAR_RANGE,
              seed: int = 0) -> GlossLobe | None:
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
    min_gain : float
        Smallest relative residual drop for which the lobe is kept.
    block : int
        Side of the squares whose means are compared, pixels; 0 = whole images.
    diffuse_range : (float, float)
        Bounds of ``diffuse_scale`` (:data:`DIFFUSE_RANGE`).
    specular_range : (float, float)
        Bounds of ``specular`` (:data:`SPECULAR_RANGE`).
    seed : int
        Sampler seed of the fitting renders.

    Returns
    -------
    GlossLobe or None
        None when the material is matte (no lobe lowers the residual by ``min_gain``).
    """
    from ..render import HeightFieldRenderer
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
    dd, dI, II = float(np.sum(D * D)), float(np.sum(D * obs)), float(np.sum(obs * obs))
    kd0 = max(dI / dd, 0.0) if dd > 0 else 0.0
    r0 = II - 2 * kd0 * dI + kd0 * kd0 * dd  # residual of the best diffuse-only fit
    best = None
    for a in alphas:
        spec = HeightFieldRenderer(h, np.zeros_like(g), dict(base, alpha=float(a), specular_reflectance=1.0),
                                   albedo_key="diffuse_reflectance", **common)
        S = np.stack([feat(spec.render(settings[i], channels="gray", seed=seed)) for i in idx])
        kd, ks = _box_ls2(D, S, obs, diffuse_range, specular_range)
        r = float(np.sum((kd * D + ks * S - obs) ** 2))
        if best is None or r < best[0]:
            best = (r, float(a), ks, kd)
    r, a, ks, kd = best
    gain = 1.0 - r / r0 if r0 > 0 else 0.0
    if gain < min_gain or ks <= 0:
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
    if not samples.rectified:
        return None
    root = Path(recovered)
    try:
        info = json.loads((root / "recover.json").read_text())
        size = tuple(int(v) for v in info["size"])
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
