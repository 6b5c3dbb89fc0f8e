"""A constant ocean current: the relative-velocity dynamics and the current as a nuisance.

Still water is the current-free function number for number; a vehicle in a current moves
through the water as it would in still water (the frame check of Fossen 2011, §10.3); the
exact sensitivities to the current agree with central differences; the current is
identifiable on the shipped sway design (finite CRLB) and refused where no output measures
velocity over ground or where a DVL offset cannot be told from it; and a small Monte Carlo
with sensor offsets, an unknown start and a 0.3 m/s current, estimated, has honest intervals.
"""

import argparse
import re
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from auv_excite.cli.common import current_from_args, nuisances_from_args
from auv_excite.core.errors import AuvExciteError, ModelError
from auv_excite.identification.estimation import estimate
from auv_excite.identification.evaluation import MonteCarloConfig, format_result, monte_carlo
from auv_excite.models import build_model
from auv_excite.models.current import current_components
from auv_excite.models.nuisances import NuisanceError, Nuisances
from auv_excite.models.sensitivity import initial_state_sensitivities
from auv_excite.models.simulation import make_stepper, simulate
from auv_excite.models.sixdof import body_current
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile

SIGMA = np.array([1e-3, 3e-3])  # [m/s, m/s²]: about SNR 30 on the shipped sway design
CURRENT = 0.3  # [m/s] across the heading
SEA = {"sensor_bias": {"v": -0.002, "vdot": 0.004}, "initial_state": {"v": 0.15}}
FIT = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"}, current="estimate")


@pytest.fixture(scope="module")
def sway():
    profile = load_profile(robust_design("sway"))
    return profile.build_model(), np.asarray(profile.u), profile.sample_period


def _fins(n):
    t = np.arange(n) * 0.05
    return np.column_stack([0.1 * np.sin(0.7 * t + k) for k in range(4)])


def test_still_water_is_the_current_free_function_number_for_number(sway, sixdof):
    model, u, dt = sway
    a = simulate(model, u, dt)
    b = simulate(model, u, dt, current=[0.0])
    np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-12)
    u6 = _fins(300)
    a6 = simulate(sixdof, u6, 0.05)
    b6 = simulate(sixdof, u6, 0.05, current=[0.0, 0.0, 0.0])
    np.testing.assert_allclose(b6.y, a6.y, rtol=0, atol=1e-12)
    _, S0 = initial_state_sensitivities(model, u, dt, states=["v"])
    _, S1 = initial_state_sensitivities(model, u, dt, states=["v"], current=np.zeros(1))
    np.testing.assert_allclose(S1, S0, rtol=0, atol=1e-12 * np.abs(S0).max())
    z = a.y + np.random.default_rng(0).normal(0.0, SIGMA, a.y.shape)
    plain = estimate(model, u, z, dt, sigma=SIGMA, nuisances=Nuisances(initial={"v": 0.0}))
    known = estimate(model, u, z, dt, sigma=SIGMA,
                     nuisances=Nuisances(initial={"v": 0.0}, current={"v": 0.0}))  # fmt: skip
    np.testing.assert_allclose(known.theta, plain.theta, rtol=1e-12)
    np.testing.assert_allclose(known.crlb_std, plain.crlb_std, rtol=1e-12)


def test_in_a_current_the_vehicle_moves_through_the_water_as_in_still_water(sixdof):
    # Galilean invariance: from ν(0) = trim + ν_c, the velocity relative to the water,
    # ν − R(Θ)ᵀ V_c, and the attitude follow the still-water trajectory from trim (to the
    # RK4 error of integrating ν rather than ν_r, ~1e-7 here, against a 0.3 m/s current).
    ned = np.array([0.25, -0.2, 0.05])
    u6 = _fins(300)
    still = simulate(sixdof, u6, 0.05)
    x0 = sixdof.x0.copy()
    trig0 = (0.0, 1.0, 0.0, 1.0)
    x0[3:6] += np.array([float(c) for c in body_current(trig0, 0.0, tuple(ned))])
    moving = simulate(sixdof, u6, 0.05, x0=x0, current=ned)
    phi, th, psi = moving.x[:, 0], moving.x[:, 1], moving.x[:, 2]
    trig = (np.sin(phi), np.cos(phi), np.sin(th), np.cos(th))
    vc = np.column_stack(body_current(trig, psi, tuple(ned)))
    np.testing.assert_allclose(moving.x[:, :3], still.x[:, :3], atol=1e-6)
    np.testing.assert_allclose(moving.x[:, 3:6] - vc, still.x[:, 3:6], atol=1e-6)
    np.testing.assert_allclose(moving.x[:, 6:], still.x[:, 6:], atol=1e-6)
    assert np.abs(moving.y[:, 1] - still.y[:, 1]).max() > 0.1  # the DVL sees the current


