"""Texture statistics and image-comparison metrics.

Used to judge synthesized height fields (and, later, synthesized BTF images)
against real samples of the same material.  Everything takes and returns
plain NumPy arrays / floats; images are float gray-level arrays ``(H, W)`` in
any units (heights in pixel-spacing units, radiance, ...), never assumed to
be 8-bit.

Statistics
----------
Texture comparisons follow the usual suite of stationary-texture statistics:

``histogram``
    first-order gray-level distribution; distance = 1-Wasserstein (earth
    mover's) distance between the two value distributions, in image units.
``glcm``
    gray-level co-occurrence matrices (Haralick 1973) at pixel distances
    1, 2, 4, 8 and four orientations.  The float images are quantized for the
    comparison only, with bin edges at the quantiles of the *pooled* values of
    both images, so neither image is favoured; distance = mean total-variation
    distance between the normalized co-occurrence matrices.
``lbp``
    rotation-invariant uniform local binary patterns (Ojala et al. 2002) at
    radii 1 and 2 on the float image; distance = mean total-variation distance
    of the histograms.
``gabor``
    mean energy of Gabor filter responses (5 frequencies × 4 orientations);
    distance = RMS of the natural-log ratio of energies.
``autocorr``
    the strongest normalized autocorrelation at lags of at least
    ``min_lag`` pixels; high values flag tiling or verbatim repetition (or a
    truly periodic texture).  Distance = absolute difference.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy import signal, stats

__all__ = ["texture_stats", "texture_distances", "describe", "verbatim_patch_fraction", "autocorr_peak",
           "autocorrelation", "gabor_energies", "lbp_histograms", "lbp_histogram", "lbp_codes", "glcm_matrices",
           "psnr", "ssim", "STATISTICS"]

#: Names of the statistics returned by :func:`texture_distances`, in order.
STATISTICS = ("histogram", "glcm", "lbp", "gabor", "autocorr")

_GLCM_DISTANCES = (1, 2, 4, 8)
_GLCM_ANGLES = (0.0, np.pi / 4, np.pi / 2, 3 * np.pi / 4)
_GABOR_FREQS = (0.025, 0.05, 0.1, 0.2, 0.4)
_GABOR_THETAS = (0.0, np.pi / 4, np.pi / 2, 3 * np.pi / 4)
_LBP_CONFIGS = ((8, 1.0), (16, 2.0))


def _as_image(img, name: str = "img", min_size: int = 8) -> np.ndarray:
    a = np.asarray(img)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D gray-level array, got shape {a.shape}")
    if min(a.shape) < min_size:
        raise ValueError(f"{name} must be at least {min_size}x{min_size} pixels, got {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return a


# ----------------------------------------------------------------- autocorrelation
def autocorrelation(img, max_lag: int | None = None) -> np.ndarray:
    """Normalized (non-periodic) autocorrelation of an image.

    The image is mean-subtracted and zero-padded, so lags do not wrap around;
    each lag is divided by its overlap count, then by the variance.

    Parameters
    ----------
    img : array_like, shape (H, W)
    max_lag : int, optional
        Largest lag kept along each axis; default ``min(H, W) // 2`` (beyond
        it the overlap, hence the estimate, becomes unreliable).

    Returns
    -------
    ndarray, shape (2 max_lag + 1, 2 max_lag + 1)
        ``ac[max_lag + dy, max_lag + dx]`` is the correlation at lag (dy, dx);
        the centre is 1 (0 for a constant image).
    """
    a = _as_image(img, min_size=2)
    H, W = a.shape
    m = min(H, W) // 2 if max_lag is None else int(max_lag)
    m = max(0, min(m, H - 1, W - 1))
    x = a - a.mean()
    var = float(np.mean(x * x))
    shape = (2 * H - 1, 2 * W - 1)
    fx = np.fft.rfft2(x, s=shape)
    raw = np.fft.irfft2(fx * np.conj(fx), s=shape)
    ones = np.fft.rfft2(np.ones_like(x), s=shape)
    cnt = np.fft.irfft2(ones * np.conj(ones), s=shape)
    raw = np.fft.fftshift(raw)
    cnt = np.fft.fftshift(cnt)
    cy, cx = H - 1, W - 1
    raw = raw[cy - m:cy + m + 1, cx - m:cx + m + 1]
    cnt = np.maximum(np.rint(cnt[cy - m:cy + m + 1, cx - m:cx + m + 1]), 1.0)
    if var <= 1e-30:
        out = np.zeros_like(raw)
        return out
    return raw / cnt / var


def autocorr_peak(img, min_lag: int = 24, max_lag: int | None = None) -> float:
    """Strongest normalized autocorrelation at lags of length ``>= min_lag`` pixels.

    Parameters
    ----------
    img : array_like, shape (H, W)
    min_lag : int
        Smallest Euclidean lag length considered, in pixels; short lags are
        dominated by the texture's own smoothness.
    max_lag : int, optional
        Largest lag per axis (default ``min(H, W) // 2``).

    Returns
    -------
    float
        In [-1, 1]; near 0 for a stochastic texture, near 1 for a tiled or
        periodic one.  0 for a constant image.
    """
    a = _as_image(img, min_size=2)
    ac = autocorrelation(a, max_lag)
    m = (ac.shape[0] - 1) // 2
    dy, dx = np.mgrid[-m:m + 1, -m:m + 1]
    mask = np.hypot(dy, dx) >= min_lag
    if not mask.any():
        raise ValueError(f"image {a.shape} too small for min_lag={min_lag} (max lag {m})")
    return float(ac[mask].max())


# ----------------------------------------------------------------- GLCM
def _quantize(imgs, levels: int, edges=None):
    """Quantize float images to ``levels`` gray levels with shared quantile edges."""
    if edges is None:
        pooled = np.concatenate([im.ravel() for im in imgs])
        edges = np.quantile(pooled, np.linspace(0, 1, levels + 1)[1:-1])
    return [np.searchsorted(edges, im, side="right").astype(np.uint8) for im in imgs], edges


def glcm_matrices(img_q: np.ndarray, levels: int) -> np.ndarray:
    """Symmetric normalized GLCMs of an already-quantized image.

    Returns
    -------
    ndarray, shape (levels, levels, len(distances), len(angles))
    """
    from skimage.feature import graycomatrix

    return graycomatrix(img_q, distances=list(_GLCM_DISTANCES), angles=list(_GLCM_ANGLES),
                        levels=levels, symmetric=True, normed=True)


# ----------------------------------------------------------------- LBP
def lbp_codes(img, P: int, R: float) -> np.ndarray:
    """Uniform rotation-invariant LBP codes (0 … P + 1) of the float image, 2-px border dropped.

    Computed on the float image: a quantization would create artificial ties
    on smooth height fields.  The border is dropped because the sampling
    circle leaves the image there.

    Returns
    -------
    ndarray (H - 4, W - 4) int64
    """
    from skimage.feature import local_binary_pattern

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # skimage warns about float input; it is intended here
        return local_binary_pattern(_as_image(img), P, R, method="uniform")[2:-2, 2:-2].astype(np.int64)


def lbp_histogram(codes: np.ndarray, P: int) -> np.ndarray:
    """Normalized histogram ``(P + 2,)`` of uniform LBP codes (any shape; all zeros when empty)."""
    h = np.bincount(np.asarray(codes, dtype=np.int64).ravel(), minlength=P + 2).astype(np.float64)
    return h / max(h.sum(), 1.0)


def lbp_histograms(img) -> list[np.ndarray]:
    """Uniform rotation-invariant LBP histograms at (P, R) = (8, 1) and (16, 2) (see :func:`lbp_codes`)."""
    a = _as_image(img)
    return [lbp_histogram(lbp_codes(a, P, R), P) for P, R in _LBP_CONFIGS]


# ----------------------------------------------------------------- Gabor
_GABOR_CACHE: dict = {}


def _gabor_kernels():
    if not _GABOR_CACHE:
        from skimage.filters import gabor_kernel

        _GABOR_CACHE["k"] = [gabor_kernel(f, theta=t) for f in _GABOR_FREQS for t in _GABOR_THETAS]
    return _GABOR_CACHE["k"]


def gabor_energies(img) -> np.ndarray:
    """Mean energy ``E|g * (img - mean)|^2`` of a bank of complex Gabor filters.

    Frequencies 0.025 … 0.4 cycles/px, 4 orientations (skimage's
    ``gabor_kernel``, bandwidth 1 octave); only the 'valid' part of each
    convolution is averaged, so borders do not bias the energy.  A kernel
    larger than the image is cropped to the image size.

    Returns
    -------
    ndarray, shape (20,), in squared image units
    """
    a = _as_image(img)
    x = a - a.mean()
    H, W = x.shape
    out = []
    for k in _gabor_kernels():
        kh, kw = k.shape
        if kh > H or kw > W:
            ch, cw = (kh - min(kh, H)) // 2, (kw - min(kw, W)) // 2
            k = k[ch:ch + min(kh, H), cw:cw + min(kw, W)]
        r = signal.fftconvolve(x, k, mode="valid")
        out.append(float(np.mean(np.abs(r) ** 2)))
    return np.asarray(out)


# ----------------------------------------------------------------- summary
def texture_stats(img, min_lag: int = 24, glcm_levels: int = 16) -> dict:
    """Texture statistics of one float gray-level image.

    Parameters
    ----------
    img : array_like, shape (H, W)
        At least 8×8; ``min_lag`` needs ``min(H, W) >= 2 * min_lag``.
    min_lag : int
        For ``autocorr_peak``.
    glcm_levels : int
        Gray levels of the (image's own, quantile) quantization for the GLCM
        properties.

    Returns
    -------
    dict
        ``mean, std, skewness, kurtosis`` (floats, image units),
        ``quantiles`` (1, 5, 25, 50, 75, 95, 99 %), ``glcm_contrast,
        glcm_homogeneity, glcm_correlation, glcm_energy`` (arrays over the
        distances 1, 2, 4, 8, averaged over angles), ``lbp`` (list of two
        histograms), ``gabor`` (20 energies), ``autocorr_peak`` (float).
    """
    from skimage.feature import graycoprops

    a = _as_image(img)
    out = {
        "mean": float(a.mean()),
        "std": float(a.std()),
        "skewness": float(stats.skew(a.ravel())) if a.std() > 0 else 0.0,
        "kurtosis": float(stats.kurtosis(a.ravel())) if a.std() > 0 else 0.0,
        "quantiles": np.quantile(a, [0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99]),
    }
    (q,), _ = _quantize([a], glcm_levels)
    P = glcm_matrices(q, glcm_levels)
    for prop in ("contrast", "homogeneity", "correlation", "energy"):
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f"glcm_{prop}"] = np.nan_to_num(graycoprops(P, prop)).mean(axis=1)
    out["lbp"] = lbp_histograms(a)
    out["gabor"] = gabor_energies(a)
    out["autocorr_peak"] = autocorr_peak(a, min_lag) if min(a.shape) // 2 >= min_lag else float("nan")
    return out


def describe(img, min_lag: int = 24, max_lag: int | None = None, autocorr: bool = True) -> dict:
    """Per-image part of :func:`texture_distances`, to compare one image with many.

    Parameters
    ----------
    img : array_like, shape (H, W)
    min_lag, max_lag : int
        For :func:`autocorr_peak`; the peak is ``nan`` if the image is too
        small for ``min_lag``.
    autocorr : bool
        Compute the autocorrelation peak (else ``nan``: saves an FFT when
        only the other statistics are wanted).

    Returns
    -------
    dict
        ``image`` (float64 copy), ``lbp`` (two histograms), ``gabor``
        (20 energies), ``autocorr_peak`` (float).
    """
    a = _as_image(img)
    m = min(a.shape) // 2 if max_lag is None else min(int(max_lag), min(a.shape) - 1)
    return {
        "image": a,
        "lbp": lbp_histograms(a),
        "gabor": gabor_energies(a),
        "autocorr_peak": autocorr_peak(a, min_lag, max_lag) if autocorr and m >= min_lag else float("nan"),
    }


def texture_distances(a, b, min_lag: int = 24, glcm_levels: int = 16) -> dict:
    """Distances between the texture statistics of two float images.

    The images may differ in size, but for a fair comparison give both the
    same size (every statistic is a sample estimate whose noise depends on
    the area).

    Parameters
    ----------
    a, b : array_like, shape (H, W) and (H', W'), or dicts from :func:`describe`
        (then ``min_lag`` is the one given to :func:`describe`).
    min_lag : int
        Smallest lag of the autocorrelation peak, pixels.
    glcm_levels : int
        Gray levels of the comparison-only quantization.

    Returns
    -------
    dict
        One float per name in :data:`STATISTICS` (0 for identical images):
        ``histogram`` — Wasserstein-1 distance of the values, image units;
        ``glcm`` — mean total variation between co-occurrence matrices, [0, 1];
        ``lbp`` — mean total variation between LBP histograms, [0, 1];
        ``gabor`` — RMS log-ratio of Gabor energies;
        ``autocorr`` — ``|autocorr_peak(a) - autocorr_peak(b)|`` (``nan`` if
        an image is smaller than ``2 * min_lag``).
    """
    da = a if isinstance(a, dict) else describe(a, min_lag)
    db = b if isinstance(b, dict) else describe(b, min_lag)
    A, B = da["image"], db["image"]
    out = {"histogram": float(stats.wasserstein_distance(A.ravel(), B.ravel()))}
    (qa, qb), _ = _quantize([A, B], glcm_levels)
    Pa, Pb = glcm_matrices(qa, glcm_levels), glcm_matrices(qb, glcm_levels)
    out["glcm"] = float(0.5 * np.abs(Pa - Pb).sum(axis=(0, 1)).mean())
    out["lbp"] = float(np.mean([0.5 * np.abs(x - y).sum() for x, y in zip(da["lbp"], db["lbp"])]))
    ga, gb = da["gabor"], db["gabor"]
    tiny = 1e-12 * max(ga.max(), gb.max(), 1e-30)
    out["gabor"] = float(np.sqrt(np.mean(np.log((ga + tiny) / (gb + tiny)) ** 2)))
    out["autocorr"] = float(abs(da["autocorr_peak"] - db["autocorr_peak"]))
    return out


# ----------------------------------------------------------------- verbatim copies
def _patch_keys(img: np.ndarray, patch: int, weights: np.ndarray) -> np.ndarray:
    """64-bit hash of every ``patch``×``patch`` window (top-left anchored), exact on bit patterns.

    Integer arithmetic wraps modulo 2**64, so equal windows give equal keys
    and different ones collide with probability ~2**-64.
    """
    bits = np.ascontiguousarray(img, dtype=np.float32).view(np.uint32).astype(np.uint64)
    # Fold the sign of zero: -0.0 and 0.0 are the same height.
    bits[bits == np.uint64(0x80000000)] = np.uint64(0)
    H, W = bits.shape
    h, w = H - patch + 1, W - patch + 1
    key = np.zeros((h, w), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for dy in range(patch):
            for dx in range(patch):
                key += bits[dy:dy + h, dx:dx + w] * weights[dy, dx]
    return key


def verbatim_patch_fraction(output, exemplar, patch: int = 7) -> float:
    """Fraction of the output's ``patch``×``patch`` windows that occur verbatim in the exemplar.

    A window counts when its values are bit-for-bit equal (after a float32
    cast) to some window of the exemplar at the same orientation — the
    signature of copying rather than synthesizing.

    Parameters
    ----------
    output, exemplar : array_like, shape (H, W) and (h, w)
        Both at least ``patch`` pixels on each side.
    patch : int
        Window side, pixels (>= 1).

    Returns
    -------
    float
        In [0, 1].
    """
    if int(patch) < 1:
        raise ValueError(f"patch must be >= 1, got {patch}")
    patch = int(patch)
    o = _as_image(output, "output", min_size=patch)
    e = _as_image(exemplar, "exemplar", min_size=patch)
    rng = np.random.default_rng(0x5EED)
    weights = rng.integers(1, 2 ** 63, size=(patch, patch), dtype=np.uint64) | np.uint64(1)
    ke = np.unique(_patch_keys(e, patch, weights).ravel())
    ko = _patch_keys(o, patch, weights).ravel()
    pos = np.clip(np.searchsorted(ke, ko), 0, len(ke) - 1)
    return float(np.mean(ke[pos] == ko))


# ----------------------------------------------------------------- full-reference metrics
def _data_range(a: np.ndarray, b: np.ndarray, peak) -> float:
    if peak is not None:
        if not np.isfinite(peak) or peak <= 0:
            raise ValueError(f"peak must be a positive finite number, got {peak}")
        return float(peak)
    rng_ = float(max(a.max(), b.max()) - min(a.min(), b.min()))
    return rng_ if rng_ > 0 else 1.0


def _pair(a, b):
    A, B = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if A.shape != B.shape:
        raise ValueError(f"a and b must have the same shape, got {A.shape} and {B.shape}")
    if A.ndim not in (2, 3):
        raise ValueError(f"expected (H, W) or (H, W, C) arrays, got shape {A.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("a and b must be finite")
    return A, B


def psnr(a, b, peak: float | None = None, mask=None) -> float:
    """Peak signal-to-noise ratio of ``b`` against reference ``a``, in dB.

    Parameters
    ----------
    a, b : array_like, shape (H, W) or (H, W, C), same shape
    peak : float, optional
        Peak signal value (e.g. 1.0 for images in [0, 1]).  Default: the
        value range of both images together.
    mask : array_like of bool, shape (H, W), optional
        Only these pixels count (an object's pixels in a render).

    Returns
    -------
    float
        ``inf`` for identical images (pixels).
    """
    A, B = _pair(a, b)
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != A.shape[:2]:
            raise ValueError(f"mask must have shape {A.shape[:2]}, got {m.shape}")
        if not m.any():
            raise ValueError("mask selects no pixel")
        A, B = A[m], B[m]
    mse = float(np.mean((A - B) ** 2))
    if mse == 0:
        return float("inf")
    return float(10 * np.log10(_data_range(A, B, peak) ** 2 / mse))


def flip(a, b, mask=None, ppd: float = 67.0) -> float:
    """Mean NVIDIA FLIP error of display image ``b`` against ``a`` (sRGB in [0, 1], LDR).

    Parameters
    ----------
    a, b : array_like, shape (H, W, 3), same shape, display-encoded in [0, 1]
    mask : array_like of bool, shape (H, W), optional
        Only these pixels are averaged (the error map is computed on the whole image).
    ppd : float
        Pixels per degree of the viewing condition (67: FLIP's default monitor at 0.7 m).

    Returns
    -------
    float
        In [0, 1]; 0 for identical images.
    """
    import flip_evaluator

    A, B = _pair(a, b)
    if A.ndim != 3 or A.shape[2] != 3:
        raise ValueError(f"flip needs (H, W, 3) images, got shape {A.shape}")
    err, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(A, np.float32), np.ascontiguousarray(B, np.float32),
                                        "LDR", applyMagma=False, parameters={"ppd": float(ppd)})
    err = np.asarray(err)
    err = err[..., 0] if err.ndim == 3 else err
    return float(err[np.asarray(mask, bool)].mean() if mask is not None else err.mean())


def ssim(a, b, peak: float | None = None) -> float:
    """Structural similarity (Wang et al. 2004) of two images, via skimage.

    Parameters
    ----------
    a, b : array_like, shape (H, W) or (H, W, C), same shape, each side >= 7
    peak : float, optional
        Data range; default: the value range of both images together.

    Returns
    -------
    float
        In [-1, 1]; 1 for identical images.
    """
    from skimage.metrics import structural_similarity

    A, B = _pair(a, b)
    if min(A.shape[:2]) < 7:
        raise ValueError(f"ssim needs images of at least 7x7 pixels, got {A.shape}")
    kw = {"channel_axis": -1} if A.ndim == 3 else {}
    return float(structural_similarity(A, B, data_range=_data_range(A, B, peak), **kw))
