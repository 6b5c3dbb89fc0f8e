"""The numba kernels behind :mod:`auv_excite.models.native` (imported on their first use:
importing numba costs a few tenths of a second).

Module-level functions, so that numba's on-disk cache (``cache=True``, in this package's
``__pycache__`` or numba's user cache directory) serves every later process: a closure's
cache key would change from process to process.

No fast-math: the compiler may not reorder or contract the floating-point operations, so
a row's numbers do not depend on whether it falls in a vectorised stretch of the loop.
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@numba.njit(inline="always", cache=True, fastmath=False, error_model="numpy")
def stage(x, t0, t1, t2, c, k, d0, d1, d2, a, b, q, iv):
    # one RK4 stage at (x + c k, s + c d): f and its tangent ∂f/∂v · s' + ∂f/∂θ
    xs = x + c * k
    r0 = t0 + c * d0
    r1 = t1 + c * d1
    r2 = t2 + c * d2
    ax = abs(xs)
    f = (a * xs + b * xs * ax + q) * iv
    fv = (a + 2.0 * b * ax) * iv
    return f, fv * r0 + f * iv, fv * r1 + xs * iv, fv * r2 + xs * ax * iv


@numba.njit(inline="always", cache=True, fastmath=False, error_model="numpy")
def nanmax(m, d):
    # the larger of the two, NaN if either is (jnp.maximum's rule)
    return d if (d > m or d != d) else m


@numba.njit(inline="always", cache=True, fastmath=False, error_model="numpy")
def load(theta, b0, w, m_rigid, yv, yvv, inv, ss, dev):
    # a block's parameters (Y_v, Y_vv, 1 / (m − Y_v̇)) and its output statistics zeroed
    for j in range(w):
        yv[j] = theta[b0 + j, 1]
        yvv[j] = theta[b0 + j, 2]
        inv[j] = 1.0 / (m_rigid - theta[b0 + j, 0])
        for c in range(2):
            ss[c, j] = 0.0
            dev[c, j] = 0.0


@_jit
def gram(theta, u, m_rigid, gain, h, y0, G, SS, DEV):
    # theta [B, 3], u [B, N]; out: G [B, 12] (upper triangles of the v and v̇ Gram
    # matrices, row-major), SS [B, 2], DEV [B, 2]
    nb, n = u.shape
    bl = 64
    work = np.zeros((12, bl))  # a block's state, tangents and parameters
    v, s0, s1, s2 = work[0], work[1], work[2], work[3]
    yv, yvv, inv, q = work[4], work[5], work[6], work[7]
    g = np.zeros((12, bl))
    ss, dev = work[8:10], work[10:12]
    hh = 0.5 * h
    h6 = h / 6.0
    for b0 in range(0, nb, bl):
        w = min(bl, nb - b0)
        load(theta, b0, w, m_rigid, yv, yvv, inv, ss, dev)
        for j in range(w):
            v[j] = 0.0
            s0[j] = 0.0
            s1[j] = 0.0
            s2[j] = 0.0
            for c in range(12):
                g[c, j] = 0.0
        for i in range(n):
            for j in range(w):
                q[j] = gain * u[b0 + j, i]
            for j in range(w):
                x = v[j]
                a = yv[j]
                b = yvv[j]
                iv = inv[j]
                t0 = s0[j]
                t1 = s1[j]
                t2 = s2[j]
                qj = q[j]
                k1, e0, e1, e2 = stage(x, t0, t1, t2, 0.0, 0.0, 0.0, 0.0, 0.0, a, b, qj, iv)
                # outputs at sample i: v (tangent s), v̇ = k1 (tangent e)
                g[0, j] += t0 * t0
                g[1, j] += t0 * t1
                g[2, j] += t0 * t2
                g[3, j] += t1 * t1
                g[4, j] += t1 * t2
                g[5, j] += t2 * t2
                g[6, j] += e0 * e0
                g[7, j] += e0 * e1
                g[8, j] += e0 * e2
                g[9, j] += e1 * e1
                g[10, j] += e1 * e2
                g[11, j] += e2 * e2
                ss[0, j] += x * x
                ss[1, j] += k1 * k1
                dev[0, j] = nanmax(dev[0, j], abs(x - y0[0]))
                dev[1, j] = nanmax(dev[1, j], abs(k1 - y0[1]))
                k2, f0, f1, f2 = stage(x, t0, t1, t2, hh, k1, e0, e1, e2, a, b, qj, iv)
                k3, c0, c1, c2 = stage(x, t0, t1, t2, hh, k2, f0, f1, f2, a, b, qj, iv)
                k4, l0, l1, l2 = stage(x, t0, t1, t2, h, k3, c0, c1, c2, a, b, qj, iv)
                v[j] = x + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                s0[j] = t0 + h6 * (e0 + 2.0 * f0 + 2.0 * c0 + l0)
                s1[j] = t1 + h6 * (e1 + 2.0 * f1 + 2.0 * c1 + l1)
                s2[j] = t2 + h6 * (e2 + 2.0 * f2 + 2.0 * c2 + l2)
        for j in range(w):
            for c in range(12):
                G[b0 + j, c] = g[c, j]
            for c in range(2):
                SS[b0 + j, c] = ss[c, j]
                DEV[b0 + j, c] = dev[c, j]


@_jit
def sim(theta, u, m_rigid, gain, h, y0, SS, DEV):
    nb, n = u.shape
    bl = 64
    work = np.zeros((9, bl))  # a block's state, parameters and output statistics
    v, yv, yvv, inv, q = work[0], work[1], work[2], work[3], work[4]
    ss, dev = work[5:7], work[7:9]
    hh = 0.5 * h
    h6 = h / 6.0
    for b0 in range(0, nb, bl):
        w = min(bl, nb - b0)
        load(theta, b0, w, m_rigid, yv, yvv, inv, ss, dev)
        for j in range(w):
            v[j] = 0.0
        for i in range(n):
            for j in range(w):
                q[j] = gain * u[b0 + j, i]
            for j in range(w):
                x = v[j]
                a = yv[j]
                b = yvv[j]
                iv = inv[j]
                k1 = (a * x + b * x * abs(x) + q[j]) * iv
                ss[0, j] += x * x
                ss[1, j] += k1 * k1
                dev[0, j] = nanmax(dev[0, j], abs(x - y0[0]))
                dev[1, j] = nanmax(dev[1, j], abs(k1 - y0[1]))
                x2 = x + hh * k1
                k2 = (a * x2 + b * x2 * abs(x2) + q[j]) * iv
                x3 = x + hh * k2
                k3 = (a * x3 + b * x3 * abs(x3) + q[j]) * iv
                x4 = x + h * k3
                k4 = (a * x4 + b * x4 * abs(x4) + q[j]) * iv
                v[j] = x + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        for j in range(w):
            for c in range(2):
                SS[b0 + j, c] = ss[c, j]
                DEV[b0 + j, c] = dev[c, j]