def test_the_sway_model_drifts_with_the_current_and_the_stepper_agrees(sway):
    model, u, dt = sway
    still = simulate(model, u, dt)
    moving = simulate(model, u, dt, x0=[CURRENT], current=[CURRENT])
    np.testing.assert_allclose(moving.y[:, 0] - CURRENT, still.y[:, 0], atol=1e-12)
    np.testing.assert_allclose(moving.y[:, 1], still.y[:, 1], atol=1e-12)
    # NED: the sway model (heading north) sees the east component
    east = simulate(model, u, dt, x0=[CURRENT], current=[0.4, CURRENT, 0.0])
    np.testing.assert_array_equal(east.y, moving.y)
    step = make_stepper(model, dt, current=[CURRENT])
    x = np.array([CURRENT])
    for k in range(50):
        x, y = step(x, u[k])
        np.testing.assert_allclose(y, moving.y[k], atol=1e-12)


def test_current_sensitivities_agree_with_central_differences(sway, sixdof):
    model, u, dt = sway
    u = u[:400]
    c, h = np.array([CURRENT]), 1e-6
    y, S = initial_state_sensitivities(model, u, dt, x0=[0.1], states=["v"], current=c,
                                       current_estimated=["v"])  # fmt: skip
    np.testing.assert_allclose(y, simulate(model, u, dt, x0=[0.1], current=c).y, atol=1e-14)
    fd = (simulate(model, u, dt, x0=[0.1], current=c + h).y
          - simulate(model, u, dt, x0=[0.1], current=c - h).y) / (2 * h)  # fmt: skip
    np.testing.assert_allclose(S[..., 4], fd, rtol=1e-6, atol=1e-8)
    u6, ned = _fins(300), np.array([0.2, 0.3, 0.02])
    few = build_model("6dof", identified=["Yv", "Nr"])  # few columns: a quick compile
    _, S6 = initial_state_sensitivities(few, u6, 0.05, current=ned,
                                        current_estimated=["N", "E", "D"])  # fmt: skip
    p = few.n_parameters
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        fd = (simulate(sixdof, u6, 0.05, current=ned + e).y
              - simulate(sixdof, u6, 0.05, current=ned - e).y) / (2 * h)  # fmt: skip
        np.testing.assert_allclose(S6[..., p + j], fd, rtol=1e-5, atol=1e-8)


def _sway_data(model, u, dt, seed):
    y = simulate(model, u, dt, x0=[0.15], current=[CURRENT]).y
    b = np.array([SEA["sensor_bias"][o] for o in model.output_names])
    return y + b + np.random.default_rng(seed).normal(0.0, SIGMA, y.shape)


