"""Input signals: bounds, hold times, orthogonality, m-sequence period, reproducibility."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from auv_excite.signals import (
    MLS_TAPS,
    AprbsSchedule,
    SignalError,
    aprbs_from_levels,
    doublet,
    mls,
    multisine,
    multisine_harmonics,
    prbs,
    random_aprbs,
    random_aprbs_schedule,
    three_two_one_one,
    time_grid,
)

DEG = np.pi / 180


def _runs(x):
    """Lengths [samples] of the runs of equal values in a 1-D array."""
    change = np.flatnonzero(np.diff(x) != 0) + 1
    edges = np.concatenate([[0], change, [x.size]])
    return np.diff(edges)


# --- time grid -------------------------------------------------------------------------


def test_time_grid_is_dt_arange():
    t = time_grid(60.0, 0.05)
    assert t.shape == (1200,)
    np.testing.assert_array_equal(t, 0.05 * np.arange(1200))


def test_non_uniform_grid_is_refused():
    t = 0.05 * np.arange(100)
    t[50] += 0.01
    with pytest.raises(SignalError, match="uniform grid"):
        random_aprbs(t, -1, 1, 0.5, rng=0)


# --- APRBS (Eq. 13) ----------------------------------------------------------------------


def test_aprbs_from_levels_holds_each_level_from_its_snapped_switch():
    t = time_grid(5.0, 0.05)
    # 1.02 s snaps to sample 20 (1.00 s); 2.5 s is sample 50; u0 before t_0 = 0.5 s.
    u = aprbs_from_levels([0.1, -0.1, 0.05], [0.5, 1.02, 2.5], t, u0=0.2)
    assert u.shape == (100, 1)
    np.testing.assert_array_equal(u[:10, 0], 0.2)
    np.testing.assert_allclose(u[10:20, 0], 0.3)
    np.testing.assert_allclose(u[20:50, 0], 0.1)
    np.testing.assert_allclose(u[50:, 0], 0.25)


def test_aprbs_matches_the_step_sum_of_eq_13():
    # u(t) = u0 + sum_i (a_i - a_{i-1}) h(t - t_i), with switch times on the grid.
    t = time_grid(10.0, 0.1)
    a = np.array([0.3, -0.2, 0.1, 0.0])
    ti = np.array([0.0, 2.0, 3.5, 7.2])
    steps = np.diff(np.concatenate([[0.0], a]))
    expected = sum(d * (t >= s - 1e-12) for d, s in zip(steps, ti, strict=True))
    np.testing.assert_allclose(aprbs_from_levels(a, ti, t)[:, 0], expected, atol=1e-15)


def test_aprbs_multichannel_ragged_and_roundtrip():
    t = time_grid(4.0, 0.1)
    sched = AprbsSchedule([[0.1, -0.1], [0.2, 0.0, -0.2]], [[0, 2.0], [0, 1.0, 3.0]], 0.0)
    u = sched.sample(t)
    assert u.shape == (40, 2)
    assert _runs(u[:, 0]).tolist() == [20, 20]
    assert _runs(u[:, 1]).tolist() == [10, 20, 10]
    again = AprbsSchedule.from_dict(sched.to_dict()).sample(t)
    np.testing.assert_array_equal(u, again)


@pytest.mark.parametrize(
    ("levels", "times", "message"),
    [
        ([0.1, 0.2], [0.0], "2 level"),
        ([0.1, 0.2], [1.0, 0.5], "non-decreasing"),
        ([0.1, np.nan], [0.0, 1.0], "NaN"),
    ],
)
def test_aprbs_from_levels_refuses_bad_schedules(levels, times, message):
    with pytest.raises(SignalError, match=message):
        aprbs_from_levels(levels, times, time_grid(2.0, 0.1))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    channels=st.integers(1, 5),
    dt=st.sampled_from([0.01, 0.05, 0.1]),
    min_hold=st.floats(0.02, 3.0),
    extra=st.floats(0.0, 4.0),
    bound=st.floats(1e-3, 1.0),
)
def test_random_aprbs_respects_bounds_and_hold_times(seed, channels, dt, min_hold, extra, bound):
    t = time_grid(30.0, dt)
    max_hold = min_hold + extra
    lo = -bound * (1 + np.arange(channels))
    hi = 0.5 * bound * (1 + np.arange(channels))
    kmin = max(1, int(np.ceil(min_hold / dt - 1e-9)))
    kmax = int(np.floor(max_hold / dt + 1e-9))
    if kmax < kmin:
        with pytest.raises(SignalError, match="hold band"):
            random_aprbs(t, lo, hi, min_hold, max_hold, rng=seed)
        return
    sched = random_aprbs_schedule(t, lo, hi, min_hold, max_hold, rng=seed)
    u = sched.sample(t)
    assert u.shape == (t.size, channels)
    assert np.all(u >= lo) and np.all(u <= hi)
    for c in range(channels):
        k = np.rint(sched.switch_times[c] / dt).astype(int)
        holds = np.diff(np.concatenate([k, [t.size]]))
        # Every hold that ends in a switch lies in the band; the last is cut by the record.
        assert np.all(holds[:-1] >= kmin) and np.all(holds[:-1] <= kmax)
        assert 1 <= holds[-1] <= kmax
        # The sampled signal never switches faster than min_hold (runs merge, never split).
        assert np.all(_runs(u[:, c])[:-1] * dt >= min_hold - 1e-9)


def test_random_aprbs_seed_reproduces_bit_for_bit_and_generator_is_accepted():
    t = time_grid(60.0, 0.05)
    a = random_aprbs(t, -10 * DEG, 10 * DEG, 1.0, 4.0, channels=4, rng=123)
    b = random_aprbs(t, -10 * DEG, 10 * DEG, 1.0, 4.0, channels=4, rng=123)
    c = random_aprbs(t, -10 * DEG, 10 * DEG, 1.0, 4.0, channels=4, rng=np.random.default_rng(123))
    assert a.tobytes() == b.tobytes() == c.tobytes()
    d = random_aprbs(t, -10 * DEG, 10 * DEG, 1.0, 4.0, channels=4, rng=124)
    assert not np.array_equal(a, d)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lower": 1.0, "upper": -1.0}, "lower bound"),
        ({"min_hold": 0.0}, "min_hold"),
        ({"min_hold": 2.0, "max_hold": 1.0}, "max_hold"),
        ({"rng": "seed"}, "rng"),
        ({"lower": [-1, -1], "upper": [1, 1, 1]}, "disagree"),
    ],
)
def test_random_aprbs_refuses_bad_arguments(kwargs, message):
    args = {"lower": -1.0, "upper": 1.0, "min_hold": 0.5, "max_hold": None, "rng": 0} | kwargs
    with pytest.raises(SignalError, match=message):
        random_aprbs(time_grid(10.0, 0.05), **args)


# --- PRBS --------------------------------------------------------------------------------


def _check_maximal_length(order):
    bits = mls(order)
    period = 2**order - 1
    assert bits.size == period
    # Window property of an m-sequence: every non-zero n-bit word appears exactly once in
    # one cyclic period, i.e. the register visited all 2^n - 1 non-zero states, so the
    # period is exactly 2^n - 1 (Golomb 1967).
    ext = np.concatenate([bits, bits[: order - 1]]).astype(np.int64)
    words = sum(ext[j : j + period] << j for j in range(order))
    assert np.unique(words).size == period
    assert 0 not in words
    assert int(bits.sum()) == 2 ** (order - 1)  # balance property


@pytest.mark.parametrize("order", [n for n in MLS_TAPS if n <= 16])
def test_mls_is_maximal_length(order):
    _check_maximal_length(order)


@pytest.mark.slow
@pytest.mark.parametrize("order", [n for n in MLS_TAPS if n > 16])
def test_mls_is_maximal_length_high_orders(order):
    _check_maximal_length(order)


@settings(max_examples=30, deadline=None)
@given(
    order=st.integers(2, 9),
    k=st.integers(1, 5),
    amplitude=st.floats(1e-3, 1.0),
    offset=st.floats(-1.0, 1.0),
)
def test_prbs_period_and_levels(order, k, amplitude, offset):
    dt = 0.05
    period = (2**order - 1) * k
    t = dt * np.arange(3 * period)
    u = prbs(t, order, k * dt, amplitude, offset=offset)[:, 0]
    np.testing.assert_allclose(np.unique(u), offset + amplitude * np.array([-1.0, 1.0]))
    np.testing.assert_array_equal(u[:period], u[period : 2 * period])
    # No shorter period: a cyclic shift by any proper divisor of the period changes it.
    one = u[:period]
    for d in range(1, period):
        if period % d == 0 and d % k == 0:
            assert not np.array_equal(one, np.roll(one, d))
    # Each bit is held for exactly k samples (runs are multiples of k).
    assert np.all(_runs(u) % k == 0)


def test_prbs_shifted_channels_are_nearly_uncorrelated():
    order = 8
    period = 2**order - 1
    u = prbs(0.05 * np.arange(period), order, 0.05, 1.0, channels=3)
    c = u.T @ u / period
    # Periodic cross-correlation of shifted m-sequences in +/-1 form is -1/P.
    np.testing.assert_allclose(c, np.where(np.eye(3, dtype=bool), 1.0, -1.0 / period))


def test_prbs_refuses_bad_order():
    with pytest.raises(SignalError, match="order"):
        prbs(time_grid(1.0, 0.05), 40, 0.05, 1.0)


# --- multisine ---------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(
    channels=st.integers(1, 5),
    duration=st.sampled_from([10.0, 30.0, 60.0]),
    f_max=st.floats(0.6, 2.0),
    bound=st.floats(1e-3, 1.0),
    centre=st.floats(-1.0, 1.0),
)
def test_multisine_bounds_and_orthogonality(channels, duration, f_max, bound, centre):
    t = time_grid(duration, 0.05)
    lo, hi = centre - bound, centre + bound * (1 + np.arange(channels))
    u = multisine(t, lo, hi, f_min=0.0, f_max=f_max, channels=channels)
    assert u.shape == (t.size, channels)
    assert np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12)
    mid = 0.5 * (lo + hi)
    # The peak reaches the bound exactly (scaled to the bounds).
    np.testing.assert_allclose(np.max(np.abs(u - mid), axis=0), 0.5 * (hi - lo))
    d = u - mid
    gram = d.T @ d
    scale = np.sqrt(np.outer(np.diag(gram), np.diag(gram)))
    off = np.abs(gram / scale)[~np.eye(channels, dtype=bool)]
    assert np.all(off < 1e-10)
    # Zero mean about the centre (no DC harmonic) and starting at the centre (mkmsswp).
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(d[0], 0.0, atol=1e-9 * np.max(np.abs(d)))


def test_multisine_harmonics_are_dealt_to_channels_in_turn():
    ks = multisine_harmonics(1200, 0.05, 0.0, 0.2, 3)  # 1/T = 1/60 Hz, harmonics 1..12
    assert [k.tolist() for k in ks] == [[1, 4, 7, 10], [2, 5, 8, 11], [3, 6, 9, 12]]
    # The spectrum of each channel holds exactly its own harmonics.
    u = multisine(time_grid(60.0, 0.05), -1, 1, f_min=0.0, f_max=0.2, channels=3)
    for c in range(3):
        power = np.abs(np.fft.rfft(u[:, c])) ** 2
        assert set(np.flatnonzero(power > 1e-9 * power.max()).tolist()) == set(ks[c].tolist())


def test_multisine_refuses_a_band_too_narrow_for_the_channels():
    with pytest.raises(SignalError, match="harmonic"):
        multisine(time_grid(10.0, 0.05), -1, 1, f_min=0.1, f_max=0.15, channels=2)


# --- 3-2-1-1 and doublet -----------------------------------------------------------------


def test_3211_shape_and_timing():
    t = time_grid(20.0, 0.05)
    u = three_two_one_one(t, 5 * DEG, 0.5, start=1.0)
    assert u.shape == (400, 1)
    seg = u[20 : 20 + 70, 0]
    np.testing.assert_allclose(seg[:30], 5 * DEG)
    np.testing.assert_allclose(seg[30:50], -5 * DEG)
    np.testing.assert_allclose(seg[50:60], 5 * DEG)
    np.testing.assert_allclose(seg[60:70], -5 * DEG)
    np.testing.assert_array_equal(u[:20, 0], 0.0)
    np.testing.assert_array_equal(u[90:, 0], 0.0)


@settings(max_examples=40, deadline=None)
@given(
    channels=st.integers(1, 4),
    amplitude=st.floats(-1.0, 1.0).filter(lambda a: abs(a) > 1e-6),
    width=st.floats(0.05, 1.0),
    offset=st.floats(-1.0, 1.0),
)
def test_pulse_manoeuvres_bounds_and_one_channel_at_a_time(channels, amplitude, width, offset):
    t = time_grid(60.0, 0.05)
    for gen, n_pulses in ((three_two_one_one, 7), (doublet, 2)):
        u = gen(t, amplitude, width, offset=offset, channels=channels)
        assert np.all(np.abs(u - offset) <= abs(amplitude) + 1e-15)
        active = np.abs(u - offset) > 0
        assert np.all(active.sum(axis=1) <= 1)  # never two channels at once
        k = max(1, int(np.rint(width / 0.05)))
        assert np.all(active.sum(axis=0) == n_pulses * k)
        # Integral of the manoeuvre: 3-2-1-1 nets +1 width, the doublet nets zero.
        net = (u - offset).sum(axis=0) / (amplitude * k)
        np.testing.assert_allclose(net, 1.0 if n_pulses == 7 else 0.0, atol=1e-9)


def test_pulse_manoeuvre_that_does_not_fit_is_refused():
    with pytest.raises(SignalError, match="record is"):
        three_two_one_one(time_grid(10.0, 0.05), 0.1, 1.0, channels=2)


def test_time_grid_refuses_more_than_max_samples_with_the_limit():
    from auv_excite.signals._common import MAX_SAMPLES

    assert MAX_SAMPLES == 10_000_000
    assert time_grid(MAX_SAMPLES * 0.05, 0.05).size == MAX_SAMPLES
    with pytest.raises(SignalError, match=r"at most 1e\+07 samples.*duration <= 500000 s"):
        time_grid(1e12, 0.05)
