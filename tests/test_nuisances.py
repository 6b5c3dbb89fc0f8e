"""Nuisance parameters of the output-error fit: output biases and initial states.

Exact initial-state sensitivities agree with finite differences; each nuisance is
identifiable on the shipped sway design (finite CRLB) and refused where the outputs cannot
tell it apart; the default path is the plain fit number for number; and a Monte Carlo of a
biased start shows std/CRLB near 1 and honest 95 % intervals with the nuisances estimated,
beside how far the plain fit goes wrong.
"""

import numpy as np
import pytest

from auv_excite.identification.estimation import estimate
from auv_excite.models import build_model
from auv_excite.models.nuisances import NuisanceError, Nuisances, marginal_information
from auv_excite.models.sensitivity import initial_state_sensitivities, output_sensitivities
from auv_excite.models.simulation import simulate
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile

SIGMA = np.array([1e-3, 3e-3])  # [m/s, m/s²]: about SNR 30 on the shipped sway design
TRUE_V0, TRUE_BIAS = 0.15, {"v": -0.002, "vdot": 0.004}  # [m/s], [m/s, m/s²]
ALL = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})


@pytest.fixture(scope="module")
def sway():
    profile = load_profile(robust_design("sway"))
    return profile.build_model(), np.asarray(profile.u), profile.sample_period


def _data(model, u, dt, seed, x0=TRUE_V0, bias=TRUE_BIAS):
    y = simulate(model, u, dt, x0=[x0]).y
    b = np.array([bias.get(o, 0.0) for o in model.output_names])
    return y + b + np.random.default_rng(seed).normal(0.0, SIGMA, y.shape)


def test_initial_state_sensitivities_agree_with_central_differences(sway):
    model, u, dt = sway
    u = u[:400]
    x0 = np.array([0.15])
    _, S_rest = initial_state_sensitivities(model, u, dt, states=["v"])  # from rest
    _, S_th = output_sensitivities(model, u, dt)
    np.testing.assert_allclose(S_rest[..., :3], S_th, rtol=1e-9, atol=1e-15)
    y, S = initial_state_sensitivities(model, u, dt, x0=x0, states=["v"])
    np.testing.assert_allclose(y, simulate(model, u, dt, x0=x0).y, rtol=1e-12, atol=1e-15)
    h = 1e-6
    fd = (simulate(model, u, dt, x0=x0 + h).y - simulate(model, u, dt, x0=x0 - h).y) / (2 * h)
    np.testing.assert_allclose(S[..., 3], fd, rtol=1e-6, atol=1e-9)
    assert S[0, 0, 3] == 1.0  # v(0) is the state itself


def test_the_six_dof_initial_state_sensitivities_agree_with_central_differences(sixdof):
    t = np.arange(200) * 0.05
    u = np.column_stack([0.1 * np.sin(0.7 * t + k) for k in range(4)])
    x0 = np.array(sixdof.x0, dtype=float)
    _, S = initial_state_sensitivities(sixdof, u, 0.05, x0=x0, states=["q", "theta"])
    for j, name in enumerate(["q", "theta"]):
        i, h = sixdof.state_names.index(name), 1e-6
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        fd = (simulate(sixdof, u, 0.05, x0=xp).y - simulate(sixdof, u, 0.05, x0=xm).y) / (2 * h)
        np.testing.assert_allclose(S[..., sixdof.n_parameters + j], fd, rtol=1e-5, atol=1e-8)


def test_without_nuisances_the_fit_is_the_plain_one_number_for_number(sway):
    model, u, dt = sway
    z = _data(model, u, dt, 1, x0=0.0, bias={})
    plain = estimate(model, u, z, dt, sigma=SIGMA)
    empty = estimate(model, u, z, dt, sigma=SIGMA, nuisances=Nuisances())
    assert np.array_equal(plain.theta, empty.theta)
    assert np.array_equal(plain.crlb_std, empty.crlb_std)
    assert "nuisances" not in plain.to_dict() and empty.nuisance_names == ()


