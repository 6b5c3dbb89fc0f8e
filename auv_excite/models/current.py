"""A constant ocean current, in the relative-velocity formulation (Fossen 2011, §10.3).

The water moves with a constant velocity ``V_c`` in NED [m/s]. The state stays the velocity
over ground ν (what a bottom-locked DVL measures, REAL_VEHICLES.md); the hydrodynamic terms
(added mass, its Coriolis and centripetal terms, damping, fin lift) act on the velocity
relative to the water ν_r = ν − ν_c, the rigid-body terms on ν:

    M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ(ν_r, u),

with ν_c = [R(Θ)ᵀ V_c; 0] the current in the body frame, whose rate for a constant NED
current is ν̇_c = [−ω × v_c; 0] (from Ṙ = R S(ω)). A model given no current runs the same
traced function as before, number for number.

A model's current has the components of :attr:`~auv_excite.models.base.Model.current_components`:
``("N", "E", "D")`` for the 6-DOF model, ``("v",)`` (along the body y axis) for the 1-DOF
sway model, whose vehicle heads north (ψ = 0), so that its component is the east one of a
NED current.

A slowly varying current (:class:`CurrentDrift`) wanders about its mean as a first-order
Gauss–Markov process per horizontal NED component (Fossen 2011, §8.3.1: V̇_c + V_c / τ = w),
held over each sample period of the simulation; the added-mass force of the drift's own
rate, M_A R(Θ)ᵀ V̇_c, is left out (a slowly varying current: it is of order m_A σ / τ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from auv_excite.core.documents import excerpt
from auv_excite.core.errors import ModelError
from auv_excite.core.rng import as_generator

__all__ = ["CurrentDrift", "InCurrent", "current_components", "current_ned", "split_current"]


class InCurrent(NamedTuple):
    """The per-parameter-set ``aux`` of a model together with the current it moves in
    (a pytree, so that it passes through ``jit`` and ``scan`` as the bare ``aux`` does).

    Attributes
    ----------
    aux : pytree
        What the model's ``_prepare`` returned.
    current : array [k]
        The current in the model's components [m/s] (traced where it is differentiated).
    """

    aux: Any
    current: Any


def split_current(aux):
    """``(aux, current)`` of an :class:`InCurrent`, ``(aux, None)`` of a bare ``aux``."""
    if isinstance(aux, InCurrent):
        return aux.aux, aux.current
    return aux, None


def current_components(model, current) -> np.ndarray:
    """The current ``current`` in ``model``'s components [m/s].

    Parameters
    ----------
    model : Model
    current : sequence of float [m/s]
        Either one value per component of ``model.current_components``, or NED (N, E, D):
        the sway model keeps its east component (its vehicle heads north).

    Examples
    --------
    >>> from auv_excite.models import build_model
    >>> current_components(build_model("sway"), (0.1, 0.3, 0.0)).tolist()
    [0.3]
    """
    names = model.current_components
    c = np.asarray(current, dtype=float).ravel() if _numeric(current) else None
    if c is None or not np.all(np.isfinite(c)) or c.size not in (len(names), 3):
        raise ModelError(
            f"current: expected {len(names)} finite number(s) {list(names)} or NED (N, E, D) "
            f"[m/s] for the {model.kind} model, got {excerpt(repr(current))}"
        )
    if c.size == len(names):
        return c
    return model.current_from_ned(c)


@dataclass(frozen=True)
class CurrentDrift:
    """A slowly varying ocean current: each horizontal NED component of the current is its
    mean plus a stationary first-order Gauss–Markov deviation.

    Parameters
    ----------
    std : float
        Stationary standard deviation of the deviation of each of the north and east
        components [m/s]; 0 for a constant current.
    time_constant : float
        Correlation time τ of the deviation [s] (its autocorrelation is exp(−|Δt| / τ)).

    Examples
    --------
    >>> d = CurrentDrift(std=0.05, time_constant=120.0)
    >>> c = d.series((0.0, 0.3, 0.0), 4, 0.05, rng=1)
    >>> c.shape, bool(abs(c[0, 1] - 0.3) < 0.3), float(c[3, 2])
    ((4, 3), True, 0.0)
    """

    std: float = 0.0
    time_constant: float = 120.0

    def __post_init__(self):
        for name, low in (("std", 0.0), ("time_constant", None)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and math.isfinite(v)
            if not ok or (v < 0 if low is not None else v <= 0):
                unit = "[m/s], >= 0" if low is not None else "[s], > 0"
                raise ModelError(f"current drift {name}: expected a finite number {unit}, "
                                 f"got {excerpt(repr(v))}")  # fmt: skip

    @property
    def active(self) -> bool:
        """Whether the current varies at all."""
        return self.std > 0

    def process(self, mean, dt: float, rng=None) -> CurrentProcess:
        """The current drawn one sample period [s] at a time (a live simulator)."""
        return CurrentProcess(self, mean, dt, rng)

    def series(self, mean, n: int, dt: float, rng=None) -> np.ndarray:
        """The NED current [n, 3] [m/s] at samples k dt, k = 0 … n−1, about ``mean`` (NED
        [m/s]); the same numbers as :meth:`process` for the same arguments."""
        proc = self.process(mean, dt, rng)
        return np.array([proc.next() for _ in range(int(n))]).reshape(int(n), 3)


class CurrentProcess:
    """The NED current of a :class:`CurrentDrift` one sample at a time: the deviation starts
    from its stationary distribution and moves by the exact discretisation
    d_{k+1} = a d_k + sqrt(1 − a²) σ ε_k, a = exp(−dt / τ)."""

    def __init__(self, drift: CurrentDrift, mean, dt: float, rng=None):
        m = np.asarray(mean, dtype=float).ravel()
        if m.size != 3 or not np.all(np.isfinite(m)):
            raise ModelError(f"current drift: the mean must be NED (N, E, D) [m/s], got {mean!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ModelError(f"current drift: dt must be a finite number > 0 [s], got {dt!r}")
        self._mean, self._std = m, float(drift.std)
        self._a = math.exp(-float(dt) / drift.time_constant)
        self._b = math.sqrt(1.0 - self._a**2)
        self._gen = as_generator(rng)
        self._dev = None

    def next(self) -> np.ndarray:
        """The current of the next sample, NED [3] [m/s] (vertical: the mean's)."""
        draw = self._gen.standard_normal(2) * self._std
        self._dev = draw if self._dev is None else self._a * self._dev + self._b * draw
        return self._mean + np.array([self._dev[0], self._dev[1], 0.0])


def current_ned(model, current) -> np.ndarray:
    """The NED current [3] [m/s] of ``current`` given as NED or in ``model``'s components
    (the sway model's one component is the east one; the least-squares inverse of
    :func:`current_components`).

    Examples
    --------
    >>> from auv_excite.models import build_model
    >>> current_ned(build_model("sway"), (0.3,)).tolist()
    [0.0, 0.3, 0.0]
    """
    c = np.asarray(current, dtype=float).ravel()
    if c.size == 3:
        return current_components(model, c) if len(model.current_components) == 3 else c
    basis = np.array([current_components(model, e) for e in np.eye(3)]).T  # [k, 3]
    return np.linalg.pinv(basis) @ current_components(model, c)


def _numeric(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
