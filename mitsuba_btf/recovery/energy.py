"""Eq. 5's energy and its analytic gradient, compiled (numba): the inner loop of :mod:`.hfs`.

The conjugate-gradient solve evaluates the energy about a thousand times per
recovery; in numpy every evaluation walks ~40 temporary ``(K, H, W)`` arrays,
here two passes over the pixels do it.  The formulas are those of the
:mod:`.hfs` module doc; :func:`lobe` is the one source of the glossy lobe for
the numpy callers too (:meth:`.hfs.HFSProblem.gloss_terms`).

The kernels run in float64 (a float32 variant loses the energy differences of
small CG steps in its rounding) without ``fastmath`` (the result must not
depend on the machine's vector width) and release the GIL, so that the two
fits of :func:`mitsuba_btf.recovery.from_samples`'s ``gloss="auto"`` run on two
threads at once.  Compiled code is cached beside the module (numba's
``cache=True``): only a process's first call after an install compiles.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["lobe", "lobe_map", "energy_and_gradient_arrays"]

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@njit(**_JIT)
def lobe(c: float, s: float, m2: float, inside: float) -> tuple[float, float, float]:
    """The GGX-shaped lobe ``s u(c)``, ``s du/dc`` and ``s du/dlog m`` at ``c = n · h`` (``m2 = m²``).

    ``inside`` is 1 where ``m`` lies strictly inside its range and 0 where it is clamped
    (no gradient with respect to ``log m`` there).
    """
    c2 = c * c
    t = m2 / (c2 * (m2 - 1.0) + 1.0)  # u = t², dT/dc = 2c (m² − 1), dT/dlog m = 2 m² c²
    su = s * t * t
    k = su * t / m2  # s m⁴ / T³
    return su, (-4.0 * (m2 - 1.0)) * k * c, (inside * 4.0) * k * (1.0 - c2)


@njit(**_JIT)
def lobe_map(c: np.ndarray, s: float, m2: float, inside: float):
    """:func:`lobe` over an array of ``c`` (any shape): three arrays of its shape."""
    flat = c.ravel()
    su = np.empty_like(flat)
    dc = np.empty_like(flat)
    dm = np.empty_like(flat)
    for i in range(flat.size):
        su[i], dc[i], dm[i] = lobe(flat[i], s, m2, inside)
    return su.reshape(c.shape), dc.reshape(c.shape), dm.reshape(c.shape)


@njit(**_JIT)
def _slopes(z):
    """``p = ∂z/∂x``, ``q = −∂z/∂row``: numpy.gradient's differences (central, one-sided at the border)."""
    p = np.empty_like(z)
    q = np.empty_like(z)
    _slopes_into(z, p, q)
    return p, q


@njit(**_JIT)
def _slopes_into(z, p, q):
    H, W = z.shape
    for i in range(H):
        il, ir = max(i - 1, 0), min(i + 1, H - 1)
        for j in range(W):
            jl, jr = max(j - 1, 0), min(j + 1, W - 1)
            p[i, j] = (z[i, jr] - z[i, jl]) / (jr - jl)
            q[i, j] = -(z[ir, j] - z[il, j]) / (ir - il)


@njit(**_JIT)
def _footprint(a, side):
    """The separable kernel ``[side, 1 − 2 side, side]²`` on the last two axes, edges replicated."""
    out = np.empty_like(a)
    _footprint_into(a, side, np.empty_like(a), out)
    return out


@njit(**_JIT)
def _footprint_into(a, side, tmp, out):
    """:func:`_footprint` of ``a`` written into ``out``, with ``tmp`` as scratch (all ``(K, H, W)``)."""
    K, H, W = a.shape
    c = 1.0 - 2.0 * side
    for k in range(K):
        for i in range(H):
            for j in range(W):
                tmp[k, i, j] = c * a[k, i, j] + side * (a[k, i, max(j - 1, 0)] + a[k, i, min(j + 1, W - 1)])
        for i in range(H):
            il, ir = max(i - 1, 0), min(i + 1, H - 1)
            for j in range(W):
                out[k, i, j] = c * tmp[k, i, j] + side * (tmp[k, il, j] + tmp[k, ir, j])


@njit(**_JIT)
def _add_d1_adjoint(g, out, axis):
    """Add the adjoint of the differences of :func:`_slopes` (along ``axis``) applied to ``g`` into ``out``."""
    H, W = g.shape
    n = W if axis == 1 else H
    for i in range(H):
        for j in range(W):
            v = g[i, j]
            t = j if axis == 1 else i
            lo, hi = max(t - 1, 0), min(t + 1, n - 1)
            v = v / (hi - lo)
            if axis == 1:
                out[i, hi] += v
                out[i, lo] -= v
            else:
                out[hi, j] += v
                out[lo, j] -= v


@njit(**_JIT)
def _curvature(f, weight, grad):
    """``Σ weight (f_xx² + f_yy²)`` (weights at the centre pixel); its gradient is added into ``grad``."""
    H, W = f.shape
    e = 0.0
    for i in range(H):
        for j in range(1, W - 1):
            d = f[i, j + 1] - 2.0 * f[i, j] + f[i, j - 1]
            wd = weight[i, j] * d
            e += wd * d
            grad[i, j + 1] += 2.0 * wd
            grad[i, j - 1] += 2.0 * wd
            grad[i, j] -= 4.0 * wd
    for i in range(1, H - 1):
        for j in range(W):
            d = f[i + 1, j] - 2.0 * f[i, j] + f[i - 1, j]
            wd = weight[i, j] * d
            e += wd * d
            grad[i + 1, j] += 2.0 * wd
            grad[i - 1, j] += 2.0 * wd
            grad[i, j] -= 4.0 * wd
    return e


