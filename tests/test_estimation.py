"""Output-error estimator: recovery, exact Jacobian, CRLB, refusals, reported failures."""

import argparse
import json

import numpy as np
import pytest

from auv_excite.cli.estimate import add_estimate_arguments, run_estimate_cli
from auv_excite.identification.estimation import (
    EstimationError,
    _Problem,
    estimate,
    load_measurement,
    save_measurement,
)
from auv_excite.models import build_model
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.models.simulation import simulate
from auv_excite.signals import random_aprbs, time_grid

DT = 0.05
DEG = np.pi / 180


@pytest.fixture(scope="module")
def sway():
    model = build_model("sway", "hydrolab300")
    t = time_grid(60.0, DT)
    u = random_aprbs(t, -10 * DEG, 10 * DEG, 1.0, 4.0, rng=7)
    y = simulate(model, u, DT).y
    sigma = np.sqrt(np.mean(y**2, axis=0)) / 30.0  # MODEL.md §8, SNR 30
    return model, t, u, y, sigma


def _corners(lo, hi):
    p = lo.size
    return [np.where([(k >> j) & 1 for j in range(p)], hi, lo) for k in range(2**p)]


def test_noise_free_data_are_fitted_exactly_from_every_corner_of_the_prior_box(sway):
    model, _, u, y, sigma = sway
    lo, hi = model.prior_bounds()
    for theta0 in _corners(lo, hi):
        res = estimate(model, u, y, DT, theta0=theta0, sigma=sigma)
        assert res.converged, res.message
        np.testing.assert_allclose(res.theta, model.theta_nominal, rtol=1e-7)
        assert res.cost < 1e-12


def test_random_starts_in_the_box_reach_the_same_minimum(sway):
    model, _, u, y, sigma = sway
    rng = np.random.default_rng(11)
    z = y + sigma * rng.standard_normal(y.shape)
    lo, hi = model.prior_bounds()
    ref = estimate(model, u, z, DT, sigma=sigma)
    assert ref.converged
    for _ in range(6):
        res = estimate(model, u, z, DT, theta0=rng.uniform(lo, hi), sigma=sigma)
        assert res.converged, res.message
        np.testing.assert_allclose(res.theta, ref.theta, rtol=1e-6)


def test_the_jacobian_is_the_exact_derivative_of_the_residuals(sway):
    model, _, u, y, sigma = sway
    z = y + sigma * np.random.default_rng(0).standard_normal(y.shape)
    scale = np.abs(model.theta_nominal)
    prob = _Problem(model, u, z, DT, scale, 1)
    prob.inv_sigma = 1.0 / sigma
    x = np.array([-1.1, -0.9, -1.2])
    J = prob.jacobian(x)
    h = 1e-6
    fd = np.column_stack(
        [(prob.residuals(x + h * e) - prob.residuals(x - h * e)) / (2 * h) for e in np.eye(3)]
    )
    np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_crlb_is_that_of_the_fisher_information_at_the_estimate(sway):
    # Eq. 4-5: M = sum_i S_i^T R^-1 S_i, CRLB std = sqrt(diag M^-1), computed here directly.
    model, _, u, y, sigma = sway
    z = y + sigma * np.random.default_rng(1).standard_normal(y.shape)
    res = estimate(model, u, z, DT, sigma=sigma)
    _, S = output_sensitivities(model, u, DT, res.theta)
    M = np.einsum("nci,ncj->ij", S / sigma[None, :, None], S / sigma[None, :, None])
    np.testing.assert_allclose(res.fim, M, rtol=1e-9)
    np.testing.assert_allclose(res.crlb_std, np.sqrt(np.diag(np.linalg.inv(M))), rtol=1e-8)
    # ... and the core's information module gives the same bound from the same FIM.
    from auv_excite.design.information import crlb_std, fisher_information

    np.testing.assert_allclose(fisher_information(S, sigma), M, rtol=1e-10)
    np.testing.assert_allclose(res.crlb_std, crlb_std(M), rtol=1e-8)
    np.testing.assert_allclose(
        res.relative_crlb_percent, 100 * res.crlb_std / np.abs(res.theta), rtol=1e-12
    )
    # Residual RMS is that of the noise (the model is right).
    np.testing.assert_allclose(res.residual_rms, sigma, rtol=0.1)


