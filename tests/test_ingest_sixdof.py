"""6-DOF identification from a bag of nav_msgs/Odometry, sensor_msgs/Imu and a custom fin
message, in ROS frames: attitude as an ENU quaternion, body velocity and rates in FLU,
specific force at an IMU 0.3 m ahead of and 0.05 m above the origin (tests/ingest_trials.py)."""

import numpy as np
import pytest
from ingest_trials import FIN_TYPE, SIXDOF_MAP, sixdof_trial, write_bag

from auv_excite.cli.logs import estimate_from_log
from auv_excite.ingest.mapping import loads_map
from auv_excite.ingest.reader import open_log
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    log_map = loads_map(SIXDOF_MAP)
    model = log_map.build_model()
    profile = load_profile(robust_design("6dof"))
    # heading 3.1 rad at the start, through ±π and back (3.05 to 3.15): offsets = ["psi"]
    trial = sixdof_trial(model, np.asarray(profile.u), profile.sample_period,
                         np.random.default_rng(7), psi0=3.1)  # fmt: skip
    return trial, write_bag(trial, tmp_path_factory.mktemp("bag") / "sixdof", storage="sqlite3")


def test_the_custom_fin_message_decodes_from_the_bag_s_own_definition(bag):
    _, path = bag
    with open_log(path) as log:
        assert log.topics["/fins/state"].msgtype == FIN_TYPE
        msg = next(iter(log.messages(["/fins/state"]))).data
    assert msg.angles_deg.shape == (4,) and msg.thrust_n == pytest.approx(275.145, rel=1e-6)


@pytest.mark.slow
def test_sixdof_estimates_from_odometry_imu_and_fins(bag):
    trial, path = bag
    est = estimate_from_log(path, loads_map(SIXDOF_MAP))
    r = est.result
    assert r.converged, r.message
    err = (r.theta - trial.theta) / r.crlb_std
    assert np.mean(np.abs(err) < 3.0) >= 0.9, dict(zip(r.parameter_names, np.round(err, 2)))
    sigma = np.array([trial.sigma[n] for n in r.output_names])
    assert np.allclose(r.sigma, sigma, rtol=0.1)
    assert r.output_names[-3:] == ("f_x", "f_y", "f_z")
    offset = r.nuisances[list(r.nuisance_names).index("bias_psi")]
    assert abs(offset - 3.1) < 0.01
