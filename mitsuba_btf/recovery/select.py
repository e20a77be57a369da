"""Which images to recover geometry from (paper Sec. 7) and whether they can do it.

The paper recovers each material from four images "chosen to have different
viewing/lighting settings and a relatively small number of shadowed pixels".
:func:`pick_images` makes that concrete.  Every candidate image gets a cost

    c_k = mean shadow fraction + mean highlight fraction + w_view · tan θ_view

(shadowed and specular pixels are outliers to the Lambertian model, and an
oblique view shows the relief's parallax, ``h · tan θ_view`` pixels, which no
registration by translation undoes), and every set ``S`` of ``n`` images the
score

    score(S) = ln σ_min(L_S / sqrt(n)) − w_outlier · mean_{k∈S} c_k

where ``L_S`` stacks the light vectors: ``1 / σ_min`` bounds how much image
noise the photometric solve amplifies, so distinct, well-spread lights win.
The best-scoring set among the lowest-cost candidates is returned.

:func:`check_images` is the guard for any image list: at least three usable
(not almost entirely shadowed) images whose lights are not nearly coplanar
with the origin (collinear or coplanar light vectors leave a normal component
undetermined).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..directions import angles_to_vector
from ..errors import InputError
from .weights import dark_pixels

__all__ = ["ImageStats", "image_stats", "light_conditioning", "pick_images", "rank_images", "image_cost", "check_images",
           "lights_of", "MAX_SHADOW_FRACTION", "MIN_CONDITIONING"]

#: Images with more shadowed pixels than this are unusable.
MAX_SHADOW_FRACTION = 0.9
#: Smallest accepted ``σ_min / σ_max`` of the stacked light vectors.
MIN_CONDITIONING = 0.05


@dataclass
class ImageStats:
    """Per-image outlier estimates, each ``(N,)``: fractions of pixels (inside the mask)."""

    shadow: np.ndarray
    highlight: np.ndarray


def _stat_view(img: np.ndarray, max_side: int) -> np.ndarray:
    step = max(1, int(np.ceil(max(img.shape[:2]) / max_side)))
    return img[::step, ::step]


def image_stats(images, lights: np.ndarray, mask: np.ndarray | None = None, max_side: int = 128) -> ImageStats:
    """Shadow and highlight fractions of gray images (decimated to at most ``max_side`` pixels a side).

    Shadow pixels are those of :func:`mitsuba_btf.recovery.weights.dark_pixels`;
    highlight pixels are, by the same normalisation, brighter than three times
    their median over the images.

    Parameters
    ----------
    images : sequence of ndarray ``(H, W)``
    lights : ndarray, shape ``(N, 3)``
    mask : ndarray of bool ``(H, W)``, optional
    """
    I = np.stack([_stat_view(np.asarray(im, dtype=np.float64), max_side) for im in images])
    m = None if mask is None else _stat_view(np.asarray(mask, bool), max_side)
    L = np.asarray(lights, dtype=np.float64)
    dark = dark_pixels(I, L, m)
    norm = I / np.maximum(L[:, 2], 0.1)[:, None, None]
    bright = norm > 3.0 * np.median(norm, axis=0)[None]
    inside = np.ones(I.shape[1:], bool) if m is None else m
    n = max(int(inside.sum()), 1)
    return ImageStats(shadow=dark[:, inside].sum(axis=1) / n, highlight=(bright & ~dark)[:, inside].sum(axis=1) / n)


def light_conditioning(lights: np.ndarray) -> float:
    """``σ_min / σ_max`` of the stacked unit light vectors ``(K, 3)``: 0 for coplanar lights."""
    s = np.linalg.svd(np.asarray(lights, dtype=np.float64), compute_uv=False)
    return float(s[-1] / s[0]) if len(s) == 3 and s[0] > 0 else 0.0


def lights_of(settings: np.ndarray) -> np.ndarray:
    """Unit light vectors ``(N, 3)`` of settings ``(N, 4)`` in degrees."""
    s = np.asarray(settings, dtype=np.float64)
    return angles_to_vector(s[:, 2], s[:, 3])


def image_cost(settings: np.ndarray, stats: ImageStats, w_view: float = 1.0) -> np.ndarray:
    """The cost ``c_k`` of every image (module doc): shadowed and specular fractions plus the view's obliqueness."""
    settings = np.asarray(settings, dtype=np.float64)
    return stats.shadow + stats.highlight + w_view * np.tan(np.radians(settings[:, 0]))


