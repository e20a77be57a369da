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
agree once ``n`` points out of the surface.  ``N`` is the pixel count, so the
energy of a 64² and a 200² problem have the same scale.

With one constant ``ρ``, ``α ≡ 1`` and a constant ``λ`` (``constant_albedo``)
this is the original Leclerc–Bobick energy extended to several images.

Differences follow :func:`numpy.gradient` (central inside, one-sided at the
border) so that :func:`mitsuba_btf.surface.normals_from_height` with
``periodic=False`` gives exactly the normals the energy sees.  ``y`` runs
against the rows, hence ``q = −∂z/∂row``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

__all__ = ["HFSProblem", "energy_and_gradient", "solve", "ContinuationSchedule"]


# -- finite differences and their adjoints (column axis; rows via transposes) --

def _d1(z: np.ndarray) -> np.ndarray:
    g = np.empty_like(z)
    g[:, 1:-1] = 0.5 * (z[:, 2:] - z[:, :-2])
    g[:, 0] = z[:, 1] - z[:, 0]
    g[:, -1] = z[:, -1] - z[:, -2]
    return g


def _d1_t(g: np.ndarray) -> np.ndarray:
    out = np.zeros_like(g)
    out[:, 2:] += 0.5 * g[:, 1:-1]
    out[:, :-2] -= 0.5 * g[:, 1:-1]
    out[:, 1] += g[:, 0]
    out[:, 0] -= g[:, 0]
    out[:, -1] += g[:, -1]
    out[:, -2] -= g[:, -1]
    return out


def _d2(z: np.ndarray) -> np.ndarray:
    return z[:, 2:] - 2.0 * z[:, 1:-1] + z[:, :-2]


def _d2_t(g: np.ndarray, shape) -> np.ndarray:
    out = np.zeros(shape)
    out[:, 2:] += g
    out[:, 1:-1] -= 2.0 * g
    out[:, :-2] += g
    return out


def slopes(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q) = (∂z/∂x, ∂z/∂y)`` of heights ``(H, W)`` in the material frame (dimensionless)."""
    return _d1(z), -_d1(z.T).T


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
    mu : float
        Weight of the albedo's second differences.
    constant_albedo : bool
        One albedo for the whole patch (the original Leclerc–Bobick energy).
    """

    images: np.ndarray
    lights: np.ndarray
    alpha: np.ndarray
    lam: np.ndarray
    mu: float = 0.0
    constant_albedo: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        return self.images.shape[1:]

    def pack(self, z: np.ndarray, rho) -> np.ndarray:
        r = np.atleast_1d(np.mean(rho)) if self.constant_albedo else np.ravel(rho)
        return np.concatenate([np.ravel(z), r]).astype(np.float64)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        H, W = self.shape
        z = x[:H * W].reshape(H, W)
        rho = np.full((H, W), x[H * W]) if self.constant_albedo else x[H * W:].reshape(H, W)
        return z, rho


def energy_terms(problem: HFSProblem, z: np.ndarray, rho: np.ndarray) -> dict:
    """The three terms of Eq. 5 (each divided by the pixel count) for heights and albedo ``(H, W)``."""
    n = z.size
    p, q = slopes(z)
    R = reflectance(p, q, problem.lights)
    r = rho[None] * R - problem.images
    lam = problem.lam
    ez = np.sum(lam[:, 1:-1] * _d2(z) ** 2) + np.sum(lam[1:-1, :] * _d2(z.T).T ** 2)
    er = 0.0 if problem.constant_albedo else problem.mu * (np.sum(_d2(rho) ** 2) + np.sum(_d2(rho.T) ** 2))
    return {"data": float(np.sum(problem.alpha * r * r)) / n, "smooth": float(ez) / n, "albedo": float(er) / n}


