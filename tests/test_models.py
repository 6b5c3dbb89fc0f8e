"""Physics of the models: signs (MODEL.md errata), equilibria, energy, closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.core.errors import ModelError
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.models import build_model
from auv_excite.models.simulation import simulate
from auv_excite.models.sixdof import mass_matrices
from auv_excite.models.vehicle import HYDRODYNAMIC_DERIVATIVES, load_vehicle

DT = 0.05  # [s], MODEL.md §6-7
DAMPING = [n for n in HYDRODYNAMIC_DERIVATIVES if not n.endswith("dot")]


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("hydrolab300")


@pytest.fixture(scope="module")
def sixdof(vehicle):
    return build_model("6dof", vehicle)


@pytest.fixture(scope="module")
def sway(vehicle):
    return build_model("sway", vehicle)


def _idx(model, *names):
    return [model.state_names.index(n) for n in names]


def _jacobian_x(model, x, u=None):
    """A = ∂f/∂x at (x, u, θ_nominal)."""
    u = model.u0 if u is None else u
    jac = jax.jit(jax.jacfwd(model.dynamics))
    return np.asarray(jac(jnp.asarray(x, float), jnp.asarray(u), jnp.asarray(model.theta_nominal)))


def _xdot(model, x):
    """f(x, u0, θ_nominal), jitted (one compile instead of op-by-op dispatch)."""
    f = jax.jit(model.dynamics)
    return np.asarray(
        f(jnp.asarray(x, float), jnp.asarray(model.u0), jnp.asarray(model.theta_nominal))
    )


def _mass(model):
    P = model.full_parameters(jnp.asarray(model.theta_nominal))
    M_RB, M_A = mass_matrices(P)
    return np.asarray(M_RB + M_A)


def _nu(model, x):
    return np.asarray(x)[..., _idx(model, "u", "v", "w", "p", "q", "r")]


# --------------------------------------------------------------------------- the model API


def test_model_attributes(sway, sixdof):
    assert sway.state_names == ("v",) and sway.output_names == ("v", "vdot")
    assert sway.parameter_names == ("Yvdot", "Yv", "Yvv")
    np.testing.assert_allclose(sway.theta_nominal, [-189.9, -1936.0, -2067.0])
    assert sixdof.output_names == ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
    assert sixdof.n_parameters == 30 and sixdof.n_states == 9 and sixdof.n_inputs == 4
    np.testing.assert_allclose(sixdof.input_upper, np.deg2rad(10.0))
    np.testing.assert_allclose(sixdof.input_lower, -np.deg2rad(10.0))
    lo, hi = sixdof.prior_bounds()
    np.testing.assert_allclose(hi - lo, 0.5 * np.abs(sixdof.theta_nominal))


def test_position_states_are_optional(vehicle):
    m = build_model("6dof", vehicle, position=True)
    assert m.state_names[:3] == ("x", "y", "z") and m.n_states == 12
    u = np.zeros((200, 4))
    u[:, :2] = 0.1  # a turn
    a = simulate(m, u, DT)
    b = simulate(build_model("6dof", vehicle), u, DT)
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-12)  # position feeds back into nothing
    # Straight line at U for the first sample period (fins act through u² δ only from t=0).
    assert a.x[-1, 0] > 0.0 and abs(a.x[-1, 1]) > 0.0
    with pytest.raises(ModelError, match="only offered by the 6dof"):
        build_model("sway", vehicle, position=True)


def test_build_model_refuses_bad_requests(vehicle):
    with pytest.raises(ModelError, match="not known"):
        build_model("4dof", vehicle)
    with pytest.raises(ModelError, match="channels"):
        build_model("6dof", vehicle, channels=["delta_rT", "rudder"])
    with pytest.raises(ModelError, match="identified"):
        build_model("sway", vehicle, identified=["Yv", "Yw"])


def test_thrust_channel_neutral_is_trim(vehicle):
    m = build_model(
        "6dof", vehicle, channels=["delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop"]
    )
    U = vehicle.value("U")
    trim = -(vehicle.value("Xu") * U + vehicle.value("Xuu") * U * U)
    assert m.u0[-1] == pytest.approx(trim)
    assert m.input_upper[-1] - m.input_lower[-1] == pytest.approx(2 * vehicle.value("X_prop_band"))


# --------------------------------------------------------------------------- 6-DOF physics


def test_munk_moment_is_destabilising(vehicle):
    """Added-mass Coriolis pitch moment (Xudot − Zwdot) u w > 0 for w > 0 (Fossen 2011 §6.3).

    With r_G at the origin and no rotation, C_RB(ν)ν vanishes; with damping and restoring
    removed, the pitch row of (M_RB + M_A) ν̇ is the Munk moment alone. A positive w at
    positive u is a positive angle of attack; a positive (nose-up) moment increases it.
    """
    v0 = vehicle.replace(**{n: 0.0 for n in DAMPING}, zG=0.0)
    m = build_model("6dof", v0)
    x = np.array(m.x0)
    u_, w_ = 1.5, 0.2
    x[_idx(m, "u", "w")] = u_, w_
    xdot = _xdot(m, x)
    forces = _mass(m) @ _nu(m, xdot)
    munk = (vehicle.value("Xudot") - vehicle.value("Zwdot")) * u_ * w_
    assert munk > 0
    assert forces[4] == pytest.approx(munk, rel=1e-12)
    # The paper's printed sign (+(Zwdot - Xudot) u w) would give the opposite moment.
    assert np.sign(forces[4]) == np.sign(w_)


def test_munk_alone_makes_trim_unstable_in_pitch(vehicle):
    """Damping and fins off, no restoring moment: heave/pitch at trim has a growing mode."""
    m = build_model("6dof", vehicle.replace(**{n: 0.0 for n in DAMPING}, zG=0.0))
    assert m.trim_thrust == 0.0  # nothing to balance without surge damping
    idx = _idx(m, "w", "q", "theta")
    A = _jacobian_x(m, m.x0)[np.ix_(idx, idx)]
    eig = np.linalg.eigvals(A)
    # Closed form: λ² = U² (m − Xudot)(Xudot − Zwdot)/det(M_wq) for the (w, q) block.
    P = {n: vehicle.value(n) for n in ("m", "Xudot", "Zwdot", "Zqdot", "Mwdot", "Mqdot", "Iy")}
    detM = (P["m"] - P["Zwdot"]) * (P["Iy"] - P["Mqdot"]) - P["Zqdot"] * P["Mwdot"]
    lam2 = 1.5**2 * (P["m"] - P["Xudot"]) * (P["Xudot"] - P["Zwdot"]) / detM
    assert eig.real.max() == pytest.approx(np.sqrt(lam2), rel=1e-2)
    assert eig.real.max() > 0.5


def test_linearised_model_at_trim_is_stable(sixdof):
    """MODEL.md §7 check: every mode decays except the heading ψ (nothing depends on ψ)."""
    A = _jacobian_x(sixdof, sixdof.x0)
    psi = sixdof.state_names.index("psi")
    np.testing.assert_allclose(A[:, psi], 0.0, atol=1e-12)
    keep = [i for i in range(sixdof.n_states) if i != psi]
    eig = np.linalg.eigvals(A[np.ix_(keep, keep)])
    assert eig.real.max() < -1e-3


def test_trim_holds_for_60_s(sixdof):
    N = int(round(60.0 / DT))
    tr = simulate(sixdof, np.tile(sixdof.u0, (N, 1)), DT)
    np.testing.assert_allclose(tr.x, np.broadcast_to(sixdof.x0, tr.x.shape), rtol=0, atol=1e-12)
    assert tr.y[-1, 0] == pytest.approx(sixdof.vehicle.value("U"), abs=1e-12)


@pytest.mark.parametrize("axis", ["phi", "theta"])
def test_bottom_heavy_vehicle_rights_itself(sixdof, axis):
    """Released at 0.3 rad in roll or pitch with neutral input, the angle returns towards 0.

    Roll: restoring z_G W sin φ against Ix − Kpdot (overdamped, ~1 s). Pitch: the slow
    mode of the linearisation at trim (~60 s). With the paper's printed pitch sign it
    would diverge.
    """
    N = int(round(60.0 / DT))
    x0 = np.array(sixdof.x0)
    x0[_idx(sixdof, axis)] = 0.3
    tr = simulate(sixdof, np.tile(sixdof.u0, (N, 1)), DT, x0=x0)
    angle = tr.x[:, sixdof.state_names.index(axis)]
    assert np.all(np.abs(angle) <= 0.3 + 1e-9)
    if axis == "phi":
        assert abs(angle[int(10 / DT)]) < 1e-3
    else:
        assert 0 < angle[-1] < 0.5 * 0.3
        assert np.all(np.diff(angle[int(5 / DT) :]) < 0)  # monotone return after transients


def test_bottom_heavy_restoring_moment_sign(vehicle):
    """At rest, pitched nose-up, the restoring moment is nose-down (and likewise in roll)."""
    m = build_model("6dof", vehicle.replace(U=0.0))
    W, zG = vehicle.value("m") * vehicle.value("g"), vehicle.value("zG")
    for axis, row in (("phi", 3), ("theta", 4)):
        x = np.zeros(m.n_states)
        x[_idx(m, axis)] = 0.2
        moment = (_mass(m) @ _nu(m, _xdot(m, x)))[row]
        assert moment == pytest.approx(-zG * W * np.sin(0.2), rel=1e-12)


@pytest.fixture(scope="module")
def conservative(vehicle):
    """No damping, no restoring (z_G = 0, B = W), no thrust: a free rigid body in fluid."""
    v0 = vehicle.replace(**{n: 0.0 for n in DAMPING}, zG=0.0)
    assert v0.value("B") == pytest.approx(v0.value("m") * v0.value("g"))
    return build_model("6dof", v0)


def test_kinetic_energy_is_conserved(conservative):
    """T = ½ νᵀ (M_RB + M_A) ν is a constant of the motion; RK4 keeps it to O(dt⁴)."""
    m = conservative
    assert m.trim_thrust == 0.0
    x0 = np.zeros(m.n_states)
    x0[_idx(m, "u", "v", "w", "p", "q", "r")] = [1.2, 0.3, -0.2, 0.8, 0.15, -0.1]
    x0[_idx(m, "phi", "theta")] = 0.1, -0.05
    M = _mass(m)
    np.testing.assert_allclose(M, M.T, atol=0)  # symmetric M_A (axisymmetric vehicle)
    drifts = []
    for dt in (0.02, 0.01):
        N = int(round(20.0 / dt))
        nu = _nu(m, simulate(m, np.zeros((N, 4)), dt, x0=x0).x)
        T = 0.5 * np.einsum("ni,ij,nj->n", nu, M, nu)
        drifts.append(np.max(np.abs(T / T[0] - 1)))
        # the motion is not trivial: energy moves between the axes (p is a constant of
        # the motion of an axisymmetric body, Iy = Iz; the others are not)
        assert np.ptp(nu[:, 4]) > 0.1 and np.ptp(nu[:, 1]) > 0.1
    assert drifts[1] < 1e-8
    # Integration error, not a modelling term: halving dt cuts the drift by ≳ 2⁴ / 2.
    assert drifts[1] < drifts[0] / 8


def test_free_body_with_offset_centres_keeps_kirchhoffs_invariants(vehicle):
    """Centres of gravity and buoyancy off the origin (at one point, B = W: no restoring
    moment), no damping, no thrust: Kirchhoff's equations of a body in ideal fluid keep the
    energy T = ½ νᵀ M ν and, of the body-frame impulse (P, L) = M ν, |P|² and P·L. The
    energy cannot tell the order of a cross product in C_RB or C_A (each such term does no
    work whatever its sign); P·L can, and the offsets bring in the r_G terms of C_RB."""
    r = dict(xG=0.1, yG=-0.05, zG=0.03, xB=0.1, yB=-0.05, zB=0.03)
    m = build_model("6dof", vehicle.replace(**{n: 0.0 for n in DAMPING}, **r))
    assert m.trim_thrust == 0.0
    W, B = m.vehicle.value("m") * m.vehicle.value("g"), m.vehicle.value("B")
    assert B == pytest.approx(W, rel=1e-12)
    x0 = np.zeros(m.n_states)
    x0[_idx(m, "u", "v", "w", "p", "q", "r")] = [1.2, 0.3, -0.2, 0.8, 0.15, -0.1]
    x0[_idx(m, "phi", "theta")] = 0.1, -0.05
    M = _mass(m)
    nu = _nu(m, simulate(m, np.zeros((2000, 4)), 0.01, x0=x0).x)
    h = nu @ M.T
    P, L = h[:, :3], h[:, 3:]
    invariants = {
        "T": 0.5 * np.einsum("ni,ni->n", nu, h),
        "|P|²": np.einsum("ni,ni->n", P, P),
        "P·L": np.einsum("ni,ni->n", P, L),
    }
    for name, q in invariants.items():
        assert np.max(np.abs(q / q[0] - 1)) < 1e-7, name  # RK4 at 0.01 s: ~2e-9
    assert np.all(np.ptp(nu, axis=0) > 0.5)  # with the offsets every axis moves, roll too


def _rotation(phi, theta, psi):
    """Body-to-NED rotation from scipy (zyx: yaw, then pitch, then roll), independent of
    the model's own expressions."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix()


