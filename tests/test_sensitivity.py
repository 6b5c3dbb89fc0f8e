"""Exact sensitivities agree with the paper's finite differences; FIM properties.

FIM = Σ_i S_iᵀ diag(1/σ²) S_i (paper Eq. 5), from
:func:`auv_excite.design.information.fisher_information`.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from auv_excite.core.jaxtools import jax, jnp
from auv_excite.design.information import fisher_information
from auv_excite.models.sensitivity import (
    gram_function,
    output_gram,
    output_sensitivities,
    output_sensitivities_fd,
)
from auv_excite.models.simulation import simulate, trajectory_function

DT = 0.05  # [s]
N_SWAY = 400  # 20 s
N_6DOF = 200  # 10 s: every mode but the slow pitch one has settled several times
DEG10 = np.deg2rad(10.0)


def _steps(rng, N, m, hold, amp):
    """Random piecewise-constant input [N, m] with ``hold`` samples per level."""
    levels = rng.uniform(-amp, amp, (N // hold + 1, m))
    return np.repeat(levels, hold, axis=0)[:N]


def _column_error(S, S_ref):
    """max |S − S_ref| per parameter column, relative to that column's max |S_ref|."""
    return np.max(np.abs(S - S_ref), axis=(-3, -2)) / np.max(np.abs(S_ref), axis=(-3, -2))


@pytest.fixture(scope="module")
def sway_input():
    return _steps(np.random.default_rng(11), N_SWAY, 1, 20, DEG10)


@pytest.fixture(scope="module")
def sixdof_case(sixdof):
    """One 10 s APRBS-like run on all four fins, exact and FD sensitivities at one θ."""
    rng = np.random.default_rng(7)
    u = _steps(rng, N_6DOF, 4, 15, DEG10)
    theta = sixdof.theta_nominal * rng.uniform(0.8, 1.2, sixdof.n_parameters)
    y, S = output_sensitivities(sixdof, u, DT, theta)
    return u, theta, y, S


# --------------------------------------------------------------------------- exact vs FD


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.75, 1.25))
def test_sway_exact_matches_central_differences(sway, seed, scale):
    rng = np.random.default_rng(seed)
    u = _steps(rng, N_SWAY, 1, int(rng.integers(5, 60)), DEG10)
    theta = sway.theta_nominal * scale
    y, S = output_sensitivities(sway, u, DT, theta)
    y_fd, S_fd = output_sensitivities_fd(sway, u, DT, theta, rel_step=1e-4)
    np.testing.assert_allclose(y, y_fd, rtol=0, atol=1e-15)
    assert np.all(_column_error(S_fd, S) < 1e-5)


def test_sixdof_exact_matches_central_differences(sixdof, sixdof_case):
    """All 30 columns to 1e-5 relative (δθ = 1e-3 |θ|: truncation ~1e-7, roundoff ≪)."""
    u, theta, y, S = sixdof_case
    assert S.shape == (N_6DOF, 9, 30)
    y_fd, S_fd = output_sensitivities_fd(sixdof, u, DT, theta, rel_step=1e-3)
    np.testing.assert_allclose(y, y_fd, rtol=0, atol=1e-13)
    err = _column_error(S_fd, S)
    worst = sixdof.parameter_names[int(np.argmax(err))]
    assert np.all(err < 1e-5), f"worst column {worst}: {err.max():.2e}"
    # the test is not vacuous: every parameter moves some output
    assert np.all(np.max(np.abs(S), axis=(0, 1)) > 0)


def test_sway_paper_way_agrees_with_exact_in_the_continuous_limit(sway, sway_input):
    """solve_ivp (RK45, rtol 1e-8) central differences vs exact sensitivities.

    Both tend to the continuous-time sensitivities; the exact ones are taken with 16 RK4
    substeps so that the RK4 discretisation (~4e-4 at dt = 0.05 s) is out of the way.
    solve_ivp restarts at each input switch; stepping across the jumps instead made its
    step choice depend on θ and put noise of order rtol/δθ on the weakly excited
    Y_{v|v|} column (70 % at δθ = 1e-4).
    """
    u = sway_input[:120]
    y, S = output_sensitivities(sway, u, DT, substeps=16)
    y_ivp, S_ivp = output_sensitivities_fd(sway, u, DT, integrator="solve_ivp")
    assert np.all(_column_error(S_ivp, S) < 1e-4)
    assert np.max(np.abs(y_ivp - y)) < 1e-7 * np.max(np.abs(y))


