"""Process noise in the simulator and the filter-error method (Jategaonkar 2015, ch. 5).

The claims: the forces are off by default and change nothing then; they are seeded and
have the spectrum and the variance ratio asked for; the filter-error cost's exact gradient
matches central differences; at zero process noise filter error gives output error's
estimates and bounds; under process noise filter error's 95 % intervals hold the truth as
often as they say while output error's do not.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from sim_probe import idle_truth

from auv_excite.cli.common import ArgumentParser
from auv_excite.cli.evaluation import _process_settings, add_evaluate_arguments
from auv_excite.cli.main import main
from auv_excite.core.errors import AuvExciteError
from auv_excite.identification.estimation import EstimationError, estimate
from auv_excite.identification.evaluation import (
    EvaluationError,
    Experiment,
    MonteCarloConfig,
    monte_carlo,
)
from auv_excite.identification.filter_error import (
    filter_error_cost,
    filter_error_information,
    fit_filter_error,
    innovations,
)
from auv_excite.middleware.nodes import SimConfig
from auv_excite.middleware.trial import _process_arguments
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.models.nuisances import NuisanceError, Nuisances
from auv_excite.models.process_noise import (
    ForceProcess,
    ProcessNoise,
    ProcessNoiseError,
    force_sequence,
    markov_coefficient,
    simulate_forced,
)
from auv_excite.models.simulation import simulate
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


@pytest.fixture(scope="module")
def sway():
    """The shipped robust sway design: model, inputs, dt, noise-free y and SNR-30 σ."""
    profile = load_profile(robust_design("sway"))
    model = profile.build_model()
    u, dt = np.asarray(profile.u, dtype=float), float(profile.sample_period)
    y = simulate(model, u, dt).y
    return model, u, dt, y, NoiseModel().sigma(y)


def _measure(sway, ratio, seed, cutoff=2.0):
    model, u, dt, y, sigma = sway
    rng = np.random.default_rng(seed)
    q = ProcessNoise(ratio=ratio, cutoff=cutoff).force_std(model, dt, model.theta_nominal,
                                                           sigma, len(u))  # fmt: skip
    w = force_sequence(model, len(u), dt, q, cutoff, rng)
    return add_noise(simulate_forced(model, u, dt, w).y, sigma, rng), q * q


def test_no_force_changes_nothing(sway):
    model, u, dt, y, _ = sway
    tr = simulate_forced(model, u, dt, np.zeros((len(u), 1)))
    np.testing.assert_allclose(tr.y, y, rtol=0, atol=1e-12)
    assert not ProcessNoise().active and ProcessNoise(ratio=0.5).active
    experiment = Experiment.from_profile(robust_design("sway"))
    with ThreadPoolExecutor(1) as ex:
        plain = monte_carlo(experiment, MonteCarloConfig(runs=3, seed=4), executor=ex,
                            progress=False)  # fmt: skip
        off_config = MonteCarloConfig(runs=3, seed=4, process_noise=ProcessNoise())
        off = monte_carlo(experiment, off_config, executor=ex, progress=False)
    np.testing.assert_allclose(off.array("theta_hat"), plain.array("theta_hat"), rtol=1e-12,
                               atol=0)  # fmt: skip
    assert plain.to_dict() == off.to_dict()


def test_forces_are_seeded_and_have_the_spectrum_asked_for(sway):
    model = sway[0]
    w = force_sequence(model, 200_000, 0.05, 3.0, 2.0, 11)
    np.testing.assert_array_equal(w, force_sequence(model, 200_000, 0.05, 3.0, 2.0, 11))
    assert w.shape == (200_000, 1)
    assert abs(np.std(w) / 3.0 - 1) < 0.03
    lag1 = np.corrcoef(w[1:, 0], w[:-1, 0])[0, 1]
    assert abs(lag1 - markov_coefficient(2.0, 0.05)) < 0.01


def test_the_ratio_is_that_of_the_output_variances(sway):
    model, u, dt, y, sigma = sway
    q = ProcessNoise(ratio=2.0).force_std(model, dt, model.theta_nominal, sigma, len(u))
    rng = np.random.default_rng(2)
    ratios = []
    for _ in range(40):
        w = force_sequence(model, len(u), dt, q, 2.0, rng)
        d = simulate_forced(model, u, dt, w).y - y
        ratios.append(np.mean(np.mean(d**2, axis=0) / sigma**2))
    # the linearised variance at rest describes the run within a few per cent
    assert abs(np.mean(ratios) / 2.0 - 1) < 0.1


def test_bad_process_noise_is_refused(sway):
    model = sway[0]
    for bad in ({"ratio": -1.0}, {"cutoff": 0.0}, {"ratio": math.nan}, {"std": -2.0},
                {"ratio": 1.0, "std": 1.0}):  # fmt: skip
        with pytest.raises(ProcessNoiseError):
            ProcessNoise(**bad)
    with pytest.raises(ProcessNoiseError, match="expected shape"):
        simulate_forced(model, np.zeros((10, 1)), 0.05, np.zeros((9, 1)))
    with pytest.raises(EvaluationError, match="method"):
        MonteCarloConfig(runs=1, method="kalman")


def test_filter_error_gradient_matches_central_differences(sway):
    model, u, dt, _, sigma = sway
    z, var = _measure(sway, 0.5, 1)
    theta = model.theta_nominal * np.array([1.02, 0.99, 1.05])
    J, g, M = filter_error_information(model, u, z, dt, theta, var, sigma)
    assert J == pytest.approx(filter_error_cost(model, u, z, dt, theta, var, sigma), rel=1e-12)
    phi = np.concatenate([theta, [var]])
    for j in range(phi.size):
        h = 1e-5 * abs(phi[j])
        hi, lo = phi.copy(), phi.copy()
        hi[j] += h
        lo[j] -= h
        fd = (filter_error_cost(model, u, z, dt, hi[:3], hi[3], sigma)
              - filter_error_cost(model, u, z, dt, lo[:3], lo[3], sigma)) / (2 * h)  # fmt: skip
        assert g[j] == pytest.approx(fd, rel=2e-5), j
    assert np.all(np.linalg.eigvalsh(M) > 0)
    # with σ among the unknowns: the same cost, and its gradient in each σ_c² too
    Js, gs, Ms = filter_error_information(model, u, z, dt, theta, var, sigma, estimate_sigma=True)
    assert Js == pytest.approx(J, rel=1e-12) and gs.shape == (6,) and Ms.shape == (6, 6)
    np.testing.assert_allclose(gs[:4], g, rtol=1e-9)
    for c in range(2):
        h = 1e-5 * sigma[c] ** 2
        hi, lo = sigma.copy(), sigma.copy()
        hi[c], lo[c] = np.sqrt(sigma[c] ** 2 + h), np.sqrt(sigma[c] ** 2 - h)
        fd = (filter_error_cost(model, u, z, dt, theta, var, hi)
              - filter_error_cost(model, u, z, dt, theta, var, lo)) / (2 * h)  # fmt: skip
        assert gs[4 + c] == pytest.approx(fd, rel=2e-5), c
    e, B = innovations(model, u, z, dt, theta, var, sigma)
    assert e.shape == z.shape and B.shape == (len(z), 2, 2)
    # with no process noise the innovations are the output errors and B is R
    e0, B0 = innovations(model, u, z, dt, theta, 0.0, sigma)
    np.testing.assert_allclose(e0, z - simulate(model, u, dt, theta).y, atol=1e-12)
    np.testing.assert_allclose(B0, np.broadcast_to(np.diag(sigma**2), B0.shape), rtol=1e-12)


SEA = {"sensor_bias": {"v": -0.002, "vdot": 0.004}, "initial_state": {"v": 0.15}}
SEA_FIT = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})


def test_the_gradient_in_the_nuisances_matches_central_differences(sway):
    """φ = (θ, V, x0_v, current_v, bias_vdot): the filter starts from x0_v, moves in the
    current and takes the offset off every innovation; J's exact gradient in all of them
    agrees with central differences, and a known offset is the estimated one held."""
    model, u, dt, _, sigma = sway
    rng = np.random.default_rng(4)
    w = force_sequence(model, len(u), dt, 0.15, 2.0, rng)
    y = simulate_forced(model, u, dt, w, x0=np.array([0.15]), current=(0.3,)).y
    z = add_noise(y + np.array([0.0, 0.004]), sigma, rng)
    n = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"}, current="estimate")
    theta, var = model.theta_nominal * np.array([1.02, 0.99, 1.05]), 0.02
    eta = np.array([0.14, 0.31, 0.003])
    J, g, M = filter_error_information(model, u, z, dt, theta, var, sigma, nuisances=n,
                                       nuisance_values=eta)  # fmt: skip
    assert g.shape == (7,) and np.all(np.linalg.eigvalsh(M) > 0)

    def cost(ph):
        return filter_error_cost(model, u, z, dt, ph[:3], ph[3], sigma, nuisances=n,
                                 nuisance_values=ph[4:])  # fmt: skip

    phi = np.concatenate([theta, [var], eta])
    assert cost(phi) == pytest.approx(J, rel=1e-12)
    for j in range(phi.size):
        h = 1e-6 * max(abs(phi[j]), 1e-3)
        hi, lo = phi.copy(), phi.copy()
        hi[j] += h
        lo[j] -= h
        assert g[j] == pytest.approx((cost(hi) - cost(lo)) / (2 * h), rel=1e-5), j
    known = Nuisances(bias={"vdot": 0.003}, initial={"v": 0.14}, current={"v": 0.31})
    assert filter_error_cost(model, u, z, dt, theta, var, sigma, nuisances=known) == (
        pytest.approx(J, rel=1e-12))  # fmt: skip
    # a current given outright is the known one; still water is another model
    zb = z - np.array([0.0, 0.003])
    given = filter_error_cost(model, u, zb, dt, theta, var, sigma, x0=[0.14], current=(0.31,))
    assert given == pytest.approx(J, rel=1e-12)
    assert filter_error_cost(model, u, zb, dt, theta, var, sigma, x0=[0.14]) > J + 100
    # an estimated state starts from a given x0
    start = fit_filter_error(model, u, z, dt, theta0=theta, sigma=sigma, variance0=var,
                             nuisances=n, x0=[0.14], max_iterations=0)  # fmt: skip
    assert start.nuisances[0] == 0.14


def test_at_sea_under_process_noise_filter_error_estimates_the_nuisances_honestly():
    """A moving start and two offsets under strong process noise (ρ = 2), estimated with
    the derivatives: filter error's intervals hold the truth as often as they say, output
    error's do not (200 runs of each: ``python studies/sway_process_noise.py --sea``)."""
    runs = 40
    se3 = 3 * math.sqrt(0.95 * 0.05 / runs)
    fe, oe = _strong_process_noise(runs, 23, nuisances=SEA_FIT, **SEA)
    assert fe.converged == runs, fe.records[0].message
    assert [p.name for p in fe.nuisances] == ["x0_v", "bias_v", "bias_vdot"]
    assert [p.nominal for p in fe.nuisances] == [0.15, -0.002, 0.004]
    for p_fe, p_oe in zip(fe.parameters, oe.parameters, strict=True):
        assert abs(p_fe.coverage_95 - 0.95) <= se3, p_fe
        assert 0.75 < p_fe.std_over_crlb < 1.3, p_fe
        assert p_oe.coverage_95 < 0.95 - se3, p_oe
    for p in fe.nuisances:
        assert abs(p.coverage_95 - 0.95) <= se3, p
    rec = fe.to_dict(include_runs=True)["run_records"][0]
    assert rec["nuisance_names"] == ["x0_v", "bias_v", "bias_vdot"]
    assert rec["process_variance_hat"] > 0 and len(rec["nuisance_crlb_std_true"]) == 3


