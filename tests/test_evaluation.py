"""Monte Carlo evaluation: statistical efficiency against the CRLB, seeds, executors, failures."""

import argparse
import json
import math
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.stats

from auv_excite.cli.evaluation import add_evaluate_arguments, run_evaluate_cli
from auv_excite.identification.estimation import estimate
from auv_excite.identification.evaluation import (
    Z_95,
    EvaluationError,
    Experiment,
    MonteCarloConfig,
    format_result,
    monte_carlo,
)
from auv_excite.models import build_model
from auv_excite.signals import random_aprbs, time_grid
from auv_excite.signals.designs import robust_design

DT = 0.05
DEG = np.pi / 180
SIX_DOF_CHANNELS = ("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop")


def _sway_experiment(amplitude=10 * DEG, seed=7):
    model = build_model("sway", "hydrolab300")
    u = random_aprbs(time_grid(60.0, DT), -amplitude, amplitude, 1.0, 4.0, rng=seed)
    return Experiment.from_model(model, u, DT)


def _six_dof_experiment(seed=0):
    """A 5-input APRBS (4 fins and thrust, half their ranges) that excites every axis."""
    model = build_model("6dof", "hydrolab300", channels=SIX_DOF_CHANNELS)
    mid = 0.5 * (model.input_lower + model.input_upper)
    half = 0.5 * (model.input_upper - model.input_lower)
    t = time_grid(60.0, DT)
    u = random_aprbs(t, mid - 0.5 * half, mid + 0.5 * half, 1.0, 4.0, rng=seed)
    return Experiment.from_model(model, u, DT)


@pytest.fixture(scope="module")
def sway():
    return _sway_experiment()


def _threads(n=2):
    return ThreadPoolExecutor(n)


def test_experiment_pickles_and_rebuilds_the_same_model(sway):
    import pickle

    again = pickle.loads(pickle.dumps(sway))
    assert again.key == sway.key
    m = again.build_model()
    assert m.parameter_names == ("Yvdot", "Yv", "Yvv")
    np.testing.assert_array_equal(m.theta_nominal, build_model("sway").theta_nominal)


def test_seeded_campaign_is_bit_for_bit_the_same_on_threads_and_spawned_processes(sway):
    cfg = MonteCarloConfig(runs=10, uncertainty=0.25, seed=5)
    with _threads() as ex:
        a = monte_carlo(sway, cfg, executor=ex, chunk_size=4, progress=False)
    b = monte_carlo(sway, cfg, workers=2, chunk_size=3, progress=False)
    assert json.dumps(a.to_dict(include_runs=True)) == json.dumps(b.to_dict(include_runs=True))
    assert a.runs == a.converged == 10
    # Another seed gives other numbers.
    with _threads() as ex:
        c = monte_carlo(sway, MonteCarloConfig(10, 0.25, seed=6), executor=ex, progress=False)
    assert c.records[0].theta_true != a.records[0].theta_true


def test_run_i_depends_only_on_the_base_seed_and_i(sway):
    with _threads() as ex:
        short = monte_carlo(sway, MonteCarloConfig(4, 0.25, seed=9), executor=ex, progress=False)
        long = monte_carlo(sway, MonteCarloConfig(9, 0.25, seed=9), executor=ex, progress=False)
    for r_short, r_long in zip(short.records, long.records[:4], strict=True):
        assert r_short == r_long


_calls = {"n": 0}
_lock = threading.Lock()


def _fit_failing_on_third_call(*args, **kwargs):
    with _lock:
        _calls["n"] += 1
        n = _calls["n"]
    if n == 3:
        raise RuntimeError("injected failure")
    return estimate(*args, **kwargs)


def test_one_failed_fit_is_counted_as_not_converged_and_the_campaign_goes_on(sway):
    _calls["n"] = 0
    with _threads() as ex:
        res = monte_carlo(
            sway,
            MonteCarloConfig(runs=8, seed=1),
            executor=ex,
            fit=_fit_failing_on_third_call,
            progress=False,
        )
    assert res.runs == 8 and res.converged == 7
    failed = [r for r in res.records if not r.converged]
    assert len(failed) == 1 and "RuntimeError: injected failure" in failed[0].message
    assert res.to_dict()["failures"] == [{"run": failed[0].run, "message": failed[0].message}]
    assert res.constraint_checked == 8  # the data were made before the fit failed