@pytest.mark.parametrize(
    "nuisances, names",
    [
        (Nuisances(current="estimate", initial={"v": 0.15}, bias={"v": -0.002, "vdot": 0.004}),
         ["current_v"]),
        (FIT, ["x0_v", "current_v", "bias_vdot"]),
    ],
)  # fmt: skip
def test_the_current_is_identifiable_on_the_shipped_sway_design(sway, nuisances, names):
    model, u, dt = sway
    r = estimate(model, u, _sway_data(model, u, dt, 4), dt, sigma=SIGMA, nuisances=nuisances)
    assert r.converged and list(r.nuisance_names) == names
    assert np.all(np.isfinite(r.nuisance_crlb_std)) and np.all(r.nuisance_crlb_std > 0)
    assert np.all(np.isfinite(r.crlb_std))
    k = names.index("current_v")
    # with v(0) estimated too the DVL offset joins the current (one unknown, see below)
    truth = CURRENT + (SEA["sensor_bias"]["v"] if len(names) > 1 else 0.0)
    assert abs(r.nuisances[k] - truth) < 4 * r.nuisance_crlb_std[k]
    assert np.all(np.abs(r.theta - model.theta_nominal) < 4 * r.crlb_std)
    doc = {d["name"]: d for d in r.to_dict()["nuisances"]}
    assert doc["current_v"]["crlb_std"] == pytest.approx(r.nuisance_crlb_std[k])


def test_a_current_no_output_can_see_is_refused(sway, sixdof):
    model, u, dt = sway
    z = _sway_data(model, u, dt, 5)
    with pytest.raises(NuisanceError, match=r"\['v'\]: not identifiable from outputs \['vdot'\]"):
        Nuisances(current="estimate").check(model, outputs=("vdot",))
    with pytest.raises(NuisanceError, match="none of which measures velocity over ground"):
        Nuisances(current={"N": "estimate"}).check(sixdof, outputs=("p", "q", "r", "phi"))
    # v(0), the DVL offset and the current all estimated: the sway data see only their sum
    both = Nuisances(bias={"v": "estimate"}, initial={"v": "estimate"}, current="estimate")
    with pytest.raises(NuisanceError, match=r"'current_v'.*cannot be identified"):
        estimate(model, u, z, dt, sigma=SIGMA, nuisances=both)
    with pytest.raises(NuisanceError, match=r"current \['N'\].*components are \['v'\]"):
        Nuisances(current={"N": "estimate"}).check(model)
    with pytest.raises(NuisanceError, match="expected a finite number"):
        Nuisances(current={"v": "fast"})


def test_the_command_line_current_is_ned_with_degrees_only_at_the_edge(sway):
    model = sway[0]
    ns = argparse.Namespace
    assert current_from_args(ns(current=None)) is None
    np.testing.assert_allclose(current_from_args(ns(current="0.3@45deg")),
                               [0.3 / np.sqrt(2), 0.3 / np.sqrt(2), 0.0])  # fmt: skip
    assert current_from_args(ns(current="0.3")) == (0.0, 0.3, 0.0)
    assert current_components(model, current_from_args(ns(current="0.3@90"))) == pytest.approx(
        [0.3]
    )
    for bad in ("0.3@north", "1,2", "nan,0,0"):
        with pytest.raises(AuvExciteError, match="--current"):
            current_from_args(ns(current=bad))
    with pytest.raises(ModelError, match="expected 1 finite number"):
        current_components(model, [0.1, 0.2])
    n = nuisances_from_args(ns(bias=None, initial=["v"], current_estimate=["all"]))
    assert n.names(model) == ("x0_v", "current_v")
    assert n.arguments() == ["--initial", "v", "--current-estimate", "all"]