def test_at_zero_process_noise_filter_error_is_output_error(sway):
    model, u, dt, _, sigma = sway
    z, _ = _measure(sway, 0.0, 8)
    oe = estimate(model, u, z, dt, sigma=sigma)
    fe = estimate(model, u, z, dt, sigma=sigma, method="filter-error")
    assert oe.converged and fe.converged, fe.message
    # the variance estimate is noise about zero: a small V moves θ̂ by a fraction of a bound
    assert np.all(np.abs(fe.theta - oe.theta) < 0.25 * oe.crlb_std)
    np.testing.assert_allclose(fe.crlb_std, oe.crlb_std, rtol=0.1)
    assert fe.crlb_std.min() > 0 and fe.nuisances[0] >= 0
    doc = fe.to_dict()
    assert doc["method"] == "filter-error" and doc["process_noise"]["cutoff"] == 2.0
    assert doc["nuisances"][0]["name"] == "process_variance_Y_w"
    assert "method" not in oe.to_dict() and "process_noise" not in oe.to_dict()


def test_filter_error_refuses_what_it_cannot_do(sway):
    model, u, dt, y, sigma = sway
    with pytest.raises(EstimationError, match="method"):
        estimate(model, u, y, dt, sigma=sigma, method="kalman")
    # in sway, once v(0) is free, a current and a DVL offset are one unknown: refused as
    # output error refuses it
    both = Nuisances(bias={"v": "estimate"}, current="estimate", initial={"v": "estimate"})
    with pytest.raises(NuisanceError, match=r"'current_v', 'bias_v'\] cannot be identified"):
        estimate(model, u, y, dt, sigma=sigma, method="filter-error", nuisances=both)


