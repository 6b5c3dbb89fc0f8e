"""From trial messages to estimator inputs: windows, gaps, rolling blocks."""

import numpy as np
import pytest

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import Measurement, Trial
from auv_excite.middleware.nodes.estimating import assemble
from auv_excite.models import build_model

MODEL = build_model("sway")
TRIAL = Trial(seq=0, stamp_ns=0, trial_id="w", event="start", duration=3.0, sample_period=0.05)


def _meas(k, trial_id="w"):
    return Measurement(
        seq=k, stamp_ns=k, trial_id=trial_id, k=k, t=0.05 * k, dt=0.05,
        y={"v": 0.001 * k, "vdot": 0.0}, u_applied={"delta_r": 0.01 * k},
    )  # fmt: skip


def test_final_window_is_cut_at_the_duration_and_ignores_other_trials():
    msgs = [_meas(k) for k in range(80)] + [_meas(3, "other")]
    data = assemble(TRIAL, msgs, MODEL, final=True)
    assert data.n_samples == 60  # t < 3.0 s
    np.testing.assert_allclose(data.u[:, 0], 0.01 * np.arange(60))
    assert data.missing == 0


def test_a_gap_cuts_the_window_and_is_counted():
    msgs = [_meas(k) for k in range(60) if k != 25]
    data = assemble(TRIAL, msgs, MODEL, final=True)
    assert data.n_samples == 25
    assert data.missing == 60 - 25


def test_rolling_windows_are_whole_blocks():
    msgs = [_meas(k) for k in range(47)]
    data = assemble(TRIAL, msgs, MODEL, final=False, block=20)
    assert data.n_samples == 40
    assert data.t_end == pytest.approx(40 * 0.05)
    assert data.missing == 0  # the block cut is no gap
    with pytest.raises(AuvExciteError, match="fewer than one rolling block"):
        assemble(TRIAL, msgs[:15], MODEL, final=False, block=20)
    with pytest.raises(AuvExciteError, match="block must be a positive"):
        assemble(TRIAL, msgs, MODEL, final=False, block=0)


def test_missing_first_sample_is_refused():
    with pytest.raises(AuvExciteError, match="k = 0"):
        assemble(TRIAL, [_meas(k) for k in range(1, 10)], MODEL)