def test_monte_carlo_with_a_current_estimated_has_honest_intervals():
    # 120 runs of the shipped sway design with DVL and IMU offsets, v(0) = 0.15 m/s and a
    # 0.3 m/s current: std/CRLB within ±25 % and 95 % coverage within 3 binomial standard
    # errors (studies/sway_nuisances.py gives the 500-run campaign); the plain fit on the
    # same data misses the truth by many times its bound.
    runs = 100
    config = MonteCarloConfig(runs=runs, seed=11, current=(CURRENT,), nuisances=FIT, **SEA)
    plain = MonteCarloConfig(runs=10, seed=11, current=(CURRENT,), **SEA)
    with ThreadPoolExecutor(1) as ex:
        fit = monte_carlo(str(robust_design("sway")), config, executor=ex, progress=False)
        bad = monte_carlo(str(robust_design("sway")), plain, executor=ex, progress=False)
    assert fit.converged == runs
    band = 3 * np.sqrt(0.95 * 0.05 / runs)
    for p in fit.parameters:
        assert abs(p.std_over_crlb - 1) <= 0.25, (p.name, p.std_over_crlb)
        assert abs(p.coverage_95 - 0.95) <= band, (p.name, p.coverage_95)
    assert all(abs(p.error_mean) > 100 * p.crlb_std for p in bad.parameters)
    # the nuisances are summarised against the sea's values, and every run records them
    assert [(p.name, p.nominal) for p in fit.nuisances] == [
        ("x0_v", 0.15), ("current_v", CURRENT), ("bias_vdot", 0.004)]  # fmt: skip
    for p in fit.nuisances:
        assert abs(p.std_over_crlb - 1) <= 0.25, (p.name, p.std_over_crlb)
    # the DVL offset, not estimated, is one unknown with the current and the start in sway:
    # both come out shifted by it, within 3 standard errors, while the IMU offset is honest
    dvl = SEA["sensor_bias"]["v"]
    for p in fit.nuisances[:2]:
        assert abs(p.error_mean - dvl) <= 3 * p.error_std / np.sqrt(runs), (p.name, p)
    assert abs(fit.nuisances[2].coverage_95 - 0.95) <= band, fit.nuisances[2]
    doc = fit.to_dict(include_runs=True)
    assert [n["name"] for n in doc["nuisances"]] == ["x0_v", "current_v", "bias_vdot"]
    rec = doc["run_records"][0]
    assert rec["nuisance_names"] == ["x0_v", "current_v", "bias_vdot"]
    assert len(rec["nuisance_hat"]) == len(rec["nuisance_crlb_std_true"]) == 3
    assert "nuisances" not in bad.to_dict() and bad.records[0].nuisance_names is None


def test_the_sea_does_not_make_the_sensors_noisier():
    """A 0.3 m/s current adds 0.3 m/s to what the DVL measures, and so to the RMS of v, but
    the Monte Carlo's σ (SNR 30) stays the calm trial's, as the sim node sets it: the bound
    at the truth it records, and the one ``analyse`` gives, is that of the sea's
    sensitivities with the calm σ."""
    from auv_excite.design.information import analyse
    from auv_excite.identification.evaluation import _crlb_at
    from auv_excite.middleware.nodes.sim import noise_sigma_for_profile
    from auv_excite.models.nuisances import nuisance_sensitivities

    prof = load_profile(robust_design("sway"))
    m = prof.build_model()
    config = MonteCarloConfig(runs=1, seed=2, current=(CURRENT,), nuisances=FIT, **SEA)
    with ThreadPoolExecutor(1) as ex:
        rec = monte_carlo(str(robust_design("sway")), config, executor=ex,
                          progress=False).records[0]  # fmt: skip
    calm = noise_sigma_for_profile(m, prof.u, prof.sample_period, m.theta_nominal, 30.0)
    sigma = np.array([calm[n] for n in m.output_names])
    y, S = nuisance_sensitivities(m, prof.u, prof.sample_period, m.theta_nominal,
                                  np.array([0.15]), FIT, current=(CURRENT,))  # fmt: skip
    assert np.sqrt(np.mean(y[:, 0] ** 2)) / 30 > 5 * sigma[0]  # the current's RMS: not σ
    bound = _crlb_at(m, S, sigma)
    np.testing.assert_allclose(rec.crlb_std_true, bound[:3], rtol=1e-9)
    np.testing.assert_allclose(rec.nuisance_crlb_std_true, bound[3:], rtol=1e-9)
    # ... and the bound `crlb --current` prints is the same one
    a = analyse(m, prof.u, prof.sample_period, nuisances=FIT, x0=[0.15], current=(CURRENT,))
    np.testing.assert_allclose(a.sigma, sigma, rtol=1e-12)
    np.testing.assert_allclose(a.crlb_std, bound[:3], rtol=1e-7)


