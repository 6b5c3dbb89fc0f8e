"""Other tools' MCAP: JSON channels (schema encoding jsonschema), Foxglove-style stamps."""

import json

import numpy as np
import pytest
from ingest_trials import SWAY_MAP, T0_NS, sway_trial, write_bag
from mcap.writer import Writer

from auv_excite.cli_logs import estimate_from_log
from auv_excite.ingest.mapping import loads_map

JSON_MAP = """
model = "sway"
[inputs.delta_r]
topic = "rudder"
field = "angle"
unit = "deg"
scale = -1.0
[outputs.v]
topic = "dvl"
field = "velocity.y"
frame = "flu"
[outputs.vdot]
topic = "imu"
field = "linear_acceleration.y"
frame = "flu"
"""


def _write_json_mcap(trial, path):
    schema = json.dumps({"type": "object"}).encode()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="a JSON logger")
        sid = w.register_schema(name="Sample", encoding="jsonschema", data=schema)
        ch = {t: w.register_channel(topic=t, message_encoding="json", schema_id=sid)
              for t in ("rudder", "dvl", "imu")}  # fmt: skip
        rows = []
        for topic, s in trial.streams.items():
            ns = T0_NS + np.round(s.t * 1e9).astype(np.int64)
            log = ns + np.round(s.delay * 1e9).astype(np.int64)
            for i in np.flatnonzero(s.keep):
                stamp = {"sec": int(ns[i] // 10**9), "nsec": int(ns[i] % 10**9)}
                if topic == "/fins/rudder":  # no stamp: the log time is the sample time
                    rows.append((int(log[i]), "rudder", {"angle": float(s.values["deg"][i])}))
                elif topic == "/dvl/twist":
                    v = {"x": 0.0, "y": -float(s.values["v"][i]), "z": 0.0}
                    rows.append((int(log[i]), "dvl", {"timestamp": stamp, "velocity": v}))
                else:
                    a = {"x": 0.0, "y": -float(s.values["vdot"][i]), "z": 9.81}
                    rows.append((int(log[i]), "imu", {"timestamp": stamp,
                                                      "linear_acceleration": a}))  # fmt: skip
        for log_ns, topic, doc in sorted(rows, key=lambda r: r[0]):
            w.add_message(ch[topic], log_time=log_ns, data=json.dumps(doc).encode(),
                          publish_time=log_ns)  # fmt: skip
        w.finish()
    return path


@pytest.fixture(scope="module")
def trial(sway):
    return sway_trial(sway, np.random.default_rng(4), duration=20.0)


def test_a_json_mcap_gives_the_estimate_of_the_same_data_as_a_bag(trial, tmp_path):
    a = estimate_from_log(_write_json_mcap(trial, tmp_path / "j.mcap"), loads_map(JSON_MAP))
    b = estimate_from_log(write_bag(trial, tmp_path / "bag"), loads_map(SWAY_MAP))
    assert a.result.converged and b.result.converged
    assert np.allclose(a.result.theta, b.result.theta, rtol=1e-12, atol=0)
    stamps = {s.name: s.stamp_from for s in a.series.inputs + a.series.outputs}
    assert stamps == {"delta_r": "log", "v": "header", "vdot": "header"}
