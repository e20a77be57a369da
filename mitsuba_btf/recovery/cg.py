"""Preconditioned nonlinear conjugate gradients (Polak–Ribière+), the solver of Eq. 5.

The paper minimises its energy "numerically using the conjugate gradient
algorithm" (Press et al.).  scipy's ``CG`` spends ~8 evaluations per iteration
in its Wolfe line search on this problem; here the line search is one
secant step on the directional derivative (the energy is close to quadratic
along a search direction), so an iteration usually costs two evaluations,
and a diagonal preconditioner equalises the very different curvatures of
heights and albedo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["CGResult", "minimize_pcg"]


@dataclass
class CGResult:
    """Outcome of :func:`minimize_pcg`: final point, energy, counts, energy after each iteration."""

    x: np.ndarray
    fun: float
    nit: int
    nfev: int
    energies: list = field(default_factory=list)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum keeps the reduction single-threaded: BLAS threads fight other work on a shared machine.
    return float(np.einsum("i,i->", a, b))


def minimize_pcg(fun, x0: np.ndarray, precond: np.ndarray | None = None, maxiter: int = 100,
                 ftol: float = 1e-6, gtol: float = 1e-10) -> CGResult:
    """Minimise ``fun`` (returning energy and gradient) by preconditioned Polak–Ribière+ CG.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> (float, ndarray)``.
    x0 : ndarray, shape ``(n,)``
    precond : ndarray, shape ``(n,)``, optional
        Inverse of a positive diagonal approximation of the Hessian.
    maxiter : int
    ftol : float
        Stop when the energy decreased by less than ``ftol`` (relative) in
        each of three consecutive iterations.
    gtol : float
        Stop when the gradient's max-norm is below this.

    Returns
    -------
    CGResult
    """
    x = np.array(x0, dtype=np.float64)
    m = np.ones_like(x) if precond is None else np.asarray(precond, dtype=np.float64)
    e, g = fun(x)
    nfev = 1
    s = m * g
    d = -s
    gs = _dot(g, s)
    t = 1.0
    energies = []
    slow = 0
    it = 0
    for it in range(1, maxiter + 1):
        if np.max(np.abs(g)) < gtol:
            it -= 1
            break
        gd = _dot(g, d)
        if gd >= 0:  # not a descent direction: restart along the preconditioned gradient
            d, gd = -s, -gs
        e1, g1 = fun(x + t * d)
        nfev += 1
        gd1 = _dot(g1, d)
        curv = gd1 - gd
        a = min(t * (-gd) / curv, 4.0 * t) if curv > 0 else 4.0 * t
        if e1 < e and abs(a - t) <= 0.1 * t:
            a, e_new, g_new = t, e1, g1
        else:
            e_new, g_new = fun(x + a * d)
            nfev += 1
            if not e_new <= e + 1e-4 * a * gd:
                if e1 <= e + 1e-4 * t * gd:
                    a, e_new, g_new = t, e1, g1
                else:  # both trial points rose: backtrack from the smaller one
                    a = min(a, t)
                    for _ in range(20):
                        a *= 0.25
                        e_new, g_new = fun(x + a * d)
                        nfev += 1
                        if e_new <= e + 1e-4 * a * gd:
                            break
                    else:
                        break
        x = x + a * d
        decrease = e - e_new
        e, g = e_new, g_new
        energies.append(float(e))
        s_new = m * g
        gs_new = _dot(g, s_new)
        beta = max(0.0, (gs_new - _dot(g, s)) / max(gs, 1e-300))
        s, gs = s_new, gs_new
        d = -s + beta * d
        # Next trial step: the accepted one, rescaled by the change of the slope (Nocedal & Wright 3.60).
        gd_new = _dot(g, d)
        t = a * gd / gd_new if gd_new < 0 else a
        t = float(np.clip(t, 1e-8, 1e8))
        slow = slow + 1 if decrease < ftol * max(abs(e), 1e-300) else 0
        if slow >= 3:
            break
    return CGResult(x=x, fun=float(e), nit=it, nfev=nfev, energies=energies)