def test_batched_sensitivities_match_single(sway, sway_input):
    thetas = sway.theta_nominal * np.array([[1.0, 1.0, 1.0], [1.2, 0.8, 1.1]])
    yb, Sb = output_sensitivities(sway, sway_input, DT, thetas)
    assert Sb.shape == (2, N_SWAY, 2, 3)
    y1, S1 = output_sensitivities(sway, sway_input, DT, thetas[1])
    np.testing.assert_allclose(Sb[1], S1, rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(yb[1], simulate(sway, sway_input, DT, thetas[1]).y, atol=1e-15)


def test_fd_refuses_bad_options(sway, sway_input):
    with pytest.raises(ValueError, match="integrator"):
        output_sensitivities_fd(sway, sway_input, DT, integrator="euler")
    with pytest.raises(ValueError, match="rel_step"):
        output_sensitivities_fd(sway, sway_input, DT, rel_step=0.0)
    with pytest.raises(ValueError, match="one trajectory"):
        output_sensitivities_fd(sway, np.stack([sway_input] * 2), DT)


# --------------------------------------------------------------------------- FIM properties


def _sigma(y, snr=30.0):
    """MODEL.md §8 default: σ per channel = RMS(noise-free y) / SNR."""
    return np.sqrt(np.mean(y**2, axis=-2)) / snr


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=arrays(float, 3, elements=st.floats(0.75, 1.25)))
def test_sway_fim_is_symmetric_psd(sway, seed, scale):
    rng = np.random.default_rng(seed)
    u = _steps(rng, N_SWAY, 1, int(rng.integers(2, 80)), DEG10)
    y, S = output_sensitivities(sway, u, DT, sway.theta_nominal * scale)
    M = fisher_information(S, _sigma(y))
    raw = np.einsum("nip,i,niq->pq", S, 1.0 / _sigma(y) ** 2, S)
    # Symmetric to round-off on the matrix's scale (an off-diagonal entry 1e-6 of the
    # diagonal carries the diagonal's absolute rounding error, not its own).
    np.testing.assert_allclose(raw, raw.T, rtol=1e-12, atol=1e-14 * np.abs(raw).max())
    np.testing.assert_allclose(M, raw, rtol=1e-12)
    d = np.sqrt(np.diag(M))
    lam = np.linalg.eigvalsh(M / np.outer(d, d))  # equilibrated: units do not matter
    assert lam.min() > -1e-12


def test_sixdof_fim_is_symmetric_psd(sixdof_case):
    _, _, y, S = sixdof_case
    sigma = np.maximum(_sigma(y), 1e-6)
    M = fisher_information(S, sigma)
    np.testing.assert_allclose(M, M.T, rtol=1e-12)
    d = np.sqrt(np.diag(M))
    assert np.all(d > 0)
    assert np.linalg.eigvalsh(M / np.outer(d, d)).min() > -1e-10


@pytest.fixture(scope="module")
def sway_reparam(sway):
    """S_ψ of θ(ψ) = θ_N + J ψ, differentiated through the whole composite map."""
    traj = trajectory_function(sway, DT)

    def sens_psi(psi, J, u):
        return jax.jacfwd(lambda q: traj(jnp.asarray(sway.theta_nominal) + J @ q, u)[1])(psi)

    return jax.jit(sens_psi)


@settings(max_examples=25, deadline=None)
@given(
    J=arrays(float, (3, 3), elements=st.floats(-2.0, 2.0)).filter(
        lambda J: abs(np.linalg.det(J)) > 0.1
    ),
    psi=arrays(float, 3, elements=st.floats(-0.2, 0.2)),
)
def test_reparameterisation_transforms_fim_as_JtMJ(sway, sway_input, sway_reparam, J, psi):
    """θ = θ_N + D J ψ (D = diag|θ_N| for scale): M_ψ = (DJ)ᵀ M_θ (DJ) at the same point."""
    A = np.diag(np.abs(sway.theta_nominal)) @ J * 0.1
    theta = sway.theta_nominal + A @ psi
    y, S = output_sensitivities(sway, sway_input, DT, theta)
    sigma = _sigma(y)
    M_theta = fisher_information(S, sigma)
    S_psi = np.asarray(sway_reparam(jnp.asarray(psi), jnp.asarray(A), jnp.asarray(sway_input)))
    M_psi = fisher_information(S_psi, sigma)
    expected = A.T @ M_theta @ A
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    np.testing.assert_allclose(M_psi / scale, expected / scale, rtol=0, atol=1e-10)


def test_log_reparameterisation_of_sixdof(sixdof, sixdof_case):
    """Relative (log) parameters θ = θ_N exp(ψ): M_ψ = D M_θ D with D = diag(θ)."""
    u, theta, y, S = sixdof_case
    sigma = np.maximum(_sigma(y), 1e-6)
    # S_ψ from finite differences in ψ (an independent route), then the JᵀMJ identity
    _, S_fd = output_sensitivities_fd(sixdof, u, DT, theta, rel_step=1e-3)
    D = np.diag(theta)
    M_expected = D @ fisher_information(S, sigma) @ D
    M_fd = fisher_information(S_fd * theta, sigma)  # ∂y/∂ψ_j = θ_j ∂y/∂θ_j
    d = np.sqrt(np.diag(M_expected))
    np.testing.assert_allclose(M_fd / np.outer(d, d), M_expected / np.outer(d, d), atol=1e-5)


