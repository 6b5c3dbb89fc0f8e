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
``python -m pytest tests/test_native.py`` checks them against the JAX kernel (to 1e-12,
relative) and against central differences of whole trajectories.

Rows are independent and each row's arithmetic does not depend on where in the batch it
sits (no fast-math: the compiler may not reorder or fuse the floating-point operations),
so a split of the batch over threads gives the same numbers bit for bit.
"""

from __future__ import annotations

import functools

import numpy as np

from auv_excite.core.jaxtools import jnp
from auv_excite.models.sway import SwayModel

__all__ = ["available", "sway_constants", "sway_statistics", "sway_outputs"]


@functools.cache
def available() -> bool:
    """Whether the compiled kernels can run here: numba imports (a numba built for
    another numpy does not)."""
    try:
        import numba  # noqa: F401
    except Exception:  # ImportError, or numba's own refusal of this numpy
        return False
    return True


def sway_constants(model) -> tuple[float, float]:
    """(m [kg], 2 Y_{uuδr} U² [N/rad]) of a sway model the kernels serve.

    Raises ValueError, saying why, for any other model: another kind, or other identified
    parameters or channels. The kernels are those of still water (the designer's models
    have no current).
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
    return float(model.vehicle.value("m")), float(aux[3])


def _kernels():
    """The two compiled kernels (numba compiles them on their first call, or loads them
    from its cache; the module is imported on the first use)."""
    from auv_excite.models import _native_kernels as k

    return k.gram, k.sim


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
