"""The multi-rate estimator: its events, the grid case, and a Monte Carlo on irregular data."""

import json
import re

import numpy as np
import pytest
from ingest_trials import SWAY_MAP, sway_trial, true_outputs

from auv_excite.cli.main import main
from auv_excite.identification.estimation import estimate
from auv_excite.identification.multirate import (
    MultiRateData,
    MultiRateError,
    estimate_multirate,
    event_grid,
    multirate_information,
    simulate_events,
)
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.models.simulation import simulate
from auv_excite.signals import random_aprbs, time_grid


def _grid_case(model, seed=0, T=30.0):
    u = random_aprbs(time_grid(T, 0.05), -0.17, 0.17, 0.5, channels=1, rng=seed)
    y = simulate(model, u, 0.05).y
    z = add_noise(y, NoiseModel().sigma(y), seed + 1)
    return u, z


def test_on_a_uniform_grid_the_numbers_are_those_of_estimate(sway):
    u, z = _grid_case(sway)
    a = estimate(sway, u, z, 0.05)
    b = estimate_multirate(sway, MultiRateData.uniform(sway, u, z, 0.05))
    assert a.converged and b.converged
    assert np.allclose(b.theta, a.theta, rtol=1e-11, atol=0)
    assert np.allclose(b.crlb_std, a.crlb_std, rtol=1e-11, atol=0)
    assert np.allclose(b.sigma, a.sigma, rtol=1e-11, atol=0)
    assert np.allclose(b.fim, a.fim, rtol=1e-10, atol=0)
    assert (b.nfev, b.noise_iterations) == (a.nfev, a.noise_iterations)


def test_inputs_are_held_from_their_stamps_and_no_sample_is_invented(sway):
    d = MultiRateData(
        ("delta_r",), (np.array([0.0, 0.3, 1.0]),), (np.array([0.0, 0.1, -0.1]),),
        ("v", "vdot"), (np.array([0.0, 0.5, 0.9]), np.array([0.1, 0.3, 0.31, 1.2])),
        (np.zeros(3), np.zeros(4)),
    )  # fmt: skip
    g = event_grid(sway, d, max_step=0.25)
    # events: start, every stamp, and integration points splitting gaps > 0.25 s
    for t in (0.0, 0.1, 0.3, 0.31, 0.5, 0.9, 1.0, 1.2):
        assert np.any(np.isclose(g.t, t, atol=1e-15))
    assert np.all(np.diff(g.t) <= 0.25 + 1e-12) and np.all(np.diff(g.t) > 0)
    # zero-order hold: the value of the last input stamp at or before each event
    want = np.where(g.t >= 1.0, -0.1, np.where(g.t >= 0.3, 0.1, 0.0))
    assert np.array_equal(g.u[:, 0], want)
    # exactly the given samples, each at its own stamp
    assert g.z.size == 7 and np.array_equal(g.n_samples, [3, 4])
    assert np.allclose(np.sort(g.t[g.obs_event[g.obs_channel == 1]]), [0.1, 0.3, 0.31, 1.2])