def test_noise_is_estimated_from_the_residuals(sway):
    model, _, u, y, sigma = sway
    z = y + sigma * np.random.default_rng(2).standard_normal(y.shape)
    res = estimate(model, u, z, DT, theta0=0.8 * model.theta_nominal)
    assert res.noise_estimated and res.converged, res.message
    np.testing.assert_allclose(res.sigma, sigma, rtol=0.06)  # 1200 samples: ~2 % std
    np.testing.assert_allclose(res.sigma, res.residual_rms, rtol=2e-3)
    # Weighting by the estimated instead of the true sigma moves the estimate by a small
    # fraction of its own uncertainty.
    known = estimate(model, u, z, DT, sigma=sigma)
    assert np.all(np.abs(res.theta - known.theta) < 0.05 * known.crlb_std)


def test_an_unsettled_noise_estimate_reports_the_sigma_its_crlb_used(sway):
    # Stopped at max_noise_iterations before σ settled: the FIM and CRLB must be those of
    # the σ reported, not of the one before the last update.
    model, _, u, y, sigma = sway
    z = y + sigma * np.random.default_rng(3).standard_normal(y.shape)
    res = estimate(model, u, z, DT, theta0=0.8 * model.theta_nominal, max_noise_iterations=1)
    assert res.noise_estimated and not res.converged and "not settled" in res.message
    _, S = output_sensitivities(model, u, DT, res.theta)
    s = np.asarray(res.sigma)
    M = np.einsum("nci,ncj->ij", S / s[None, :, None], S / s[None, :, None])
    np.testing.assert_allclose(res.fim, M, rtol=1e-9)


def test_a_seeded_fit_is_bit_for_bit_repeatable(sway):
    model, _, u, y, sigma = sway
    z = y + sigma * np.random.default_rng(3).standard_normal(y.shape)
    a = estimate(model, u, z, DT, theta0=1.2 * model.theta_nominal, sigma=sigma)
    b = estimate(model, u, z, DT, theta0=1.2 * model.theta_nominal, sigma=sigma)
    assert a.theta.tobytes() == b.theta.tobytes()
    assert a.crlb_std.tobytes() == b.crlb_std.tobytes()
    assert json.dumps(a.to_dict()) == json.dumps(b.to_dict())


def test_non_convergence_is_reported_not_hidden(sway):
    model, _, u, y, sigma = sway
    res = estimate(model, u, y, DT, theta0=1.2 * model.theta_nominal, sigma=sigma, max_nfev=1)
    assert not res.converged
    assert res.status == 0 and "evaluations" in res.message
    # A start where the model is singular (m - Yvdot = 0): the simulation is not finite.
    bad = model.theta_nominal.copy()
    bad[0] = model.vehicle.value("m")
    res = estimate(model, u, y, DT, theta0=bad, sigma=sigma)
    assert not res.converged and "not finite" in res.message


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda u, z: (u, z[:-1]), "samples but z has"),
        (lambda u, z: (u, np.where(np.arange(len(z))[:, None] == 5, np.nan, z)), "sample 5"),
        (lambda u, z: (u[:, [0, 0]], z), r"shape \[N, 1\]"),
        (lambda u, z: (u, z[:, :1]), r"shape \[N, 2\]"),
        (lambda u, z: (u[:2], z[:2]), "too few samples"),
    ],
)
def test_bad_data_are_refused_with_a_clear_message(sway, change, message):
    model, _, u, y, sigma = sway
    uu, zz = change(u, y)
    with pytest.raises(EstimationError, match=message):
        estimate(model, uu, zz, DT, sigma=sigma)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"sigma": [0.0, 1.0]}, "sigma"),
        ({"sigma": [1.0, 2.0, 3.0]}, r"one per output \(2: \[.v., .vdot.\]\), got 3 value"),
        ({"sigma": [1.0, 1.0], "theta0": [1.0, 2.0]}, "theta0"),
        ({"sigma": [1.0, 1.0], "theta0": [np.nan, 1.0, 1.0]}, "theta0"),
    ],
)
def test_bad_options_are_refused(sway, kwargs, message):
    model, _, u, y, _ = sway
    with pytest.raises(EstimationError, match=message):
        estimate(model, u, y, DT, **kwargs)


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_measurement_files_round_trip(tmp_path, sway, suffix):
    model, t, _, y, _ = sway
    path = tmp_path / f"meas{suffix}"
    save_measurement(path, t, y, model.output_names)
    t2, z2 = load_measurement(path, model.output_names)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(z2, y)