def test_the_sim_node_and_the_trial_launcher_take_a_current():
    from auv_excite.cli.common import ArgumentParser
    from auv_excite.cli.middleware import _sim_config, add_node_arguments
    from auv_excite.middleware.nodes.sim import SimConfig
    from auv_excite.middleware.trial import TrialSpec

    parser = ArgumentParser(prog="auv-excite node")
    add_node_arguments(parser)
    config = _sim_config(parser.parse_args(["sim", "--current", "0.3@90deg"]))
    np.testing.assert_allclose(config.current, (0.0, 0.3, 0.0), atol=1e-15)
    assert _sim_config(parser.parse_args(["sim"])).current is None
    assert SimConfig(model="6dof", current=[0.1, 0.2, 0.0]).current == (0.1, 0.2, 0.0)
    with pytest.raises(AuvExciteError, match=r"current must be 1 finite number\(s\) \['v'\]"):
        SimConfig(current=(0.1, 0.2))
    with pytest.raises(AuvExciteError, match="trial current: expected NED"):
        TrialSpec(profile="p.json", current=(float("nan"),))


def test_a_multi_rate_fit_estimates_the_current_and_a_map_asks_for_it(sway):
    from ingest_trials import SWAY_MAP

    from auv_excite.identification.multirate import MultiRateData, estimate_multirate
    from auv_excite.ingest.mapping import MappingError, loads_map

    model, u, dt = sway
    u = u[:600]
    y = simulate(model, u, dt, x0=[CURRENT], current=[CURRENT], substeps=5).y
    rng = np.random.default_rng(8)
    t = dt * np.arange(u.shape[0])
    zv = y[::4, 0] + rng.normal(0.0, SIGMA[0], t[::4].size)  # a DVL at 5 Hz, an IMU at 20
    za = y[:, 1] + rng.normal(0.0, SIGMA[1], t.size)
    data = MultiRateData(("delta_r",), (t,), (u[:, 0],), ("v", "vdot"), (t[::4], t), (zv, za))
    r = estimate_multirate(model, data, sigma=SIGMA, x0=[CURRENT], current={"v": "estimate"})
    assert r.converged and r.nuisance_names == ("current_v",)
    assert abs(r.nuisances[0] - CURRENT) < 4 * r.nuisance_crlb_std[0]
    assert np.all(np.abs(r.theta - model.theta_nominal) < 4 * r.crlb_std)
    imu = MultiRateData(("delta_r",), (t,), (u[:, 0],), ("vdot",), (t,), (za,))
    with pytest.raises(NuisanceError, match="none of which measures velocity over ground"):
        estimate_multirate(model, imu, sigma=SIGMA[1:], current={"v": "estimate"})
    assert loads_map(SWAY_MAP + "\n[current]\nestimate = true\n").current == {"v": "estimate"}
    assert loads_map(SWAY_MAP + "\n[current]\nv = 0.2\n").current == {"v": 0.2}
    assert loads_map(SWAY_MAP).current is None
    no_dvl = (
        SWAY_MAP[: SWAY_MAP.index("[outputs.v]")] + SWAY_MAP[SWAY_MAP.index("[outputs.vdot]") :]
    )
    for text, message in (
        (no_dvl + "\n[current]\nestimate = true\n", "none measures velocity over ground"),
        (SWAY_MAP + "\n[current]\nN = 0.1\n", "unknown key(s) ['N']"),
        (SWAY_MAP + '\n[current]\nv = "fast"\n', 'v must be "estimate" or a finite number'),
    ):
        with pytest.raises(MappingError, match=re.escape(message)):
            loads_map(text)


