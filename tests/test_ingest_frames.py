"""Frames (REP 103 FLU/ENU vs Fossen FRD/NED), units, vector maps and the accelerometer model."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from ingest_trials import SIXDOF_MAP

from auv_excite.ingest.frames import (
    FrameError,
    body_vector_to_frd,
    euler_from_quaternion,
    quaternion_from_euler,
    quaternion_from_ned_frd,
    quaternion_multiply,
    quaternion_to_ned_frd,
    unit_factor,
    world_vector_to_ned,
)
from auv_excite.ingest.mapping import MappingError, loads_map
from auv_excite.models.accelerometer import SixDofAccelerometerModel
from auv_excite.models.simulation import simulate


def _rotate(q, v):
    """q ⊗ (v, 0) ⊗ q*: a body vector in the world."""
    qv = np.append(v, 0.0)
    conj = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return quaternion_multiply(quaternion_multiply(q, qv), conj)[:3]


unit_quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1
)
vectors = st.lists(st.floats(-10, 10), min_size=3, max_size=3)


@settings(max_examples=50, deadline=None)
@given(unit_quaternions, vectors)
def test_a_ros_orientation_rotates_frd_vectors_into_ned_as_it_rotates_flu_into_enu(q, v):
    q = np.asarray(q) / np.linalg.norm(q)
    v = np.asarray(v)
    in_enu = _rotate(q, v)  # v given in FLU
    in_ned = _rotate(quaternion_to_ned_frd(q, "enu"), body_vector_to_frd(v, "flu"))
    assert np.allclose(world_vector_to_ned(in_enu, "enu"), in_ned, atol=1e-9)
    # and back
    back = quaternion_from_ned_frd(quaternion_to_ned_frd(q, "enu"), "enu")
    assert np.allclose(np.abs(np.dot(back, q)), 1.0)


@pytest.mark.parametrize("psi_enu_deg", [0.0, 30.0, 90.0, 135.0, -100.0])
def test_heading_ned_is_90_degrees_minus_heading_enu(psi_enu_deg):
    # REP 103: yaw about z up, from east; Fossen: ψ about z down, from north
    q_enu = quaternion_from_euler([0.0, 0.0, math.radians(psi_enu_deg)])
    phi, theta, psi = euler_from_quaternion(quaternion_to_ned_frd(q_enu, "enu"))
    want = (math.pi / 2 - math.radians(psi_enu_deg) + math.pi) % (2 * math.pi) - math.pi
    assert abs(phi) < 1e-12 and abs(theta) < 1e-12 and abs(psi - want) < 1e-12


def test_roll_and_pitch_keep_their_sense_pitch_up_is_positive_in_both():
    # nose up: ROS pitch about y-left is negative; Fossen θ about y-right is positive
    q_enu = quaternion_from_euler([0.0, math.radians(-10.0), 0.0])  # FLU, nose up
    _, theta, _ = euler_from_quaternion(quaternion_to_ned_frd(q_enu, "enu"))
    assert theta == pytest.approx(math.radians(10.0))
    q_enu = quaternion_from_euler([math.radians(5.0), 0.0, 0.0])  # FLU, right side down
    phi, _, _ = euler_from_quaternion(quaternion_to_ned_frd(q_enu, "enu"))
    assert phi == pytest.approx(math.radians(5.0))


def test_units_and_frames_refuse_what_they_do_not_know():
    assert unit_factor("deg/s", "rad/s") == pytest.approx(math.pi / 180)
    assert unit_factor("knot", "m/s") == pytest.approx(0.514444, rel=1e-5)
    with pytest.raises(FrameError, match=r"allowed: \['rad', 'deg'\]"):
        unit_factor("grad", "rad")
    with pytest.raises(FrameError, match="body frame 'nwu'"):
        body_vector_to_frd([1, 2, 3], "nwu")
    with pytest.raises(FrameError, match="zero or non-finite"):
        quaternion_to_ned_frd([0, 0, 0, 0], "enu")


def test_a_vector_map_expands_to_one_source_per_component_in_frd():
    m = loads_map(SIXDOF_MAP)
    by = {s.channel: s for s in m.outputs}
    assert m.output_names == ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi",
                              "f_x", "f_y", "f_z")  # fmt: skip
    assert (by["v"].kind, by["v"].frame, by["v"].component) == ("vector", "flu", 1)
    assert by["psi"].kind == "quaternion" and by["psi"].component == 2
    assert m.imu_position == (0.3, 0.0, -0.05)  # FLU (0.3, 0, 0.05) in FRD
    model = m.build_model()
    assert isinstance(model, SixDofAccelerometerModel) and model.imu_position == m.imu_position
    assert model.input_names == ("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop")


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (('outputs = ["u", "v", "w"]', 'outputs = ["u", "v"]'), "must list 3 output names"),
        (('outputs = ["u", "v", "w"]', 'outputs = ["u", "p", "w"]'), "share one unit"),
        (('outputs = ["phi", "theta", "psi"]', 'outputs = ["phi", "u", ""]'), "orientation"),
        (('frame = "enu"', 'frame = "enu"\nunit = "deg"'), "'unit' does not apply"),
        (('outputs = ["p", "q", "r"]', 'outputs = ["p", "q", "r"]\nposition = [0, 0, 0]'),
         "'position' is the accelerometer's"),
        (('outputs = ["u", "v", "w"]', 'outputs = ["u", "v", "w"]\n[vectors.again]\n'
          'topic = "/x"\nfield = "a"\nframe = "frd"\noutputs = ["u", "", ""]'),
         "output 'u' is also mapped"),
    ],
)  # fmt: skip
def test_vector_map_refusals(edit, match):
    with pytest.raises(MappingError, match=match):
        loads_map(SIXDOF_MAP.replace(*edit, 1))


def test_an_accelerometer_at_rest_reads_minus_g_on_frd_z(sixdof):
    channels = (*sixdof.channels, "X_prop")
    m = SixDofAccelerometerModel(sixdof.vehicle, channels, sixdof.identified)
    x = np.zeros(m.n_states)  # at rest, level, no thrust: g = 9.81 m/s² (vehicle file)
    y = np.asarray(m.outputs(x, np.zeros(5), m.theta_nominal))
    assert np.allclose(y[-3:], [0.0, 0.0, -9.81], atol=1e-12)  # REP 145: +9.81 on FLU z
    # anywhere on a body at rest the reading is the same
    m = SixDofAccelerometerModel(sixdof.vehicle, channels, sixdof.identified,
                                 imu_position=(1.0, -0.2, 0.3))  # fmt: skip
    y = np.asarray(m.outputs(x, np.zeros(5), m.theta_nominal))
    assert np.allclose(y[-3:], [0.0, 0.0, -9.81], atol=1e-12)


def test_specific_force_is_the_acceleration_of_the_sensor_point_minus_gravity(sixdof):
    """Against a finite difference of the sensor's NED velocity along a simulated manoeuvre."""
    r = np.array([0.3, 0.1, -0.05])
    m = SixDofAccelerometerModel(
        sixdof.vehicle, sixdof.channels, sixdof.identified, position=True, imu_position=r
    )
    dt = 0.002
    u = np.zeros((1500, 4))
    u[:, 0] = u[:, 1] = 0.15
    u[:, 2] = -0.1
    tr = simulate(m, u, dt)
    phi, th, psi = tr.x[:, 3], tr.x[:, 4], tr.x[:, 5]
    uvw, pqr = tr.x[:, 6:9], tr.x[:, 9:12]
    c, s = np.cos, np.sin

    def R(i):  # body -> NED (Fossen 2011, Eq. 2.18)
        return np.array([
            [c(psi[i]) * c(th[i]), -s(psi[i]) * c(phi[i]) + c(psi[i]) * s(th[i]) * s(phi[i]),
             s(psi[i]) * s(phi[i]) + c(psi[i]) * c(phi[i]) * s(th[i])],
            [s(psi[i]) * c(th[i]), c(psi[i]) * c(phi[i]) + s(phi[i]) * s(th[i]) * s(psi[i]),
             -c(psi[i]) * s(phi[i]) + s(th[i]) * s(psi[i]) * c(phi[i])],
            [-s(th[i]), c(th[i]) * s(phi[i]), c(th[i]) * c(phi[i])],
        ])  # fmt: skip

    vel = np.array([R(i) @ (uvw[i] + np.cross(pqr[i], r)) for i in range(len(tr.t))])
    for i in (200, 700, 1200):
        a_ned = (vel[i + 1] - vel[i - 1]) / (2 * dt)
        f_body = R(i).T @ (a_ned - np.array([0.0, 0.0, 9.81]))
        assert np.allclose(tr.y[i, -3:], f_body, atol=2e-4), (i, tr.y[i, -3:], f_body)
