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
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from auv_excite.core.documents import excerpt
from auv_excite.core.errors import ModelError

__all__ = ["InCurrent", "current_components", "split_current"]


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


def _numeric(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
