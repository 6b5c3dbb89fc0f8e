"""The shipped sway designs, checked from outside the package's own simulator.

The envelope claim (|v̇| ≤ 0.05 m/s² under the ±25 % prior) is checked with the vehicle's
sway equation (MODEL.md §6),

    (m − Y_v̇) v̇ = Y_v v + Y_{v|v|} v|v| + 2 Y_{uuδr} U² δr,

integrated by scipy's adaptive Runge–Kutta (rtol 1e-10) over each hold of the profile's
zero-order-held input, for 1000 draws of (Y_v̇, Y_v, Y_{v|v|}) from the ±25 % box at once;
v̇ at each sample from the equation with the input held from that sample; white noise at SNR
30 (σ = RMS of the run's own noise-free v̇ / 30, MODEL.md §8) on v̇; the envelope
|v̇| ≤ 0.05 m/s² must hold at every sample of the measured v̇. Only the profile JSON and the
vehicle file's constants are read (the profile found through
:func:`auv_excite.signals.designs.shipped_design`); nothing of the package's models or
integrators is used.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auv_excite.models.vehicle import load_vehicle
from auv_excite.signals.designs import shipped_design

BOUND = 0.05  # [m/s²] the paper's sway-acceleration envelope
DRAWS = 1000


def _sway_outside(u: np.ndarray, dt: float, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v [B, N] and v̇ [B, N] at the sample times of the held input u [N] [rad]."""
    veh = load_vehicle("hydrolab300")
    mass = veh.value("m") - theta[:, 0]  # [kg]
    yv, yvv = theta[:, 1], theta[:, 2]  # [kg/s], [kg/m]
    gain = 2.0 * veh.value("Yuudr") * veh.value("U") ** 2  # [N/rad], both rudders

    def vdot(v, d, col=False):
        k = (slice(None), None) if col else slice(None)
        return (yv[k] * v + yvv[k] * v * np.abs(v) + gain * d) / mass[k]

    n = u.size
    switches = np.flatnonzero(np.diff(u)) + 1
    edges = np.concatenate([[0], switches, [n]])
    v = np.zeros((theta.shape[0], n))
    state = np.zeros(theta.shape[0])
    for a, b in zip(edges[:-1], edges[1:]):
        d = u[a]
        t_eval = dt * np.arange(a, b + 1)
        sol = solve_ivp(
            lambda _t, x, d=d: vdot(x, d), (t_eval[0], t_eval[-1]), state,
            t_eval=t_eval, rtol=1e-10, atol=1e-13,
        )  # fmt: skip
        assert sol.success, sol.message
        v[:, a:b] = sol.y[:, :-1]
        state = sol.y[:, -1]
    return v, vdot(v, u[None, :], col=True)


def _profile(name: str) -> tuple[np.ndarray, float, dict]:
    doc = json.loads(shipped_design(f"sway-{name}").read_text())
    u = np.asarray(doc["u"], dtype=float)[:, 0]
    return u, float(doc["sample_period"]), doc["design"]


@pytest.fixture(scope="module")
def draws():
    veh = load_vehicle("hydrolab300")
    nominal = veh.values(["Yvdot", "Yv", "Yvv"])
    lo, hi = np.sort(np.stack([0.75 * nominal, 1.25 * nominal]), axis=0)
    return lo + np.random.default_rng(2017).random((DRAWS, 3)) * (hi - lo)


def _kept_measured(name: str, theta: np.ndarray, seed: int) -> float:
    u, dt, _ = _profile(name)
    _, a = _sway_outside(u, dt, theta)
    sigma = np.sqrt(np.mean(a**2, axis=1, keepdims=True)) / 30.0
    z = a + sigma * np.random.default_rng(seed).standard_normal(a.shape)
    return float(np.mean(np.max(np.abs(z), axis=1) <= BOUND))


def test_outside_simulator_agrees_with_the_package_at_nominal():
    # The check below is only as good as its simulator: at nominal it must reproduce the
    # package's RK4 outputs to within RK4's own discretisation error (h = 0.05 s, τ ≈ 0.19 s).
    from auv_excite.models import build_model
    from auv_excite.models.simulation import simulate

    u, dt, _ = _profile("robust")
    theta = load_vehicle("hydrolab300").values(["Yvdot", "Yv", "Yvv"])[None, :]
    v, a = _sway_outside(u, dt, theta)
    y = simulate(build_model("sway"), u[:, None], dt).y
    assert np.max(np.abs(y[:, 0] - v[0])) <= 1e-3 * np.max(np.abs(v))
    assert np.max(np.abs(y[:, 1] - a[0])) <= 1e-3 * np.max(np.abs(a))


@pytest.mark.parametrize("seed", [0, 1])
def test_robust_design_keeps_the_measured_envelope_on_99_percent_of_the_prior(draws, seed):
    assert _kept_measured("robust", draws, seed) >= 0.99
    assert _kept_measured("minimax", draws, seed) >= 0.99


@pytest.mark.parametrize("seed", [0, 1])
def test_optimal_design_breaks_the_measured_envelope_on_more_than_10_percent(draws, seed):
    assert _kept_measured("optimal", draws, seed) <= 0.90


def test_optimal_design_keeps_the_measured_envelope_at_nominal():
    theta = load_vehicle("hydrolab300").values(["Yvdot", "Yv", "Yvv"])
    assert _kept_measured("optimal", np.repeat(theta[None, :], 200, axis=0), 3) == 1.0
