"""The 1-DOF sway model (Nouri & Valadi 2017, Eq. 21 of Section 3.2; MODEL.md §6).

    (m − Y_v̇) v̇ = Y_v v + Y_{v|v|} v|v| + Y_{uuδr} U² δr

with δr the common angle of both rudders, so Y_{uuδr} here is the two-rudder value,
twice the per-fin value of the vehicle file (2 × 62.5 = 125 kg/(m rad), assumed).
State v [m/s]; input δr [rad]; outputs v [m/s] and v̇ [m/s²] (v̇ at t_i uses the input
held from t_i); initial state rest, v = 0.

In a current ``v_c`` along the body y axis (:mod:`auv_excite.models.current`; constant, so
v̇_c = 0 and m v̇ − Y_v̇ v̇_r = (m − Y_v̇) v̇) the damping acts on v_r = v − v_c:

    (m − Y_v̇) v̇ = Y_v v_r + Y_{v|v|} v_r|v_r| + Y_{uuδr} U² δr,

and the outputs stay v over ground (a DVL) and v̇.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auv_excite.core.jaxtools import jnp
from auv_excite.models.base import Model
from auv_excite.models.current import split_current

__all__ = ["SwayModel"]


@dataclass(frozen=True, eq=False)
class SwayModel(Model):
    kind = "sway"
    state_names = ("v",)
    output_names = ("v", "vdot")
    output_units = ("m/s", "m/s^2")
    all_channels = ("delta_r",)
    channel_units = {"delta_r": "rad"}
    current_components = ("v",)
    ground_velocity_outputs = ("v",)

    @property
    def x0(self) -> np.ndarray:
        return np.zeros(1)

    def current_from_ned(self, ned) -> np.ndarray:
        """The east component of a NED current [m/s]: across the heading ψ = 0."""
        return np.asarray(ned, dtype=float)[1:2].copy()

    def _channel_limits(self):
        d = self.vehicle.value("delta_max")
        return {"delta_r": (-d, d)}

    def _prepare(self, P):
        # Both rudders together: Y = 2 Yuudr U^2 delta_r (MODEL.md §6 table).
        gain = 2.0 * P["Yuudr"] * P["U"] ** 2
        return (P["m"] - P["Yvdot"], P["Yv"], P["Yvv"], gain)

    def _rhs(self, x, u, aux):
        (mass, yv, yvv, gain), current = split_current(aux)
        v = x[0] if current is None else x[0] - current[0]
        vdot = (yv * v + yvv * v * jnp.abs(v) + gain * u[0]) / mass
        return jnp.stack([vdot])

    def _observe(self, x, u, aux):
        return jnp.stack([x[0], self._rhs(x, u, aux)[0]])