@njit(**_JIT)
def energy_and_gradient_arrays(z, rho, lights, images, alpha, lam, mu, side, halves, s, m2, inside, work, work2):
    """Eq. 5's three terms (sums, not yet divided by the pixel count) and their gradients.

    Parameters
    ----------
    z, rho : ndarray ``(H, W)``
        Heights (pixel units) and albedo (images' scale).
    lights : ndarray ``(K, 3)``
    images, alpha : ndarray ``(K, H, W)``
    lam, mu : ndarray ``(H, W)``
        Smoothness weights of the heights and of the albedo.
    side : float
        Footprint kernel's side weight.
    halves : ndarray ``(K, 3)`` or ``(0, 3)``
        Half vectors; none: no lobe.
    s, m2, inside : float
        The lobe's peak, squared width and whether its width is inside its range.
    work, work2 : ndarray ``(8, K, H, W)`` and ``(11, H, W)``
        Scratch space, reused from call to call: allocating it afresh costs more than the
        arithmetic (the allocator hands megabytes back to the system between calls, and the
        page faults that follow dominate a 200² evaluation).

    Returns
    -------
    e_data, e_smooth, e_alb : float
    g_z, g_rho : ndarray ``(H, W)``
    g_log_s, g_log_m : float
    """
    K, H, W = images.shape
    gloss = halves.shape[0] > 0
    # Loops run image by image over whole planes, so that the compiler vectorizes them.
    p, q, iw, pw, qw, sx, sy, arr, hx, hy, bsc = (work2[0], work2[1], work2[2], work2[3], work2[4], work2[5],
                                                  work2[6], work2[7], work2[8], work2[9], work2[10])
    _slopes_into(z, p, q)
    for i in range(H):
        for j in range(W):
            iw[i, j] = 1.0 / np.sqrt(1.0 + p[i, j] * p[i, j] + q[i, j] * q[i, j])
            pw[i, j] = p[i, j] * iw[i, j]
            qw[i, j] = q[i, j] * iw[i, j]
    R, pred, fp, ar, dc, cc, su, dm = work[0], work[1], work[2], work[3], work[4], work[5], work[6], work[7]
    for k in range(K):
        lx, ly, lz = lights[k, 0], lights[k, 1], lights[k, 2]
        for i in range(H):
            for j in range(W):
                r = -lx * pw[i, j] - ly * qw[i, j] + lz * iw[i, j]
                R[k, i, j] = r
                pred[k, i, j] = r * rho[i, j]
        if gloss:
            h0, h1, h2 = halves[k, 0], halves[k, 1], halves[k, 2]
            for i in range(H):
                for j in range(W):
                    c = min(max(-h0 * pw[i, j] - h1 * qw[i, j] + h2 * iw[i, j], 0.0), 1.0)
                    a, b, d = lobe(c, s, m2, inside)
                    su[k, i, j], dc[k, i, j], dm[k, i, j], cc[k, i, j] = a, b, d, c
                    pred[k, i, j] += a
    _footprint_into(pred, side, ar, fp)
    e_data = 0.0
    for k in range(K):
        for i in range(H):
            for j in range(W):
                r = fp[k, i, j] - images[k, i, j]
                e_data += alpha[k, i, j] * r * r
                fp[k, i, j] = alpha[k, i, j] * r
    _footprint_into(fp, side, pred, ar)  # the footprint is symmetric: its own adjoint
    # dR_k/dp = (−x_k − R_k p / w) / w (and alike for q): the data gradient needs only
    # Σ_k α r x_k, Σ_k α r y_k and Σ_k α r R_k; the lobe enters through c = n · h_k alike.
    g_s = 0.0
    g_m = 0.0
    for plane in (sx, sy, arr, hx, hy, bsc):
        plane[:] = 0.0
    for k in range(K):
        lx, ly = lights[k, 0], lights[k, 1]
        for i in range(H):
            for j in range(W):
                a = ar[k, i, j]
                sx[i, j] += lx * a
                sy[i, j] += ly * a
                arr[i, j] += a * R[k, i, j]
        if gloss:
            h0, h1 = halves[k, 0], halves[k, 1]
            for i in range(H):
                for j in range(W):
                    a = ar[k, i, j]
                    bs = a * dc[k, i, j]
                    hx[i, j] += h0 * bs
                    hy[i, j] += h1 * bs
                    bsc[i, j] += bs * cc[k, i, j]
                    g_s += a * su[k, i, j]
                    g_m += a * dm[k, i, j]
    g_z = np.zeros((H, W))
    g_rho = np.empty((H, W))
    gp, gq = sx, sy  # overwritten in place: each pixel reads its own sums before writing
    for i in range(H):
        for j in range(W):
            f = 2.0 * rho[i, j] * iw[i, j]
            g_rho[i, j] = 2.0 * arr[i, j]
            gp[i, j] = f * (-sx[i, j] - arr[i, j] * pw[i, j]) + 2.0 * iw[i, j] * (-hx[i, j] - bsc[i, j] * pw[i, j])
            # the sign of q = −∂z/∂row folded in
            gq[i, j] = f * (sy[i, j] + arr[i, j] * qw[i, j]) + 2.0 * iw[i, j] * (hy[i, j] + bsc[i, j] * qw[i, j])
    _add_d1_adjoint(gp, g_z, 1)
    _add_d1_adjoint(gq, g_z, 0)
    e_smooth = _curvature(z, lam, g_z)
    e_alb = _curvature(rho, mu, g_rho)  # 0 for one constant albedo
    return e_data, e_smooth, e_alb, g_z, g_rho, 2.0 * g_s, 2.0 * g_m