def _strong_process_noise(runs: int, seed: int, **sea):
    """Filter error's and output error's campaigns on the same runs of the shipped sway
    design under process noise of ratio 2, in the sea ``sea``."""
    experiment = Experiment.from_profile(robust_design("sway"))
    out = {}
    with ThreadPoolExecutor(1) as ex:
        for method in ("filter-error", "output-error"):
            config = MonteCarloConfig(runs=runs, seed=seed, method=method,
                                      process_noise=ProcessNoise(ratio=2.0), **sea)  # fmt: skip
            out[method] = monte_carlo(experiment, config, executor=ex, progress=False)
    return out["filter-error"], out["output-error"]


def test_under_process_noise_filter_error_is_honest_and_output_error_is_not():
    runs = 40
    se3 = 3 * math.sqrt(0.95 * 0.05 / runs)
    fe, oe = _strong_process_noise(runs, 21)
    assert fe.converged == runs and oe.converged == runs
    for p_fe, p_oe in zip(fe.parameters, oe.parameters, strict=True):
        assert abs(p_fe.coverage_95 - 0.95) <= se3, p_fe
        assert 0.75 < p_fe.std_over_crlb < 1.3, p_fe
        assert p_oe.coverage_95 < 0.95 - se3, p_oe
    variance = np.array([(r.process_variance_hat, r.process_variance_true) for r in fe.records])
    assert abs(np.mean(variance[:, 0]) / variance[0, 1] - 1) < 0.05
    assert fe.to_dict()["method"] == "filter-error"


