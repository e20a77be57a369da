"""Height from shading computed directly on heights (Leclerc & Bobick 1991; paper Eq. 3–5).

The unknowns are the heights ``z`` (pixel-spacing units) and the albedo
``ρ`` on the pixel grid; no normal field is integrated.  With the symmetric
first differences ``p = ∂z/∂x``, ``q = ∂z/∂y`` and the second differences
``u = ∂²z/∂x²``, ``v = ∂²z/∂y²`` (and ``s``, ``t`` of ``ρ``), the energy of
Eq. 5 is::

    E = 1/N Σ_ij [ Σ_k α_k(i,j) (ρ_ij R_k(p_ij, q_ij) − I_k(i,j))²
                   + λ(i,j) (u_ij² + v_ij²) + μ (s_ij² + t_ij²) ]

with the Lambertian reflectance of Eq. 4 written in the material frame of
:mod:`mitsuba_btf.directions` (normal ``(−p, −q, 1) / sqrt(1 + p² + q²)``)::

    R_k(p, q) = (−x_k p − y_k q + z_k) / sqrt(1 + p² + q²).

The paper's Eq. 4 has the opposite sign convention for the normal; the two
agree once ``n`` points out of the surface.  As in Eq. 4, ``R`` is not
clamped at 0: attached-shadow pixels are left to the pixel classification
(:mod:`mitsuba_btf.recovery.weights`), which gives them a small weight.  ``N`` is the pixel count, so the
energy of a 64² and a 200² problem have the same scale.

A camera pixel integrates over its area, and between texel centres the
surface is interpolated, so a pixel sees its neighbours' shading too.  With
``footprint = a > 0`` the prediction ``ρ R_k`` is filtered by the separable
kernel ``[a, 1 − 2a, a]`` before it is compared with ``I_k`` (``a = 1/8`` is
a box pixel over a bilinearly interpolated surface); ``a = 0`` compares
point samples, as the paper does.

With one constant ``ρ``, ``α ≡ 1`` and a constant ``λ`` (``constant_albedo``)
this is the original Leclerc–Bobick energy extended to several images.

Gloss (an extension; ``halves`` given): a glossy surface adds a highlight
where the normal meets image ``k``'s half vector ``h_k``, and a Lambertian
fit explains it away by tilting the normals toward the light (steeper
slopes).  The prediction then gets one global lobe of GGX's shape::

    ρ_ij R_k + s · u(c),   u(c) = (m² / (c² (m² − 1) + 1))²,   c = n · h_k

(peak ``s`` at ``n = h_k``, width ``m``, GGX's α), whose ``log s`` and
``log m`` are two more unknowns of the same solve.

Differences follow :func:`numpy.gradient` (central inside, one-sided at the
border) so that :func:`mitsuba_btf.surface.normals_from_height` with
``periodic=False`` gives exactly the normals the energy sees.  ``y`` runs
against the rows, hence ``q = −∂z/∂row``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cg import minimize_pcg
from .energy import _footprint, _slopes, energy_and_gradient_arrays, lobe_map

#: Range of the glossy lobe's width ``m`` (GGX α), and its start ``(s, m)``: a dormant lobe grows
#: only where the data ask for it.
GLOSS_WIDTH_RANGE = (0.02, 1.0)
GLOSS_START = (0.02, 0.2)

__all__ = ["HFSProblem", "energy_and_gradient", "energy_terms", "preconditioner", "solve", "ContinuationSchedule",
           "SolveLog", "slopes", "reflectance", "footprint_filter"]


def footprint_filter(a: np.ndarray, side: float) -> np.ndarray:
    """The pixel-footprint kernel ``[side, 1 − 2 side, side]²`` on the last two axes (module doc).

    The operator is symmetric, so it is also its own adjoint (the gradient's back-projection).
    """
    if side == 0.0:
        return a
    a = np.asarray(a, dtype=np.float64)
    flat = np.ascontiguousarray(a.reshape((-1,) + a.shape[-2:]))
    return _footprint(flat, float(side)).reshape(a.shape)


def slopes(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q) = (∂z/∂x, ∂z/∂y)`` of heights ``(H, W)`` in the material frame (dimensionless)."""
    return _slopes(np.ascontiguousarray(z, dtype=np.float64))


def reflectance(p: np.ndarray, q: np.ndarray, lights: np.ndarray) -> np.ndarray:
    """Eq. 4, unclamped: ``n · L_k`` for slopes ``(H, W)`` and lights ``(K, 3)`` → ``(K, H, W)``."""
    w = np.sqrt(1.0 + p * p + q * q)
    L = np.asarray(lights, dtype=np.float64)
    return (-L[:, 0, None, None] * p - L[:, 1, None, None] * q + L[:, 2, None, None]) / w


@dataclass
class HFSProblem:
    """The data of Eq. 5 (everything except the unknowns).

    Attributes
    ----------
    images : ndarray, shape ``(K, H, W)``
        Registered surface-plane intensities, any common scale.
    lights : ndarray, shape ``(K, 3)``
        Unit light vectors in the material frame.
    alpha : ndarray, shape ``(K, H, W)``
        Per-image, per-pixel data weights (0 outside the mask).
    lam : ndarray, shape ``(H, W)``
        Smoothness weight ``λ(i, j)`` of the height's second differences.
    mu : float or ndarray ``(H, W)``
        Weight of the albedo's second differences (a map or one value).
    constant_albedo : bool
        One albedo for the whole patch (the original Leclerc–Bobick energy).
    footprint : float
        Side weight ``a`` of the pixel-footprint kernel (module doc); 0: point samples.
    halves : ndarray, shape ``(K, 3)``, optional
        Unit half vectors of the images: the prediction gets the glossy lobe (module doc).
    gloss : ndarray ``(2,)``, optional
        ``(log s, log m)`` of the lobe (default :data:`GLOSS_START`); the solve's last value
        is left here (:meth:`unpack` writes it).
    """

    images: np.ndarray
    lights: np.ndarray
    alpha: np.ndarray
    lam: np.ndarray
    mu: float | np.ndarray = 0.0
    constant_albedo: bool = False
    footprint: float = 0.0
    halves: np.ndarray | None = None
    gloss: np.ndarray | None = None
    _work: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.images.shape[1:]

    @property
    def mu_map(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.mu, dtype=np.float64), self.shape)

    def pack(self, z: np.ndarray, rho) -> np.ndarray:
        r = np.atleast_1d(np.mean(rho)) if self.constant_albedo else np.ravel(rho)
        parts = [np.ravel(z), r]
        if self.halves is not None:
            if self.gloss is None:
                self.gloss = np.log(np.asarray(GLOSS_START, dtype=np.float64))
            parts.append(np.asarray(self.gloss, dtype=np.float64))
        return np.concatenate(parts).astype(np.float64)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H, W = self.shape
        z = x[:H * W].reshape(H, W)
        end = len(x)
        if self.halves is not None:
            end -= 2
            self.gloss = np.array(x[end:], dtype=np.float64)
        rho = np.full((H, W), x[H * W]) if self.constant_albedo else x[H * W:end].reshape(H, W)
        return z, rho

    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """Scratch arrays of :func:`.energy.energy_and_gradient_arrays`, kept from call to call."""
        K, H, W = self.images.shape
        if self._work is None or self._work[0].shape[1:] != (K, H, W):
            self._work = (np.zeros((8, K, H, W)), np.zeros((11, H, W)))
        return self._work

    def lobe(self) -> tuple[float, float] | None:
        """The glossy lobe's ``(s, m)`` (images' scale, GGX α), or None without one."""
        if self.halves is None:
            return None
        g = self.gloss if self.gloss is not None else np.log(GLOSS_START)
        return float(np.exp(min(g[0], 5.0))), float(np.exp(np.clip(g[1], *np.log(GLOSS_WIDTH_RANGE))))

    def gloss_terms(self, p: np.ndarray, q: np.ndarray):
        """The lobe at slopes ``p, q``: ``(s u, s du/dc, s du/dlog m, c)``, each ``(K, H, W)``; None without one."""
        if self.halves is None:
            return None
        c = np.clip(reflectance(p, q, self.halves), 0.0, 1.0)
        su, du_dc, du_dlogm = lobe_map(np.ascontiguousarray(c), *self.lobe_arguments())
        return su, du_dc, du_dlogm, c

    def lobe_arguments(self) -> tuple[float, float, float]:
        """``(s, m², inside)`` of :func:`.energy.lobe`: ``inside`` is 0 where ``m`` is clamped (no gradient)."""
        s, m = self.lobe()
        return s, m * m, float(GLOSS_WIDTH_RANGE[0] < m < GLOSS_WIDTH_RANGE[1])


