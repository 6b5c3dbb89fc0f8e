"""The hybrid design method: exact gradients of the smooth objective, the result checked by
the exact feasibility rule, a seed reproduced bit for bit, and the population spread over a
Dask cluster with the single-machine result."""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from test_design import _short_sway as short_sway

import auv_excite.design.problem as problem_module
from auv_excite.design.problem import (
    ChannelSpec,
    DesignError,
    _hold_samples,
    _Objective,
    _reference_cost,
    _Setup,
    _smooth_objective,
    aprbs_input,
    design,
)
from auv_excite.design.pso import LazyViolation, PenaltySchedule, PSOOptions
from auv_excite.design.refine import LevelMap, RefineOptions

D10 = math.radians(10.0)


def _short_sway(encoding="increments", **kw):
    # test_design's short case, with the level encoding chosen
    chan = ChannelSpec("delta_r", D10, segments=6, min_hold=0.5, encoding=encoding)
    return short_sway(**{"channels": (chan,), **kw})


def _level_map(pr, setup):
    return LevelMap(
        pr.n_samples,
        [_hold_samples(c, pr.sample_period) for c in pr.channels],
        [c.bound for c in pr.channels],
        [c.encoding == "increments" for c in pr.channels],
        setup.u0,
    )


def _point(setup, seed):
    rng = np.random.default_rng(seed)
    return setup.lb + rng.random(setup.lb.size) * (setup.ub - setup.lb)


@pytest.mark.parametrize("encoding", ["increments", "levels"])
def test_exact_level_map_is_the_designers_input(encoding):
    pr = _short_sway(encoding)
    s = _Setup(pr, 1)
    lm = _level_map(pr, s)
    for seed in range(5):
        x = _point(s, seed)
        np.testing.assert_array_equal(lm.input([x], exact=True), aprbs_input(pr, x, s.u0))
        # the relaxed input differs only at the samples a switch falls inside
        diff = np.abs(lm.input([x]) - aprbs_input(pr, x, s.u0))[:, 0]
        assert np.count_nonzero(diff > 1e-12) <= pr.channels[0].segments - 1


def test_smooth_criterion_equals_the_designers_on_the_grid():
    pr = _short_sway()
    s = _Setup(pr, 1)
    ref = _reference_cost(s)
    obj = _Objective(s, 0, ref)
    crit, _ = obj.fixed
    u = aprbs_input(pr, _point(s, 3), s.u0)
    smooth = _smooth_objective(s, ref, RefineOptions())
    k = crit.shape[0]
    G, ss, _ = s.ev.sens(crit, np.repeat(u[None], k, axis=0))
    exact = obj.normalise(s.criteria(G, ss, crit))
    np.testing.assert_allclose(smooth.criterion_values(u, crit), exact, rtol=1e-10)


@pytest.mark.parametrize("criterion", ["trace", "det"])
def test_gradient_matches_central_differences(criterion):
    # levels and duration weights of the relaxed input, envelope penalty active
    pr = _short_sway(criterion=criterion, constraints=None)
    s = _Setup(pr, 1)
    ref = _reference_cost(s)
    crit, con = _Objective(s, 0, ref).fixed
    smooth = _smooth_objective(s, ref, RefineOptions())
    lm = _level_map(pr, s)
    x = _point(s, 7)
    x[:6] = 0.6 * D10 * np.array([1.0, -1.5, 1.4, -1.2, 1.1, -0.5])  # inside ±κ: no clipping
    mu = 1e3

    def value(z):
        return smooth.value_and_grad(lm.input([z]), lm.input([z], exact=True), crit, con, mu)

    v, g, g_exact = value(x)
    assert v > smooth.criterion_values(lm.input([x]), crit).mean()  # the penalty is on
    grad = lm.pullback([x], g)[0] + lm.pullback([x], g_exact, exact=True)[0]
    for i in range(x.size):
        h = 1e-6 if i < 6 else 1e-7
        e = np.zeros_like(x)
        e[i] = h
        # the exact input's envelope does not move with a weight (floor) unless a switch
        # crosses a grid sample: one-sided where that happens is excluded by small h
        fd = (value(x + e)[0] - value(x - e)[0]) / (2 * h)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-6 * max(1.0, abs(v))), i