@pytest.mark.parametrize("kind", ["sway", "6dof"])
def test_process_noise_in_a_current_is_the_current_s_motion_plus_the_forces(kind):
    """With zero disturbance forces, the forced simulation and the forced stepper in a
    current are the plain ones in that current (the forces act on the body whatever water it
    moves in); with forces, the trajectory differs from still water's forced one."""
    from auv_excite.models.process_noise import (
        force_sequence,
        force_shape,
        make_forced_stepper,
        simulate_forced,
    )

    profile = load_profile(robust_design(kind))
    model = build_model(kind, channels=tuple(profile.channels))
    u = np.asarray(profile.u)[:200]
    dt = profile.sample_period
    c = (0.2, 0.2, 0.0) if kind == "6dof" else (0.3,)
    w0 = np.zeros((u.shape[0], force_shape(model).size))
    plain = simulate(model, u, dt, current=c).y
    forced = simulate_forced(model, u, dt, w0, current=c).y
    assert np.allclose(forced, plain, rtol=1e-12, atol=1e-12)
    x1, y1 = make_forced_stepper(model, dt, current=c)(model.x0, u[0], w0[0], model.theta_nominal)
    x1_plain, y1_plain = make_stepper(model, dt, current=c)(model.x0, u[0], model.theta_nominal)
    assert np.allclose(x1, x1_plain, rtol=1e-12, atol=1e-15)
    assert np.allclose(y1, y1_plain, rtol=1e-12, atol=1e-15)
    w = force_sequence(model, u.shape[0], dt, 5.0, 2.0, rng=1)
    in_current = simulate_forced(model, u, dt, w, current=c).y
    assert not np.allclose(in_current, simulate_forced(model, u, dt, w).y)
    assert not np.allclose(in_current, plain)


# ------------------------------------------------------------------ a slowly varying current


def test_a_drifting_current_has_the_spectrum_asked_for_and_is_seeded():
    from auv_excite.models.current import CurrentDrift

    d = CurrentDrift(std=0.05, time_constant=2.0)
    dt, n = 0.05, 100_000
    c = d.series((0.1, 0.3, 0.02), n, dt, rng=3)
    assert np.array_equal(c, d.series((0.1, 0.3, 0.02), n, dt, rng=3))
    proc = d.process((0.1, 0.3, 0.02), dt, rng=3)
    assert np.array_equal(np.array([proc.next() for _ in range(5)]), c[:5])
    dev = c[:, :2] - [0.1, 0.3]
    # stationary std within 5 % (about 1250 correlation times), lag-1 correlation exp(-dt/τ)
    np.testing.assert_allclose(dev.std(axis=0), 0.05, rtol=0.05)
    lag = [np.corrcoef(dev[:-1, j], dev[1:, j])[0, 1] for j in range(2)]
    np.testing.assert_allclose(lag, np.exp(-dt / 2.0), atol=2e-3)
    assert np.all(c[:, 2] == 0.02)  # the vertical component keeps its mean
    assert np.all(CurrentDrift(0.0).series((0.0, 0.3, 0.0), 10, dt, rng=1) == [0.0, 0.3, 0.0])
    for bad, message in (
        ({"std": -0.1}, "std: expected a finite number"),
        ({"time_constant": 0.0}, "time_constant: expected a finite number"),
    ):
        with pytest.raises(ModelError, match=message):
            CurrentDrift(**bad)


def test_a_step_in_a_given_current_is_the_step_of_a_stepper_made_in_it():
    # the per-step current of a drifting sea: held over the step, the constant-current step
    m = build_model("sway")
    prof = load_profile(robust_design("sway"))
    u = np.asarray(prof.u[:200])
    ref = simulate(m, u, prof.sample_period, current=(0.0, 0.25, 0.0)).y
    step = make_stepper(m, prof.sample_period, current=(0.0, 0.0, 0.0))
    x, ys = m.x0, []
    for uk in u:
        x, y = step(x, uk, current=(0.25,))
        ys.append(y)
    np.testing.assert_allclose(np.array(ys), ref, rtol=1e-12, atol=1e-15)