def energy_and_gradient(x: np.ndarray, problem: HFSProblem) -> tuple[float, np.ndarray]:
    """Eq. 5 and its analytic gradient at the packed unknowns ``x`` (see :meth:`HFSProblem.pack`).

    Returns
    -------
    energy : float
    gradient : ndarray, same shape as ``x``
    """
    z, rho = problem.unpack(x)
    H, W = z.shape
    n = z.size
    L = problem.lights
    K = len(L)
    p, q = slopes(z)
    w = np.sqrt(1.0 + p * p + q * q)
    # Per-image loops over (H, W) planes: K is small, and BLAS threads on tiny
    # products cost more than they save on a shared machine.
    R = np.empty_like(problem.images)
    for k in range(K):
        R[k] = (L[k, 2] - L[k, 0] * p - L[k, 1] * q) / w
    r = rho * R - problem.images
    ar = problem.alpha * r
    e_data = np.einsum("khw,khw->", ar, r)
    # dR_k/dp = (−x_k − R_k p / w) / w (and alike for q), so the data gradient needs only
    # Σ_k α r x_k, Σ_k α r y_k and Σ_k α r R_k.
    sx = np.einsum("k,khw->hw", L[:, 0], ar)
    sy = np.einsum("k,khw->hw", L[:, 1], ar)
    arR = np.einsum("khw,khw->hw", ar, R)
    f = 2.0 * rho / w
    gp = f * (-sx - arR * (p / w))
    gq = f * (-sy - arR * (q / w))
    gz = _d1_t(gp) - _d1_t(gq.T).T
    lam = problem.lam
    ux, uy = _d2(z), _d2(z.T).T
    lx, ly = lam[:, 1:-1] * ux, lam[1:-1, :] * uy
    e_smooth = np.sum(lx * ux) + np.sum(ly * uy)
    gz += 2.0 * (_d2_t(lx, (H, W)) + _d2_t(ly.T, (W, H)).T)
    grho = 2.0 * arR
    if problem.constant_albedo:
        e_alb = 0.0
        grho = np.atleast_1d(grho.sum())
    else:
        sx, sy = _d2(rho), _d2(rho.T).T
        e_alb = problem.mu * (np.sum(sx * sx) + np.sum(sy * sy))
        grho = grho + 2.0 * problem.mu * (_d2_t(sx, (H, W)) + _d2_t(sy.T, (W, H)).T)
        grho = grho.ravel()
    e = (e_data + e_smooth + e_alb) / n
    return float(e), np.concatenate([gz.ravel(), grho]) / n


@dataclass
class ContinuationSchedule:
    """Leclerc–Bobick continuation: the smoothness weight starts high and is lowered step by step.

    Attributes
    ----------
    factors : tuple of float
        Multipliers of ``λ(i, j)``, applied in order (the last should be 1).
    maxiter : int
        Conjugate-gradient iterations per step.
    gtol : float
        Gradient-norm tolerance per step.
    """

    factors: tuple = (16.0, 4.0, 1.0)
    maxiter: int = 150
    gtol: float = 1e-7


@dataclass
class SolveLog:
    """Energies seen by the solver: one list per continuation step."""

    steps: list = field(default_factory=list)


def solve(problem: HFSProblem, z0: np.ndarray, rho0, schedule: ContinuationSchedule | None = None,
          log: SolveLog | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Minimize Eq. 5 by nonlinear conjugate gradients (Polak–Ribière, scipy ``CG``) with continuation on λ.

    Parameters
    ----------
    problem : HFSProblem
    z0 : ndarray, shape ``(H, W)``
        Initial heights, pixel units.
    rho0 : ndarray ``(H, W)`` or float
        Initial albedo in the images' scale.
    schedule : ContinuationSchedule, optional
    log : SolveLog, optional
        Receives, per continuation step, ``{"lambda_factor", "energies", "iterations"}``.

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
            energies = []
            last = {}

            def fun(xk):
                e, g = energy_and_gradient(xk, problem)
                last["x"], last["e"] = xk, e
                return e, g

            def record(xk):
                # The accepted iterate is almost always the line search's last evaluation.
                same = "x" in last and np.array_equal(last["x"], xk)
                energies.append(last["e"] if same else energy_and_gradient(xk, problem)[0])

            res = minimize(fun, x, jac=True, method="CG", callback=record,
                           options={"maxiter": schedule.maxiter, "gtol": schedule.gtol})
            x = res.x
            if log is not None:
                log.steps.append({"lambda_factor": float(f), "iterations": int(res.nit),
                                  "energies": [float(e) for e in energies] or [float(res.fun)]})
    finally:
        problem.lam = base_lam
    return problem.unpack(x)