def _hybrid(pr, seed=5, **kw):
    return design(
        pr,
        pso=PSOOptions(particles=6, iterations=3, penalty=PenaltySchedule(scale=10.0)),
        rng=seed,
        method="hybrid",
        refine=RefineOptions(iterations=6, rounds=2),
        **kw,
    )


def test_hybrid_is_feasible_by_the_exact_rule_reproducible_and_no_worse_than_its_swarm():
    pr = _short_sway()
    seen = []
    r1 = _hybrid(pr, progress=lambda r: seen.append(r.nit))
    r2 = _hybrid(pr)
    assert seen == [0, 1, 2, 3]
    assert np.array_equal(r1.x, r2.x) and np.array_equal(r1.u, r2.u)
    assert r1.criterion_expected == r2.criterion_expected
    assert r1.design_block["refinement"] == r2.design_block["refinement"]
    # the result, re-scored by the designer's own objective on the same samples
    s = _Setup(pr, 1)
    obj = _Objective(s, r1.seed, _reference_cost(s))
    F, V = obj.raw(aprbs_input(pr, r1.x[None], s.u0), *obj.fixed)
    assert r1.pso.success and V[0] == 0.0 and r1.pso.maxcv == 0.0
    assert obj.normalise(F)[0] == r1.pso.criterion
    start = r1.design_block["refinement"]["start"]
    # the feasibility rule: feasible beats the swarm's infeasible best, else no worse
    assert start["maxcv"] > 0 or r1.pso.criterion <= start["criterion_normalised"]
    np.testing.assert_array_equal(r1.schedule.sample(r1.t), r1.u)
    assert r1.design_block["design_method"] == "hybrid"


def test_hybrid_refuses_what_it_does_not_refine():
    for pr in (_short_sway(robustness="minimax"), _short_sway(resample=True)):
        with pytest.raises(DesignError, match="hybrid"):
            _hybrid(pr)
    with pytest.raises(DesignError, match="method must be one of"):
        design(_short_sway(), method="newton")