def test_fits_that_do_not_converge_are_reported(sway):
    with _threads() as ex:
        res = monte_carlo(
            sway,
            MonteCarloConfig(runs=3, start="random", max_nfev=1),
            executor=ex,
            progress=False,
        )
    assert res.runs == 3 and res.converged == 0
    assert all(p.mean is None and p.std_over_crlb is None for p in res.parameters)
    json.dumps(res.to_dict())  # still JSON-able


_starts: list = []


def _fit_recording_the_start(*args, theta0=None, **kwargs):
    with _lock:
        _starts.append(np.array(theta0))
    return estimate(*args, theta0=theta0, **kwargs)


@pytest.mark.parametrize("uncertainty", [0.1, 0.0])
def test_random_starts_come_from_the_box_the_truth_is_drawn_from(sway, uncertainty):
    # --uncertainty 0.1 --start random started from the vehicle's ±25 % box, outside the
    # truth's ±10 %; at nominal (no truth box) the vehicle's prior box is the one.
    _starts.clear()
    with _threads() as ex:
        monte_carlo(sway, MonteCarloConfig(runs=12, uncertainty=uncertainty, start="random",
                    seed=4), executor=ex, fit=_fit_recording_the_start, progress=False)  # fmt: skip
    model = sway.build_model()
    nominal = model.theta_nominal
    rel = np.abs(np.array(_starts) - nominal) / np.abs(nominal)
    box = uncertainty if uncertainty > 0 else model.vehicle.prior_fraction
    assert len(_starts) == 12 and np.all(rel <= box) and np.max(rel) > 0.5 * box


def test_constraint_count_is_on_the_measured_outputs(sway):
    gentle = _sway_experiment(amplitude=1.0 * DEG)
    with _threads() as ex:
        cfg = MonteCarloConfig(runs=6, uncertainty=0.25, seed=2)
        hard = monte_carlo(sway, cfg, executor=ex, progress=False)
        soft = monte_carlo(gentle, cfg, executor=ex, progress=False)
        # A bound inside the noise band of vdot: noise alone breaks it (noise included).
        tight = MonteCarloConfig(runs=6, seed=2, output_bounds={"vdot": (-1e-4, 1e-4)})
        noisy = monte_carlo(gentle, tight, executor=ex, progress=False)
    # 10 deg steps drive |vdot| to ~0.2 m/s^2 > 0.05 (MODEL.md §6); 1 deg stays well inside.
    assert (hard.constraint_kept, hard.constraint_checked) == (0, 6)
    assert (soft.constraint_kept, soft.constraint_checked) == (6, 6)
    assert noisy.constraint_kept == 0
    assert soft.output_bounds == {"vdot": (-0.05, 0.05)}


def test_under_uncertainty_ru_is_eq_25_from_each_estimates_own_crlb(sway):
    with _threads() as ex:
        res = monte_carlo(
            sway, MonteCarloConfig(20, uncertainty=0.25, seed=4), executor=ex, progress=False
        )
    hat = res.array("theta_hat")
    ru = 100 * res.array("crlb_std_hat") / np.abs(hat)
    for j, p in enumerate(res.parameters):
        assert p.ru_mean == pytest.approx(ru[:, j].mean(), rel=1e-12)
        assert p.ru_std == pytest.approx(ru[:, j].std(ddof=1), rel=1e-12)
    true = res.array("theta_true")
    lo, hi = build_model("sway").prior_bounds()
    assert np.all((true >= lo) & (true <= hi))
    # The errors theta_hat - theta_true still scatter as the CRLB at the true values
    # (20 runs: the sample std is good to about +-16 %, so a +-50 % band).
    for p in res.parameters:
        assert 0.5 <= p.std_over_crlb <= 1.5, p