def _evaluate(problem: HFSProblem, z: np.ndarray, rho: np.ndarray):
    """The compiled Eq. 5 (:func:`.energy.energy_and_gradient_arrays`) on the problem's data."""
    if problem.halves is None:
        halves, s, m2, inside = np.empty((0, 3)), 0.0, 1.0, 0.0
    else:
        halves = np.ascontiguousarray(problem.halves, dtype=np.float64)
        s, m2, inside = problem.lobe_arguments()
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    return energy_and_gradient_arrays(
        f64(z), f64(np.broadcast_to(rho, z.shape)), f64(problem.lights), f64(problem.images), f64(problem.alpha),
        f64(np.broadcast_to(problem.lam, z.shape)), f64(problem.mu_map), float(problem.footprint), halves,
        s, m2, inside, *problem.workspace())


def energy_terms(problem: HFSProblem, z: np.ndarray, rho: np.ndarray) -> dict:
    """The three terms of Eq. 5 (each divided by the pixel count) for heights and albedo ``(H, W)``."""
    e_data, e_smooth, e_alb = _evaluate(problem, z, rho)[:3]
    n = z.size
    return {"data": float(e_data) / n, "smooth": float(e_smooth) / n, "albedo": float(e_alb) / n}


def energy_and_gradient(x: np.ndarray, problem: HFSProblem) -> tuple[float, np.ndarray]:
    """Eq. 5 and its analytic gradient at the packed unknowns ``x`` (see :meth:`HFSProblem.pack`).

    Returns
    -------
    energy : float
    gradient : ndarray, same shape as ``x``
    """
    z, rho = problem.unpack(x)
    e_data, e_smooth, e_alb, gz, grho, g_s, g_m = _evaluate(problem, z, rho)
    parts = [gz.ravel(), np.atleast_1d(grho.sum()) if problem.constant_albedo else grho.ravel()]
    if problem.halves is not None:
        parts.append(np.array([g_s, g_m]))
    n = z.size
    return float(e_data + e_smooth + e_alb) / n, np.concatenate(parts) / n