def test_position_rates_rotate_body_velocity_to_ned():
    from auv_excite.models.sixdof import position_rates

    rng = np.random.default_rng(4)
    for _ in range(20):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3) * (1.0, 1.0, 2.5)
        uvw = rng.normal(size=3)
        trig = (np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta))
        got = np.asarray(position_rates(trig, psi, tuple(uvw)), dtype=float)
        np.testing.assert_allclose(got, _rotation(phi, theta, psi) @ uvw, atol=1e-12)


def test_euler_rates_turn_the_body_at_its_angular_velocity():
    """Θ̇ = T(Θ) ω is right when moving the angles along it turns R(Θ) at the body rate:
    Rᵀ dR/dt = S(ω) (central differences of scipy's rotation, away from θ = ±90°)."""
    from auv_excite.models.sixdof import euler_rates

    def S(w):
        return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])

    rng = np.random.default_rng(5)
    eps = 1e-6
    for _ in range(20):
        ang = rng.uniform(-1.2, 1.2, 3) * (1.0, 1.0, 2.5)
        w = rng.normal(size=3)
        trig = (np.sin(ang[0]), np.cos(ang[0]), np.sin(ang[1]), np.cos(ang[1]))
        rate = np.asarray(euler_rates(trig, tuple(w)), dtype=float)
        dR = (_rotation(*(ang + eps * rate)) - _rotation(*(ang - eps * rate))) / (2 * eps)
        np.testing.assert_allclose(_rotation(*ang).T @ dR, S(w), atol=1e-7)