def rank_images(settings: np.ndarray, stats: ImageStats, w_view: float = 1.0) -> np.ndarray:
    """The usable images (not almost entirely in shadow), lowest cost ``c_k`` first (module doc)."""
    usable = np.nonzero(stats.shadow <= MAX_SHADOW_FRACTION)[0]
    return usable[np.argsort(image_cost(settings, stats, w_view)[usable], kind="stable")]


def pick_images(settings: np.ndarray, stats: ImageStats, n: int = 4, candidates: int = 20,
                w_view: float = 1.0, w_outlier: float = 4.0, where=None) -> list[int]:
    """Choose ``n`` images: distinct, well-spread lights, few shadowed or specular pixels, near-frontal views.

    Parameters
    ----------
    settings : ndarray, shape ``(N, 4)``
        Degrees.
    stats : ImageStats
        From :func:`image_stats` over the same images.
    n : int
        How many images.
    candidates : int
        Only the ``candidates`` lowest-cost usable images enter the exhaustive search.
    w_view, w_outlier : float
        Weights of the cost terms (see the module doc).
    where : path, optional
        Named in the error (the set's ``samples.json``).

    Returns
    -------
    list of int
        Indices, sorted.

    Raises
    ------
    InputError
        Fewer than 3 images are usable.
    """
    settings = np.asarray(settings, dtype=np.float64)
    usable = np.nonzero(stats.shadow <= MAX_SHADOW_FRACTION)[0]
    if len(usable) < 3:
        raise InputError(where, f"only {len(usable)} of {len(settings)} images are not almost entirely in "
                               f"shadow; recovery needs at least 3")
    cost = image_cost(settings, stats, w_view)
    order = rank_images(settings, stats, w_view)[:max(candidates, n)]
    n = min(n, len(order))
    L = lights_of(settings)
    combos = np.array(list(itertools.combinations(order, n)))
    s_min = np.linalg.svd(L[combos] / np.sqrt(n), compute_uv=False)[:, -1]
    score = np.log(np.maximum(s_min, 1e-9)) - w_outlier * cost[combos].mean(axis=1)
    return sorted(int(i) for i in combos[int(np.argmax(score))])


def check_images(indices, files, settings: np.ndarray, stats: ImageStats, where) -> None:
    """Raise :class:`InputError` unless the chosen images can determine normals.

    Parameters
    ----------
    indices : sequence of int
        Chosen images.
    files : sequence of path
        All files of the set (for the messages).
    settings : ndarray, shape ``(N, 4)``
        All settings of the set.
    stats : ImageStats
        Statistics of the chosen images, in the order of ``indices``.
    where : path
        What to name when the problem is the combination (the set's ``samples.json``).
    """
    indices = list(indices)
    for k, i in enumerate(indices):
        if stats.shadow[k] > MAX_SHADOW_FRACTION:
            raise InputError(files[i], f"image is almost entirely in shadow ({100 * stats.shadow[k]:.0f}% of "
                                       f"pixels dark); choose other images")
    if len(indices) < 3:
        raise InputError(where, f"recovery needs at least 3 images, got {len(indices)}")
    c = light_conditioning(lights_of(np.asarray(settings)[indices]))
    if c < MIN_CONDITIONING:
        names = ", ".join(getattr(files[i], "name", str(files[i])) for i in indices)
        raise InputError(where, f"the lights of images {indices} ({names}) are nearly coplanar or collinear "
                                f"(conditioning {c:.3f} < {MIN_CONDITIONING}); the normals are ill-determined")