@dataclass
class ContinuationSchedule:
    """Leclerc–Bobick continuation: the smoothness weight starts high and is lowered step by step.

    Attributes
    ----------
    factors : tuple of float
        Multipliers of ``λ(i, j)``, applied in order (the last should be 1).
    maxiter : int
        Conjugate-gradient iterations per step (at most).
    ftol : float
        A step ends when three iterations in a row lower the energy by less than this (relative).
    """

    factors: tuple = (16.0, 4.0, 1.0)
    maxiter: int = 60
    ftol: float = 1e-4


@dataclass
class SolveLog:
    """Energies seen by the solver: one list per continuation step."""

    steps: list = field(default_factory=list)


def preconditioner(problem: HFSProblem, x: np.ndarray) -> np.ndarray:
    """Inverse diagonal of the Gauss–Newton Hessian of Eq. 5 at ``x`` (for :func:`cg.minimize_pcg`)."""
    z, rho = problem.unpack(x)
    H, W = z.shape
    L = problem.lights
    p, q = slopes(z)
    w = np.sqrt(1.0 + p * p + q * q)
    R = reflectance(p, q, L)
    rp = (-L[:, 0, None, None] - R * (p / w)) / w
    rq = (-L[:, 1, None, None] - R * (q / w)) / w
    # A pixel's prediction reaches its neighbours' residuals through the footprint:
    # the diagonal sums the kernel's squared weights.
    a = problem.footprint
    gain = ((1.0 - 2.0 * a) ** 2 + 2.0 * a * a) ** 2
    jp = 2.0 * gain * rho ** 2 * np.einsum("khw,khw->hw", problem.alpha, rp * rp)
    jq = 2.0 * gain * rho ** 2 * np.einsum("khw,khw->hw", problem.alpha, rq * rq)
    # z_ij enters p of its row neighbours and q of its column neighbours with weight 1/2.
    dz = np.zeros((H, W))
    dz[:, 1:] += 0.25 * jp[:, :-1]
    dz[:, :-1] += 0.25 * jp[:, 1:]
    dz[1:, :] += 0.25 * jq[:-1, :]
    dz[:-1, :] += 0.25 * jq[1:, :]
    dz += 24.0 * problem.lam
    drho = 2.0 * gain * np.einsum("khw,khw->hw", problem.alpha, R * R)
    if problem.constant_albedo:
        drho = np.atleast_1d(drho.sum())
    else:
        drho = (drho + 24.0 * problem.mu_map).ravel()
    parts = [dz.ravel(), drho]
    gl = problem.gloss_terms(p, q)
    if gl is not None:
        # Both curvatures vanish with the lobe's height: floor it, so that a dormant lobe takes small steps.
        s = problem.lobe()[0]
        f2 = (max(s, 0.05) / s) ** 2
        parts.append(2.0 * gain * f2 * np.array([np.einsum("khw,khw,khw->", problem.alpha, gl[0], gl[0]),
                                                 np.einsum("khw,khw,khw->", problem.alpha, gl[2], gl[2])]))
    d = np.concatenate(parts) / z.size
    return 1.0 / np.maximum(d, 1e-12 * max(float(d.max()), 1e-300))


def solve(problem: HFSProblem, z0: np.ndarray, rho0, schedule: ContinuationSchedule | None = None,
          log: SolveLog | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Minimize Eq. 5 by preconditioned nonlinear conjugate gradients with continuation on λ.

    Parameters
    ----------
    problem : HFSProblem
    z0 : ndarray, shape ``(H, W)``
        Initial heights, pixel units.
    rho0 : ndarray ``(H, W)`` or float
        Initial albedo in the images' scale.
    schedule : ContinuationSchedule, optional
    log : SolveLog, optional
        Receives, per continuation step, ``{"lambda_factor", "iterations", "evaluations", "energies"}``.

    Returns
    -------
    z, rho : ndarray, shape ``(H, W)``
    """
    schedule = schedule or ContinuationSchedule()
    x = problem.pack(z0, rho0)
    base_lam = problem.lam
    try:
        for f in schedule.factors:
            problem.lam = base_lam * f
            res = minimize_pcg(lambda xk: energy_and_gradient(xk, problem), x, preconditioner(problem, x),
                               maxiter=schedule.maxiter, ftol=schedule.ftol)
            x = res.x
            if log is not None:
                log.steps.append({"lambda_factor": float(f), "iterations": res.nit, "evaluations": res.nfev,
                                  "energies": res.energies or [res.fun]})
    finally:
        problem.lam = base_lam
    return problem.unpack(x)