@pytest.mark.parametrize(
    "nuisances, names",
    [
        (Nuisances(bias={"v": "estimate"}), ["bias_v"]),
        (Nuisances(bias={"vdot": "estimate"}), ["bias_vdot"]),
        (Nuisances(initial={"v": "estimate"}), ["x0_v"]),
        (ALL, ["x0_v", "bias_v", "bias_vdot"]),
    ],
)
def test_each_nuisance_is_identifiable_on_the_shipped_design(sway, nuisances, names):
    model, u, dt = sway
    r = estimate(model, u, _data(model, u, dt, 2), dt, sigma=SIGMA, nuisances=nuisances)
    assert list(r.nuisance_names) == names and r.converged
    assert np.all(np.isfinite(r.nuisance_crlb_std)) and np.all(r.nuisance_crlb_std > 0)
    # the derivatives' bound accounts for the nuisances: never below the known-nuisance one
    known = np.sqrt(np.diag(np.linalg.inv(r.fim[:3, :3])))
    assert np.all(r.crlb_std >= known * (1 - 1e-9))
    np.testing.assert_allclose(
        r.crlb_std, np.sqrt(np.diag(np.linalg.inv(marginal_information(r.fim, 3)))), rtol=1e-6
    )
    doc = r.to_dict()["nuisances"]
    assert [d["name"] for d in doc] == names and all(d["crlb_std"] > 0 for d in doc)


def test_known_nuisances_are_used_not_estimated(sway):
    model, u, dt = sway
    z = _data(model, u, dt, 3)
    known = Nuisances(bias={k: v for k, v in TRUE_BIAS.items()}, initial={"v": TRUE_V0})
    r = estimate(model, u, z, dt, sigma=SIGMA, nuisances=known)
    assert r.nuisance_names == () and r.converged
    assert np.all(np.abs(r.theta - model.theta_nominal) < 3 * r.crlb_std)
    measured = estimate(model, u, z, dt, sigma=SIGMA,
                        nuisances=Nuisances(initial={"v": "measured"}, bias=TRUE_BIAS))  # fmt: skip
    assert measured.converged and measured.nuisance_names == ()


@pytest.mark.parametrize(
    "nuisances, message",
    [
        (Nuisances(bias={"w": "estimate"}), r"bias of \['w'\]: the sway model has no such output"),
        (Nuisances(initial={"r": 0.0}), r"initial state \['r'\]: the sway model has no such"),
    ],
)
def test_a_nuisance_the_model_lacks_is_refused_by_name(sway, nuisances, message):
    model, u, dt = sway
    with pytest.raises(NuisanceError, match=message):
        estimate(model, u, _data(model, u, dt, 4), dt, sigma=SIGMA, nuisances=nuisances)


def test_bad_nuisance_values_are_refused_with_what_is_allowed():
    with pytest.raises(NuisanceError, match=r"bias of 'v': expected a finite number or one of"):
        Nuisances(bias={"v": "guess"})
    with pytest.raises(NuisanceError, match="initial of 'v'"):
        Nuisances(initial={"v": float("nan")})


def test_a_nuisance_the_outputs_cannot_see_is_refused():
    # The 6-DOF outputs (velocities, rates, attitude) do not depend on where the vehicle
    # is: its initial north position cannot be identified; and "measured" needs an output.
    model = build_model("6dof", position=True)
    t = np.arange(120) * 0.05
    u = np.column_stack([0.1 * np.sin(0.7 * t + k) for k in range(4)])
    z = simulate(model, u, 0.05).y
    with pytest.raises(NuisanceError, match=r"\['x0_x'\] cannot be identified from outputs"):
        estimate(model, u, z, 0.05, sigma=1e-3, nuisances=Nuisances(initial={"x": "estimate"}))
    with pytest.raises(NuisanceError, match=r"'measured': no output of that name measures it"):
        estimate(model, u, z, 0.05, sigma=1e-3, nuisances=Nuisances(initial={"x": "measured"}))