def test_output_gram_matches_sensitivities(sixdof, sixdof_case):
    """G_c = Σ_i S_icᵀ S_ic from the same compiled call; Σ_c G_c/σ_c² is the FIM."""
    u, theta, y, S = sixdof_case
    yg, G = output_gram(sixdof, u, DT, theta)
    np.testing.assert_allclose(yg, y, rtol=0, atol=1e-15)
    assert G.shape == (9, 30, 30)
    G_ref = np.einsum("nip,niq->ipq", S, S)
    for c in range(G.shape[0]):  # to round-off on each channel's own scale
        np.testing.assert_allclose(G[c], G_ref[c], rtol=1e-12, atol=1e-14 * np.abs(G_ref[c]).max())
    sigma = np.maximum(_sigma(y), 1e-6)
    M = np.einsum("ipq,i->pq", G, 1.0 / sigma**2)
    np.testing.assert_allclose(M, fisher_information(S, sigma), rtol=1e-10)


@pytest.mark.parametrize("block", [1, 7, 30])
@pytest.mark.parametrize("kind", ["sway", "6dof"])
def test_gram_blocks_and_statistics_fold_agree_with_sensitivities(kind, block, sway, sixdof):
    """Every block size (N = 47 is a multiple of none but 1) gives the Gram matrices of
    S-then-contract to round-off, for a batch; ``reduce`` folds y into the scan exactly
    (checked at block 7)."""
    model = sway if kind == "sway" else sixdof
    rng = np.random.default_rng(4)
    lo, hi = model.prior_bounds()
    theta = lo + rng.random((3, model.n_parameters)) * (hi - lo)
    u = np.stack([_steps(rng, 47, model.n_inputs, 9, 0.15) for _ in range(3)])
    y, S = output_sensitivities(model, u, DT, theta)
    yg, G = output_gram(model, u, DT, theta, block=block)
    np.testing.assert_array_equal(yg, y)
    G_ref = np.einsum("bnip,bniq->bipq", S, S)
    scale = np.abs(G_ref).max(axis=(-1, -2), keepdims=True)
    np.testing.assert_allclose(G / scale, G_ref / scale, rtol=0, atol=1e-13)
    if block != 7:
        return  # one block size is enough for the fold (each is a 6-DOF compile)
    init = (jnp.zeros(model.n_outputs), jnp.zeros(model.n_outputs))
    fold = (init, lambda acc, yi: (acc[0] + yi * yi, jnp.maximum(acc[1], jnp.abs(yi))))
    fn = jax.jit(jax.vmap(gram_function(model, DT, block=block, reduce=fold)))
    (ss, peak), G2 = fn(jnp.asarray(theta), jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(ss), np.sum(y**2, axis=1), rtol=1e-13)
    np.testing.assert_array_equal(np.asarray(peak), np.abs(y).max(axis=1))
    np.testing.assert_allclose(np.asarray(G2) / scale, G_ref / scale, rtol=0, atol=1e-13)


def test_gram_block_must_be_a_positive_int(sway):
    with pytest.raises(ValueError, match="block must be an int >= 1"):
        gram_function(sway, DT, block=0)


@pytest.mark.parametrize("kind, block", [("sway", 1), ("6dof", 7)])
def test_gram_with_initial_state_and_offset_directions_is_that_of_the_nuisance_fit(
    kind, block, sway, sixdof
):
    """The initial states' and offsets' directions appended to θ give the Gram matrices of
    the output-error fit's own Jacobian (``nuisance_sensitivities``: its x0 columns by
    forward mode from the initial state, its offset columns one-hot)."""
    from auv_excite.models.nuisances import Nuisances, nuisance_sensitivities

    model = sway if kind == "sway" else sixdof
    rng = np.random.default_rng(8)
    states = ["v"] if kind == "sway" else ["v", "r", "phi"]
    outs = list(model.output_names)[-2:]
    n = Nuisances(bias=dict.fromkeys(outs, "estimate"), initial=dict.fromkeys(states, "estimate"))
    u = _steps(rng, 47, model.n_inputs, 9, 0.15)
    theta = model.theta_nominal * (1 + 0.1 * rng.standard_normal(model.n_parameters))
    y, S = nuisance_sensitivities(model, u, DT, theta, model.x0, n)
    si = [list(model.state_names).index(s) for s in n.estimated_states(model)]
    bi = [list(model.output_names).index(o) for o in n.estimated_biases(model)]
    fn = jax.jit(gram_function(model, DT, block=block, states=si, biases=bi))
    yg, G = fn(jnp.asarray(theta), jnp.asarray(u))
    assert G.shape == (model.n_outputs, S.shape[-1], S.shape[-1])
    np.testing.assert_allclose(np.asarray(yg), y, rtol=1e-12, atol=1e-14)
    G_ref = np.einsum("nip,niq->ipq", S, S)
    scale = np.abs(G_ref).max(axis=(-1, -2), keepdims=True)
    np.testing.assert_allclose(np.asarray(G) / scale, G_ref / scale, rtol=0, atol=1e-12)
    # the offsets' own block: N samples on their channel, nothing across channels
    p = S.shape[-1] - len(bi)
    for j, c in enumerate(bi):
        assert float(G[c, p + j, p + j]) == u.shape[0]
        assert all(float(G[o, p + j, p + j]) == 0 for o in range(model.n_outputs) if o != c)
