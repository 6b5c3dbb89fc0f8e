"""A ROS 2 vehicle for the bridge's tests: the sway simulator behind ROS 2 CDR messages only.

It knows nothing of the contract. On rmw_zenoh keys it takes ``std_msgs/msg/Float64``
rudder commands on ``/fins/rudder_cmd`` [deg, the vehicle's sign: −δ_r], and every sample
period publishes, in ROS frames (FLU), the rudder feedback on ``/fins/rudder``
(``std_msgs/msg/Float64`` [deg, −δ_r]), the DVL's ``geometry_msgs/msg/TwistStamped`` on
``/dvl/twist`` (``twist.linear.y = −v``) and the IMU's ``sensor_msgs/msg/Imu`` on
``/imu/data`` (``linear_acceleration.y = −v̇``), each with rmw_zenoh's attachment and
stamped with the sample's wall time. Its conversions are written out here, not taken from
the bridge or the log import: ``docs/maps/sway.toml`` describes this vehicle.
"""

import math
import threading
import time

import numpy as np

from auv_excite.middleware.ros2 import (
    Ros2Types,
    attachment,
    dds_type_name,
    entity_gid,
    entity_token,
    header,
    parse_attachment,
    topic_key,
)
from auv_excite.middleware.zenoh_config import open_session
from auv_excite.models import build_model
from auv_excite.models.simulation import make_stepper

F64, TWIST, IMU = "std_msgs/msg/Float64", "geometry_msgs/msg/TwistStamped", "sensor_msgs/msg/Imu"
TOPIC_TYPES = {"/fins/rudder_cmd": F64, "/fins/rudder": F64, "/dvl/twist": TWIST, "/imu/data": IMU}


class Ros2Vehicle(threading.Thread):
    """The vehicle, on its own thread and Zenoh session, until ``stop`` is set.

    Parameters
    ----------
    settings : ZenohSettings
    theta : array
        The simulated vehicle's parameters [SI].
    sigma : dict
        Noise standard deviation of ``v`` [m/s] and ``vdot`` [m/s²].
    seed : int
        Seed of the noise.
    dt : float
        Sample period [s].
    rate_factor : float
        Speed (x real time).
    """

    def __init__(self, settings, theta, sigma, seed=0, dt=0.05, rate_factor=4.0):
        super().__init__(daemon=True)
        self.settings, self.theta, self.sigma = settings, np.asarray(theta), sigma
        self.rng = np.random.default_rng(seed)
        self.dt, self.rate_factor = dt, rate_factor
        self.stop = threading.Event()
        self.types = Ros2Types()
        self.commands: list[tuple[float, tuple]] = []  # (value [deg], attachment fields)
        self.bad_attachments = 0
        self.ticks = 0
        self.error = None

    def _key(self, topic):
        t = TOPIC_TYPES[topic]
        return topic_key(topic, t, self.types.type_hash(t))

    def run(self):
        try:
            self._run()
        except BaseException as exc:  # reported by the test
            self.error = exc

    def _run(self):
        model = build_model("sway")
        step = make_stepper(model, self.dt)
        step(model.x0, model.u0, self.theta)
        lo, hi = float(model.input_lower[0]), float(model.input_upper[0])
        held = [0.0]  # the rudder command [deg, vehicle sign]
        lock = threading.Lock()

        def on_command(sample):
            value = self.types.decode(sample.payload.to_bytes(), F64).data
            try:
                fields = parse_attachment(sample.attachment.to_bytes())
            except Exception:
                fields = None
                self.bad_attachments += 1
            with lock:
                held[0] = float(value)
                self.commands.append((float(value), fields))

        with open_session(self.settings) as session:
            zid = str(session.info.zid())
            sub = session.declare_subscriber(self._key("/fins/rudder_cmd"), on_command)
            pubs = {}
            for eid, topic in enumerate(("/fins/rudder", "/dvl/twist", "/imu/data"), start=1):
                t = TOPIC_TYPES[topic]
                token = entity_token("MP", 0, zid, 0, eid, "vehicle", topic, dds_type_name(t),
                                     self.types.type_hash(t))  # fmt: skip
                pubs[topic] = (session.declare_publisher(self._key(topic)), entity_gid(token), [1])

            def put(topic, msg):
                pub, gid, seq = pubs[topic]
                raw = self.types.encode(msg, TOPIC_TYPES[topic])
                pub.put(raw, attachment=attachment(seq[0], time.time_ns(), gid))
                seq[0] += 1

            store = self.types.store
            x = np.array(model.x0, dtype=float)
            period = self.dt / self.rate_factor
            next_tick = time.monotonic()
            while not self.stop.is_set():
                with lock:
                    u = min(max(-math.radians(held[0]), lo), hi)  # FLU deg -> rad, model sign
                x_next, y = step(x, np.array([u]), self.theta)
                v = float(y[0]) + self.sigma["v"] * self.rng.standard_normal()
                vdot = float(y[1]) + self.sigma["vdot"] * self.rng.standard_normal()
                now = time.time_ns()
                fb = self.types.default(F64)
                fb.data = -math.degrees(u)
                put("/fins/rudder", fb)
                tw = self.types.default(TWIST)
                tw.header = header(store, now, "base_link")
                tw.twist.linear.y = -v  # FRD starboard -> FLU left
                put("/dvl/twist", tw)
                imu = self.types.default(IMU)
                imu.header = header(store, now, "imu_link")
                imu.linear_acceleration.y = -vdot
                put("/imu/data", imu)
                x = np.asarray(x_next)
                self.ticks += 1
                next_tick += period
                self.stop.wait(max(0.0, next_tick - time.monotonic()))
            sub.undeclare()

    def finish(self, timeout=30):
        self.stop.set()
        self.join(timeout)
        assert not self.is_alive(), "the ROS 2 vehicle did not stop"
        assert self.error is None, self.error
