"""The zigzag manoeuvre (paper Table 5, Fig. 9; MODEL.md §8), recorded as an open-loop input.

The rudder is put to ±δ with the sign that turns the vehicle towards the next heading
target, +ψ_sw first; when ψ passes the target the command flips and the target becomes
−ψ_sw, and so on (a 10°/10° zigzag by default). With the fins aft a positive rudder
turns ψ negative, so the first command is −δ. In the vertical plane the stern planes do
the same on pitch θ (a positive stern-plane angle pitches the nose down). The loop is
closed on the *nominal* 6-DOF vehicle, noise-free, the command decided at each sample
from the state at that sample and held over the sample period; the recorded command is
then used as an open-loop input, like any other profile.

For the 1-DOF sway model, which has no heading, the horizontal zigzag is generated on the
6-DOF model of the same vehicle and its common rudder angle becomes δr.
"""

from __future__ import annotations

import math

import numpy as np

from auv_excite.core.jaxtools import jax, jnp
from auv_excite.models import Model, build_model
from auv_excite.models.simulation import rk4_step
from auv_excite.signals._common import SignalError, _check_fin_angle, _time_grid

__all__ = ["zigzag"]

_PLANES = ("horizontal", "vertical", "both")


def _zigzag_loop(plant: Model, dt: float, n: int, horizontal: bool, vertical: bool):
    """Jitted closed loop: (delta, switch, pitch_delta, pitch_switch) -> commands [n, 2]."""
    key = ("zigzag", dt, n, horizontal, vertical)
    if key in plant._cache:
        return plant._cache[key]
    i_psi, i_theta = plant.state_names.index("psi"), plant.state_names.index("theta")
    x0 = jnp.asarray(plant.x0)

    def flip(angle, target):
        # The target flips sign once the angle has passed it.
        passed = jnp.where(target > 0, angle >= target, angle <= target)
        return jnp.where(passed, -target, target)

    def run(delta, switch, pitch_delta, pitch_switch):
        aux = plant.prepare(jnp.asarray(plant.theta_nominal))

        def step(carry, _):
            x, psi_target, theta_target = carry
            psi_target = flip(x[i_psi], psi_target) if horizontal else psi_target
            theta_target = flip(x[i_theta], theta_target) if vertical else theta_target
            # Aft fins: a positive angle turns psi (pitches theta) negative, hence the minus.
            rudder = -delta * jnp.sign(psi_target) if horizontal else 0.0 * delta
            sterns = -pitch_delta * jnp.sign(theta_target) if vertical else 0.0 * delta
            u = jnp.stack([rudder, rudder, sterns, sterns])
            xn = rk4_step(lambda s, v: plant.rhs(s, v, aux), x, u, dt)
            return (xn, psi_target, theta_target), jnp.stack([rudder, sterns])

        carry = (x0, switch + 0.0 * delta, pitch_switch + 0.0 * delta)
        (x_end, _, _), commands = jax.lax.scan(step, carry, None, length=n)
        return commands, jnp.all(jnp.isfinite(x_end))

    plant._cache[key] = jax.jit(run)
    return plant._cache[key]


_PLANTS: dict = {}


def _plant_for(vehicle) -> Model:
    """The nominal 6-DOF plant of ``vehicle``, built once (its compiled loops are kept)."""
    key = id(vehicle)
    if key not in _PLANTS or _PLANTS[key].vehicle is not vehicle:
        _PLANTS[key] = build_model("6dof", vehicle)
    return _PLANTS[key]


def zigzag(
    model: Model,
    t,
    *,
    delta: float = math.radians(10.0),
    switch: float = math.radians(10.0),
    plane: str | None = None,
    pitch_delta: float | None = None,
    pitch_switch: float | None = None,
) -> np.ndarray:
    """Zigzag input for ``model``'s channels on the time grid ``t``.

    Parameters
    ----------
    model : Model
        A sway or 6-DOF model; the loop is closed on the 6-DOF model of its vehicle.
    t : array_like [N]
        Uniform time grid from 0 [s].
    delta : float
        Rudder amplitude [rad] (default 10°), within the actuator limit.
    switch : float
        Heading switch angle ψ_sw [rad] (default 10°), > 0.
    plane : {"horizontal", "vertical", "both"}, optional
        Which loops run; default "horizontal" for sway and "both" for 6-DOF.
    pitch_delta, pitch_switch : float, optional
        Stern-plane amplitude and pitch switch angle [rad]; default ``delta``, ``switch``.

    Returns
    -------
    ndarray [N, m]
        The recorded commands of ``model.input_names`` [rad; thrust held at trim].
    """
    t, dt = _time_grid(t)
    plane = plane or ("horizontal" if model.kind == "sway" else "both")
    if plane not in _PLANES:
        raise SignalError(f"plane: expected one of {_PLANES}, got {plane!r}")
    if model.kind == "sway" and plane != "horizontal":
        raise SignalError("plane: the sway model has only the horizontal zigzag")
    pitch_delta = delta if pitch_delta is None else pitch_delta
    pitch_switch = switch if pitch_switch is None else pitch_switch
    for name, value in (("delta", delta), ("pitch_delta", pitch_delta)):
        _check_fin_angle(model, value, name)
    for name, value in (("switch", switch), ("pitch_switch", pitch_switch)):
        if not (0 < value < math.pi / 2):
            raise SignalError(f"{name}: expected an angle in (0, pi/2) rad, got {value}")

    plant = _plant_for(model.vehicle)
    loop = _zigzag_loop(plant, dt, t.size, plane != "vertical", plane != "horizontal")
    cmd, finite = loop(delta, switch, pitch_delta, pitch_switch)
    if not bool(finite):
        raise SignalError("zigzag: the closed loop diverged on the nominal vehicle")
    commands = np.asarray(cmd)

    columns = {
        "delta_r": commands[:, 0],
        "delta_rT": commands[:, 0],
        "delta_rB": commands[:, 0],
        "delta_sR": commands[:, 1],
        "delta_sL": commands[:, 1],
    }
    u0 = model.u0
    return np.stack(
        [columns.get(c, np.full(t.size, u0[j])) for j, c in enumerate(model.input_names)],
        axis=1,
    )
