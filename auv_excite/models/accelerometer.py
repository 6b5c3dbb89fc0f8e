"""The 6-DOF model with the outputs an accelerometer measures: specific force at the sensor.

An IMU's ``linear_acceleration`` is specific force (REP 145; ../shared/spec/REAL_VEHICLES.md),
not ν̇: in the body frame (FRD), at a sensor at r from the body origin,

    f = v̇ + ω × v + ω̇ × r + ω × (ω × r) − g_b,   g_b = g (−sin θ, cos θ sin φ, cos θ cos φ)

(Fossen 2011, Eq. 2.18 for g_b as R(Θ)ᵀ (0, 0, g); the rigid-body acceleration of a point
of the body, Eq. 3.9). At rest and level f = (0, 0, −g): an IMU with z up reads +9.81 m/s².
The outputs are those of :class:`~auv_excite.models.sixdof.SixDofModel` followed by
``f_x, f_y, f_z`` [m/s²].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auv_excite.core.errors import ModelError
from auv_excite.core.jaxtools import jnp
from auv_excite.models.current import split_current
from auv_excite.models.sixdof import SixDofModel

__all__ = ["SPECIFIC_FORCE_OUTPUTS", "SixDofAccelerometerModel"]

#: Output names of the specific force at the sensor, body FRD axes [m/s²].
SPECIFIC_FORCE_OUTPUTS = ("f_x", "f_y", "f_z")


@dataclass(frozen=True, eq=False)
class SixDofAccelerometerModel(SixDofModel):
    """The 6-DOF model whose outputs include specific force at an IMU.

    Parameters
    ----------
    imu_position : tuple of 3 floats
        Position of the accelerometer from the body origin, body FRD axes [m].
    """

    imu_position: tuple = (0.0, 0.0, 0.0)

    output_names = SixDofModel.output_names + SPECIFIC_FORCE_OUTPUTS
    output_units = SixDofModel.output_units + ("m/s^2",) * 3

    def __post_init__(self):
        super().__post_init__()
        r = np.asarray(self.imu_position, dtype=float)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise ModelError(
                f"imu_position: expected 3 finite numbers [m] (FRD), got {self.imu_position!r}"
            )
        object.__setattr__(self, "imu_position", tuple(float(c) for c in r))

    def _observe(self, x, uact, aux):
        P = split_current(aux)[0][0]
        k = 3 if self.position else 0
        phi, theta = x[k], x[k + 1]
        rates = self._rhs(x, uact, aux)
        vel, omega = x[k + 3 : k + 6], x[k + 6 : k + 9]
        vdot, omegadot = rates[k + 3 : k + 6], rates[k + 6 : k + 9]
        r = jnp.asarray(self.imu_position)
        accel = vdot + jnp.cross(omega, vel) + jnp.cross(omegadot, r)
        accel = accel + jnp.cross(omega, jnp.cross(omega, r))
        g = P["g"]
        g_body = g * jnp.stack(
            [-jnp.sin(theta), jnp.cos(theta) * jnp.sin(phi), jnp.cos(theta) * jnp.cos(phi)]
        )
        return jnp.concatenate([super()._observe(x, uact, aux), accel - g_body])