@pytest.mark.parametrize("method", ["hybrid", "pso-native", "pso"])
def test_design_on_a_dask_cluster_is_bit_for_bit_the_single_machine_design(method, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    # pso: the JAX kernels, with 32 extra envelope draws (the partial envelope check)
    pr = _short_sway(constraint_samples=32) if method == "pso" else _short_sway()
    partials = []

    def spied(lower, complete, partial=None):  # counts the partial checks asked for
        def counted(mask):
            partials.append(int(mask.sum()))
            return partial(mask)

        return LazyViolation(lower, complete, None if partial is None else counted)

    monkeypatch.setattr(problem_module, "LazyViolation", spied)
    if method == "hybrid":
        run = _hybrid
    else:

        def run(pr, **kw):
            opt = PSOOptions(particles=6, iterations=3, penalty=PenaltySchedule(scale=10.0))
            return design(pr, pso=opt, rng=5, method=method, **kw)

    here = run(pr)
    n_here = len(partials)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:  # fmt: skip
        with distributed.Client(cluster) as client:
            there = run(pr, executor=client.get_executor(), tasks=2)
    assert there.design_block["design_method"] == method
    if method == "pso":  # the partial check ran, as often here as on the cluster
        assert n_here > 0 and len(partials) == 2 * n_here
    assert np.array_equal(there.x, here.x)
    assert np.array_equal(there.pso.history.best_fun, here.pso.history.best_fun)
    assert there.criterion_expected == here.criterion_expected


class _RecordingPool(ThreadPoolExecutor):
    """An executor that keeps the arguments of every task it is given."""

    def __init__(self):
        super().__init__(2)
        self.calls = []

    def submit(self, fn, *args, **kwargs):
        future = super().submit(fn, *args, **kwargs)
        self.calls.append((args, future))
        return future


@pytest.mark.parametrize(
    "extra", [{}, {"noise": "own"}, {"nuisance_biases": ("v", "vdot")}],
    ids=["known-noise", "own-noise", "offsets-marginalised"],
)  # fmt: skip
def test_a_cluster_task_carries_each_particles_input_once(extra):
    # a particle's k criterion rows (and its envelope rows) share one input: a task sends
    # the swarm positions its rows' inputs are made from, once each, and every row's index
    # into them, not k copies of the sampled input (and the prior samples once each); it
    # gets back each row's criterion (from the information weighted by the client's σ,
    # nuisances marginalised on the worker), not the ny Gram matrices, and the design is
    # the single-machine one bit for bit
    pr = _short_sway(**extra)
    opt = PSOOptions(particles=6, iterations=3, penalty=PenaltySchedule(scale=10.0))
    here = design(pr, pso=opt, rng=5)
    with _RecordingPool() as pool:
        there = design(pr, pso=opt, rng=5, executor=pool, tasks=2)
    assert np.array_equal(there.x, here.x)
    assert np.array_equal(there.pso.history.best_fun, here.pso.history.best_fun)
    assert there.criterion_expected == here.criterion_expected
    kinds = {"criteria": 0, "sim": 0}
    # the workers evaluate with the client's kernel: the compiled one under the default
    # method where it serves (known and own noise), JAX's with the offsets
    kernel = {"pso-native": "native", "pso": "jax"}[here.design_block["design_method"]]
    assert kernel == ("jax" if extra.get("nuisance_biases") else "native")
    s = _Setup(pr, 1, kernel=kernel)
    known = s.sigma_known  # the reference input's σ, or None: each row's own
    for (_problem, kind, (samples, which), positions, rows, sigma, k), future in pool.calls:
        assert k == kernel
        kinds[kind] += 1
        theta = samples[which]  # the distinct prior samples, once each, and an index
        assert len(np.unique(samples, axis=0)) == len(samples) <= pr.samples + 8 + 4
        assert positions.shape[1:] == s.lb.shape  # positions, not inputs
        assert (sigma is None) if known is None else np.array_equal(sigma, known)
        if kind == "criteria":
            assert future.result()[0].shape == theta.shape[:1]  # one number per row
        assert rows.shape == theta.shape[:1]
        assert np.array_equal(np.unique(rows), np.arange(positions.shape[0]))  # each used
        # rows per input: the k samples, or the box's 8 corners and the extra draws
        per_input = pr.samples if kind == "criteria" else 8 + pr.constraint_samples
        assert positions.shape[0] <= -(-theta.shape[0] // per_input) + 1
    assert kinds["criteria"] >= 2 * (opt.iterations + 1) and kinds["sim"] >= 1


def test_threads_of_the_refinement_give_the_same_sums():
    pr = _short_sway()
    s = _Setup(pr, 2)
    ref = _reference_cost(s)
    crit, con = _Objective(s, 0, ref).fixed
    smooth = _smooth_objective(s, ref, RefineOptions())
    u = aprbs_input(pr, _point(s, 1), s.u0)
    one = smooth.value_and_grad(u, u, crit, con, 1e3, workers=2)
    with ThreadPoolExecutor(2) as pool:
        two = smooth.value_and_grad(u, u, crit, con, 1e3, workers=2, pool=pool)
    assert one[0] == two[0]
    assert np.array_equal(one[1], two[1]) and np.array_equal(one[2], two[2])


def test_design_cli_takes_a_method_and_refuses_a_scheduler_that_does_not_answer(tmp_path, capsys):
    from auv_excite.cli.main import main

    out = str(tmp_path / "d.json")
    argv = ["design", "--out", out, "-q", "--segments", "6", "--min-hold", "0.5"]
    with pytest.raises(SystemExit):
        main([*argv, "--method", "newton"])
    assert main([*argv, "--scheduler", "tcp://127.0.0.1:1"]) == 2
    assert "--scheduler tcp://127.0.0.1:1: cannot connect" in capsys.readouterr().err


def test_hybrid_resumes_its_swarm_from_a_checkpoint(tmp_path):
    # the swarm stage resumes as the PSO does; the refinement reruns from its result
    pr = _short_sway()

    def run(iterations, **kw):
        return design(pr, pso=PSOOptions(particles=5, iterations=iterations), rng=2,
                      method="hybrid", refine=RefineOptions(iterations=4, rounds=1),
                      **kw)  # fmt: skip

    full = run(4)
    ck = tmp_path / "design.npz"
    run(2, checkpoint=ck)
    resumed = run(4, checkpoint=ck, resume=True)
    assert np.array_equal(resumed.x, full.x)
    assert resumed.design_block["refinement"] == full.design_block["refinement"]