def test_a_measurement_file_without_an_output_is_refused(tmp_path, sway):
    model, t, _, y, _ = sway
    path = tmp_path / "m.csv"
    save_measurement(path, t, y[:, :1], ["v"])
    with pytest.raises(EstimationError, match="vdot"):
        load_measurement(path, model.output_names)


def test_estimate_cli_fits_a_profile_and_a_measurement(tmp_path, sway, capsys):
    profiles = pytest.importorskip("auv_excite.signals.profiles")
    Profile, save_profile = profiles.Profile, profiles.save_profile

    model, t, u, y, sigma = sway
    prof_path = tmp_path / "sway.json"
    save_profile(
        Profile(
            model="sway", vehicle="hydrolab300", sample_period=DT, channels=["delta_r"], t=t, u=u
        ),
        prof_path,
    )
    z = y + sigma * np.random.default_rng(5).standard_normal(y.shape)
    meas = tmp_path / "z.csv"
    save_measurement(meas, t, z, model.output_names)
    parser = argparse.ArgumentParser()
    add_estimate_arguments(parser)
    out = tmp_path / "fit.json"
    args = parser.parse_args([str(prof_path), str(meas), "--json", str(out)])
    assert run_estimate_cli(args) == 0
    printed = capsys.readouterr().out
    assert "Yvv" in printed and "converged" in printed
    doc = json.loads(out.read_text())
    assert [p["name"] for p in doc["parameters"]] == ["Yvdot", "Yv", "Yvv"]
    direct = estimate(model, u, z, DT)
    np.testing.assert_allclose([p["estimate"] for p in doc["parameters"]], direct.theta)
    # Both a file and --synthetic, or neither, is refused (exit status 2).
    assert run_estimate_cli(parser.parse_args([str(prof_path)])) == 2
    # --json -: stdout is the JSON alone (the table goes to stderr), so it parses
    assert run_estimate_cli(parser.parse_args([str(prof_path), str(meas), "--json", "-"])) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out) == doc and "converged" in cap.err
    # an output that cannot be written is refused before the fit
    res = run_estimate_cli(parser.parse_args([str(prof_path), str(meas), "--json", str(tmp_path)]))
    assert res == 2 and "is a directory" in capsys.readouterr().err


@pytest.mark.parametrize(
    "content, message",
    [("[1, 2]", "a JSON list, expected an object"), (b"\xff\xfe{", "not UTF-8 text")],
)
def test_measurement_file_that_is_not_a_measurement_object_is_refused(tmp_path, content, message):
    path = tmp_path / "m.json"
    path.write_bytes(content.encode() if isinstance(content, str) else content)
    with pytest.raises(EstimationError, match=message):
        load_measurement(path, ("v", "vdot"))


@pytest.mark.slow
def test_six_dof_noise_free_fit_from_a_box_corner():
    model = build_model("6dof", channels=("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop"))
    t = time_grid(60.0, DT)
    mid = 0.5 * (model.input_lower + model.input_upper)
    half = 0.5 * (model.input_upper - model.input_lower)
    u = random_aprbs(t, mid - 0.5 * half, mid + 0.5 * half, 1.0, 4.0, rng=0)
    y = simulate(model, u, DT).y
    sigma = np.sqrt(np.mean(y**2, axis=0)) / 30.0
    lo, hi = model.prior_bounds()
    theta0 = np.where(np.arange(model.n_parameters) % 2 == 0, lo, hi)
    res = estimate(model, u, y, DT, theta0=theta0, sigma=sigma)
    assert res.converged, res.message
    # Noise-free data: the estimate is the truth, to a small fraction of each CRLB.
    assert np.all(np.abs(res.theta - model.theta_nominal) < 1e-3 * res.crlb_std)