def test_a_constant_current_fit_in_a_drifting_current_is_not_honest():
    """A 1 cm/s wander (τ 60 s) of the 0.3 m/s current, which the DVL sees directly, breaks
    a fit that estimates the current as a constant: its intervals hold the truth in well
    under 95 % of the runs; with the drift's std at 0 the campaign is the constant one,
    record for record."""
    from auv_excite.models.current import CurrentDrift

    fit = Nuisances(initial={"v": "estimate"}, current="estimate")
    runs = {}
    for std, n in ((None, 20), (0.0, 4), (0.01, 20)):
        drift = None if std is None else CurrentDrift(std, 60.0)
        config = MonteCarloConfig(runs=n, seed=4, current=(CURRENT,), nuisances=fit,
                                  initial_state={"v": 0.1}, current_drift=drift)  # fmt: skip
        with ThreadPoolExecutor(1) as ex:
            runs[std] = monte_carlo(str(robust_design("sway")), config, executor=ex,
                                    progress=False)  # fmt: skip
    assert runs[None].records[:4] == runs[0.0].records
    drifting = runs[0.01]
    doc = drifting.to_dict()  # the campaign says the current drifted
    assert doc["current"] == [CURRENT] and doc["current_drift"] == {
        "std": 0.01,
        "time_constant": 60.0,
    }
    assert "drifting with std 0.01 m/s, tau 60 s" in format_result(drifting)
    assert "current_drift" not in runs[0.0].to_dict()
    assert all(p.ru_mean is None for p in drifting.nuisances)  # no RU of a truth near 0
    assert drifting.converged == 20
    assert all(p.coverage_95 < 0.7 and p.std_over_crlb > 2 for p in drifting.parameters)
    assert all(abs(p.std_over_crlb - 1) < 0.35 for p in runs[None].parameters)


def test_the_drift_reaches_the_sim_node_and_the_trial_from_the_command_line():
    from auv_excite.cli.common import ArgumentParser, current_drift_from_args
    from auv_excite.cli.middleware import _sim_config, add_node_arguments
    from auv_excite.middleware.trial import TrialSpec
    from auv_excite.models.current import CurrentDrift

    parser = ArgumentParser(prog="auv-excite node")
    add_node_arguments(parser)
    config = _sim_config(parser.parse_args(["sim", "--current", "0.3", "--current-drift",
                                            "0.02@90"]))  # fmt: skip
    assert config.current_drift == CurrentDrift(0.02, 90.0)
    assert _sim_config(parser.parse_args(["sim"])).current_drift is None
    for bad in ("0.02", "x@90", "0.02@-1"):
        with pytest.raises((AuvExciteError, ModelError), match="current.drift"):
            current_drift_from_args(argparse.Namespace(current_drift=bad))
    with pytest.raises(AuvExciteError, match="trial current_drift: expected a CurrentDrift"):
        TrialSpec(profile="p.json", current_drift=(0.02, 90.0))


@pytest.mark.realtime
def test_the_sim_node_moves_a_vehicle_at_rest_in_a_drifting_current():
    # No commands, no mean current: in still water the vehicle stays at v = 0; a drifting
    # current carries it (the truth's v is over ground).
    from sim_probe import idle_truth

    from auv_excite.middleware.nodes import SimConfig
    from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh
    from auv_excite.models.current import CurrentDrift

    z_sim, z_probe = mesh(free_tcp_ports(2))
    config = SimConfig(rate_factor=10.0, zenoh=z_sim, sigma={"v": 5e-4, "vdot": 2e-4},
                       current_drift=CurrentDrift(0.05, 2.0))  # fmt: skip
    truth, summary = idle_truth(config, z_probe)
    v = np.array([t.x["v"] for t in truth])
    assert len(v) >= 60 and np.std(v) > 1e-4 and summary and summary.exit_code == 0


def test_a_drifting_current_is_refused_with_live_filter_error(capsys):
    from auv_excite.cli.main import main
    from auv_excite.middleware.trial import TrialSpec
    from auv_excite.models.current import CurrentDrift

    with pytest.raises(AuvExciteError, match="'filter-error' models a constant current"):
        TrialSpec(profile="p.json", method="filter-error", current_drift=CurrentDrift(0.02, 60.0))
    TrialSpec(profile="p.json", method="filter-error", current=(0.3,))  # a constant one is fine
    with pytest.raises(AuvExciteError, match="method_cutoff is the filter-error method's"):
        TrialSpec(profile="p.json", method_cutoff=1.0)
    # crlb --map plans rates; the sea and the nuisances are for crlb without it
    profile, sway_map = str(robust_design("sway")), "docs/maps/sway.toml"
    assert main(["crlb", profile, "--map", sway_map, "--current", "0.3"]) == 2
    assert "does not take --current" in capsys.readouterr().err
