"""The compiled sway kernel (auv_excite.models.native) against the JAX kernel, against
central differences of whole trajectories, and as the designer's evaluator."""

from __future__ import annotations

import numpy as np
import pytest

from auv_excite.cli.main import main
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.design.problem import (
    ChannelSpec,
    DesignError,
    DesignProblem,
    _Setup,
    default_method,
    design,
    native_kernel_refusal,
)
from auv_excite.design.pso import CheckpointError, PenaltySchedule, PSOOptions
from auv_excite.models import build_model, native
from auv_excite.models.sensitivity import gram_function, output_sensitivities_fd

DT = 0.05  # [s]
N = 600  # 30 s
DEG10 = np.deg2rad(10.0)


def _steps(rng, n, hold, amp):
    levels = rng.uniform(-amp, amp, n // hold + 1)
    return np.repeat(levels, hold)[:n]


@pytest.fixture(scope="module")
def sway():
    return build_model("sway")


@pytest.fixture(scope="module")
def constants(sway):
    m_rigid, gain = native.sway_constants(sway)
    return {"m_rigid": m_rigid, "gain": gain, "dt": DT}


@pytest.fixture(scope="module")
def rows(sway):
    """70 rows (a 64-row block and a remainder): θ over twice the ±25 % prior box, inputs
    from small to the actuator limit and, in the last rows, beyond it (|v| where the
    quadratic term matters)."""
    rng = np.random.default_rng(3)
    b = 70
    theta = sway.theta_nominal * rng.uniform(0.5, 1.5, (b, 3))
    amp = np.geomspace(0.1, 1.0, b) * DEG10
    amp[-6:] = np.deg2rad(90.0)
    u = np.stack([_steps(rng, N, int(rng.integers(5, 60)), a) for a in amp])
    return theta, u


def _jax_statistics(model, theta, u):
    def stats(acc, y):
        ss, dev = acc
        return ss + y * y, jnp.maximum(dev, jnp.abs(y))

    gram = gram_function(model, DT, reduce=((jnp.zeros(2), jnp.zeros(2)), stats))
    (ss, dev), G = jax.jit(jax.vmap(gram))(jnp.asarray(theta), jnp.asarray(u[:, :, None]))
    return np.asarray(G), np.asarray(ss), np.asarray(dev)


def test_kernel_equals_the_jax_kernel_of_the_same_model(sway, constants, rows):
    """Gram matrices, Σ y² and max |y| of every row to round-off (1e-12 relative)."""
    theta, u = rows
    G, ss, dev = native.sway_statistics(theta, u, **constants)
    Gj, ssj, devj = _jax_statistics(sway, theta, u)
    scale = np.max(np.abs(Gj), axis=(-1, -2), keepdims=True)
    assert np.max(np.abs(G - Gj) / scale) < 1e-12
    np.testing.assert_allclose(ss, ssj, rtol=1e-12, atol=0)
    np.testing.assert_allclose(dev, devj, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(G, np.swapaxes(G, -1, -2))  # symmetric by construction
    # the rows beyond the actuator limit reach |v| where Y_vv v|v| is a tenth of Y_v v
    v_peak = dev[-6:, 0]  # max |v − 0|
    assert np.all(np.abs(theta[-6:, 2]) * v_peak > 0.1 * np.abs(theta[-6:, 1]))


def test_kernel_matches_central_differences_of_whole_trajectories(sway, constants, rows):
    """G from the paper's Eq. 7 (2p + 1 trajectories, δθ = 1e-4 |θ|) to 1e-6 relative."""
    theta, u = rows
    G, _, _ = native.sway_statistics(theta, u, **constants)
    for b in (0, 35, 69):
        _, S = output_sensitivities_fd(sway, u[b][:, None], DT, theta[b], rel_step=1e-4)
        G_fd = np.einsum("ncp,ncq->cpq", S, S)
        err = np.max(np.abs(G[b] - G_fd), axis=(-1, -2)) / np.max(np.abs(G_fd), axis=(-1, -2))
        assert np.all(err < 1e-6), (b, err)


def test_outputs_kernel_is_the_gram_kernels_statistics_bit_for_bit(constants, rows):
    theta, u = rows
    _, ss, dev = native.sway_statistics(theta, u, **constants, y0=(0.01, -0.002))
    ss2, dev2 = native.sway_outputs(theta, u[:, :, None], **constants, y0=(0.01, -0.002))
    np.testing.assert_array_equal(ss2, ss)
    np.testing.assert_array_equal(dev2, dev)


def test_a_row_does_not_depend_on_its_place_in_the_batch(constants, rows):
    """Alone, in a shuffled batch, in the vectorised block or the remainder: bit for bit."""
    theta, u = rows
    G, ss, dev = native.sway_statistics(theta, u, **constants)
    perm = np.random.default_rng(0).permutation(theta.shape[0])
    Gp, ssp, devp = native.sway_statistics(theta[perm], u[perm], **constants)
    np.testing.assert_array_equal(Gp, G[perm])
    np.testing.assert_array_equal(ssp, ss[perm])
    for b in (0, 63, 64, 69):
        Gb, ssb, devb = native.sway_statistics(theta[b : b + 1], u[b : b + 1], **constants)
        np.testing.assert_array_equal(Gb[0], G[b])
        np.testing.assert_array_equal(devb[0], dev[b])


def test_kernels_refuse_what_they_do_not_model(sway, constants):
    with pytest.raises(ValueError, match="sway model only"):
        native.sway_constants(build_model("6dof"))
    with pytest.raises(ValueError, match=r"Yvdot, Yv, Yvv"):
        native.sway_constants(build_model("sway", identified=("Yv", "Yvv")))
    with pytest.raises(ValueError, match=r"theta must be \[B, 3\]"):
        native.sway_statistics(np.zeros((2, 3)), np.zeros((3, 10)), **constants)
    with pytest.raises(ValueError, match="one input channel"):
        native.sway_outputs(np.zeros((2, 3)), np.zeros((2, 10, 2)), **constants)


# --------------------------------------------------------------------------- as the designer's


def _swarm(particles=12, iterations=15):
    return PSOOptions(particles=particles, iterations=iterations,
                      penalty=PenaltySchedule(scale=10.0))  # fmt: skip


def test_default_method_is_the_native_kernel_where_it_serves():
    assert default_method(DesignProblem()) == "pso-native"
    assert default_method(DesignProblem(model="6dof")) == "pso"
    assert default_method(DesignProblem(nuisance_biases=("v",))) == "pso"
    assert "nuisance" in native_kernel_refusal(DesignProblem(nuisance_states=("v",)))
    with pytest.raises(DesignError, match="'pso-native' cannot evaluate.*sway model only"):
        design(DesignProblem(model="6dof"), method="pso-native", pso=_swarm(2, 1))
    with pytest.raises(DesignError, match="'pso-native' cannot evaluate.*nuisance"):
        design(DesignProblem(nuisance_biases=("v",)), method="pso-native", pso=_swarm(2, 1))
    with pytest.raises(DesignError, match="native kernel has no nuisance directions"):
        _Setup(DesignProblem(nuisance_states=("v",)), 1, kernel="native")


def test_without_an_importable_numba_the_default_is_the_jax_kernels(monkeypatch):
    monkeypatch.setattr(native, "available", lambda: False)
    assert default_method(DesignProblem()) == "pso"
    assert "numba does not import here" in native_kernel_refusal(DesignProblem())
    with pytest.raises(DesignError, match="'pso-native' cannot evaluate.*numba does not import"):
        design(DesignProblem(), method="pso-native", pso=_swarm(2, 1))


def test_the_command_line_refuses_the_native_kernel_where_it_does_not_serve(tmp_path, capsys):
    out = tmp_path / "D.json"
    code = main(["design", "--model", "6dof", "--method", "pso-native", "--out", str(out)])
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "--method pso-native: native kernels exist for the sway model only" in err
    assert "use --method pso" in err


@pytest.mark.parametrize(
    "settings",
    [{"robustness": "bayesian"}, {"robustness": "minimax"}, {"noise": "own"},
     {"robustness": "none"}],
    ids=["bayesian", "minimax", "own-noise", "nominal"],
)  # fmt: skip
def test_native_design_takes_the_jax_designs_path(settings):
    """Same seed, same swarm: the kernels' last-digit differences change no comparison of
    the swarm here, so the two methods end at the same position; the criteria agree to
    round-off. Corners checked lazily, as the PSO always does."""
    pr = DesignProblem(samples=6, horizon=30.0, **settings)
    a = design(pr, method="pso", pso=_swarm(), rng=4)
    b = design(pr, method="pso-native", pso=_swarm(), rng=4)
    np.testing.assert_array_equal(b.x, a.x)
    assert b.criterion_expected == pytest.approx(a.criterion_expected, rel=1e-12)
    assert b.pso.fun == pytest.approx(a.pso.fun, rel=1e-12)
    assert b.constraint_satisfaction == a.constraint_satisfaction
    assert b.design_block["design_method"] == "pso-native"
    assert "compiled sway kernel" in b.design_block["method"]


def test_native_design_reproduces_bit_for_bit_on_any_number_of_threads():
    # 12 particles x 12 samples: 144 rows, split over 2 threads at 64 rows or more each
    pr = DesignProblem(samples=12, horizon=30.0, channels=(ChannelSpec("delta_r", DEG10, 8),))
    runs = [design(pr, pso=_swarm(), rng=9, workers=w) for w in (1, 2, 1)]
    for r in runs[1:]:
        np.testing.assert_array_equal(r.x, runs[0].x)
        assert r.criterion_expected == runs[0].criterion_expected
    assert runs[0].design_block["design_method"] == "pso-native"


def test_a_checkpoint_of_one_kernel_does_not_resume_under_the_other(tmp_path):
    pr = DesignProblem(samples=4, horizon=20.0)
    ck = tmp_path / "swarm.npz"
    design(pr, method="pso", pso=_swarm(6, 2), rng=2, checkpoint=ck)
    with pytest.raises(CheckpointError, match="different objective"):
        design(pr, method="pso-native", pso=_swarm(6, 4), rng=2, checkpoint=ck, resume=True)
