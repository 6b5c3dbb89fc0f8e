"""RK4 simulation: shapes and batching, errors, order of accuracy, stepper = scan."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auv_excite.core.errors import ModelError
from auv_excite.models.simulation import broadcast_batch, make_stepper, simulate

DT = 0.05  # [s]


def _steps(rng, N, m, hold, amp):
    """Random piecewise-constant input [N, m] with ``hold`` samples per level."""
    levels = rng.uniform(-amp, amp, (N // hold + 1, m))
    return np.repeat(levels, hold, axis=0)[:N]


def test_shapes_and_batching(sway):
    rng = np.random.default_rng(0)
    u = _steps(rng, 100, 1, 10, 0.17)
    one = simulate(sway, u, DT)
    assert one.t.shape == (100,) and one.x.shape == (100, 1) and one.y.shape == (100, 2)
    np.testing.assert_allclose(one.t, DT * np.arange(100))
    assert one.x[0, 0] == 0.0  # starts at rest
    # a 1-D input of a single-channel model is taken as [N, 1]
    np.testing.assert_array_equal(simulate(sway, u[:, 0], DT).y, one.y)
    thetas = sway.theta_nominal * np.array([[1.0, 1.0, 1.0], [1.2, 0.9, 1.1], [0.8, 1.1, 0.9]])
    batch = simulate(sway, u, DT, thetas)
    assert batch.y.shape == (3, 100, 2) and batch.u.shape == (3, 100, 1)
    np.testing.assert_allclose(batch.y[0], one.y, rtol=0, atol=1e-15)
    assert np.max(np.abs(batch.y[1] - batch.y[0])) > 1e-4  # the parameters act
    us = np.stack([u, -u])
    both = simulate(sway, us, DT)
    np.testing.assert_allclose(both.y[1], -both.y[0], rtol=0, atol=1e-15)  # odd model
    paired = simulate(sway, us, DT, thetas[:2])
    np.testing.assert_allclose(paired.y[1], simulate(sway, -u, DT, thetas[1]).y, atol=1e-15)


def test_broadcast_batch_errors(sway):
    u = np.zeros((10, 1))
    with pytest.raises(ModelError, match=r"\[N, 1\]"):
        broadcast_batch(sway, np.zeros((10, 2)), None)
    with pytest.raises(ModelError, match="theta must have shape"):
        broadcast_batch(sway, u, np.zeros(4))
    with pytest.raises(ModelError, match="finite"):
        broadcast_batch(sway, np.full((10, 1), np.nan), None)
    with pytest.raises(ModelError, match="do not broadcast"):
        broadcast_batch(sway, np.zeros((2, 10, 1)), np.zeros((3, 3)))
    with pytest.raises(ModelError, match="sample period"):
        simulate(sway, u, 0.0)
    with pytest.raises(ModelError, match="x0"):
        simulate(sway, u, DT, x0=[0.0, 1.0])


def test_rk4_is_fourth_order(sway):
    """Global error against a tight solve_ivp reference falls as dt⁴ (smooth input)."""
    T = 4.0
    mass = sway.vehicle.value("m") - sway.vehicle.value("Yvdot")
    Yv, Yvv = sway.vehicle.value("Yv"), sway.vehicle.value("Yvv")
    gain = 2 * sway.vehicle.value("Yuudr") * sway.vehicle.value("U") ** 2
    d = np.deg2rad(8.0)
    ref = solve_ivp(
        lambda t, v: (Yv * v + Yvv * v * np.abs(v) + gain * d) / mass,
        (0, T),
        [0.0],
        rtol=1e-13,
        atol=1e-15,
    ).y[0, -1]
    errs = []
    for dt in (0.1, 0.05, 0.025):
        N = int(round(T / dt)) + 1
        errs.append(abs(simulate(sway, np.full((N, 1), d), dt).x[-1, 0] - ref))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(rates > 3.5), rates


def test_substeps_converge(sway):
    rng = np.random.default_rng(3)
    u = _steps(rng, 200, 1, 20, 0.17)
    fine = simulate(sway, u, DT, substeps=8).y
    coarse = simulate(sway, u, DT).y
    two = simulate(sway, u, DT, substeps=2).y
    assert np.max(np.abs(two - fine)) < np.max(np.abs(coarse - fine)) / 8


def test_stepper_matches_scan(sixdof):
    rng = np.random.default_rng(5)
    u = _steps(rng, 60, 4, 10, np.deg2rad(10))
    theta = sixdof.theta_nominal * rng.uniform(0.8, 1.2, sixdof.n_parameters)
    ref = simulate(sixdof, u, DT, theta)
    step = make_stepper(sixdof, DT)
    x = sixdof.x0
    for i in range(u.shape[0]):
        x_next, y = step(x, u[i], theta)
        np.testing.assert_allclose(y, ref.y[i], rtol=1e-12, atol=1e-14)
        x = x_next
    assert np.max(np.abs(ref.y[:, 1])) > 1e-3  # the fins did something


def test_reduce_folds_the_outputs_the_scan_would_stack(sixdof):
    # The designer's constraint check folds Σy² and max|y| into the scan instead of
    # stacking y; the fold must see exactly the outputs simulate() returns.
    from auv_excite.core.jaxtools import jax, jnp
    from auv_excite.models.simulation import trajectory_function

    rng = np.random.default_rng(11)
    u = _steps(rng, 80, 4, 10, np.deg2rad(10))
    theta = sixdof.theta_nominal * rng.uniform(0.8, 1.2, sixdof.n_parameters)
    ny = sixdof.n_outputs

    def update(acc, y):
        ss, peak, n = acc
        return ss + y * y, jnp.maximum(peak, jnp.abs(y)), n + 1

    fold = jax.jit(
        trajectory_function(sixdof, DT, reduce=((jnp.zeros(ny), jnp.zeros(ny), 0), update))
    )
    ss, peak, n = fold(jnp.asarray(theta), jnp.asarray(u))
    y = simulate(sixdof, u, DT, theta).y
    assert int(n) == u.shape[0]
    np.testing.assert_allclose(ss, np.sum(y**2, axis=0), rtol=1e-12, atol=0)
    np.testing.assert_array_equal(peak, np.max(np.abs(y), axis=0))


@pytest.mark.parametrize("workers", [1, 2])
def test_a_row_does_not_depend_on_the_batch_it_is_padded_into(sway, workers):
    """XLA's CPU code can round a row of a batch that is no multiple of the vector width
    differently in its remainder loop; call_split(pad=True) pads every call to 8 rows, so
    any cut of the rows (a design's population, a cluster's tasks) gives each row the same
    bits. (On a CPU whose remainder loop rounds as its vector loop does, this passes
    without the padding too; on the AMD EPYC 2-core machine it does not.)"""
    from auv_excite.core.jaxtools import jax
    from auv_excite.models.sensitivity import gram_function
    from auv_excite.models.simulation import call_split

    gram = jax.jit(jax.vmap(gram_function(sway, 0.05)))
    rng = np.random.default_rng(5)
    b = 37
    theta = sway.theta_nominal * rng.uniform(0.75, 1.25, (b, 3))
    u = np.repeat(rng.uniform(-0.17, 0.17, (b, 20, 1)), 15, axis=1)
    y, G = call_split(gram, theta, u, workers=workers, pad=True)
    assert y.shape == (b, 300, 2) and G.shape == (b, 2, 3, 3)  # the padding cut off
    for a, e in ((0, 1), (0, 5), (3, 4), (5, 18), (30, 37), (1, 9)):
        ya, Ga = call_split(gram, theta[a:e], u[a:e], workers=workers, pad=True)
        np.testing.assert_array_equal(ya, y[a:e])
        np.testing.assert_array_equal(Ga, G[a:e])
