"""Tests of the constraint-robust PSO on standard benchmarks with known optima.

Constrained problems are stated as in Liang et al. (2006), "Problem definitions and
evaluation criteria for the CEC 2006 special session on constrained real-parameter
optimization" (g04, g06, g08, with their best known values), and the pressure vessel of
Kannan & Kramer (1994) in its continuous form (best known 5885.3328 at
x = (0.7781686, 0.3846492, 40.3196187, 200), e.g. Garg 2016, the paper's ref. [32]).
Violation V = Σ max(0, g_j), as in the paper's Eq. 17.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.design.pso import (
    CheckpointError,
    LazyViolation,
    ParticleSwarm,
    PenaltySchedule,
    PSOOptions,
    constriction_coefficient,
    minimize_pso,
)


def _violation(g: np.ndarray) -> np.ndarray:
    return np.maximum(g, 0.0).sum(axis=1)


def g04(x):
    # CEC 2006 g04 (Himmelblau); f* = -30665.538671783317.
    x1, x2, x3, x4, x5 = x.T
    u = 85.334407 + 0.0056858 * x2 * x5 + 0.0006262 * x1 * x4 - 0.0022053 * x3 * x5
    v = 80.51249 + 0.0071317 * x2 * x5 + 0.0029955 * x1 * x2 + 0.0021813 * x3**2
    w = 9.300961 + 0.0047026 * x3 * x5 + 0.0012547 * x1 * x3 + 0.0019085 * x3 * x4
    f = 5.3578547 * x3**2 + 0.8356891 * x1 * x5 + 37.293239 * x1 - 40792.141
    return f, _violation(np.stack([u - 92, -u, v - 110, 90 - v, w - 25, 20 - w], axis=1))


G04_BOUNDS = [(78, 102), (33, 45), (27, 45), (27, 45), (27, 45)]
G04_FSTAR = -30665.538671783317


def g06(x):
    # CEC 2006 g06; f* = -6961.8138755801685 at (14.095, 0.84296).
    x1, x2 = x.T
    f = (x1 - 10) ** 3 + (x2 - 20) ** 3
    g = np.stack([-((x1 - 5) ** 2) - (x2 - 5) ** 2 + 100, (x1 - 6) ** 2 + (x2 - 5) ** 2 - 82.81], 1)
    return f, _violation(g)


G06_BOUNDS = [(13, 100), (0, 100)]
G06_FSTAR = -6961.8138755801685


def g08(x):
    # CEC 2006 g08; f* = -0.0958250414180359 at (1.2279713, 4.2453733).
    x1, x2 = x.T
    with np.errstate(invalid="ignore", divide="ignore"):
        f = -(np.sin(2 * np.pi * x1) ** 3) * np.sin(2 * np.pi * x2) / (x1**3 * (x1 + x2))
    return f, _violation(np.stack([x1**2 - x2 + 1, 1 - x1 + (x2 - 4) ** 2], 1))


G08_FSTAR = -0.0958250414180359


def pressure_vessel(x):
    # Kannan & Kramer 1994, continuous; volume constraint divided by 1296000 so the three
    # constraints have comparable scale; g4 (x4 <= 240) is inactive inside the box.
    x1, x2, x3, x4 = x.T
    f = 0.6224 * x1 * x3 * x4 + 1.7781 * x2 * x3**2 + 3.1661 * x1**2 * x4 + 19.84 * x1**2 * x3
    vol = np.pi * x3**2 * x4 + 4.0 / 3.0 * np.pi * x3**3
    g = np.stack([-x1 + 0.0193 * x3, -x2 + 0.00954 * x3, 1.0 - vol / 1296000.0], 1)
    return f, _violation(g)


PV_BOUNDS = [(0, 99), (0, 99), (10, 200), (10, 200)]
PV_FSTAR = 5885.3328


def sphere(x):
    return np.sum(x**2, axis=1)


def rosenbrock(x):
    return np.sum(100 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (1 - x[:, :-1]) ** 2, axis=1)


def _rel(f, fstar):
    return (f - fstar) / abs(fstar)


# ------------------------------------------------------------------ coefficients


def test_constriction_coefficient_clerc_value():
    # Clerc & Kennedy 2002: phi = 4.1 gives chi = 0.729843788...
    assert constriction_coefficient(2.05, 2.05) == pytest.approx(0.7298437881283576, rel=1e-15)
    assert PSOOptions().chi == pytest.approx(0.7298437881283576, rel=1e-15)


@pytest.mark.parametrize("phi1,phi2", [(2.0, 2.0), (1.0, 1.5), (-1.0, 6.0)])
def test_constriction_rejects_phi_not_above_four(phi1, phi2):
    with pytest.raises(ValueError, match="phi"):
        constriction_coefficient(phi1, phi2)


def test_penalty_schedule_is_joines_houck():
    s = PenaltySchedule(c=0.5, alpha=2.0, scale=3.0)
    assert s.weight(0) == pytest.approx(3.0 * 0.25)
    assert s.weight(9) == pytest.approx(3.0 * 25.0)
    w = [s.weight(t) for t in range(50)]
    assert np.all(np.diff(w) > 0)
    assert PenaltySchedule(alpha=0.0).weight(100) == 1.0


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"particles": 1}, "particles"),
        ({"iterations": -1}, "iterations"),
        ({"constraint_handling": "death"}, "constraint_handling"),
        ({"boundary": "wrap"}, "boundary"),
        ({"velocity_clamp": 0.0}, "velocity_clamp"),
        ({"topology": "star"}, "topology"),
        ({"feasibility_tol": -1.0}, "feasibility_tol"),
        ({"stall_iterations": 0}, "stall_iterations"),
        ({"phi1": 1.0}, "phi"),
    ],
)
def test_options_validation_names_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PSOOptions(**kwargs)


def test_penalty_schedule_validation():
    with pytest.raises(ValueError, match="scale"):
        PenaltySchedule(scale=0.0)
    with pytest.raises(ValueError, match="alpha"):
        PenaltySchedule(alpha=-1.0)


def test_bad_bounds_and_objective_shapes_are_reported():
    with pytest.raises(ValueError, match="upper must exceed lower"):
        minimize_pso(sphere, [(0, 1), (2, 2)])
    with pytest.raises(ValueError, match="cost of shape"):
        minimize_pso(lambda x: np.zeros(3), [(0, 1)], options=PSOOptions(particles=4))
    with pytest.raises(ValueError, match="violation of shape"):
        minimize_pso(
            lambda x: (np.zeros(len(x)), np.zeros(1)), [(0, 1)], options=PSOOptions(particles=4)
        )
    with pytest.raises(TypeError, match="rng"):
        minimize_pso(sphere, [(0, 1)], rng="seed")


# ------------------------------------------------------------------ unconstrained


def test_sphere_converges_to_origin():
    r = minimize_pso(
        sphere, [(-5, 5)] * 10, options=PSOOptions(particles=30, iterations=300), rng=0
    )
    assert r.success
    assert r.fun < 1e-10
    assert r.maxcv == 0.0
    assert r.nfev == 30 * 301
    assert r.nit == 300
    assert len(r.history) == 301
    assert np.all(np.diff(r.history.best_fun) <= 0)  # global best never gets worse


def test_rosenbrock_2d_converges_to_ones():
    r = minimize_pso(
        rosenbrock, [(-2, 2)] * 2, options=PSOOptions(particles=30, iterations=500), rng=1
    )
    np.testing.assert_allclose(r.x, [1.0, 1.0], atol=1e-6)
    assert r.fun < 1e-12


# ------------------------------------------------------------------ constrained benchmarks


@pytest.mark.parametrize("handling", ["penalty", "feasibility"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_g04(handling, seed):
    opt = PSOOptions(
        particles=40,
        iterations=500,
        constraint_handling=handling,
        penalty=PenaltySchedule(scale=1e4),
    )
    r = minimize_pso(g04, G04_BOUNDS, options=opt, rng=seed)
    assert r.success and r.maxcv == 0.0
    assert abs(_rel(r.criterion, G04_FSTAR)) < 1e-6
    np.testing.assert_allclose(r.x[[0, 1, 3]], [78.0, 33.0, 45.0], atol=1e-3)


@pytest.mark.parametrize("handling", ["penalty", "feasibility"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_g06_narrow_feasible_region(handling, seed):
    # The feasible crescent is ~0.007 % of the box; damping boundaries avoid the trap of an
    # infeasible minimum of V on the edge x1 = 13.
    opt = PSOOptions(
        particles=40,
        iterations=500,
        constraint_handling=handling,
        boundary="damping",
        penalty=PenaltySchedule(scale=1e4),
    )
    r = minimize_pso(g06, G06_BOUNDS, options=opt, rng=seed)
    assert r.success and r.maxcv == 0.0
    assert 0.0 <= _rel(r.criterion, G06_FSTAR) < 1e-4  # cannot beat the true optimum
    np.testing.assert_allclose(r.x, [14.095, 0.84296], atol=5e-3)


@pytest.mark.parametrize("handling", ["penalty", "feasibility"])
def test_g08(handling):
    opt = PSOOptions(particles=30, iterations=200, constraint_handling=handling)
    r = minimize_pso(g08, [(0, 10), (0, 10)], options=opt, rng=3)
    assert r.success
    assert abs(_rel(r.criterion, G08_FSTAR)) < 1e-9
    np.testing.assert_allclose(r.x, [1.2279713, 4.2453733], atol=1e-6)


def test_pressure_vessel():
    # Ring topology (lbest) with feasibility rules; the optimum sits on the bound x4 = 200,
    # which the absorbing boundary handles naturally.
    errs = []
    for seed in range(5):
        opt = PSOOptions(
            particles=40, iterations=500, constraint_handling="feasibility", topology="ring"
        )
        r = minimize_pso(pressure_vessel, PV_BOUNDS, options=opt, rng=seed)
        assert r.success and r.maxcv == 0.0
        errs.append(_rel(r.criterion, PV_FSTAR))
    errs = np.array(errs)
    assert np.all(errs > -1e-6)  # no run beats the best known value
    assert np.all(errs < 5e-2)
    assert np.median(errs) < 1e-4


def test_feasibility_rules_prefer_feasible_over_lower_cost():
    # Cost is lowest at x = 0, but only x >= 0.6 is feasible: optimum x = 0.6.
    def fun(x):
        return x[:, 0] ** 2, np.maximum(0.6 - x[:, 0], 0.0)

    for handling in ("feasibility", "penalty"):
        opt = PSOOptions(
            particles=10,
            iterations=100,
            constraint_handling=handling,
            penalty=PenaltySchedule(scale=10.0),
        )
        r = minimize_pso(fun, [(-1, 1)], options=opt, rng=0)
        assert r.success, handling
        assert r.x[0] == pytest.approx(0.6, abs=1e-6)


def test_penalty_that_is_too_weak_reports_infeasible_best():
    # h(t) * V never outweighs the cost gain: the result must say so, not claim success.
    def fun(x):
        return -1e6 * x[:, 0], np.maximum(x[:, 0], 0.0)

    opt = PSOOptions(particles=10, iterations=20, penalty=PenaltySchedule(scale=1e-6))
    r = minimize_pso(fun, [(-1, 1)], options=opt, rng=0)
    assert not r.success
    assert r.maxcv > 0
    assert "violates the constraints" in r.message
    assert r.fun == pytest.approx(r.criterion + opt.penalty.weight(20) * r.maxcv)
    np.testing.assert_allclose(r.history.penalty_weight, [opt.penalty.weight(t) for t in range(21)])


def test_nonfinite_objective_values_are_treated_as_worst():
    def fun(x):
        f = np.sum(x**2, axis=1)
        f[x[:, 0] > 0.5] = np.nan
        return f, np.where(x[:, 1] > 0.5, np.nan, 0.0)

    r = minimize_pso(
        fun, [(-1, 1), (-1, 1)], options=PSOOptions(particles=20, iterations=50), rng=0
    )
    assert np.isfinite(r.criterion) and r.maxcv == 0.0
    assert r.fun < 1e-6


# ------------------------------------------------------------------ mechanics


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    boundary=st.sampled_from(["absorb", "reflect", "damping"]),
    clamp=st.sampled_from([None, 0.2, 1.0]),
    lo=st.floats(-10, 10),
    width=st.floats(0.01, 5),
)
def test_every_evaluated_position_is_inside_the_bounds(seed, boundary, clamp, lo, width):
    seen = []

    def fun(x):
        seen.append(x.copy())
        return -np.sum(x, axis=1)  # drives particles into the upper bound

    b = [(lo, lo + width), (lo - 1, lo + 2 * width)]
    opt = PSOOptions(particles=8, iterations=15, boundary=boundary, velocity_clamp=clamp)
    minimize_pso(fun, b, options=opt, rng=seed)
    allx = np.concatenate(seen)
    lb, ub = np.array(b).T
    assert np.all(allx >= lb) and np.all(allx <= ub)


def test_same_seed_reproduces_run_bit_for_bit():
    opt = PSOOptions(particles=12, iterations=40, boundary="damping")
    r1 = minimize_pso(g06, G06_BOUNDS, options=opt, rng=123)
    r2 = minimize_pso(g06, G06_BOUNDS, options=opt, rng=np.random.default_rng(123))
    r3 = minimize_pso(g06, G06_BOUNDS, options=opt, rng=124)
    assert np.array_equal(r1.x, r2.x)
    assert np.array_equal(r1.history.best_fun, r2.history.best_fun)
    assert np.array_equal(r1.population, r2.population)
    assert not np.array_equal(r1.x, r3.x)


@pytest.mark.parametrize("handling", ["penalty", "feasibility"])
def test_lazy_violation_gives_the_eager_run_and_completes_few_particles(handling):
    # g06 with its violation split as the designer splits it: one part known with the
    # cost (the lower bound), the other expensive and completed only where asked.
    asked = []

    def eager(x):
        f, v = g06(x)
        return f, v

    def lazy(x):
        f, v = g06(x)

        def complete(mask):
            asked.append(int(mask.sum()))
            return v[mask]

        return f, LazyViolation(0.5 * v, complete)

    opt = PSOOptions(particles=20, iterations=60, constraint_handling=handling)
    r_eager = minimize_pso(eager, G06_BOUNDS, options=opt, rng=7)
    r_lazy = minimize_pso(lazy, G06_BOUNDS, options=opt, rng=7)
    assert np.array_equal(r_lazy.x, r_eager.x)
    assert np.array_equal(r_lazy.population, r_eager.population)
    for k in ("best_fun", "best_criterion", "best_violation", "nfev"):
        assert np.array_equal(getattr(r_lazy.history, k), getattr(r_eager.history, k))
    assert asked[0] == 20  # the initial swarm has no bests to beat: all completed
    assert sum(asked[1:]) < 20 * 60  # moves that cannot beat their best are not completed


@pytest.mark.parametrize("handling", ["penalty", "feasibility"])
def test_a_partial_bound_gives_the_eager_run_and_completes_fewer_particles(handling):
    # the violation in three layers: a quarter known with the cost, half from the partial
    # check, the whole from the completion; the run is the eager one bit for bit
    asked = {"partial": [], "complete": []}

    def staged(partial):
        def fun(x):
            f, v = g06(x)

            def part(mask):
                asked["partial"].append(int(mask.sum()))
                return 0.5 * v[mask]

            def complete(mask):
                asked["complete"].append(int(mask.sum()))
                return v[mask]

            return f, LazyViolation(0.25 * v, complete, part if partial else None)

        return fun

    opt = PSOOptions(particles=20, iterations=60, constraint_handling=handling)
    r_eager = minimize_pso(g06, G06_BOUNDS, options=opt, rng=7)
    r_two = minimize_pso(staged(False), G06_BOUNDS, options=opt, rng=7)
    two = sum(asked["complete"])
    asked["complete"].clear()
    r_three = minimize_pso(staged(True), G06_BOUNDS, options=opt, rng=7)
    for r in (r_two, r_three):
        assert np.array_equal(r.x, r_eager.x)
        assert np.array_equal(r.population, r_eager.population)
        for k in ("best_fun", "best_criterion", "best_violation", "nfev"):
            assert np.array_equal(getattr(r.history, k), getattr(r_eager.history, k))
    assert sum(asked["complete"][1:]) < sum(asked["partial"])  # some cut by the partial bound
    assert sum(asked["complete"]) < two


def test_a_partial_bound_below_the_lower_bound_is_refused():
    def fun(x):
        v = np.ones(x.shape[0])
        return x[:, 0], LazyViolation(v, lambda mask: v[mask], lambda mask: 0.5 * v[mask])

    with pytest.raises(ValueError, match="partial returned less"):
        minimize_pso(fun, [(0, 1)], options=PSOOptions(particles=4, iterations=2), rng=0)


def test_lazy_violation_below_its_own_bound_is_refused():
    def fun(x):
        v = np.ones(x.shape[0])
        return x[:, 0], LazyViolation(v, lambda mask: 0.5 * v[mask])

    with pytest.raises(ValueError, match="lower bound"):
        minimize_pso(fun, [(0, 1)], options=PSOOptions(particles=4, iterations=2), rng=0)


def _noisy_objective(seed):
    # A stochastic objective in the style of the design problem's redrawn samples: its random
    # numbers come from (seed, iteration), so a resumed run sees the same draws.
    def fun(x, iteration):
        noise = np.random.default_rng([seed, iteration]).normal(0, 0.01, x.shape[0])
        return np.sum(x**2, axis=1) + noise, np.maximum(0.2 - x[:, 0], 0.0)

    return fun


@pytest.mark.parametrize("topology", ["global", "ring"])
def test_checkpoint_resume_equals_uninterrupted_run(tmp_path, topology):
    bounds = [(-1, 1)] * 3
    full = PSOOptions(particles=10, iterations=30, topology=topology, boundary="damping")
    ref = minimize_pso(_noisy_objective(5), bounds, options=full, rng=9, pass_iteration=True)

    ck = tmp_path / "swarm.npz"
    part = PSOOptions(particles=10, iterations=12, topology=topology, boundary="damping")
    first = minimize_pso(
        _noisy_objective(5), bounds, options=part, rng=9, pass_iteration=True, checkpoint=ck
    )
    assert first.nit == 12 and ck.exists()
    resumed = minimize_pso(
        _noisy_objective(5),
        bounds,
        options=full,
        rng=999,  # ignored on resume: the saved generator state is used
        pass_iteration=True,
        checkpoint=ck,
        resume=True,
    )
    assert resumed.nit == 30 and resumed.nfev == ref.nfev
    assert np.array_equal(resumed.x, ref.x)
    assert resumed.fun == ref.fun
    for name in ("best_fun", "best_criterion", "best_violation", "feasible_fraction", "nfev"):
        assert np.array_equal(getattr(resumed.history, name), getattr(ref.history, name)), name


def test_checkpoint_for_other_problem_is_refused(tmp_path):
    ck = tmp_path / "swarm.npz"
    opt = PSOOptions(particles=6, iterations=3)
    minimize_pso(sphere, [(-1, 1)] * 2, options=opt, rng=0, checkpoint=ck)
    with pytest.raises(CheckpointError, match="bounds"):
        minimize_pso(sphere, [(-2, 2)] * 2, options=opt, checkpoint=ck, resume=True)
    with pytest.raises(CheckpointError, match="particles"):
        minimize_pso(
            sphere,
            [(-1, 1)] * 2,
            options=PSOOptions(particles=7, iterations=3),
            checkpoint=ck,
            resume=True,
        )
    bad = tmp_path / "not.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot read"):
        ParticleSwarm.load(bad, sphere, [(-1, 1)] * 2)


def test_x_init_seeds_the_swarm_and_callback_can_stop():
    calls = []

    def cb(res):
        calls.append(res.nit)
        return res.nit >= 3

    r = minimize_pso(
        sphere,
        [(-5, 5)] * 4,
        options=PSOOptions(particles=8, iterations=50),
        x_init=np.zeros((1, 4)),
        callback=cb,
        rng=0,
    )
    assert r.fun == 0.0 and np.array_equal(r.x, np.zeros(4))  # seeded optimum kept
    assert calls == [0, 1, 2, 3]
    assert r.nit == 3 and not r.success and "callback" in r.message
    with pytest.raises(ValueError, match="x_init"):
        minimize_pso(
            sphere, [(-1, 1)] * 2, x_init=np.zeros((3, 3)), options=PSOOptions(particles=4)
        )


def test_target_and_stall_stop_rules():
    r = minimize_pso(
        sphere, [(-5, 5)] * 2, options=PSOOptions(particles=20, iterations=500, target=1e-4), rng=0
    )
    assert r.success and r.fun <= 1e-4 and r.nit < 500 and "target" in r.message
    r = minimize_pso(
        lambda x: np.zeros(len(x)),
        [(-1, 1)],
        options=PSOOptions(particles=5, iterations=500, stall_iterations=7),
        rng=0,
    )
    assert r.nit == 7 and "unchanged" in r.message


def test_a_truncated_checkpoint_is_refused_by_name(tmp_path):
    ck = tmp_path / "swarm.npz"
    minimize_pso(sphere, [(-1, 1)] * 2, options=PSOOptions(particles=6, iterations=3), rng=0,
                 checkpoint=ck)  # fmt: skip
    raw = ck.read_bytes()
    cut = tmp_path / "ckt.npz"
    for size in (100, len(raw) // 2, len(raw) - 10):
        cut.write_bytes(raw[:size])
        with pytest.raises(CheckpointError, match=r"cannot read PSO checkpoint '.*ckt\.npz'"):
            ParticleSwarm.load(cut, sphere, [(-1, 1)] * 2)


def test_a_checkpoint_of_format_1_with_integer_random_state_still_resumes(tmp_path):
    """Format /1 held the 128-bit generator state as JSON integers; it is still read."""
    import json

    bounds = [(-1, 1)] * 3
    full = PSOOptions(particles=10, iterations=20)
    ref = minimize_pso(_noisy_objective(5), bounds, options=full, rng=9, pass_iteration=True)
    ck = tmp_path / "swarm.npz"
    part = PSOOptions(particles=10, iterations=8)
    minimize_pso(_noisy_objective(5), bounds, options=part, rng=9, pass_iteration=True,
                 checkpoint=ck)  # fmt: skip
    with np.load(ck, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    meta["format"] = "auv-excite-pso-checkpoint/1"
    meta["rng"]["state"] = {k: int(v) for k, v in meta["rng"]["state"].items()}
    assert max(meta["rng"]["state"].values()) >= 2**63  # wider than the documents' integers
    data["meta"] = np.array(json.dumps(meta))
    np.savez(ck, **data)
    resumed = minimize_pso(_noisy_objective(5), bounds, options=full, pass_iteration=True,
                           checkpoint=ck, resume=True)  # fmt: skip
    assert np.array_equal(resumed.x, ref.x) and resumed.fun == ref.fun
