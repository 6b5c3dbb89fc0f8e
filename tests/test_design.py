"""Tests of the robust input design (MODEL.md §3–5, paper Table 1).

Fast tests use short horizons and tiny swarms; the paper-scale comparisons of robust and
optimal designs are behind ``@pytest.mark.slow``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.cli.design import add_design_arguments
from auv_excite.design.information import criterion, fisher_information
from auv_excite.design.problem import (
    ChannelSpec,
    DesignError,
    DesignProblem,
    OutputConstraint,
    _Objective,
    _reference_cost,
    _Setup,
    _switch_samples,
    aprbs_input,
    design,
    reference_input,
)
from auv_excite.design.pso import PenaltySchedule, PSOOptions
from auv_excite.models import build_model
from auv_excite.models.noise import NoiseModel
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.models.simulation import simulate
from auv_excite.signals import aprbs_from_levels

D10 = math.radians(10.0)


def _short_sway(**kw):
    base = dict(
        model="sway",
        horizon=6.0,
        channels=(ChannelSpec("delta_r", D10, segments=6, min_hold=0.5),),
        samples=3,
        constraint_samples=4,
        rescore_samples=16,
        check_samples=32,
    )
    base.update(kw)
    return DesignProblem(**base)


# ------------------------------------------------------------------ problem definition


def test_defaults_reproduce_the_paper_cases():
    sway = DesignProblem()
    assert sway.model == "sway" and sway.robustness == "bayesian" and sway.criterion == "trace"
    assert sway.horizon == 60.0 and sway.sample_period == 0.05 and sway.n_samples == 1200
    assert [c.name for c in sway.channels] == ["delta_r"]
    assert sway.channels[0].bound == pytest.approx(D10)
    assert sway.constraints == (OutputConstraint("vdot", 0.05),)
    six = DesignProblem(model="6dof")
    assert [c.name for c in six.channels] == ["delta_rT", "delta_rB", "delta_sR", "delta_sL"]
    assert all(c.bound == pytest.approx(D10) for c in six.channels)
    assert {c.output for c in six.constraints} == {"phi", "theta"}
    assert all(c.bound == pytest.approx(math.radians(25)) for c in six.constraints)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"model": "3dof"}, "model"),
        ({"criterion": "trace2"}, "criterion"),
        ({"robustness": "worst"}, "robustness"),
        ({"sampling": "halton"}, "sampling"),
        ({"noise": "loud"}, "noise must be one of \\('reference', 'own'\\)"),
        ({"samples": 0}, "samples"),
        ({"horizon": -1.0}, "horizon"),
        ({"prior_fraction": 1.5}, "prior_fraction"),
        ({"margin_sigmas": -1.0}, "margin_sigmas"),
        ({"channels": (ChannelSpec("delta_r", D10, segments=200, min_hold=1.0),)}, "do not fit"),
        ({"prior_overrides": {"Yv": 2.0}}, "prior_overrides"),
    ],
)
def test_problem_validation_names_the_field(kwargs, match):
    with pytest.raises(DesignError, match=match):
        DesignProblem(**kwargs)


def test_channel_and_constraint_validation():
    with pytest.raises(DesignError, match="bound"):
        ChannelSpec("delta_r", 0.0)
    with pytest.raises(DesignError, match="min_hold"):
        ChannelSpec("delta_r", D10, min_hold=0.0)
    with pytest.raises(DesignError, match="encoding"):
        ChannelSpec("delta_r", D10, encoding="deltas")
    with pytest.raises(DesignError, match="bound"):
        OutputConstraint("vdot", -1.0)
    with pytest.raises(DesignError, match="unknown outputs"):
        _Setup(_short_sway(constraints=(OutputConstraint("w", 1.0),)), 1)
    with pytest.raises(DesignError, match="unknown parameters"):
        _Setup(_short_sway(prior_overrides={"Nrr": 0.1}), 1)
    # A bound beyond the fins' travel would design an input no profile can hold.
    with pytest.raises(DesignError, match=r"exceeds the actuator limits .* allowed up to 0.1745"):
        _Setup(
            _short_sway(channels=(ChannelSpec("delta_r", 2 * D10, segments=6, min_hold=0.5),)), 1
        )


def test_prior_box_and_overrides():
    s = _Setup(_short_sway(prior_overrides={"Yv": 0.1}), 1)
    th = s.theta_nominal
    names = list(s.model.parameter_names)
    half = 0.25 * np.abs(th)
    half[names.index("Yv")] = 0.1 * abs(th[names.index("Yv")])
    np.testing.assert_allclose(s.prior_lo, th - half)
    np.testing.assert_allclose(s.prior_hi, th + half)
    assert s.corners().shape == (8, 3)


@pytest.mark.parametrize("method", ["random", "lhs", "sobol"])
def test_prior_samples_lie_in_the_box_and_reproduce(method):
    s = _Setup(_short_sway(), 1)
    a = s.draw(16, method, np.random.default_rng(4))
    b = s.draw(16, method, np.random.default_rng(4))
    assert np.array_equal(a, b)
    assert np.all(a >= s.prior_lo) and np.all(a <= s.prior_hi)
    if method == "lhs":  # one point per stratum in every coordinate
        unit = (a - s.prior_lo) / (s.prior_hi - s.prior_lo)
        for j in range(unit.shape[1]):
            assert sorted(np.floor(unit[:, j] * 16).astype(int)) == list(range(16))


# ------------------------------------------------------------------ APRBS mapping


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    segments=st.integers(1, 12),
    min_hold=st.floats(0.05, 0.5),
    zero_weights=st.booleans(),
    encoding=st.sampled_from(["increments", "levels"]),
)
def test_aprbs_mapping_keeps_bounds_and_min_hold(seed, segments, min_hold, zero_weights, encoding):
    spec = ChannelSpec("delta_r", D10, segments=segments, min_hold=min_hold, encoding=encoding)
    pr = _short_sway(channels=(spec,))
    rng = np.random.default_rng(seed)
    d = 2 * segments
    lb = np.r_[-D10 * np.ones(segments), np.zeros(segments)]
    ub = np.r_[D10 * np.ones(segments), np.ones(segments)]
    x = lb + rng.random((5, d)) * (ub - lb)
    if zero_weights:
        x[:, segments:] = 0.0
    u = aprbs_input(pr, x, np.zeros(1))
    assert u.shape == (5, pr.n_samples, 1)
    assert np.all(np.abs(u) <= D10)
    kmin = math.ceil(min_hold / pr.sample_period - 1e-9)
    k = _switch_samples(x[:, segments:], pr.n_samples, kmin)
    assert np.all(k[:, 0] == 0)
    holds = np.diff(np.concatenate([k, np.full((5, 1), pr.n_samples)], axis=1), axis=1)
    assert np.all(holds >= kmin)
    levels = x[:, :segments].copy()
    if encoding == "increments":  # Eq. 13's level changes, saturated at the bound
        for i in range(1, segments):
            levels[:, i] = np.clip(levels[:, i - 1] + x[:, i], -D10, D10)
    # The same input from the signals module, switch times on the grid.
    for i in range(5):
        t = pr.sample_period * np.arange(pr.n_samples)
        ref = aprbs_from_levels(levels[i], k[i] * pr.sample_period, t)
        np.testing.assert_array_equal(u[i], ref)


# ------------------------------------------------------------------ batched evaluation


@pytest.mark.parametrize("kind", ["sway", pytest.param("6dof", marks=pytest.mark.slow)])
def test_fused_fim_equals_core_sensitivities(kind):
    if kind == "sway":
        pr = _short_sway()
    else:
        pr = DesignProblem(
            model="6dof",
            horizon=3.0,
            channels=tuple(
                ChannelSpec(c, D10, segments=3, min_hold=0.5)
                for c in ("delta_rT", "delta_rB", "delta_sR", "delta_sL")
            ),
        )
    s = _Setup(pr, 2)
    rng = np.random.default_rng(0)
    th = s.draw(3, "random", rng)
    x = s.lb + rng.random((3, s.lb.size)) * (s.ub - s.lb)
    u = aprbs_input(pr, x, s.u0)
    G, ss, dev = s.ev.sens(th, u)
    y, S = output_sensitivities(s.model, u, pr.sample_period, th)
    sigma = NoiseModel(snr=pr.snr).sigma(y)
    np.testing.assert_allclose(s.sigma(ss), sigma, rtol=1e-12)
    M_core = fisher_information(S, sigma)
    M_fused = np.einsum("bc,bcpq->bpq", 1 / sigma**2, G)
    np.testing.assert_allclose(M_fused, M_core, rtol=1e-10, atol=1e-12 * np.abs(M_core).max())
    # The known R (noise="reference", the default): σ from the reference input's outputs
    # at nominal, simulated independently, the same for every candidate.
    y_ref = simulate(s.model, reference_input(s), pr.sample_period).y
    sig_known = NoiseModel(snr=pr.snr).sigma(y_ref)
    np.testing.assert_allclose(s.sigma_known, sig_known, rtol=1e-12)
    # tr(M⁻¹) of a 3 s 6-DOF record (~1e7: nearly singular) amplifies the round-off of M
    # (1e-12 relative) by its condition number, hence 1e-6 here against 1e-10 on M itself.
    crit_rtol = 1e-8 if kind == "sway" else 1e-6
    np.testing.assert_allclose(
        s.criteria(G, ss, th),
        criterion(fisher_information(S, sig_known), th, kind=pr.criterion),
        rtol=crit_rtol,
    )
    # σ from each candidate's own outputs (noise="own").
    s_own = _Setup(dataclasses.replace(pr, noise="own"), 2)
    assert s_own.sigma_known is None
    np.testing.assert_allclose(
        s_own.criteria(G, ss, th), criterion(M_core, th, kind=pr.criterion), rtol=crit_rtol
    )
    ref_dev = np.max(np.abs(y[..., s.cidx] - s.y0[s.cidx]), axis=1)
    np.testing.assert_allclose(dev, ref_dev, rtol=1e-12, atol=1e-15)
    ss2, dev2 = s.ev.sim(th, u)
    np.testing.assert_allclose(ss2, ss, rtol=1e-12)
    np.testing.assert_allclose(dev2, dev, rtol=1e-12, atol=1e-15)


def test_violation_is_relative_exceedance_of_the_tightened_bound():
    s = _Setup(_short_sway(margin_sigmas=2.0), 1)
    n = s.problem.n_samples
    # One constrained output (vdot): RMS(vdot) = 0.3 gives sigma = 0.3 / 30 = 0.01.
    ss = np.array([[1.0, (0.3**2) * n], [1.0, (0.3**2) * n]])
    dev = np.array([[0.02], [0.045]])
    v = s.violation(ss, dev)
    bound = 0.05 - 2.0 * 0.01
    np.testing.assert_allclose(v, [0.0, (0.045 - bound) / 0.05])


def test_objective_aggregates_bayesian_minimax_and_nominal():
    out = {}
    for rob in ("none", "bayesian", "minimax"):
        s = _Setup(_short_sway(robustness=rob), 1)
        ob = _Objective(s, seed=3, ref=1.0)
        x = s.lb + np.random.default_rng(2).random((4, s.lb.size)) * (s.ub - s.lb)
        cost, lazy = ob(x, 0)
        # The violation comes lazily: a lower bound, completed (exactly the eager value,
        # and never below the bound) for the particles the swarm asks about.
        mask = np.array([True, False, True, True])
        exact = lazy.complete(mask)
        crit_th, con_th = ob.fixed
        F, V = ob.raw(aprbs_input(s.problem, x, s.u0), crit_th, con_th)
        np.testing.assert_array_equal(exact, V[mask])
        assert np.all(lazy.lower <= V) and np.all(lazy.lower >= 0)
        np.testing.assert_array_equal(cost, ob.normalise(F))
        # ... and the cost is, independently of the objective's batched Gram kernel, the
        # mean (Bayesian, Eq. 12) or the worst (minimax) of tr(M_rel⁻¹) over the criterion
        # samples, M from the exact sensitivities with the design's known σ (Eq. 5)
        U = aprbs_input(s.problem, x, s.u0)
        model = build_model("sway")
        per = np.array(
            [
                [
                    criterion(
                        fisher_information(
                            output_sensitivities(model, U[i], s.problem.sample_period, th)[1],
                            s.sigma_known,
                        ),
                        th,
                        "trace",
                    )
                    for th in crit_th
                ]
                for i in range(x.shape[0])
            ]
        )
        agg = {"none": per[:, 0], "bayesian": per.mean(axis=1), "minimax": per.max(axis=1)}
        np.testing.assert_allclose(cost, agg[rob] / ob.ref, rtol=1e-9)
        out[rob] = (cost, V)
        if rob == "none":
            assert crit_th.shape == (1, 3) and np.array_equal(crit_th[0], s.theta_nominal)
        else:
            assert crit_th.shape == (3, 3) and con_th.shape == (8 + 4, 3)  # corners + extra
    # Same fixed samples (same seed): worst case >= mean for every particle.
    assert np.all(out["minimax"][0] >= out["bayesian"][0] - 1e-12)
    assert np.all(out["minimax"][1] >= out["bayesian"][1] - 1e-12)


@pytest.mark.parametrize("robustness", ["bayesian", "minimax"])
def test_the_partial_envelope_check_bounds_the_violation_and_completes_to_the_eager_value(
    robustness,
):
    # With 8 corners and 32 extra draws (40 >= 32) the envelope check comes in two parts:
    # a quarter of the constraint samples first, a bound between the lower one and the
    # exact violation; completed, with or without the partial part, the eager value bit
    # for bit (each (particle, sample) row is simulated once, in whichever call)
    s = _Setup(_short_sway(robustness=robustness, constraint_samples=32), 1)
    ob = _Objective(s, seed=3, ref=1.0)
    x = s.lb + np.random.default_rng(2).random((6, s.lb.size)) * (s.ub - s.lb)
    cost, lazy = ob(x, 0)
    assert lazy.partial is not None
    crit_th, con_th = ob.fixed
    assert con_th.shape == (8 + 32, 3)
    _, V = ob.raw(aprbs_input(s.problem, x, s.u0), crit_th, con_th)
    asked = np.array([True, True, False, True, False, True])
    bound = lazy.partial(asked)
    assert np.all(lazy.lower[asked] <= bound) and np.all(bound <= V[asked])
    assert np.any(bound > lazy.lower[asked])  # the corners of a 6 s sway trial do bind
    # the partial check's quarter: the samples on which the reference input comes closest
    # to the envelope (none of the other samples closer than any of them)
    first = ob._closest_to_the_envelope(con_th)
    ss, dev = s.ev.sim(con_th, np.repeat(reference_input(s)[None], len(con_th), axis=0))
    closeness = s.exceedance(ss, dev)
    assert first.size == 10 and closeness[first].min() >= np.delete(closeness, first).max()
    np.testing.assert_array_equal(
        np.maximum(closeness, 0.0), s.violation(ss, dev)
    )  # the violation before its clip at 0
    done = np.array([True, False, True, True, False, False])  # partial-ed or not
    np.testing.assert_array_equal(lazy.complete(done), V[done])
    np.testing.assert_array_equal(lazy.complete(~done), V[~done])
    # the sway default (8 corners, no extra draws) has no partial part
    assert _Objective(_Setup(_short_sway(constraint_samples=0), 1), 3, 1.0)(x, 0)[1].partial is None


@pytest.mark.parametrize("method", ["pso", "pso-native"])
def test_a_design_with_the_partial_envelope_check_is_the_design_without_it(monkeypatch, method):
    import auv_excite.design.problem as problem_module

    pr = _short_sway(constraint_samples=32)
    opt = PSOOptions(particles=8, iterations=6, penalty=PenaltySchedule(scale=10.0))
    calls = []
    real = problem_module._Setup.sim_rows

    def counted(self, theta, *args, **kwargs):
        calls.append(len(theta))
        return real(self, theta, *args, **kwargs)

    monkeypatch.setattr(problem_module._Setup, "sim_rows", counted)
    staged = design(pr, pso=opt, rng=4, method=method)
    rows_staged, calls[:] = sum(calls), []
    monkeypatch.setattr(problem_module, "_PARTIAL_MIN_SAMPLES", 10**9)
    whole = design(pr, pso=opt, rng=4, method=method)
    assert np.array_equal(staged.x, whole.x)
    for k in ("best_fun", "best_criterion", "best_violation", "nfev"):
        assert np.array_equal(getattr(staged.pso.history, k), getattr(whole.pso.history, k))
    assert staged.criterion_expected == whole.criterion_expected
    assert rows_staged < sum(calls)  # fewer envelope simulations for the same design


# ------------------------------------------------------------------ whole design


def test_small_design_runs_reproducibly_and_records_its_settings():
    pr = _short_sway()
    opt = PSOOptions(particles=6, iterations=4, penalty=PenaltySchedule(scale=10.0))
    seen = []
    r1 = design(pr, pso=opt, rng=11, progress=lambda r: seen.append(r.nit))
    r2 = design(pr, pso=opt, rng=11)
    assert seen == [0, 1, 2, 3, 4]
    assert np.array_equal(r1.u, r2.u) and r1.criterion_expected == r2.criterion_expected
    assert r1.u.shape == (pr.n_samples, 1) and np.all(np.abs(r1.u) <= D10 + 1e-15)
    assert r1.pso.nfev == 6 * 5
    b = r1.design_block
    assert b["seed"] == 11
    assert b["problem"]["robustness"] == "bayesian" and b["problem"]["samples"] == 3
    assert b["pso"]["particles"] == 6 and b["pso"]["iterations"] == 4
    assert b["prior"]["parameters"] == ["Yvdot", "Yv", "Yvv"]
    assert b["criterion"]["expected_samples"] == 16
    assert 0.0 <= b["constraint_satisfaction"]["fraction"] <= 1.0
    assert b["software"]["version"]
    np.testing.assert_array_equal(r1.schedule.sample(r1.t), r1.u)


def test_design_resumes_from_checkpoint(tmp_path):
    pr = _short_sway(resample=True)  # redrawn samples are derived from (seed, iteration)
    full = design(pr, pso=PSOOptions(particles=5, iterations=6), rng=2)
    ck = tmp_path / "design.npz"
    design(pr, pso=PSOOptions(particles=5, iterations=3), rng=2, checkpoint=ck)
    resumed = design(
        pr, pso=PSOOptions(particles=5, iterations=6), rng=2, checkpoint=ck, resume=True
    )
    assert np.array_equal(resumed.x, full.x)
    assert np.array_equal(resumed.pso.history.best_fun, full.pso.history.best_fun)
    # A resume under another problem or seed would continue bests scored by the old one.
    from auv_excite.design.pso import CheckpointError

    for other, seed in ((_short_sway(resample=True, robustness="minimax"), 2), (pr, 3)):
        with pytest.raises(CheckpointError, match="different objective"):
            design(other, pso=PSOOptions(particles=5, iterations=8), rng=seed, checkpoint=ck,
                   resume=True)  # fmt: skip


def test_warm_start_from_a_robust_design_makes_the_optimal_one_no_worse_at_nominal(tmp_path):
    from auv_excite.design.problem import save_design_profile, warm_start_positions
    from auv_excite.signals.profiles import load_profile

    opt = PSOOptions(particles=6, iterations=4, penalty=PenaltySchedule(scale=10.0))
    robust = design(_short_sway(), pso=opt, rng=5)
    path = save_design_profile(robust, tmp_path / "robust.json")
    x = warm_start_positions([path], _short_sway(robustness="none"))
    np.testing.assert_array_equal(x[0], robust.x)  # recorded exactly in the profile
    nominal = _short_sway(robustness="none")
    seeded = design(nominal, pso=opt, rng=6, x_init=x)
    # The robust design is feasible at nominal, so the seeded swarm's best can only be
    # better there (both re-scored by the same nominal criterion).
    assert seeded.pso.maxcv == 0.0
    assert seeded.criterion_nominal <= robust.criterion_nominal * (1 + 1e-12)
    # Different channels are refused, naming both.
    other = DesignProblem(
        model="sway", horizon=6.0, channels=(ChannelSpec("delta_r", D10, segments=5, min_hold=0.5),)
    )
    with pytest.raises(DesignError, match="designed for model 'sway' with channels"):
        warm_start_positions([load_profile(path)], other)


def test_cli_channel_arguments_build_the_channels():
    from auv_excite.cli.design import channels_from_arguments

    assert channels_from_arguments("6dof", None, None, None) is None  # the paper's default
    ch = channels_from_arguments("6dof", "delta_sR,delta_sL,X_prop", 20, 1.5, 8.0)
    assert [c.name for c in ch] == ["delta_sR", "delta_sL", "X_prop"]
    assert ch[0].bound == pytest.approx(math.radians(8.0)) and ch[2].bound == 50.0
    assert all(c.segments == 20 and c.min_hold == 1.5 for c in ch)
    with pytest.raises(DesignError, match="unknown \\['delta_q'\\].*allowed"):
        channels_from_arguments("6dof", "delta_q", None, None)


def test_reference_cost_is_finite_and_positive():
    s = _Setup(_short_sway(), 1)
    assert np.isfinite(_reference_cost(s)) and _reference_cost(s) > 0


def test_cli_arguments_parse_with_paper_defaults():
    p = argparse.ArgumentParser()
    add_design_arguments(p)
    a = p.parse_args(["--out", "x.json"])
    assert (a.model, a.robust, a.criterion, a.seed) == ("sway", "bayesian", "trace", 0)
    a = p.parse_args(
        ["--model", "6dof", "--robust", "minimax", "--samples", "4", "--particles", "9"]
        + ["--iterations", "3", "--criterion", "det", "--seed", "5", "--out", "p.json"]
    )
    assert (a.model, a.robust, a.samples, a.particles, a.iterations) == ("6dof", "minimax", 4, 9, 3)
    with pytest.raises(SystemExit):
        p.parse_args(["--robust", "maybe", "--out", "x.json"])


@pytest.mark.slow
def test_sway_robust_design_keeps_the_measured_constraint_under_the_prior():
    # Reduced paper case (full horizon, smaller swarm). The robust design keeps the v̇
    # envelope on measured outputs (SNR 30) for >= 99 % of fresh prior draws; the optimal
    # design keeps it at nominal. (Whether the optimal design breaks it under the prior
    # depends on whether the bound is active at the nominal optimum; not asserted.)
    opt = PSOOptions(particles=20, iterations=60, penalty=PenaltySchedule(scale=10.0))
    res = {}
    for rob in ("bayesian", "none"):
        pr = DesignProblem(robustness=rob, samples=8, rescore_samples=200, check_samples=400)
        res[rob] = design(pr, pso=opt, rng=0)
        assert res[rob].pso.success, rob
    assert res["bayesian"].constraint_satisfaction >= 0.99
    s = _Setup(res["bayesian"].problem, 1)
    # Simulated independently: |v̇| inside 0.05 at every corner for the robust input, and
    # at nominal for the optimal one.
    y = simulate(s.model, res["bayesian"].u, 0.05, s.corners()).y
    assert np.max(np.abs(y[..., 1])) <= 0.05
    y = simulate(s.model, res["none"].u, 0.05).y
    assert np.max(np.abs(y[:, 1])) <= 0.05


@pytest.mark.slow
def test_cli_writes_a_loadable_profile_with_the_design_block(tmp_path):
    from auv_excite.cli.design import run_design_cli
    from auv_excite.signals.profiles import load_profile

    p = argparse.ArgumentParser()
    add_design_arguments(p)
    out = tmp_path / "sway.json"
    args = p.parse_args(
        ["--iterations", "2", "--particles", "4", "--samples", "2", "--seed", "3"]
        + ["--quiet", "--out", str(out)]
    )
    rc = run_design_cli(args)
    assert rc in (0, 1)  # 1: best point infeasible after 2 moves; the profile is written
    prof = load_profile(out)
    assert prof.model == "sway" and prof.u.shape == (1200, 1)
    d = prof.design
    assert d["seed"] == 3 and d["pso"]["particles"] == 4 and d["problem"]["samples"] == 2
    assert d["criterion"]["expected_samples"] == 1000
    assert d["prior"]["parameters"] == ["Yvdot", "Yv", "Yvv"]
    if rc == 1:
        # A design that failed its constraints does not replace the profile already there.
        before = out.read_bytes()
        assert run_design_cli(args) == 1
        assert out.read_bytes() == before
        assert load_profile(tmp_path / "sway.failed.json").u.shape == (1200, 1)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--out", "{tmp}"], "is a directory"),
        (["--out", "/dev/null"], "not a regular file"),
        (["--out", "{tmp}/no/such/../x.json"], None),  # a folder made when written: fine
        (["--out", "{tmp}/p.json", "--resume"], "--resume needs --checkpoint"),
        (["--out", "{tmp}/p.json", "--resume", "--checkpoint", "{tmp}/none.npz"], None),
        (["--out", "{tmp}/p.json", "--checkpoint", "{tmp}/old.npz"], "add --resume to continue"),
        (["--out", "{tmp}/p.json", "--checkpoint", "{tmp}/old.npz", "--resume"], None),
    ],
)
def test_cli_refuses_files_it_would_lose_work_on_before_designing(tmp_path, argv, message):
    from auv_excite.cli.design import _check_files
    from auv_excite.core.errors import AuvExciteError

    (tmp_path / "old.npz").write_bytes(b"an earlier run")
    p = argparse.ArgumentParser()
    add_design_arguments(p)
    args = p.parse_args([a.replace("{tmp}", str(tmp_path)) for a in argv])
    if message is None:
        _check_files(args)
    else:
        with pytest.raises(AuvExciteError, match=message):
            _check_files(args)


def test_population_statistics_do_not_depend_on_how_the_batch_is_split():
    # The designer splits each population over min(4, cores) threads; a seed must give
    # the same design on a 2-core CI runner and a 16-core workstation, so the rows' numbers
    # must not depend on the chunk shape (batch 80 in 1, 2 or 4 calls of 80, 40, 24 rows).
    from auv_excite.design.problem import aprbs_input

    pr = DesignProblem()
    out = {}
    for workers in (1, 2, 4):
        s = _Setup(pr, workers)
        rng = np.random.default_rng(0)
        th = s.prior_lo + rng.random((80, s.prior_lo.size)) * (s.prior_hi - s.prior_lo)
        x = s.lb + rng.random((80, s.lb.size)) * (s.ub - s.lb)
        u = np.stack([aprbs_input(pr, xi, s.u0) for xi in x])
        out[workers] = s.ev.sens(th, u) + s.ev.sim(th, u)
    for workers in (2, 4):
        for a, b in zip(out[1], out[workers], strict=True):
            np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ nuisances


def test_a_design_for_a_fit_with_nuisances_scores_their_marginal_information():
    """With an unknown start and unknown offsets, the designer's criterion at each prior
    sample is ``analyse``'s with those nuisances marginalised (the Schur complement the
    fit's CRLB has), never better than the same input's with them known; a problem
    without nuisances has the fields left out of its fingerprint."""
    from auv_excite.design.information import analyse
    from auv_excite.design.problem import _Setup
    from auv_excite.models.nuisances import Nuisances

    pr = _short_sway(nuisance_biases=("v", "vdot"), nuisance_states=("v",))
    res = design(pr, pso=PSOOptions(particles=4, iterations=2), rng=5)
    assert res.design_block["criterion"]["marginalised"] == ["x0_v", "bias_v", "bias_vdot"]
    assert res.design_block["problem"]["nuisance_biases"] == ["v", "vdot"]
    assert "nuisance_biases" not in _short_sway().to_dict()
    s, s0 = _Setup(pr, 1), _Setup(_short_sway(), 1)
    n = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})
    th = s.draw(3, "random", np.random.default_rng(0))
    u = np.broadcast_to(res.u, (3, *res.u.shape))
    G, ss, _ = s.ev.sens(th, u)
    F = s.criteria(G, ss, th)
    G0, ss0, _ = s0.ev.sens(th, u)
    F0 = s0.criteria(G0, ss0, th)
    for j in range(3):
        a = analyse(s.model, res.u, pr.sample_period, th[j], sigma=s.sigma_known, nuisances=n)
        assert F[j] == pytest.approx(a.criteria["trace"], rel=1e-9)
        assert F[j] > F0[j]  # estimating more from the same data: less information
    assert res.criterion_nominal == pytest.approx(
        analyse(s.model, res.u, pr.sample_period, sigma=s.sigma_known, nuisances=n)
        .criteria["trace"], rel=1e-9
    )  # fmt: skip


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"nuisance_biases": ("w",)}, r"unknown outputs \['w'\]; the sway model's outputs"),
        ({"nuisance_states": ("vdot",)}, r"unknown states \['vdot'\]"),
        ({"nuisance_biases": "v"}, "must be a sequence of names"),
        ({"nuisance_states": ("v", "v")}, "more than once"),
        ({"nuisance_biases": 3}, "must be a sequence of names"),
    ],
)
def test_nuisances_of_a_design_that_the_model_has_not_are_refused(kw, message):
    from auv_excite.design.problem import _Setup

    with pytest.raises(DesignError, match=message):
        _Setup(_short_sway(**kw), 1)


@pytest.mark.slow
def test_a_design_refuses_nuisances_that_no_input_can_separate():
    """With no current, the initial heading ψ(0) and an offset on ψ both only add a
    constant to ψ: every input scores them inf, so the designer refuses the pair by name
    before it starts (the sway nuisances of
    ``test_a_design_for_a_fit_with_nuisances_scores_their_marginal_information`` pass the
    same check)."""
    from auv_excite.design.problem import score_input

    pr = DesignProblem(model="6dof", horizon=3.0, samples=2, rescore_samples=2,
                       nuisance_states=("psi",), nuisance_biases=("psi",), channels=tuple(
                           ChannelSpec(c, D10, segments=3, min_hold=0.5)
                           for c in ("delta_rT", "delta_rB", "delta_sR", "delta_sL")))  # fmt: skip
    message = (r"nuisance\(s\) \['x0_psi', 'bias_psi'\] cannot be identified from outputs "
               r"\['u', .*'psi'\] with any input tried")  # fmt: skip
    with pytest.raises(DesignError, match=message):
        design(pr, pso=PSOOptions(particles=3, iterations=1), rng=0)
    with pytest.raises(DesignError, match=message):
        score_input(pr, np.zeros((pr.n_samples, 4)), draws=2)


def test_the_design_cli_takes_nuisance_names_and_refuses_values_and_hybrid(tmp_path, capsys):
    from auv_excite.cli.design import run_design_cli

    p = argparse.ArgumentParser()
    add_design_arguments(p)
    base = ["--quiet", "--out", str(tmp_path / "d.json")]
    for argv, message in (
        (["--bias", "v=0.01"], "--bias 'v=0.01': a design marginalises what the fit will "
                               "estimate, so it takes names only"),
        (["--bias", "v,vdot", "--initial", "v", "--method", "hybrid"],
         "method 'hybrid' has no nuisances in its smooth criterion"),
        (["--initial", "r"], "nuisance_states names unknown states ['r']"),
    ):  # fmt: skip
        assert run_design_cli(p.parse_args([*argv, *base])) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()
    args = p.parse_args(["--bias", "v,vdot", "--initial", "v", *base])
    assert (args.bias, args.initial) == (["v,vdot"], ["v"])


def test_none_means_no_nuisances_and_score_input_checks_its_arguments():
    from auv_excite.design.problem import score_input

    assert "nuisance_biases" not in _short_sway(nuisance_biases=None).to_dict()
    pr = _short_sway()
    for draws in (0, 2.5, True):
        with pytest.raises(DesignError, match="draws must be an integer >= 1"):
            score_input(pr, np.zeros((pr.n_samples, 1)), draws=draws)
    with pytest.raises(DesignError, match=r"u must be \[120, 1\]"):
        score_input(pr, np.zeros((7, 1)), draws=2)
