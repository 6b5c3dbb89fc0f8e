"""Compiled kernels of hand-derived forward-sensitivity equations (the sway model).

The JAX kernels of :mod:`auv_excite.models.sensitivity` serve any model, through
forward-mode autodiff. For a model as small as the 1-DOF sway model (one state, three
parameters) XLA's CPU backend spends most of each RK4 step on the boundaries between the
dozens of small loops it splits the step into, not on the arithmetic. This module writes
the same discretised model's tangent equations by hand and compiles them with numba into
one loop over the batch per step, which the compiler vectorises.

The sway model (MODEL.md §6), θ = (Y_v̇, Y_v, Y_{v|v|}), a = m − Y_v̇:

    f(v, δ) = (Y_v v + Y_{v|v|} v|v| + g δ) / a,    g = 2 Y_{uuδr} U²,
    ∂f/∂v = (Y_v + 2 Y_{v|v|} |v|) / a,
    ∂f/∂θ = (f / a, v / a, v|v| / a),

and through one RK4 step with the input held, each stage's tangent is
``∂f/∂v · (s + c h k′) + ∂f/∂θ`` at that stage's state. The outputs are v and v̇ = f(v_i, δ_i)
at every sample, the state before the step, as
:func:`auv_excite.models.sensitivity.gram_function` has them.

:func:`sway_statistics` returns what the designer's evaluator needs of each trajectory:
the per-output Gram matrices G_c = Σ_i s_ic s_icᵀ, Σ_i y_ic² and max_i |y_ic − y0_c|.
``python -m pytest tests/test_native.py`` checks them against the JAX kernel (to ~1e-13,
relative) and against central differences of whole trajectories.

Rows are independent and each row's arithmetic does not depend on where in the batch it
sits (no fast-math: the compiler may not reorder or fuse the floating-point operations),
so a split of the batch over threads gives the same numbers bit for bit.
"""

from __future__ import annotations

import importlib.util
import threading

import numpy as np

from auv_excite.core.jaxtools import jnp
from auv_excite.models.sway import SwayModel

__all__ = ["available", "sway_constants", "sway_statistics", "sway_outputs"]


def available() -> bool:
    """Whether the compiled kernels can run here (numba installed)."""
    return importlib.util.find_spec("numba") is not None


def sway_constants(model) -> tuple[float, float]:
    """(m [kg], 2 Y_{uuδr} U² [N/rad]) of a sway model the kernels serve.

    Raises ValueError, saying why, for any other model: another kind, other identified
    parameters or channels, or a current (the kernels are those of still water).
    """
    if not isinstance(model, SwayModel):
        raise ValueError(f"native kernels exist for the sway model only, not {model.kind!r}")
    if tuple(model.identified) != ("Yvdot", "Yv", "Yvv") or tuple(model.channels) != ("delta_r",):
        raise ValueError(
            "the native sway kernel identifies (Yvdot, Yv, Yvv) from delta_r, got "
            f"{list(model.identified)} from {list(model.channels)}"
        )
    th = np.asarray(model.theta_nominal, dtype=float)
    aux = model.prepare(jnp.asarray(th))
    if not isinstance(aux, tuple) or len(aux) != 4:
        raise ValueError(f"the native sway kernel needs the sway model's (m - Yvdot, Yv, Yvv, "
                         f"gain), got {type(aux).__name__}")  # fmt: skip
    mass, _, _, gain = (float(a) for a in aux)
    return mass + float(th[0]), gain


def _kernels():
    """Compile (or load from numba's cache) the two kernels, once per process."""
    with _LOCK:
        if "gram" not in _COMPILED:
            _COMPILED["gram"], _COMPILED["sim"] = _compile()
        return _COMPILED["gram"], _COMPILED["sim"]


