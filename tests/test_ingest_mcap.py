"""Other tools' MCAP: JSON (jsonschema) and protobuf channels, Foxglove-style stamps."""

import json

import numpy as np
import pytest
from ingest_trials import SWAY_MAP, T0_NS, sway_trial, write_bag
from mcap.writer import Writer

from auv_excite.cli.logs import estimate_from_log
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


PROTO_MAP = JSON_MAP.replace('field = "velocity.y"', 'field = "linear.y"').replace(
    'field = "linear_acceleration.y"', 'field = "linear.y"'
)


def _protobuf_classes():
    """Twist {google.protobuf.Timestamp timestamp; Vector3 linear}, Fin {double angle}, built
    as descriptors at run time (no protoc), as a Foxglove-style protobuf logger would ship."""
    descriptor_pb2 = pytest.importorskip("google.protobuf.descriptor_pb2")
    # optional dependency (the test extra has it): skipped above where it is missing
    from google.protobuf import descriptor_pool, message_factory, timestamp_pb2

    ts_file = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts_file)
    f = descriptor_pb2.FileDescriptorProto(
        name="demo.proto", package="demo", dependency=["google/protobuf/timestamp.proto"]
    )
    D = T = descriptor_pb2.FieldDescriptorProto  # label and type enums
    vec = f.message_type.add(name="Vector3")
    for i, n in enumerate("xyz", 1):
        vec.field.add(name=n, number=i, type=T.TYPE_DOUBLE, label=D.LABEL_OPTIONAL)
    tw = f.message_type.add(name="Twist")
    tw.field.add(name="timestamp", number=1, type=T.TYPE_MESSAGE, label=D.LABEL_OPTIONAL,
                 type_name=".google.protobuf.Timestamp")  # fmt: skip
    tw.field.add(name="linear", number=2, type=T.TYPE_MESSAGE, label=D.LABEL_OPTIONAL,
                 type_name=".demo.Vector3")  # fmt: skip
    fin = f.message_type.add(name="Fin")
    fin.field.add(name="angle", number=1, type=T.TYPE_DOUBLE, label=D.LABEL_OPTIONAL)
    fds = descriptor_pb2.FileDescriptorSet(file=[ts_file, f])
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    get = lambda n: message_factory.GetMessageClass(pool.FindMessageTypeByName(n))  # noqa: E731
    return fds.SerializeToString(), get("demo.Twist"), get("demo.Fin")


def _write_protobuf_mcap(trial, path):
    fds, Twist, Fin = _protobuf_classes()
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="a protobuf logger")
        sid = {n: w.register_schema(name=n, encoding="protobuf", data=fds)
               for n in ("demo.Twist", "demo.Fin")}  # fmt: skip
        ch = {
            "rudder": w.register_channel("rudder", "protobuf", sid["demo.Fin"]),
            "dvl": w.register_channel("dvl", "protobuf", sid["demo.Twist"]),
            "imu": w.register_channel("imu", "protobuf", sid["demo.Twist"]),
        }
        rows = []
        for topic, s in trial.streams.items():
            ns = T0_NS + np.round(s.t * 1e9).astype(np.int64)
            log = ns + np.round(s.delay * 1e9).astype(np.int64)
            for i in np.flatnonzero(s.keep):
                if topic == "/fins/rudder":
                    rows.append((int(log[i]), "rudder", Fin(angle=float(s.values["deg"][i]))))
                    continue
                value = -float(s.values["v" if topic == "/dvl/twist" else "vdot"][i])
                msg = Twist()
                msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(ns[i]), 10**9)
                msg.linear.y = value
                rows.append((int(log[i]), "dvl" if topic == "/dvl/twist" else "imu", msg))
        for log_ns, topic, msg in sorted(rows, key=lambda r: r[0]):
            w.add_message(ch[topic], log_time=log_ns, data=msg.SerializeToString(),
                          publish_time=log_ns)  # fmt: skip
        w.finish()
    return path


def test_a_protobuf_mcap_decodes_from_its_own_descriptors(trial, tmp_path):
    path = _write_protobuf_mcap(trial, tmp_path / "p.mcap")
    a = estimate_from_log(path, loads_map(PROTO_MAP))
    b = estimate_from_log(write_bag(trial, tmp_path / "bag"), loads_map(SWAY_MAP))
    assert np.allclose(a.result.theta, b.result.theta, rtol=1e-12, atol=0)
    stamps = {s.name: s.stamp_from for s in a.series.inputs + a.series.outputs}
    assert stamps == {"delta_r": "log", "v": "header", "vdot": "header"}