def test_coverage_is_of_the_intervals_each_run_reports_around_its_estimate(sway):
    # coverage_95 and z_std are computed from what a user of one run sees: the estimate
    # and the std it reports (the bound at the estimate, not at the unknown truth).
    with _threads() as ex:
        res = monte_carlo(
            sway, MonteCarloConfig(20, uncertainty=0.25, seed=4), executor=ex, progress=False
        )
    z = (res.array("theta_hat") - res.array("theta_true")) / res.array("crlb_std_hat")
    assert np.all(np.isfinite(z))
    for j, p in enumerate(res.parameters):
        assert p.coverage_95 == np.mean(np.abs(z[:, j]) <= Z_95)
        assert p.z_std == pytest.approx(z[:, j].std(ddof=1), rel=1e-12)
    assert Z_95 == pytest.approx(scipy.stats.norm.ppf(0.975), rel=1e-15)
    table = format_result(res).splitlines()
    assert "cover95 %" in table[0]
    assert table[1].split()[-1] == f"{100 * res.parameters[0].coverage_95:.1f}"


def test_a_run_without_a_finite_bound_is_a_miss_and_has_no_normalised_error(sway):
    from auv_excite.identification.evaluation import RunRecord, _summarise

    model = sway.build_model()
    th = list(model.theta_nominal)
    std = [1.0, 1.0, 1.0]

    def run(i, err, crlb):
        return RunRecord(i, th, list(np.add(th, err)), crlb, std, True, False, None, 1, "ok")

    records = [
        run(0, [0.5, 0.5, 0.5], std),
        run(1, [-1.0, 3.0, 1.5], std),  # outside for Yv (3 > 1.96)
        run(2, [0.1, 0.2, 0.3], [1.0, float("nan"), 1.0]),  # no bound for Yv: a miss
        run(3, [2.5, 0.0, -2.5], std),
    ]
    with np.errstate(all="raise"):
        res = _summarise(model, MonteCarloConfig(runs=4), records, {})
    cov = [p.coverage_95 for p in res.parameters]
    assert cov == [0.75, 0.5, 0.75]
    z_yv = [0.5, 3.0, 0.0]  # run 2 has no z for Yv
    assert res.parameters[1].z_std == pytest.approx(np.std(z_yv, ddof=1), rel=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"runs": 0}, "runs"),
        ({"runs": 5, "uncertainty": 1.5}, "uncertainty"),
        ({"runs": 5, "snr": -3.0}, "snr"),
        ({"runs": 5, "start": "middle"}, "start"),
        ({"runs": 5, "seed": -1}, "seed"),
        ({"runs": 5, "output_bounds": {"vdot": (1.0, -1.0)}}, "lower"),
    ],
)
def test_bad_configurations_are_refused(kwargs, message):
    with pytest.raises(EvaluationError, match=message):
        MonteCarloConfig(**kwargs)


def test_unknown_constrained_output_is_refused(sway):
    cfg = MonteCarloConfig(runs=2, output_bounds={"theta": (-1.0, 1.0)})
    with pytest.raises(EvaluationError, match="not outputs of the sway model"):
        monte_carlo(sway, cfg, executor=_threads(1), progress=False)


@pytest.mark.slow
def test_sway_at_nominal_the_estimator_is_efficient_500_runs(sway):
    # Issue 3, done-when: over 500 runs every parameter's Monte Carlo std is within +-15 % of
    # its CRLB std and its mean within 3 std / sqrt(n) of nominal.
    res = monte_carlo(sway, MonteCarloConfig(runs=500, seed=2017), workers=2, progress=False)
    assert res.converged == 500
    for p in res.parameters:
        assert abs(p.std_over_crlb - 1) <= 0.15, p
        assert abs(p.mean - p.nominal) <= 3 * p.std / math.sqrt(res.converged), p
        _assert_honest(p, res.converged)


def _assert_honest(p, n):
    """The std a run reports is honest: its 95 % intervals hold the truth in 95 % of the runs
    (within 3 binomial standard errors) and the normalised errors have unit std (+-15 %)."""
    assert abs(p.coverage_95 - 0.95) <= 3 * math.sqrt(0.95 * 0.05 / n), p
    assert abs(p.z_std - 1) <= 0.15, p