def test_switch_time_and_initial_state_sensitivities_are_those_of_finite_differences(sway):
    """The Jacobian columns of an estimated initial state and of a switch time inside its
    stretch (forward-mode autodiff through the steps either side of the switch event) agree
    with central differences of the simulated outputs."""
    from auv_excite.identification.multirate import _simulate, _Unknowns

    t_in = np.array([0.0, 0.5, 1.0, 1.5])  # the stamp at 1.0 lost: a gap 0.5-1.5 s
    d = MultiRateData(("delta_r",), (t_in,), (np.array([0.0, 0.1, 0.1, -0.1]),), ("v", "vdot"),
                      (np.arange(0.0, 3.0, 0.2), np.arange(0.0, 3.0, 0.05)),
                      (np.zeros(15), np.zeros(60)))  # fmt: skip
    g = event_grid(sway, d)
    gap = (0, 1.0, 1.5)  # the value 0.1 at 1.0, -0.1 seen at 1.5
    unknowns = _Unknowns(np.zeros(1), np.array([0]), ((0, 1.2, 1.25),), (gap,))
    phi = np.concatenate([sway.theta_nominal, [0.04], [0.01]])  # v(0), τ = 1.235 s
    y, S = _simulate(sway, g, phi, unknowns, True)
    for j, h in ((3, 1e-6), (4, 1e-6)):
        up, down = phi.copy(), phi.copy()
        up[j] += h
        down[j] -= h
        fd = _simulate(sway, g, up, unknowns, False) - _simulate(sway, g, down, unknowns, False)
        fd /= 2 * h
        assert np.allclose(S[:, j], fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
        assert np.abs(S[:, j]).max() > 0
    # a switch pinned exactly at a sample's time: that sample still sees the old input, as
    # anywhere inside the stretch before it (the switch event sits after the sample's)
    from auv_excite.identification.multirate import _switched

    at_sample = _Unknowns(np.zeros(1), pinned=((0, 1.25, 1.5),))
    t_sw, u_sw, obs_sw, _ = _switched(g, at_sample, np.zeros(0))
    seen = dict(zip(np.round(t_sw[obs_sw], 12), u_sw[obs_sw, 0]))
    assert seen[1.25] == 0.1 and seen[1.3] == -0.1 and seen[1.2] == 0.1
    # before the switch the outputs are those of holding 0.1 to 1.5 s, after it they differ
    held = _simulate(sway, g, phi, _Unknowns(np.zeros(1), np.array([0])), False)
    t_obs = g.t[g.obs_event]
    assert np.allclose(y[t_obs < 1.235], held[t_obs < 1.235], rtol=1e-12, atol=1e-15)
    assert np.all(
        y[(t_obs > 1.235) & (g.obs_channel == 1)] != held[(t_obs > 1.235) & (g.obs_channel == 1)]
    )


def test_outputs_before_the_first_input_are_left_out_and_counted(sway):
    d = MultiRateData(
        ("delta_r",), (np.array([0.2, 1.0]),), (np.array([0.0, 0.1]),),
        ("v",), (np.array([0.0, 0.1, 0.5, 1.5]),), (np.zeros(4),),
    )  # fmt: skip
    g = event_grid(sway, d)
    assert g.left_out == {"v": 2} and g.t[0] == 0.2 and g.z.size == 2


def test_the_crlb_is_that_of_the_samples_used(sway):
    """Half the samples of a channel: its information halves (white noise, same σ)."""
    u, _ = _grid_case(sway)
    t = 0.05 * np.arange(u.shape[0])
    full = MultiRateData(("delta_r",), (t,), (u[:, 0],), ("v",), (t,), (np.zeros(t.size),))
    half = MultiRateData(
        ("delta_r",), (t,), (u[:, 0],), ("v",), (t[::2],), (np.zeros(t[::2].size),)
    )
    a = multirate_information(sway, full, sigma=[1e-3])
    b = multirate_information(sway, half, sigma=[1e-3])
    assert a.n_samples.tolist() == [t.size] and b.n_samples.tolist() == [t[::2].size]
    assert np.allclose(np.diag(b.fim), 0.5 * np.diag(a.fim), rtol=0.02)
    assert np.allclose(b.crlb_std / a.crlb_std, np.sqrt(2.0), rtol=0.1)
    # FIM = Σ s sᵀ / σ²: symmetric positive definite
    assert np.allclose(a.fim, a.fim.T) and np.all(np.linalg.eigvalsh(a.fim) > 0)


def test_an_unknown_constant_offset_is_estimated_with_the_parameters(sway):
    """A DVL bias of 0.01 m/s (20 σ): profiled out, the estimates stay within 3 CRLB of the
    truth, the offset is recovered, and the CRLB is that of θ with the offset as one more
    parameter (the augmented Fisher information, inverted)."""
    u, z = _grid_case(sway, seed=3)
    biased = z.copy()
    biased[:, 0] += 0.01
    d = MultiRateData.uniform(sway, u, biased, 0.05)
    r = estimate_multirate(sway, d, offsets=["v"])
    assert r.converged
    assert np.all(np.abs(r.theta - sway.theta_nominal) < 3 * r.crlb_std)
    assert r.nuisance_names == ("bias_v",)
    offset = r.nuisances[0]
    assert abs(offset - 0.01) < 3 * r.sigma[0] / np.sqrt(z.shape[0])
    grid = event_grid(sway, d)
    _, S = simulate_events(sway, grid, r.theta, sensitivities=True)
    w = 1.0 / r.sigma[grid.obs_channel]
    J = np.column_stack([S * w[:, None], w * (grid.obs_channel == 0)])
    augmented = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    assert np.allclose(r.crlb_std, augmented[:3], rtol=1e-6)
    assert np.allclose(r.nuisance_crlb_std, augmented[3:], rtol=1e-6)
    with pytest.raises(MultiRateError, match="offsets: \\['r'\\] are not among"):
        estimate_multirate(sway, d, offsets=["r"])


def test_refusals_of_the_data(sway):
    t = np.arange(5.0)
    with pytest.raises(MultiRateError, match="times go backwards at sample 2"):
        MultiRateData(("delta_r",), (np.array([0.0, 2.0, 1.0]),), (np.zeros(3),),
                      ("v",), (t,), (t,))  # fmt: skip
    d = MultiRateData(("delta_r",), (t,), (t,), ("r",), (t,), (t,))
    with pytest.raises(MultiRateError, match="sway model has no output.*'r'"):
        event_grid(sway, d)
    d = MultiRateData(("delta_r",), (t,), (t,), ("v",), (t[:1],), (t[:1],))
    with pytest.raises(MultiRateError, match="too few samples"):
        estimate_multirate(sway, d)


def test_crlb_with_a_map_scores_a_planned_sensor_suite(tmp_path, capsys):
    profile = "auv_excite/signals/designs/sway-robust.json"
    bounds = {}
    for rate in (5.0, 8.0):
        m = tmp_path / f"map{rate}.toml"
        m.write_text(SWAY_MAP.replace("rate = 5.0", f"rate = {rate}"))
        assert main(["crlb", profile, "--map", str(m), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        n = {o["name"]: o["samples"] for o in doc["outputs"]}
        assert n == {"v": int(60 * rate), "vdot": 3000}  # 60 s at the planned rates
        bounds[rate] = np.array([p["crlb_std"] for p in doc["parameters"]])
    assert np.all(bounds[8.0] < bounds[5.0])  # a faster DVL informs every parameter more
    m.write_text(re.sub(r"rate = 5\.0.*\n", "", SWAY_MAP))
    assert main(["crlb", profile, "--map", str(m)]) == 2
    assert "give rate = <Hz> in ['[outputs.v]']" in capsys.readouterr().err


@pytest.fixture(scope="module")
def stamps_and_truth(sway):
    """One irregular trial's stamps (jitter, 5 Hz / 50 Hz / 20 Hz) and its noise-free truth."""
    tr = sway_trial(sway, np.random.default_rng(21), duration=30.0, drop=0.0)
    t_v, t_a = tr.streams["/dvl/twist"].t, tr.streams["/imu/data"].t
    y = true_outputs(sway, tr.theta, tr.fin_t, tr.fin_u, np.concatenate([t_v, t_a]))
    return tr, t_v, t_a, y[: t_v.size, 0], y[t_v.size :, 1]


@pytest.mark.slow
def test_monte_carlo_on_multirate_data_matches_the_crlb(sway, stamps_and_truth):
    """200 runs, each with its own noise, its own 5 % of sensor samples lost and its own
    5 % of fin-feedback messages lost (some at a switch, whose time is then estimated): the
    scatter of the estimates is their CRLB (±15 %) and θ̂ ± 1.96 CRLB covers the truth 95 %
    of the time (within 3 binomial standard errors)."""
    tr, t_v, t_a, y_v, y_a = stamps_and_truth
    rng = np.random.default_rng(99)
    sig = np.array([tr.sigma["v"], tr.sigma["vdot"]])
    runs = 200
    est, crlb = np.empty((runs, 3)), np.empty((runs, 3))
    switches = 0
    for i in range(runs):
        kv, ka = rng.random(t_v.size) >= 0.05, rng.random(t_a.size) >= 0.05
        kf = rng.random(tr.fin_t.size) >= 0.05
        kf[0] = True
        zv = y_v[kv] + rng.normal(0.0, sig[0], kv.sum())
        za = y_a[ka] + rng.normal(0.0, sig[1], ka.sum())
        d = MultiRateData(("delta_r",), (tr.fin_t[kf],), (tr.fin_u[kf, 0],), ("v", "vdot"),
                          (t_v[kv], t_a[ka]), (zv, za))  # fmt: skip
        r = estimate_multirate(sway, d)
        assert r.converged, r.message
        est[i], crlb[i] = r.theta, r.crlb_std
        switches += sum(n.startswith("switch_") for n in r.nuisance_names)
    assert switches > runs  # switch times were estimated in most runs
    ratio = est.std(axis=0, ddof=1) / crlb.mean(axis=0)
    assert np.all(np.abs(ratio - 1.0) < 0.15), ratio
    cover = np.mean(np.abs(est - tr.theta) <= 1.96 * crlb, axis=0)
    se = np.sqrt(0.95 * 0.05 / runs)
    assert np.all(np.abs(cover - 0.95) <= 3 * se), cover


def test_beyond_the_cap_the_smallest_switch_changes_are_held(sway, monkeypatch):
    """More lost switches than :data:`MAX_SWITCH_TIMES`: those of the largest input changes
    are estimated, the rest held, and the message counts them."""
    from auv_excite.identification import multirate

    tr = sway_trial(sway, np.random.default_rng(3), duration=20.0, fin_drop=0.2)
    f, s_v, s_a = tr.streams["/fins/rudder"], tr.streams["/dvl/twist"], tr.streams["/imu/data"]
    d = MultiRateData(("delta_r",), (f.t[f.keep],), (tr.fin_u[f.keep, 0],), ("v", "vdot"),
                      (s_v.t[s_v.keep], s_a.t[s_a.keep]),
                      (s_v.values["v"][s_v.keep], s_a.values["vdot"][s_a.keep]))  # fmt: skip
    gaps = event_grid(sway, d).input_gaps
    assert len(gaps) > 2
    monkeypatch.setattr(multirate, "MAX_SWITCH_TIMES", 2)
    r = estimate_multirate(sway, d)
    estimated = [n for n in r.nuisance_names if n.startswith("switch_")]
    pinned = re.search(r"\[(\d+) switch time\(s\) in a gap fixed", r.message)
    assert len(estimated) + (int(pinned.group(1)) if pinned else 0) == 2
    assert f"[{len(gaps) - 2} input gap(s) across a change" in r.message
