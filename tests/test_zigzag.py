"""The zigzag manoeuvre: switching logic, signs, and what it does to the vehicle."""

import numpy as np
import pytest

from auv_excite.models import build_model
from auv_excite.models.simulation import simulate
from auv_excite.signals import SignalError, time_grid, zigzag

DEG = np.pi / 180


def test_horizontal_zigzag_switches_when_heading_passes_target(sixdof):
    t = time_grid(60.0, 0.05)
    u = zigzag(sixdof, t, plane="horizontal")
    # First command is -delta: with aft fins that turns psi positive (MODEL.md §8).
    assert u[0, 0] == pytest.approx(-10 * DEG)
    np.testing.assert_array_equal(u[:, 0], u[:, 1])  # both rudders together
    assert np.all(u[:, 2:] == 0)  # stern planes neutral
    psi = simulate(sixdof, u, 0.05).y[:, 8]
    switches = np.flatnonzero(np.diff(u[:, 0]) != 0) + 1
    assert len(switches) >= 3
    for k, i in enumerate(switches):
        # The command flips at the first sample where psi has passed the target.
        target = 10 * DEG if k % 2 == 0 else -10 * DEG
        assert (psi[i] >= target) if target > 0 else (psi[i] <= target)
        assert not ((psi[i - 1] >= target) if target > 0 else (psi[i - 1] <= target))
    assert np.max(psi) > 10 * DEG and np.min(psi) < -10 * DEG
    assert np.max(np.abs(psi)) < 20 * DEG  # a zigzag overshoots a little, not a lot


def test_vertical_zigzag_on_pitch(sixdof):
    t = time_grid(60.0, 0.05)
    u = zigzag(sixdof, t, plane="vertical")
    assert np.all(u[:, :2] == 0)
    assert u[0, 2] == pytest.approx(-10 * DEG)  # nose up first
    theta = simulate(sixdof, u, 0.05).y[:, 7]
    assert theta.max() > 10 * DEG and theta.min() < -10 * DEG


def test_sway_zigzag_uses_the_6dof_heading_loop(sixdof):
    t = time_grid(30.0, 0.05)
    u_sway = zigzag(build_model("sway"), t)
    u_6 = zigzag(sixdof, t, plane="horizontal")
    np.testing.assert_array_equal(u_sway[:, 0], u_6[:, 0])


def test_zigzag_refuses_bad_settings(sixdof):
    t = time_grid(10.0, 0.05)
    with pytest.raises(SignalError, match="delta"):
        zigzag(sixdof, t, delta=20 * DEG)
    with pytest.raises(SignalError, match="plane"):
        zigzag(sixdof, t, plane="diagonal")
    with pytest.raises(SignalError, match="switch"):
        zigzag(sixdof, t, switch=0.0)