@pytest.mark.slow
def test_sway_under_uncertainty_the_reported_uncertainties_are_honest_400_runs(sway):
    # Under +-25 % each run's truth differs: the interval each run reports around its own
    # estimate, with the noise estimated from its own residuals as `auv-excite estimate`
    # does, still holds that truth in 95 % of the runs (the 500-run test above: sigma known).
    cfg = MonteCarloConfig(runs=400, uncertainty=0.25, seed=2018, estimate_noise=True)
    res = monte_carlo(sway, cfg, workers=2, progress=False)
    assert res.converged == 400
    for p in res.parameters:
        _assert_honest(p, res.converged)


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_numbers(sway):
    distributed = pytest.importorskip("dask.distributed")
    cfg = MonteCarloConfig(runs=6, uncertainty=0.25, seed=12)
    with _threads() as ex:
        local = monte_carlo(sway, cfg, executor=ex, progress=False)
    with (
        distributed.LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = monte_carlo(
            sway, cfg, executor=client.get_executor(), chunk_size=2, progress=False
        )
    assert json.dumps(local.to_dict(include_runs=True)) == json.dumps(
        remote.to_dict(include_runs=True)
    )


@pytest.mark.slow
def test_six_dof_most_parameters_are_efficient_small_run():
    # CI version of the 6-DOF check (benchmark: 200 runs, >= 27/30 within +-25 %). With
    # n = 30 runs the sample std of a Gaussian estimate has a relative std of
    # 1/sqrt(2 (n - 1)) = 13 %, so the band here is +-40 % (3 of those).
    res = monte_carlo(
        _six_dof_experiment(), MonteCarloConfig(runs=30, seed=6), workers=2, progress=False
    )
    assert res.converged == 30
    inside = [p.name for p in res.parameters if abs(p.std_over_crlb - 1) <= 0.40]
    assert len(inside) >= 27, [(p.name, p.std_over_crlb) for p in res.parameters]


def _save_sway_profile(path, sway, **extra):
    """The sway experiment's input as a 60 s profile file (``extra``: e.g. ``design``)."""
    from auv_excite.signals.profiles import Profile, save_profile

    profile = Profile(
        model="sway",
        vehicle="hydrolab300",
        sample_period=DT,
        channels=["delta_r"],
        t=time_grid(60.0, DT),
        u=sway.u,
        **extra,
    )
    save_profile(profile, path)
    return path


def test_evaluate_cli_writes_the_json_of_issue_3(tmp_path, sway, capsys):
    prof = _save_sway_profile(tmp_path / "sway.json", sway)
    parser = argparse.ArgumentParser()
    add_evaluate_arguments(parser)
    out = tmp_path / "mc.json"
    args = parser.parse_args(
        [
            str(prof),
            "--runs",
            "4",
            "--uncertainty",
            "0",
            "--seed",
            "3",
            "--workers",
            "1",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert run_evaluate_cli(args) == 0
    assert "Yvv" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert {
        "parameters",
        "runs",
        "converged",
        "constraint_kept",
        "constraint_checked",
        "seed",
    } <= set(doc)
    assert set(doc["parameters"][0]) >= {
        "name",
        "nominal",
        "mean",
        "std",
        "crlb_std",
        "std_over_crlb",
        "ru_mean",
        "ru_std",
        "coverage_95",
        "z_std",
    }
    assert doc["runs"] == 4 and doc["seed"] == 3 and doc["uncertainty"] == 0.0
    # The same campaign through the library gives the same numbers.
    with _threads() as ex:
        direct = monte_carlo(sway, MonteCarloConfig(runs=4, seed=3), executor=ex, progress=False)
    assert doc["parameters"] == json.loads(json.dumps(direct.to_dict()))["parameters"]
    bad = parser.parse_args([str(prof), "--runs", "0", "--no-progress"])
    assert run_evaluate_cli(bad) == 2
    # an unwritable --json is refused before the campaign runs (it was lost after it)
    capsys.readouterr()
    bad = parser.parse_args([str(prof), "--runs", "4", "--json", str(tmp_path), "--no-progress"])
    assert run_evaluate_cli(bad) == 2
    cap = capsys.readouterr()
    assert "is a directory" in cap.err and "Yvv" not in cap.out
    # --json -: stdout is the JSON alone (the table on stderr)
    args = parser.parse_args(
        [str(prof), "--runs", "4", "--uncertainty", "0", "--seed", "3", "--workers", "1"]
        + ["--json", "-", "--no-progress"]
    )
    assert run_evaluate_cli(args) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out) == doc and "Yvv" in cap.err


def test_a_designed_profile_brings_its_output_constraints(tmp_path, sway):
    design = {"problem": {"constraints": [{"output": "vdot", "bound": 0.3}]}}
    prof = _save_sway_profile(tmp_path / "designed.json", sway, design=design)
    exp = Experiment.from_profile(prof)
    assert dict(exp.output_bounds) == {"vdot": (-0.3, 0.3)}  # y0 = vdot at rest = 0
    with _threads() as ex:
        res = monte_carlo(exp, MonteCarloConfig(runs=3, seed=1), executor=ex, progress=False)
        # The configuration's bounds take precedence over the profile's.
        cfg = MonteCarloConfig(runs=3, seed=1, output_bounds={"vdot": (-0.05, 0.05)})
        strict = monte_carlo(exp, cfg, executor=ex, progress=False)
    # 10 deg steps give |vdot| ~ 0.2 m/s^2: inside 0.3, outside 0.05.
    assert (res.constraint_kept, strict.constraint_kept) == (3, 0)


_CALLS = {"n": 0}


def _fit_interrupted_at_the_fourth_run(*args, **kwargs):
    from auv_excite.identification.estimation import estimate

    _CALLS["n"] += 1
    if _CALLS["n"] == 4:
        raise KeyboardInterrupt  # as Ctrl-C arrives in a worker
    return estimate(*args, **kwargs)


def test_an_interrupted_campaign_keeps_the_runs_that_finished(sway, tmp_path, monkeypatch):
    from auv_excite.identification.evaluation import CampaignInterrupted, format_result

    _CALLS["n"] = 0
    cfg = MonteCarloConfig(runs=10, uncertainty=0.0, seed=3)
    with _threads(1) as ex, pytest.raises(CampaignInterrupted) as info:
        monte_carlo(sway, cfg, executor=ex, chunk_size=1, progress=False,
                    fit=_fit_interrupted_at_the_fourth_run)  # fmt: skip
    part = info.value.partial
    assert isinstance(info.value, KeyboardInterrupt)  # callers that only know Ctrl-C
    assert part.runs == 3 and part.runs_requested == 10 and part.converged == 3
    assert [r.run for r in part.records] == [0, 1, 2]
    assert _CALLS["n"] <= 5  # the runs not started were cancelled
    # the three runs are those of the uninterrupted campaign, bit for bit
    with _threads(1) as ex:
        full = monte_carlo(sway, cfg, executor=ex, chunk_size=1, progress=False)
    for a, b in zip(part.records, full.records[:3], strict=True):
        np.testing.assert_array_equal(a.theta_hat, b.theta_hat)
    assert part.to_dict()["runs_requested"] == 10
    assert "10 runs" not in format_result(part) and "of 10 asked for" in format_result(part)
    # `auv-excite evaluate` reports and writes them, and exits 130
    import auv_excite.cli.evaluation as cli
    from auv_excite.signals.profiles import profile_from_input, save_profile

    def interrupted(*a, **kw):
        raise CampaignInterrupted(part)

    monkeypatch.setattr(cli, "monte_carlo", interrupted)
    prof = tmp_path / "p.json"
    save_profile(profile_from_input(build_model("sway"), sway.u, DT, name="p"), prof)
    parser = argparse.ArgumentParser()
    add_evaluate_arguments(parser)
    out = tmp_path / "r.json"
    args = parser.parse_args([str(prof), "--runs", "10", "--json", str(out), "--no-progress"])
    assert run_evaluate_cli(args) == 130
    doc = json.loads(out.read_text())
    assert doc["runs"] == 3 and doc["runs_requested"] == 10


@pytest.mark.slow
def test_evaluate_on_a_dask_scheduler_gives_the_single_machine_numbers(tmp_path, capsys):
    # `auv-excite evaluate --scheduler tcp://…` (a real scheduler, two workers) prints the
    # same campaign, run for run, as on this machine's own processes.
    distributed = pytest.importorskip("dask.distributed")
    from auv_excite.cli.main import main

    profile = str(robust_design("sway"))
    argv = ["evaluate", profile, "--runs", "6", "--seed", "4", "--include-runs", "--json", "-",
            "-q"]  # fmt: skip
    assert main([*argv, "--workers", "1"]) == 0
    here = json.loads(capsys.readouterr().out)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:  # fmt: skip
        assert main([*argv, "--scheduler", cluster.scheduler_address]) == 0
    there = json.loads(capsys.readouterr().out)
    assert there == here and len(there["run_records"]) == 6
    assert main([*argv, "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--scheduler tcp://127.0.0.1:1: cannot connect" in capsys.readouterr().err
