"""A recorded sway trial without the nodes, for tests that need a log to read."""

import numpy as np

from auv_excite.middleware import contract as c
from auv_excite.middleware.recording import McapRecorder
from auv_excite.models import build_model
from auv_excite.models.simulation import simulate


def synthetic_sway_log(path, n=200, dt=0.05):
    """A recorded sway trial without the nodes: 10 s of the nominal vehicle under a rudder
    doublet, lightly noisy. Returns the model."""

    keys = c.Keys("hydrolab300")
    model = build_model("sway")
    u = np.zeros((n, 1))
    u[20:80], u[80:140] = np.deg2rad(5), -np.deg2rad(5)
    y = simulate(model, u, dt).y + np.random.default_rng(0).normal(0, [2e-5, 4e-5], (n, 2))
    start = c.Trial(0, 1, "syn", "start", model="sway", vehicle="hydrolab300",
                    channels=["delta_r"], identified=list(model.parameter_names),
                    sample_period=dt, duration=n * dt)  # fmt: skip
    with McapRecorder(path, keys) as rec:
        rec.write(keys.trial, c.encode(start), log_time_ns=1, publish_time_ns=1, seq=0)
        for k in range(n):
            m = c.Measurement(k, 2 + k, "syn", k, k * dt, dt, {"v": y[k, 0], "vdot": y[k, 1]},
                              {"delta_r": u[k, 0]})  # fmt: skip
            rec.write(keys.meas, c.encode(m), log_time_ns=2 + k, publish_time_ns=2 + k, seq=k)
    return model