def test_the_live_force_process_draws_what_the_sequence_draws(sway):
    model = sway[0]
    live = ForceProcess(model, 0.05, 0.3, 2.0, 7)
    got = np.array([live.next() for _ in range(500)])
    np.testing.assert_allclose(got, force_sequence(model, 500, 0.05, 0.3, 2.0, 7), atol=1e-13)


def test_the_trial_hands_the_forces_to_the_sim_node_and_the_node_checks_them():
    assert _process_arguments(None) == [] and _process_arguments(ProcessNoise()) == []
    assert _process_arguments(ProcessNoise(ratio=0.5, cutoff=1.5)) == [
        "--process-noise", "0.5", "--process-cutoff", "1.5"]  # fmt: skip
    with pytest.raises(AuvExciteError, match="sigma > 0 for every output"):
        SimConfig(sigma={"v": 1e-4}, process_noise=ProcessNoise(ratio=0.5))


@pytest.mark.realtime
def test_the_sim_node_pushes_a_vehicle_at_rest_under_process_noise():
    # No commands: without forces the vehicle stays exactly at v = 0; with them it moves.
    z_sim, z_probe = mesh(free_tcp_ports(2))
    config = SimConfig(rate_factor=10.0, zenoh=z_sim, sigma={"v": 5e-4, "vdot": 2e-4},
                       process_noise=ProcessNoise(ratio=2.0))  # fmt: skip
    truth, summary = idle_truth(config, z_probe)
    v = np.array([t.x["v"] for t in truth])
    assert len(v) >= 60 and np.std(v) > 1e-5 and summary and summary.exit_code == 0