@pytest.mark.slow
def test_monte_carlo_with_nuisances_estimated_has_honest_intervals(sway):
    # 500 runs of the shipped sway design starting at v = 0.15 m/s with a DVL offset of
    # -2 mm/s and an accelerometer offset of 4 mm/s²: std/CRLB within ±15 % and 95 %
    # coverage within 3 binomial standard errors for every derivative and nuisance; the
    # plain fit on the same data misses the truth in most runs.
    model, u, dt = sway
    runs = 500
    est, crlb, n_est, n_crlb, plain_cover = [], [], [], [], []
    truth = model.theta_nominal
    for seed in range(runs):
        z = _data(model, u, dt, 100 + seed)
        r = estimate(model, u, z, dt, sigma=SIGMA, nuisances=ALL)
        assert r.converged, r.message
        est.append(r.theta)
        crlb.append(r.crlb_std)
        n_est.append(r.nuisances)
        n_crlb.append(r.nuisance_crlb_std)
        if seed < 50:
            p = estimate(model, u, z, dt, sigma=SIGMA)
            plain_cover.append(np.abs(p.theta - truth) < 1.96 * p.crlb_std)
    est, crlb, n_est, n_crlb = map(np.asarray, (est, crlb, n_est, n_crlb))
    n_truth = np.array([TRUE_V0, TRUE_BIAS["v"], TRUE_BIAS["vdot"]])
    band = 3 * np.sqrt(0.95 * 0.05 / runs)
    for values, bound, true in ((est, crlb, truth), (n_est, n_crlb, n_truth)):
        ratio = values.std(axis=0, ddof=1) / bound.mean(axis=0)
        cover = np.mean(np.abs(values - true) < 1.96 * bound, axis=0)
        assert np.all(np.abs(ratio - 1) <= 0.15), ratio
        assert np.all(np.abs(cover - 0.95) <= band), cover
    assert np.mean(plain_cover) < 0.5  # ignoring a biased start: most intervals miss


def _biased_log(path, nuisances):
    """A recorded sway trial of the shipped design, started at v = 0.15 m/s with sensor
    offsets, whose identifier recorded which nuisances it estimated."""
    from auv_excite.middleware import contract as c
    from auv_excite.middleware.nodes.estimating import nuisances_metadata
    from auv_excite.middleware.recording import McapRecorder

    profile = load_profile(robust_design("sway"))
    model, u, dt = profile.build_model(), np.asarray(profile.u), profile.sample_period
    z = _data(model, u, dt, 7)
    keys = c.Keys("hydrolab300")
    start = c.Trial(0, 1, "b", "start", model="sway", vehicle="hydrolab300",
                    channels=["delta_r"], identified=list(model.parameter_names),
                    sample_period=dt, duration=len(u) * dt)  # fmt: skip
    with McapRecorder(path, keys) as rec:
        rec.add_metadata("identification", nuisances_metadata(nuisances))
        rec.write(keys.trial, c.encode(start), log_time_ns=1, publish_time_ns=1, seq=0)
        for k in range(len(u)):
            m = c.Measurement(k, 2 + k, "b", k, k * dt, dt, {"v": z[k, 0], "vdot": z[k, 1]},
                              {"delta_r": u[k, 0]})  # fmt: skip
            rec.write(keys.meas, c.encode(m), log_time_ns=2 + k, publish_time_ns=2 + k, seq=k)
    return model


def test_replay_fits_the_nuisances_its_identifier_recorded(tmp_path):
    from auv_excite.middleware.nodes.estimating import nuisances_from_metadata
    from auv_excite.middleware.replay import replay_log

    model = _biased_log(tmp_path / "with.mcap", ALL)
    res = replay_log(tmp_path / "with.mcap")
    assert nuisances_from_metadata(res.log.metadata["identification"]) == ALL
    est = {p.name: p for p in res.estimate.parameters}
    for name, truth in zip(model.parameter_names, model.theta_nominal, strict=True):
        assert abs(est[name].estimate - truth) < 3 * est[name].crlb_std, name
    _biased_log(tmp_path / "without.mcap", None)  # the plain fit on the same data
    plain = {p.name: p for p in replay_log(tmp_path / "without.mcap").estimate.parameters}
    assert abs(plain["Yv"].estimate - est["Yv"].estimate) > 10 * est["Yv"].crlb_std


def test_analyse_gives_the_bound_a_fit_with_the_nuisances_attains(sway):
    # The design-side information with the nuisances marginalised is the estimator's: the
    # CRLB of analyse(..., nuisances) matches the fit's at the truth, and is never below
    # the bound that pretends the start and the offsets are known.
    from auv_excite.design.information import analyse

    model, u, dt = sway
    joint = analyse(model, u, dt, sigma=SIGMA, nuisances=ALL, x0=[TRUE_V0])
    known = analyse(model, u, dt, sigma=SIGMA, x0=[TRUE_V0])
    assert np.all(joint.crlb_std >= known.crlb_std * (1 - 1e-12))
    assert joint.crlb_std[1] > 1.5 * known.crlb_std[1]  # a DVL offset costs Yv's precision
    fit = estimate(model, u, _data(model, u, dt, 11), dt, sigma=SIGMA, nuisances=ALL)
    np.testing.assert_allclose(joint.crlb_std, fit.crlb_std, rtol=0.05)