def test_damping_dissipates_energy(sixdof):
    """With damping on and no thrust or fins, kinetic energy decreases monotonically."""
    m = build_model("6dof", sixdof.vehicle.replace(zG=0.0))
    x0 = np.zeros(m.n_states)
    x0[_idx(m, "u", "v", "w", "p", "q", "r")] = [1.2, 0.3, -0.2, 0.8, 0.15, -0.1]
    u = np.tile(m.u0, (400, 1))
    nu = _nu(m, simulate(build_model("6dof", m.vehicle, channels=m.channels), u, DT, x0=x0).x)
    # ... with the trim thrust held on, surge settles at U instead: check v, w, p, q, r only
    T = 0.5 * np.einsum("ni,ij,nj->n", nu[:, 1:], _mass(m)[1:, 1:], nu[:, 1:])
    assert np.all(np.diff(T) <= 1e-12 * T[0])  # monotone, down to round-off (T → 1e-30)
    assert T[-1] < 1e-3 * T[0]


# --------------------------------------------------------------------------- sway


def _sway_steady_state(v, delta):
    """Root of Y_v v + Y_{v|v|} v|v| + 2 Y_uuδr U² δ = 0 (MODEL.md §6), closed form."""
    Yv, Yvv = v.value("Yv"), v.value("Yvv")
    G = 2.0 * v.value("Yuudr") * v.value("U") ** 2 * delta
    s = np.sign(G)
    # s Yvv v² + Yv v + G = 0 with sign(v) = s
    return (-Yv - np.sqrt(Yv**2 - 4.0 * s * Yvv * G)) / (2.0 * s * Yvv) if G else 0.0


