"""What decoding a message costs: the contract's msgspec path against the implementation
it replaced, measured in the same process.

Per message (a sway measurement: 2 outputs, 1 input; a 6-DOF one: 9 outputs, 5 inputs;
a command), printed in µs per message, best of ``--repeat`` runs of ``--number`` calls:

- ``old``: the dataclass contract's decoder, copied below (``loads_json`` with its number
  and depth hooks, the hand-written validator :func:`contract.validate`, the dataclass
  built field by field);
- ``reference``: ``contract._decode_reference``, the same steps into the new structs (the
  path a payload takes that msgspec refuses or that is beyond its range);
- ``new``: ``contract.decode`` (msgspec's typed decoder: parse and check in one pass);
- ``json.loads`` alone, for scale;
- the ratio old / new, and encode old (``asdict`` + validate + ``json.dumps``) against new.

The absolute times depend on what else the machine runs; the ratios much less.

Run: ``python bench/bench_contract.py [--number 20000] [--repeat 7] [--json out.json]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import timeit
from dataclasses import dataclass, field

import msgspec

from auv_excite.core.documents import loads_json
from auv_excite.middleware import contract as c

STAMP = 1765970000123456789  # a wall-clock stamp of 2025 [ns]


# --------------------------------------------------------------------------------------
# The decoder the msgspec structs replaced (auv_excite/middleware/contract.py before them),
# for the measurement and the command


@dataclass(frozen=True)
class OldMeasurement:
    seq: int
    stamp_ns: int
    trial_id: str
    k: int
    t: float
    dt: float
    y: dict
    u_applied: dict
    clipped: list = field(default_factory=list)
    cmd_seq: int = -1
    cmd_stamp_ns: int = 0
    cmd_recv_ns: int = 0


@dataclass(frozen=True)
class OldCommand:
    seq: int
    stamp_ns: int
    trial_id: str
    t: float
    u: dict
    neutral: bool = False


def _floats(d):
    return {str(k): float(v) for k, v in d.items()}


def old_decode_meas(payload: bytes) -> OldMeasurement:
    d = loads_json(payload, what="meas", max_bytes=c.MAX_PAYLOAD_BYTES, max_depth=8)
    c.validate(d, c.Measurement.schema, "meas")
    return OldMeasurement(
        int(d["seq"]), int(d["stamp_ns"]), d["trial_id"], int(d["k"]), float(d["t"]),
        float(d["dt"]), _floats(d["y"]), _floats(d["u_applied"]), list(d.get("clipped", [])),
        int(d.get("cmd_seq", -1)), int(d.get("cmd_stamp_ns", 0)), int(d.get("cmd_recv_ns", 0)),
    )  # fmt: skip


def old_decode_cmd(payload: bytes) -> OldCommand:
    d = loads_json(payload, what="cmd", max_bytes=c.MAX_PAYLOAD_BYTES, max_depth=8)
    c.validate(d, c.Command.schema, "cmd")
    return OldCommand(int(d["seq"]), int(d["stamp_ns"]), d["trial_id"], float(d["t"]),
                      _floats(d["u"]), bool(d.get("neutral", False)))  # fmt: skip


def old_encode(msg, schema: dict) -> bytes:
    d = dataclasses.asdict(msg)
    c.validate(d, schema)
    return json.dumps(d, separators=(",", ":"), allow_nan=False).encode()


# --------------------------------------------------------------------------------------


def messages() -> dict[str, tuple[str, object, object]]:
    """name -> (kind, new message, old dataclass of the same fields)."""
    sway = c.Measurement(
        1234, STAMP, "trial-20261217-1", 1234, 61.7, 0.05,
        {"v": 0.01234567891234, "vdot": -0.00123456789123}, {"delta_r": 0.1745329251994},
        [], 1233, STAMP - 23_456_789, STAMP - 22_956_789,
    )  # fmt: skip
    names_y = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
    names_u = ("delta_rT", "delta_rB", "delta_sS", "delta_sP", "X_prop")
    six = c.Measurement(
        1234, STAMP, "trial-20261217-1", 1234, 61.7, 0.05,
        {n: 0.1 * (i + 1) / 3 for i, n in enumerate(names_y)},
        {n: -0.05 * (i + 1) / 7 for i, n in enumerate(names_u)},
        ["delta_rT"], 1233, STAMP - 23_456_789, STAMP - 22_956_789,
    )  # fmt: skip
    cmd = c.Command(1234, STAMP, "trial-20261217-1", 61.7, {"delta_r": 0.1745329251994})
    old = lambda m, cls: cls(**msgspec.structs.asdict(m))  # noqa: E731
    return {
        "sway meas": ("meas", sway, old(sway, OldMeasurement)),
        "6-DOF meas": ("meas", six, old(six, OldMeasurement)),
        "cmd": ("cmd", cmd, old(cmd, OldCommand)),
    }


def best_us(fn, number: int, repeat: int) -> float:
    """Best time of one call [µs] over ``repeat`` runs of ``number`` calls."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=20000, help="calls per run")
    ap.add_argument("--repeat", type=int, default=7, help="runs; the best is printed")
    ap.add_argument("--json", help="also write the figures to this file")
    a = ap.parse_args()
    old_decoders = {"meas": old_decode_meas, "cmd": old_decode_cmd}
    print(f"Python {platform.python_version()}, msgspec {msgspec.__version__}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}", flush=True)  # fmt: skip
    print(f"{'message':<12}{'bytes':>6}{'old':>9}{'reference':>11}{'new':>8}{'json.loads':>12}"
          f"{'old/new':>9}   encode: {'old':>6}{'new':>8}{'old/new':>9}"
          "   [µs/message]")  # fmt: skip
    out = {}
    for name, (kind, msg, old_msg) in messages().items():
        payload = c.encode(msg)
        old_decode = old_decoders[kind]
        # the same payload, the same fields, the same bytes back
        assert dataclasses.asdict(old_decode(payload)) == msgspec.structs.asdict(msg)
        assert c.decode(kind, payload) == msg == c._decode_reference(kind, payload)
        assert old_encode(old_msg, msg.schema) == payload
        calls = {
            "old_us": lambda: old_decode(payload),  # noqa: B023 (timed within the iteration)
            "reference_us": lambda: c._decode_reference(kind, payload),  # noqa: B023
            "new_us": lambda: c.decode(kind, payload),  # noqa: B023
            "json_loads_us": lambda: json.loads(payload),  # noqa: B023
            "encode_old_us": lambda: old_encode(old_msg, msg.schema),  # noqa: B023
            "encode_new_us": lambda: c.encode(msg),  # noqa: B023
        }
        row = {"bytes": len(payload)}
        row.update({k: best_us(f, a.number, a.repeat) for k, f in calls.items()})
        row["decode_ratio"] = row["old_us"] / row["new_us"]
        row["encode_ratio"] = row["encode_old_us"] / row["encode_new_us"]
        out[name] = row
        print(f"{name:<12}{row['bytes']:>6}{row['old_us']:>9.2f}{row['reference_us']:>11.2f}"
              f"{row['new_us']:>8.2f}{row['json_loads_us']:>12.2f}{row['decode_ratio']:>8.1f}x"
              f"   encode: {row['encode_old_us']:>6.2f}{row['encode_new_us']:>8.2f}"
              f"{row['encode_ratio']:>8.1f}x", flush=True)  # fmt: skip
    sway, six = out["sway meas"]["new_us"], out["6-DOF meas"]["new_us"]
    print(f"target: decode + validate of a measurement <= 5 µs: "
          f"{'met' if max(sway, six) <= 5 else 'NOT met'} (sway {sway:.2f} µs, "
          f"6-DOF {six:.2f} µs)")  # fmt: skip
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
