"""The three recovery methods on registered image arrays: ``hfs``, ``hfs-basic`` and ``ps``.

``hfs`` (the paper's modified height from shading, Eq. 5)
    1. First shadow guess from the images (:func:`weights.dark_pixels`).
    2. Initial guess (``init="ps"``, the default): robust photometric stereo
       — Woodham least squares with the outlier weights, re-classified twice
       — integrated to heights (DCT-Poisson).  This is *not* the paper's
       start (it starts from a flat surface, ``init="flat"``), but converges
       in a fraction of the iterations; the height-from-shading energy alone
       decides the result.
    3. ``rounds`` times: minimise Eq. 5 by conjugate gradients (the first
       round with the Leclerc–Bobick continuation on λ, later rounds at the
       final λ), then re-classify every pixel against the fit and re-weight.
    λ(i, j) is edge-adaptive, ρ a map with its own regulariser.

``hfs-basic`` (the original Leclerc–Bobick energy, the paper's Fig. 3b)
    Eq. 3 summed over the same images: one constant albedo, every pixel
    weighted 1, one constant λ, the same continuation and solver.  Its
    ``init="ps"`` start is plain (unweighted) Woodham, so no part of the
    modified method leaks into it.

``ps`` (baseline)
    Woodham least-squares photometric stereo (all pixels weighted 1), then
    DCT-Poisson integration of the normals.  The reported normals are the
    photometric-stereo normals themselves (the integrated height's normals
    are smoother but no more accurate on average).

``init="flat"`` starts from ``z = 0`` and a least-squares albedo for the
flat surface and solves coarse to fine (``levels`` pyramid levels, 2× each):
each level's result, upsampled, starts the next.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import zoom

from ..surface import normals_from_height
from . import weights as W
from .hfs import ContinuationSchedule, HFSProblem, SolveLog, solve
from .integrate import integrate_normals
from .photometric_stereo import woodham

__all__ = ["HFSParams", "Fit", "fit", "METHODS"]

METHODS = ("hfs", "hfs-basic", "ps")


@dataclass
class HFSParams:
    """Parameters of the height-from-shading methods (intensities scaled so the 99th percentile is 1).

    Attributes
    ----------
    lam : float
        Final smoothness weight λ of the height's second differences.
    mu : float
        Weight of the albedo's second differences (``hfs`` only).
    outlier_weight : float
        α of shadow and highlight pixels (normal pixels: 1).
    kappa : float
        Outlier threshold, robust standard deviations.
    dilate : int
        Pixels by which outlier regions are grown.
    rounds : int
        Fit / classify / re-weight rounds.
    edge_scale, edge_floor : float
        Edge-adaptive λ (see :func:`weights.smoothness_weights`); ``hfs`` only.
    schedule : ContinuationSchedule
        λ continuation and CG iterations of the first round.
    refine_iter : int
        CG iterations of each later round.
    init : str
        ``"ps"`` or ``"flat"``.
    levels : int
        Pyramid levels for ``init="flat"``.
    """

    lam: float = 0.002
    mu: float = 0.01
    outlier_weight: float = 0.02
    kappa: float = 2.5
    dilate: int = 1
    rounds: int = 3
    edge_scale: float = 2.0
    edge_floor: float = 0.1
    schedule: ContinuationSchedule = field(default_factory=ContinuationSchedule)
    refine_iter: int = 100
    init: str = "ps"
    levels: int = 4

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["schedule"] = dict(self.schedule.__dict__)
        return d


@dataclass
class Fit:
    """A method's result on the working grid.

    Attributes
    ----------
    height : ndarray ``(H, W)``
        Pixel-spacing units (not yet mean-free).
    albedo : ndarray ``(H, W)``
        In the images' scale (``I = albedo · n · L`` for lit Lambertian pixels).
    normals : ndarray ``(H, W, 3)``
    labels : ndarray of uint8 ``(K, H, W)``
        :data:`weights.NORMAL` / ``SHADOW`` / ``HIGHLIGHT``.
    weights : ndarray ``(K, H, W)``
        The final α_k(i, j).
    log : dict
        ``{"energies": [...per continuation step / round...], "rounds": [...]}``.
    """

    height: np.ndarray
    albedo: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    weights: np.ndarray
    log: dict


def _fill_albedo(rho: np.ndarray, mask: np.ndarray) -> np.ndarray:
    # Outside the mask the albedo only has its regulariser: start it at a typical value.
    ref = float(np.median(rho[mask])) if mask.any() else 1.0
    return np.where(mask, np.clip(rho, 0.0, 10.0 * max(ref, 1e-6)), ref)


def _down2(a: np.ndarray) -> np.ndarray:
    H, W = a.shape[-2:]
    a = a[..., :H // 2 * 2, :W // 2 * 2]
    return 0.25 * (a[..., 0::2, 0::2] + a[..., 1::2, 0::2] + a[..., 0::2, 1::2] + a[..., 1::2, 1::2])


def _up_to(a: np.ndarray, shape) -> np.ndarray:
    out = zoom(a, (shape[0] / a.shape[0], shape[1] / a.shape[1]), order=1, mode="nearest", grid_mode=True)
    return out[:shape[0], :shape[1]]


def _solve_pyramid(problem: HFSProblem, mask: np.ndarray, levels: int, schedule: ContinuationSchedule,
                   log: SolveLog) -> tuple[np.ndarray, np.ndarray]:
    """Flat start, coarse to fine; heights double at each upsampling (pixel units)."""
    probs = [problem]
    masks = [mask.astype(np.float64)]
    while len(probs) < levels and min(probs[-1].shape) >= 32:
        p = probs[-1]
        probs.append(HFSProblem(_down2(p.images), p.lights, _down2(p.alpha), 0.25 * _down2(p.lam),
                                p.mu, p.constant_albedo))
        masks.append(_down2(masks[-1]))
    z = rho = None
    for lev in range(len(probs) - 1, -1, -1):
        p = probs[lev]
        if z is None:
            z = np.zeros(p.shape)
            Lz = p.lights[:, 2]
            rho = np.sum(p.alpha * p.images * Lz[:, None, None], 0) / np.maximum(
                np.sum(p.alpha * Lz[:, None, None] ** 2, 0), 1e-9)
            rho = _fill_albedo(rho, masks[lev] > 0.5)
        else:
            z = 2.0 * _up_to(z, p.shape)
            rho = _up_to(rho, p.shape)
        z, rho = solve(p, z, rho, schedule if lev == len(probs) - 1 else
                       ContinuationSchedule((1.0,), schedule.maxiter, schedule.gtol), log)
    return z, rho


def fit(images: np.ndarray, lights: np.ndarray, mask: np.ndarray | None = None, method: str = "hfs",
        params: HFSParams | None = None) -> Fit:
    """Recover heights, albedo and normals from registered images.

    Parameters
    ----------
    images : ndarray, shape ``(K, H, W)``
        Gray, linear intensities on one surface-plane grid, scaled so that
        typical bright pixels are about 1.
    lights : ndarray, shape ``(K, 3)``
        Unit light vectors, material frame.
    mask : ndarray of bool ``(H, W)``, optional
        Pixels with data; elsewhere only the regularisers act.
    method : str
        One of :data:`METHODS`.
    params : HFSParams, optional

    Returns
    -------
    Fit
    """
    params = params or HFSParams()
    I = np.asarray(images, dtype=np.float64)
    L = np.asarray(lights, dtype=np.float64)
    K, H, Wd = I.shape
    mask = np.ones((H, Wd), bool) if mask is None else np.asarray(mask, bool)
    log = {"method": method, "rounds": []}
    ones = np.ones((K, H, Wd), dtype=np.uint8) * W.NORMAL

    if method == "ps":
        n, rho = woodham(I, L)
        z = integrate_normals(n, mask)
        return Fit(z, rho, n.astype(np.float32), ones, W.pixel_weights(ones, mask), log)

    robust = method == "hfs"
    if robust:
        labels = np.where(W.dark_pixels(I, L, mask), W.SHADOW, W.NORMAL).astype(np.uint8)
        lam = params.lam * W.smoothness_weights(I, mask, edge_scale=params.edge_scale, floor=params.edge_floor)
    else:
        labels = ones
        lam = np.full((H, Wd), params.lam)
    alpha = W.pixel_weights(labels, mask, params.outlier_weight)
    problem = HFSProblem(I, L, alpha, lam, params.mu, constant_albedo=not robust)
    slog = SolveLog()

    if params.init == "ps":
        n, rho = woodham(I, L, alpha if robust else None)
        for _ in range(2 if robust else 0):
            labels = W.classify_pixels(I, L, n, rho, mask, params.kappa, params.dilate)
            problem.alpha = alpha = W.pixel_weights(labels, mask, params.outlier_weight)
            n, rho = woodham(I, L, alpha)
        z = integrate_normals(n, mask)
        rho = _fill_albedo(rho, mask)
        if not robust:
            rho = float(np.median(rho[mask]))
        z, rho = solve(problem, z, rho, params.schedule, slog)
    elif params.init == "flat":
        z, rho = _solve_pyramid(problem, mask, params.levels, params.schedule, slog)
    else:
        raise ValueError(f"init must be 'ps' or 'flat', got {params.init!r}")

    refine = ContinuationSchedule((1.0,), params.refine_iter, params.schedule.gtol)
    for r in range(params.rounds if robust else 0):
        n = normals_from_height(z, periodic=False)
        labels = W.classify_pixels(I, L, n, rho, mask, params.kappa, params.dilate)
        problem.alpha = alpha = W.pixel_weights(labels, mask, params.outlier_weight)
        log["rounds"].append({"shadow_fraction": float(np.mean(labels[:, mask] == W.SHADOW)),
                              "highlight_fraction": float(np.mean(labels[:, mask] == W.HIGHLIGHT))})
        if r < params.rounds - 1:
            z, rho = solve(problem, z, rho, refine, slog)
    log["steps"] = slog.steps
    n = normals_from_height(z, periodic=False)
    rho = np.broadcast_to(rho, (H, Wd)).copy()
    return Fit(z, rho, n, labels, alpha, log)
