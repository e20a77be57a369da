"""The recovery methods on registered image arrays: ``hfs``, ``hfs-basic``, ``ps`` and ``ps-robust``.

``hfs`` (the paper's modified height from shading, Eq. 5)
    1. First shadow guess from the images alone (:func:`weights.dark_pixels`).
    2. Start, as the paper does, from a flat surface (``init="flat"``, the
       default) with the least-squares albedo of a flat texel, solved coarse
       to fine over ``levels`` pyramid levels (2× each; the coarse result,
       upsampled, starts the next level).  The coarsest level runs the
       Leclerc–Bobick continuation on λ (λ·16, λ·4, λ), finer levels the final λ.
       ``init="ps"`` starts instead from robust photometric stereo
       (weighted Woodham, re-classified twice) integrated to heights.
    3. ``rounds`` times: re-register the images with the current heights
       (parallax, see ``HFSParams.parallax``), re-classify every pixel against
       the fit (normal / shadow / highlight, robust statistics, a threshold
       tightening from ``kappa_start`` to ``kappa``) and re-weight, then —
       except after the last classification — minimise Eq. 5 again by
       conjugate gradients at the final λ.
    λ(i, j) is edge-adaptive, ρ a map with its own regulariser, and the
    prediction is seen through the pixel footprint (``footprint``, an
    extension: a pixel averages the shading of a surface interpolated
    between texel centres, which fine relief such as terrycloth's loops
    needs).  Defaults were tuned on seed-0 and seed-3 captures of the four
    built-in materials (see ``scripts/bench_recover.py``).
    With ``gloss`` (needs the views) the prediction also carries one global
    glossy lobe around each image's half vector, fitted with the heights
    (:mod:`.hfs` module doc), and the classification compares the images
    with the lobe taken off.

``hfs-basic`` (the original Leclerc–Bobick energy, the paper's Fig. 3b)
    Eq. 3 summed over the same images: one constant albedo, every pixel
    weighted 1, one constant λ, no re-registration, the same start,
    continuation and solver.  (Its ``init="ps"`` start is plain Woodham, so
    no part of the modified method leaks into it.)

``ps`` (baseline)
    Woodham least-squares photometric stereo (all pixels weighted 1), then
    DCT-Poisson integration of the normals.  The reported normals are the
    photometric-stereo normals themselves, not those of the integrated heights.

``ps-robust`` (second baseline)
    The same with per-pixel outlier rejection: each pixel fitted again
    without a shadowed or highlighted image (:func:`.photometric_stereo.woodham_robust`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import zoom

from ..directions import angles_to_vector
from ..surface import normals_from_height
from . import weights as W
from .hfs import (ContinuationSchedule, HFSProblem, SolveLog, energy_terms, footprint_filter, reflectance, slopes,
                  solve)
from .integrate import integrate_normals, remove_plane
from .photometric_stereo import woodham, woodham_robust
from .registration import parallax_offsets, undo_parallax

__all__ = ["HFSParams", "Fit", "fit", "METHODS", "prediction_error"]

METHODS = ("hfs", "hfs-basic", "ps", "ps-robust")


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
        Outlier threshold, robust standard deviations (of the last round).
    kappa_start : float
        Threshold of the first round; the rounds' thresholds run
        geometrically from it to ``kappa``.
    dilate : int
        Pixels by which outlier regions are grown.
    shadow_ratio, highlight_ratio : float
        Outliers must also be this far below / above the Lambertian prediction
        (see :func:`weights.classify_pixels`).
    rounds : int
        Classification rounds after the first solve; each but the last is
        followed by a solve with the new weights (fit, find outliers, re-weight).
    edge_scale, edge_floor : float
        Edge-adaptive λ (see :func:`weights.edge_weights`); ``hfs`` only.
    parallax : bool
        Between rounds, re-register the images with the current height
        field (:func:`registration.undo_parallax`); ``hfs`` only, needs the
        views (an extension of the paper, which assumes minimal parallax).
    schedule : ContinuationSchedule
        λ continuation and CG iterations of the first solve (with
        ``init="flat"``: of the finest level; each coarser level gets twice
        the iterations).
    refine_iter : int
        CG iterations of each re-weighted round.
    init : str
        ``"ps"`` or ``"flat"``.
    levels : int
        Pyramid levels for ``init="flat"``.
    footprint : float
        Pixel-footprint kernel of the data term and of the classification
        (:mod:`hfs` module doc): 1/8 for box pixels over a surface
        interpolated between texel centres, 0 for point samples (the
        paper); ``hfs`` only, on the finest level.
    gloss : bool
        Fit a global glossy lobe with the heights (:mod:`.hfs` module doc);
        ``hfs`` only, needs the views.  :func:`mitsuba_btf.recovery.from_samples`
        decides it per sample set (``gloss="auto"``).
    """

    lam: float = 0.001
    mu: float = 0.03
    outlier_weight: float = 0.02
    kappa: float = 1.5
    kappa_start: float = 8.0
    dilate: int = 0
    shadow_ratio: float = 0.6
    highlight_ratio: float = 1.25
    rounds: int = 6
    edge_scale: float = 2.0
    edge_floor: float = 0.1
    parallax: bool = True
    schedule: ContinuationSchedule = field(default_factory=ContinuationSchedule)
    refine_iter: int = 100
    init: str = "flat"
    levels: int = 2
    footprint: float = 0.125
    gloss: bool = False

    def __post_init__(self):
        if not 0.0 <= self.footprint < 1.0 / 3.0:
            raise ValueError(f"footprint must be in [0, 1/3) (the kernel's centre weight is 1 - 2a), "
                             f"got {self.footprint}")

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
        ``{"energies": [...per continuation step / round...], "rounds": [...]}``, and
        with ``gloss`` ``"gloss": {"height": s, "alpha": m}`` (images' scale, GGX α).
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
    """Flat start, coarse to fine.

    At half resolution heights (pixel units) halve and second differences
    double, so λ is divided by 4 to keep the balance of Eq. 5; an iteration
    costs a quarter, so a level gets twice the iterations of the next finer one.
    """
    probs = [problem]
    masks = [mask.astype(np.float64)]
    while len(probs) < levels and min(probs[-1].shape) >= 32:
        p = probs[-1]
        mu = p.mu if np.ndim(p.mu) == 0 else _down2(p.mu_map)
        probs.append(HFSProblem(_down2(p.images), p.lights, _down2(p.alpha), 0.25 * _down2(p.lam),
                                mu, p.constant_albedo, halves=p.halves, gloss=p.gloss))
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
            sched = ContinuationSchedule(schedule.factors, schedule.maxiter * 2 ** lev, schedule.ftol)
        else:
            z = 2.0 * _up_to(z, p.shape)
            rho = _up_to(rho, p.shape)
            sched = ContinuationSchedule((1.0,), schedule.maxiter * 2 ** lev, schedule.ftol)
            p.gloss = probs[lev + 1].gloss  # the coarser level's lobe starts this one
        z, rho = solve(p, z, rho, sched, log)
    return z, rho


def fit(images: np.ndarray, lights: np.ndarray, mask: np.ndarray | None = None, method: str = "hfs",
        params: HFSParams | None = None, views: np.ndarray | None = None) -> Fit:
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
    views : ndarray, shape ``(K, 2)``, optional
        View ``(θ, φ)`` of each image, degrees, for ``params.parallax``.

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
    all_normal = np.full((K, H, Wd), W.NORMAL, dtype=np.uint8)

    if method in ("ps", "ps-robust"):
        n, rho = woodham(I, L) if method == "ps" else woodham_robust(I, L)
        z = integrate_normals(n, mask)
        return Fit(z, rho, n.astype(np.float32), all_normal, W.pixel_weights(all_normal, mask), log)

    robust = method == "hfs"
    footprint = float(params.footprint) if robust else 0.0
    I_obs = I
    offsets = None
    if robust and params.parallax and views is not None:
        offsets = parallax_offsets(views)
        if not np.any(offsets):
            offsets = None

    def register(z):
        # Height-aware registration: each image resampled so its pixels show their own texels.
        return I_obs if offsets is None else undo_parallax(I_obs, remove_plane(z, mask), offsets)

    def classify(I, n, rho, kappa):
        labels = W.classify_pixels(I, L, n, rho, mask, kappa, params.dilate,
                                   params.shadow_ratio, params.highlight_ratio, footprint=footprint)
        return labels, W.pixel_weights(labels, mask, params.outlier_weight)

    if robust:
        labels = np.where(W.dark_pixels(I, L, mask), W.SHADOW, W.NORMAL).astype(np.uint8)
        lam = params.lam * W.edge_weights(W.intensity_edges(I), mask, params.edge_scale, params.edge_floor)
        mu = params.mu
    else:
        labels = all_normal
        lam = np.full((H, Wd), params.lam)
        mu = 0.0
    alpha = W.pixel_weights(labels, mask, params.outlier_weight)
    slog = SolveLog()

    halves = None
    if robust and params.gloss:
        if views is None:
            raise ValueError("gloss needs the views of the images")
        halves = _half_vectors(L, views)
    lobe = {"gloss": None}  # carried from solve to solve

    def make_problem(I, alpha):
        return HFSProblem(I, L, alpha, lam, mu, constant_albedo=not robust, footprint=footprint,
                          halves=halves, gloss=lobe["gloss"])

    def gloss_image(problem, z):
        # What the lobe adds to each image at heights z (0 without one), as the energy sees it.
        if halves is None:
            return 0.0
        lobe["gloss"] = problem.gloss
        return footprint_filter(problem.gloss_terms(*slopes(z))[0], footprint)

    if params.init == "ps":
        n, rho = woodham(I, L, alpha if robust else None)
        for _ in range(2 if robust else 0):
            if offsets is not None:
                I = register(integrate_normals(n, mask))
            labels, alpha = classify(I, n, rho, params.kappa)
            n, rho = woodham(I, L, alpha)
        z = integrate_normals(n, mask)
        rho = _fill_albedo(rho, mask) if robust else float(np.median(rho[mask]))
        problem = make_problem(I, alpha)
        z, rho = solve(problem, z, rho, params.schedule, slog)
    elif params.init == "flat":
        problem = make_problem(I, alpha)
        z, rho = _solve_pyramid(problem, mask, params.levels, params.schedule, slog)
    else:
        raise ValueError(f"init must be 'ps' or 'flat', got {params.init!r}")

    refine = ContinuationSchedule((1.0,), params.refine_iter, params.schedule.ftol)
    # Fit, find outliers, re-weight.  The threshold starts loose and tightens, so that an early,
    # still wrong fit cannot declare the pixels that contradict it outliers and lock itself in.
    kappas = np.geomspace(params.kappa_start, params.kappa, params.rounds) if params.rounds > 1 else [params.kappa]
    for r, kappa in enumerate(kappas if robust else []):
        I = register(z)
        g = gloss_image(problem, z)
        labels, alpha = classify(I - g, normals_from_height(z, periodic=False), rho, kappa)
        problem = make_problem(I, alpha)
        log["rounds"].append({"kappa": float(kappa),
                              "shadow_fraction": float(np.mean(labels[:, mask] == W.SHADOW)),
                              "highlight_fraction": float(np.mean(labels[:, mask] == W.HIGHLIGHT))})
        if r < params.rounds - 1:
            z, rho = solve(problem, z, rho, refine, slog)
    if halves is not None:
        s_, m_ = problem.lobe()
        log["gloss"] = {"height": s_, "alpha": m_}
    log["steps"] = slog.steps
    log["final_terms"] = energy_terms(problem, z, np.broadcast_to(rho, (H, Wd)))
    n = normals_from_height(z, periodic=False)
    rho = np.broadcast_to(rho, (H, Wd)).copy()
    return Fit(z, rho, n, labels, alpha, log)


def _half_vectors(lights: np.ndarray, views: np.ndarray) -> np.ndarray:
    v = np.asarray(views, dtype=np.float64)
    h = angles_to_vector(v[:, 0], v[:, 1]) + np.asarray(lights, dtype=np.float64)
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def prediction_error(f: Fit, images: np.ndarray, lights: np.ndarray, views: np.ndarray,
                     mask: np.ndarray | None = None, params: HFSParams | None = None) -> float:
    """Mean squared error with which a fit predicts *other* images of the same surface.

    The prediction is the fit's model (Lambertian, plus its glossy lobe when
    it has one) seen through the pixel footprint, on the images re-registered
    with the fit's heights (``params.parallax``); shadowed pixels (the fit
    predicts ``n · L ≤ 0``, or :func:`weights.dark_pixels`) are left out.
    Held-out images judge whether the lobe describes the surface or only
    absorbs the fitted images' misfit.

    Parameters
    ----------
    f : Fit
    images : ndarray ``(J, H, W)``
        In the scale of the images ``f`` was fitted to.
    lights : ndarray ``(J, 3)``
    views : ndarray ``(J, 2)``
        Degrees.
    mask : ndarray of bool ``(H, W)``, optional
    params : HFSParams, optional
        Those of the fit.
    """
    params = params or HFSParams()
    I = np.asarray(images, dtype=np.float64)
    L = np.asarray(lights, dtype=np.float64)
    mask = np.ones(I.shape[1:], bool) if mask is None else np.asarray(mask, bool)
    z = np.asarray(f.height, dtype=np.float64)
    if params.parallax:
        off = parallax_offsets(views)
        if np.any(off):
            I = undo_parallax(I, remove_plane(z, mask), off)
    p, q = slopes(z)
    R = reflectance(p, q, L)
    pred = np.asarray(f.albedo, dtype=np.float64)[None] * R
    lobe = f.log.get("gloss")
    if lobe:
        prob = HFSProblem(I, L, np.ones_like(I), np.zeros(I.shape[1:]), halves=_half_vectors(L, views),
                          gloss=np.log([lobe["height"], lobe["alpha"]]))
        pred = pred + prob.gloss_terms(p, q)[0]
    pred = footprint_filter(pred, params.footprint)
    ok = (R > 0) & ~W.dark_pixels(I, L, mask) & mask[None]
    if not ok.any():
        return float("inf")
    r = (I - pred)[ok]
    return float(np.mean(r * r))