def test_the_commands_simulate_the_forces_and_report_the_variance(tmp_path, capsys):
    profile = str(robust_design("sway"))
    out = tmp_path / "fe.json"
    argv = ["estimate", profile, "--synthetic", "3", "--process-noise", "0.5", "--method",
            "filter-error", "--sigma", "5.3048e-4", "1.689e-4", "--json", str(out),
            "-q"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    noise = doc["process_noise"]
    assert doc["method"] == "filter-error" and noise["force"] == "Y_w" and noise["cutoff"] == 2.0
    # the synthetic force's variance (ratio 0.5 at SNR 30) is about 0.011 N²
    assert abs(noise["variance"] - 0.0111) < 3 * noise["variance_crlb_std"]
    assert doc["nuisances"] == [{"name": "process_variance_Y_w", "estimate": noise["variance"],
                                 "crlb_std": noise["variance_crlb_std"]}]  # fmt: skip
    capsys.readouterr()
    assert main(["estimate", profile, str(out), "--process-noise", "0.5"]) == 2
    assert "--synthetic data only" in capsys.readouterr().err
    assert main(["estimate", profile, "--synthetic", "1", "--process-noise", "-1"]) == 2
    assert "ratio" in capsys.readouterr().err
    parser = ArgumentParser()
    add_evaluate_arguments(parser)
    args = parser.parse_args([profile, "--runs", "2", "--process-noise", "2", "--method",
                              "filter-error"])  # fmt: skip
    assert _process_settings(args) == {"method": "filter-error",
                                       "process_noise": ProcessNoise(ratio=2.0)}  # fmt: skip
    assert _process_settings(parser.parse_args([profile, "--runs", "2"])) == {}


def test_process_noise_refuses_an_accelerometer_model():
    """The 6-DOF model with specific-force outputs has no disturbance-force map for them."""
    from auv_excite.models import build_model
    from auv_excite.models.accelerometer import SixDofAccelerometerModel
    from auv_excite.models.process_noise import force_shape

    six = build_model("6dof")
    assert force_shape(six).size == 6  # the plain 6-DOF model: forces and moments
    accel = SixDofAccelerometerModel(six.vehicle, six.channels, six.identified)
    with pytest.raises(ProcessNoiseError, match="specific-force outputs"):
        force_shape(accel)


@pytest.mark.realtime
def test_a_trial_under_process_noise_is_identified_live_by_filter_error(tmp_path):
    """The trial launcher pushes the simulated vehicle with random forces and its identifier
    fits by filter error: the final estimate carries the force variance, every derivative
    is within 3 CRLB std of the truth, the log records the method, and its replay gives the
    live numbers."""
    from auv_excite.middleware.recording import read_log
    from auv_excite.middleware.replay import replay_log
    from auv_excite.middleware.trial import TrialSpec, launch_trial
    from auv_excite.models import build_model
    from auv_excite.signals import time_grid
    from auv_excite.signals.profiles import profile_from_input, save_profile
    from auv_excite.signals.standard import standard_input

    m = build_model("sway")
    u = standard_input("aprbs", m, time_grid(24.0, 0.05), amplitude=np.deg2rad(10), rng=3)
    profile = save_profile(profile_from_input(m, u, 0.05, name="waves"), tmp_path / "w.json")
    spec = TrialSpec(profile=profile, out_dir=tmp_path / "logs", trial_id="waves",
                     rate_factor=4.0, rolling_period=0, rrd=False, seed=4,
                     process_noise=ProcessNoise(ratio=1.0), method="filter-error")  # fmt: skip
    outcome = launch_trial(spec)
    assert outcome.exit_code == 0, outcome
    final = outcome.summaries["identify"]["final"]
    got = {p["name"]: p for p in final["parameters"]}
    for name, truth in zip(m.parameter_names, m.theta_nominal, strict=True):
        assert abs(got[name]["estimate"] - truth) < 3 * got[name]["crlb_std"], name
    (variance,) = final["nuisances"]
    assert variance["name"] == "process_variance_Y_w" and variance["estimate"] > 0
    log = read_log(outcome.mcap)
    record = log.metadata["identification"]
    assert record["method"] == "filter-error" and float(record["process_cutoff"]) == 2.0
    replay = replay_log(outcome.mcap)
    assert replay.max_relative_difference <= 1e-9


def test_the_live_filter_error_takes_nuisances_and_refuses_bad_settings():
    from auv_excite.middleware.nodes import IdentifierConfig
    from auv_excite.middleware.nodes.estimating import method_from_metadata
    from auv_excite.middleware.trial import TrialSpec

    n = Nuisances(bias={"v": "estimate"})  # taken: filter error estimates them too
    assert IdentifierConfig(method="filter-error", nuisances=n).nuisances == n
    assert TrialSpec(profile="p.json", method="filter-error", nuisances=n).nuisances == n
    with pytest.raises(AuvExciteError, match=r"method must be one of \['output-error'"):
        IdentifierConfig(method="kalman")
    with pytest.raises(AuvExciteError, match="process_cutoff must be a finite number > 0"):
        IdentifierConfig(method="filter-error", process_cutoff=0.0)
    with pytest.raises(AuvExciteError, match="trial method_cutoff: expected a finite number"):
        TrialSpec(profile="p.json", method="filter-error", method_cutoff=-1.0)
    from auv_excite.cli.common import ArgumentParser
    from auv_excite.cli.middleware import _identifier_config, add_node_arguments

    parser = ArgumentParser(prog="auv-excite node")
    add_node_arguments(parser)
    with pytest.raises(AuvExciteError, match="--method-cutoff is the filter-error method's"):
        _identifier_config(parser.parse_args(["identify", "--method-cutoff", "1.5"]))
    fe = _identifier_config(parser.parse_args(["identify", "--method", "filter-error"]))
    assert (fe.method, fe.process_cutoff) == ("filter-error", 2.0)
    assert method_from_metadata(None) == {"method": "output-error", "process_cutoff": 2.0}
    with pytest.raises(AuvExciteError, match="names method 'ekf'; allowed"):
        method_from_metadata({"method": "ekf"})
    with pytest.raises(AuvExciteError, match="process_cutoff 'x'; expected a number > 0"):
        method_from_metadata({"method": "filter-error", "process_cutoff": "x"})