@settings(max_examples=25, deadline=None)
@given(st.floats(-np.deg2rad(10.0), np.deg2rad(10.0)).filter(lambda d: abs(d) > 1e-4))
def test_sway_steady_state_matches_closed_form(sway, delta):
    tr = simulate(sway, np.full((200, 1), delta), DT)  # 10 s ≫ (m − Yvdot)/|Yv| ≈ 0.19 s
    v_ss = _sway_steady_state(sway.vehicle, delta)
    assert tr.y[-1, 0] == pytest.approx(v_ss, rel=1e-10)
    assert abs(tr.y[-1, 1]) < 1e-10 * abs(v_ss)  # v̇ → 0


def test_sway_10deg_gives_the_papers_magnitude(sway):
    # MODEL.md §6: Yuudr chosen so that a 10° step gives v ≈ 0.025 m/s (paper Fig. 5).
    v_ss = _sway_steady_state(sway.vehicle, np.deg2rad(10.0))
    assert v_ss == pytest.approx(0.025, rel=0.1)


def test_sway_vdot_output_is_the_rhs(sway):
    """v̇ at t_i uses the input held from t_i (issue 2 profile semantics)."""
    u = np.zeros((40, 1))
    u[10:] = np.deg2rad(5.0)
    tr = simulate(sway, u, DT)
    mass = sway.vehicle.value("m") - sway.vehicle.value("Yvdot")
    assert tr.y[10, 0] == 0.0
    expected = 2 * 62.5 * 1.5**2 * np.deg2rad(5.0) / mass
    assert tr.y[10, 1] == pytest.approx(expected, rel=1e-12)
