"""FIM, CRLB and criteria: against explicit linear algebra and an independent sway model."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.design.information import (
    analyse,
    criterion,
    crlb_covariance,
    crlb_std,
    fisher_information,
    relative_crlb,
)
from auv_excite.models import build_model
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.signals import random_aprbs, time_grid


def _spd(rng, p, n=40):
    A = rng.standard_normal((n, p))
    return A.T @ A


@given(st.integers(0, 10_000), st.integers(2, 8))
@settings(max_examples=40, deadline=None)
def test_criteria_match_explicit_inverse(seed, p):
    rng = np.random.default_rng(seed)
    M = _spd(rng, p)
    theta = rng.uniform(0.5, 5.0, p) * rng.choice([-1, 1], p)
    Mrel_inv = np.linalg.inv(M * np.abs(theta)[:, None] * np.abs(theta)[None, :])
    assert criterion(M, theta, "trace") == pytest.approx(np.trace(Mrel_inv), rel=1e-9)
    assert criterion(M, theta, "maxeig") == pytest.approx(
        np.linalg.eigvalsh(Mrel_inv).max(), rel=1e-9
    )
    assert criterion(M, theta, "det") == pytest.approx(
        np.linalg.slogdet(Mrel_inv)[1], rel=1e-9, abs=1e-9
    )
    assert criterion(M, None, "trace", scaling="none") == pytest.approx(
        np.trace(np.linalg.inv(M)), rel=1e-9
    )
    np.testing.assert_allclose(crlb_covariance(M), np.linalg.inv(M), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(
        relative_crlb(M, theta), 100 * np.sqrt(np.diag(np.linalg.inv(M))) / np.abs(theta)
    )


def test_units_do_not_fake_singularity():
    # Parameters of very different magnitudes: a badly scaled but regular M.
    rng = np.random.default_rng(3)
    M = _spd(rng, 5)
    D = np.diag([1e-6, 1e-3, 1.0, 1e3, 1e6])
    Mu = D @ M @ D
    np.testing.assert_allclose(
        crlb_std(Mu), np.sqrt(np.diag(np.linalg.inv(M))) / np.diag(D), rtol=1e-7
    )


def test_singular_information_is_reported():
    M = np.diag([1.0, 2.0, 0.0])
    assert criterion(M, np.ones(3), "trace") == np.inf
    assert criterion(M, np.ones(3), "det") == np.inf
    assert np.all(np.isnan(crlb_std(M)))
    rank1 = np.outer([1.0, 2.0], [1.0, 2.0])
    assert criterion(rank1, np.ones(2)) == np.inf


def test_batched_criteria():
    rng = np.random.default_rng(0)
    Ms = np.stack([_spd(rng, 3) for _ in range(4)])
    th = np.array([1.0, -2.0, 3.0])
    batched = criterion(Ms, th, "trace")
    assert batched.shape == (4,)
    np.testing.assert_allclose(batched, [criterion(M, th, "trace") for M in Ms])


def test_fisher_information_is_sum_of_weighted_outer_products():
    rng = np.random.default_rng(1)
    S = rng.standard_normal((30, 2, 3))
    sigma = np.array([0.5, 2.0])
    expected = sum(S[i].T @ np.diag(1 / sigma**2) @ S[i] for i in range(30))
    np.testing.assert_allclose(fisher_information(S, sigma), expected, rtol=1e-12)
    with pytest.raises(ValueError, match="sigma must be positive"):
        fisher_information(S, np.array([0.0, 1.0]))


def test_noise_model_definition():
    y = np.zeros((100, 2))
    y[:, 0] = 3.0
    y[:, 1] = np.where(np.arange(100) % 2, 1.0, -1.0)
    np.testing.assert_allclose(NoiseModel(30).sigma(y), [0.1, 1 / 30])
    # 20 log10(30) dB is the same ratio
    np.testing.assert_allclose(NoiseModel(20 * np.log10(30), snr_unit="db").sigma(y), [0.1, 1 / 30])
    assert NoiseModel().sigma(np.zeros((10, 1)))[0] == pytest.approx(1e-9)
    with pytest.raises(ValueError, match="snr_unit"):
        NoiseModel(snr_unit="percent")
    with pytest.raises(ValueError, match="positive"):
        NoiseModel(snr=-1)


def test_add_noise_is_seeded_and_has_the_right_scatter():
    y = np.zeros((20000, 2))
    z1 = add_noise(y, [0.1, 2.0], rng=5)
    z2 = add_noise(y, [0.1, 2.0], rng=5)
    np.testing.assert_array_equal(z1, z2)
    np.testing.assert_allclose(z1.std(axis=0), [0.1, 2.0], rtol=0.03)


# --- an independent implementation of MODEL.md §6, in plain numpy ------------------------
def _sway_numpy(theta, u, dt):
    """RK4 (one step per sample, ZOH) of (m - Yvdot) vdot = Yv v + Yvv v|v| + 125 U^2 dr."""
    Yvdot, Yv, Yvv = theta
    m, U, Yd = 185.0, 1.5, 125.0

    def f(v, d):
        return (Yv * v + Yvv * v * abs(v) + Yd * U**2 * d) / (m - Yvdot)

    v, ys = 0.0, []
    for d in u:
        ys.append((v, f(v, d)))
        k1 = f(v, d)
        k2 = f(v + 0.5 * dt * k1, d)
        k3 = f(v + 0.5 * dt * k2, d)
        k4 = f(v + dt * k3, d)
        v = v + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(ys)


def test_sway_relative_crlb_matches_independent_implementation():
    dt = 0.05
    t = time_grid(60.0, dt)
    u = random_aprbs(t, -np.radians(10), np.radians(10), 1.0, 5.0, rng=11)[:, 0]
    theta = np.array([-189.9, -1936.0, -2067.0])
    y = _sway_numpy(theta, u, dt)
    sigma = np.sqrt(np.mean(y**2, axis=0)) / 30.0
    S = np.zeros((len(u), 2, 3))
    for j in range(3):
        h = 1e-5 * abs(theta[j])
        tp, tm = theta.copy(), theta.copy()
        tp[j] += h
        tm[j] -= h
        S[:, :, j] = (_sway_numpy(tp, u, dt) - _sway_numpy(tm, u, dt)) / (2 * h)
    M = sum(S[i].T @ np.diag(1 / sigma**2) @ S[i] for i in range(len(u)))
    independent = 100 * np.sqrt(np.diag(np.linalg.inv(M))) / np.abs(theta)

    result = analyse(build_model("sway"), u[:, None], dt)
    np.testing.assert_allclose(result.relative_crlb_percent, independent, rtol=1e-3)
    np.testing.assert_allclose(result.sigma, sigma, rtol=1e-10)
    np.testing.assert_allclose(result.y, y, rtol=1e-10, atol=1e-14)