def _compile():
    import numba  # deferred: importing it costs a few tenths of a second

    jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")

    @numba.njit(inline="always", fastmath=False, error_model="numpy")
    def stage(x, t0, t1, t2, c, k, d0, d1, d2, a, b, q, iv):  # pragma: no cover - compiled
        # one RK4 stage at (x + c k, s + c d): f and its tangent ∂f/∂v · s' + ∂f/∂θ
        xs = x + c * k
        r0 = t0 + c * d0
        r1 = t1 + c * d1
        r2 = t2 + c * d2
        ax = abs(xs)
        f = (a * xs + b * xs * ax + q) * iv
        fv = (a + 2.0 * b * ax) * iv
        return f, fv * r0 + f * iv, fv * r1 + xs * iv, fv * r2 + xs * ax * iv

    @numba.njit(inline="always", fastmath=False, error_model="numpy")
    def load(theta, b0, w, m_rigid, yv, yvv, inv, ss, dev):  # pragma: no cover - compiled
        # a block's parameters (Y_v, Y_vv, 1 / (m − Y_v̇)) and its output statistics zeroed
        for j in range(w):
            yv[j] = theta[b0 + j, 1]
            yvv[j] = theta[b0 + j, 2]
            inv[j] = 1.0 / (m_rigid - theta[b0 + j, 0])
            for c in range(2):
                ss[c, j] = 0.0
                dev[c, j] = 0.0

    @jit
    def gram(theta, u, m_rigid, gain, h, y0, G, SS, DEV):  # pragma: no cover - compiled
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
                    dev[0, j] = max(dev[0, j], abs(x - y0[0]))
                    dev[1, j] = max(dev[1, j], abs(k1 - y0[1]))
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

    @jit
    def sim(theta, u, m_rigid, gain, h, y0, SS, DEV):  # pragma: no cover - compiled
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
                    dev[0, j] = max(dev[0, j], abs(x - y0[0]))
                    dev[1, j] = max(dev[1, j], abs(k1 - y0[1]))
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

    return gram, sim


_COMPILED: dict = {}
_LOCK = threading.Lock()
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _rows(theta, u) -> tuple[np.ndarray, np.ndarray]:
    theta = np.ascontiguousarray(theta, dtype=float)
    u = np.asarray(u, dtype=float)
    if u.ndim == 3:
        if u.shape[2] != 1:
            raise ValueError(f"the sway model has one input channel, got u of shape {u.shape}")
        u = u[:, :, 0]
    if theta.ndim != 2 or theta.shape[1] != 3 or u.ndim != 2 or u.shape[0] != theta.shape[0]:
        raise ValueError(
            f"theta must be [B, 3] and u [B, N] or [B, N, 1] with the same B, got "
            f"{theta.shape} and {u.shape}"
        )
    return theta, np.ascontiguousarray(u)


def sway_statistics(theta, u, *, m_rigid: float, gain: float, dt: float, y0=(0.0, 0.0)):
    """Per-trajectory Gram matrices and output statistics of the sway model, compiled.

    Parameters
    ----------
    theta : array_like [B, 3]
        (Y_v̇ [kg], Y_v [kg/s], Y_{v|v|} [kg/m]) of each row.
    u : array_like [B, N] or [B, N, 1]
        Rudder angle δr [rad], held over each sample period.
    m_rigid : float
        Rigid-body mass m [kg] (the inertia is m − Y_v̇).
    gain : float
        Rudder force per radian 2 Y_{uuδr} U² [N/rad].
    dt : float
        Sample period and RK4 step [s].
    y0 : (float, float)
        Outputs (v [m/s], v̇ [m/s²]) the deviations are measured from.

    Returns
    -------
    G : ndarray [B, 2, 3, 3]
        Σ_i s_ic s_icᵀ per output c (v, v̇), s_ic = ∂y_ic/∂θ.
    ss : ndarray [B, 2]
        Σ_i y_ic².
    dev : ndarray [B, 2]
        max_i |y_ic − y0_c|.
    """
    theta, u = _rows(theta, u)
    gram, _ = _kernels()
    b = theta.shape[0]
    g = np.empty((b, 12))
    ss = np.empty((b, 2))
    dev = np.empty((b, 2))
    gram(theta, u, float(m_rigid), float(gain), float(dt), np.array(y0, dtype=float),
         g, ss, dev)  # fmt: skip
    G = np.empty((b, 2, 3, 3))
    for c in range(2):
        for k, (i, j) in enumerate(_UPPER):
            G[:, c, i, j] = G[:, c, j, i] = g[:, 6 * c + k]
    return G, ss, dev


def sway_outputs(theta, u, *, m_rigid: float, gain: float, dt: float, y0=(0.0, 0.0)):
    """Σ_i y_ic² and max_i |y_ic − y0_c| [B, 2] each, without sensitivities (the
    arguments of :func:`sway_statistics`)."""
    theta, u = _rows(theta, u)
    _, sim = _kernels()
    b = theta.shape[0]
    ss = np.empty((b, 2))
    dev = np.empty((b, 2))
    sim(theta, u, float(m_rigid), float(gain), float(dt), np.array(y0, dtype=float), ss, dev)
    return ss, dev
