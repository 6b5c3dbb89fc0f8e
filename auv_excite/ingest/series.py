"""Per-channel time series from a log and a map: stamps, values in SI, the window.

Each model channel a map names becomes a :class:`Series`: integer-nanosecond stamps
(``header.stamp`` when the message has one and the map does not say otherwise, else the log
time) and values in the model's SI units, in the model's frames. Nothing is resampled or
filled in: a dropped message is a missing sample, a jittered stamp stays where it is.

Refusals (:class:`SeriesError`, each naming the topic and field and what was found): a
topic missing from the log, a field path that does not exist, a value that is no number, a
message that does not decode (:class:`~auv_excite.ingest.reader.LogReadError`), an empty
window, stamps going backwards. The log is opened read-only.
"""

from __future__ import annotations

from array import array
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auv_excite.core.documents import excerpt, is_number
from auv_excite.core.errors import AuvExciteError
from auv_excite.identification.multirate import MultiRateData
from auv_excite.ingest.frames import (
    body_vector_to_frd,
    euler_from_quaternion,
    quaternion_to_ned_frd,
)
from auv_excite.ingest.mapping import ChannelSource, LogMap
from auv_excite.ingest.reader import get_field, header_stamp_ns, open_log

__all__ = [
    "FIELD_WIDTH",
    "LogSeries",
    "Series",
    "SeriesError",
    "WRAPPED",
    "field_values",
    "read_series",
    "si_values",
]

_NS = 1_000_000_000
WRAPPED = ("phi", "psi")  # Euler angles given in (−π, π]; θ stays in [−π/2, π/2]


class SeriesError(AuvExciteError):
    """A log whose mapped channels cannot be used (missing, empty, going backwards)."""


@dataclass(frozen=True)
class Series:
    """One model channel read from a log.

    Attributes
    ----------
    source : ChannelSource
        Where it came from.
    stamps_ns : ndarray of int64 [n]
        Sample times [ns] (``stamp_from`` says which clock).
    values : ndarray [n]
        Values [SI, the model's frame].
    stamp_from : {"header", "log"}
    """

    source: ChannelSource
    stamps_ns: np.ndarray
    values: np.ndarray
    stamp_from: str

    @property
    def name(self) -> str:
        return self.source.channel

    def describe(self) -> str:
        s = self.source
        return f"{s.channel} ({s.topic} {s.field})"


@dataclass(frozen=True)
class LogSeries:
    """Every mapped channel of a log, cut to the window.

    Attributes
    ----------
    path : Path
    log_map : LogMap
    inputs, outputs : tuple of Series
        In the map's channel order. Inputs keep the last sample before the window start
        (the value held at the start).
    t0_ns : int
        Time zero of the window [ns]: its start.
    t_end_ns : int
        End of the window [ns].
    messages : dict of str to int
        Messages read per topic.
    """

    path: Path
    log_map: LogMap
    inputs: tuple[Series, ...]
    outputs: tuple[Series, ...]
    t0_ns: int
    t_end_ns: int
    messages: dict

    def to_data(self) -> MultiRateData:
        """The estimator's data: times [s] from ``t0_ns``, the simulation starting at the
        window start (or at the latest first input stamp, if later)."""

        def sec(s: Series) -> np.ndarray:
            return (s.stamps_ns - self.t0_ns).astype(float) * 1e-9

        return MultiRateData(
            input_names=tuple(s.name for s in self.inputs),
            input_times=tuple(sec(s) for s in self.inputs),
            input_values=tuple(s.values for s in self.inputs),
            output_names=tuple(s.name for s in self.outputs),
            output_times=tuple(sec(s) for s in self.outputs),
            output_values=tuple(s.values for s in self.outputs),
            t_start=0.0,
        )

    def summary(self) -> list[dict]:
        """Per channel: name, topic, field, samples, mean rate [Hz], stamp clock."""
        rows = []
        for s in self.inputs + self.outputs:
            n = s.stamps_ns.size
            span = (s.stamps_ns[-1] - s.stamps_ns[0]) * 1e-9 if n > 1 else 0.0
            rows.append(
                {
                    "channel": s.name,
                    "role": s.source.role,
                    "topic": s.source.topic,
                    "field": s.source.field,
                    "samples": int(n),
                    "rate_hz": (n - 1) / span if span > 0 else None,
                    "stamp": s.stamp_from,
                }
            )
        return rows


def _number(value, src: ChannelSource, msgtype: str) -> float:
    if isinstance(value, (np.floating, np.integer)):
        value = value.item()
    if not is_number(value):
        raise SeriesError(
            f"topic {src.topic!r} ({msgtype}): field {src.field!r} is {excerpt(value)}, "
            "not a number; name a numeric field (list items as name[0])"
        )
    return float(value)


def _components(value, src: ChannelSource, msgtype: str, names: str) -> list[float]:
    out = []
    for c in names:
        v = get_field(value, (c,), topic=src.topic, field=f"{src.field}.{c}", msgtype=msgtype)
        out.append(_number(v, src, msgtype))
    return out


#: Numbers a channel reads from its field: a scalar, a vector's x, y, z, a quaternion's
#: x, y, z, w.
FIELD_WIDTH = {"scalar": 1, "vector": 3, "quaternion": 4}


def field_values(data, src: ChannelSource, msgtype: str = "") -> list[float]:
    """The raw numbers of ``src``'s field in one decoded message (:data:`FIELD_WIDTH`
    of them), as the log import reads them; :class:`LogReadError` or :class:`SeriesError`
    naming the topic and field when they are not there or not numbers."""
    value = get_field(data, src.path, topic=src.topic, field=src.field, msgtype=msgtype)
    if src.kind == "scalar":
        return [_number(value, src, msgtype)]
    return _components(value, src, msgtype, "xyzw"[: FIELD_WIDTH[src.kind]])


def si_values(src: ChannelSource, raw) -> np.ndarray:
    """A channel's values in the model's SI units and frames from its raw field numbers
    ``raw`` [n · width] (:func:`field_values` of n messages, concatenated): unit, scale and
    frame sign, FLU → FRD for a vector, q_ENU←FLU → ZYX Euler angles in NED/FRD for an
    orientation (not unwrapped), less a known bias. The log import and the ROS 2 bridge
    both convert with this."""
    buf = np.asarray(raw, dtype=float)
    if src.kind == "scalar":
        values = buf * src.factor
    elif src.kind == "vector":
        values = body_vector_to_frd(buf.reshape(-1, 3), src.frame)[:, src.component]
        values = values * src.factor
    else:
        q = quaternion_to_ned_frd(buf.reshape(-1, 4), src.frame)
        values = euler_from_quaternion(q)[:, src.component]
    if src.bias:
        values = values - src.bias  # a known sensor bias [SI, model frame]
    return values


def read_series(path, log_map: LogMap) -> LogSeries:
    """Read the channels ``log_map`` names from the log at ``path``, cut to its window.

    Parameters
    ----------
    path : str or Path
        A rosbag2 folder, or a ``.mcap`` or ``.db3`` file.
    log_map : LogMap

    Raises
    ------
    SeriesError, LogReadError
        See the module docstring.
    """
    path = Path(path)
    by_topic: dict[str, list[ChannelSource]] = defaultdict(list)
    for s in log_map.sources:
        by_topic[s.topic].append(s)
    # one raw buffer per (topic, field, kind): a vector is read once for its three outputs
    width = {"scalar": 1, "vector": 3, "quaternion": 4}
    raw: dict[tuple, array] = {}
    stamps: dict[str, array] = {t: array("q") for t in by_topic}
    stamp_from: dict[str, str] = {}
    counts: dict[str, int] = defaultdict(int)
    with open_log(path) as log:
        missing = [t for t in by_topic if t not in log.topics]
        if missing:
            raise SeriesError(
                f"{path}: topic(s) {missing} not in the log; it has "
                f"{excerpt(sorted(log.topics), 600)}"
            )
        keys = {
            t: list(dict.fromkeys((s.field, s.kind) for s in srcs)) for t, srcs in by_topic.items()
        }
        for key_t, ks in keys.items():
            for k in ks:
                raw[(key_t, *k)] = array("d")
        first = {t: next(iter(by_topic[t])) for t in by_topic}
        source_of = {
            (t, s.field, s.kind): s for t, srcs in by_topic.items() for s in reversed(srcs)
        }
        for msg in log.messages(by_topic):
            topic = msg.topic
            msgtype = log.topics[topic].msgtype
            counts[topic] += 1
            if topic not in stamp_from:
                rule = first[topic].stamp
                has = header_stamp_ns(msg.data) is not None
                if rule == "header" and not has:
                    raise SeriesError(
                        f"topic {topic!r} ({msgtype}): stamp = 'header' but the message has no "
                        "header.stamp; use stamp = 'log' or 'auto'"
                    )
                stamp_from[topic] = "header" if rule != "log" and has else "log"
            if stamp_from[topic] == "header":
                t_ns = header_stamp_ns(msg.data)
                if t_ns is None:
                    raise SeriesError(
                        f"topic {topic!r}: message {counts[topic] - 1} has no header.stamp"
                    )
            else:
                t_ns = msg.log_time_ns
            stamps[topic].append(t_ns)
            for field, kind in keys[topic]:
                src = source_of[(topic, field, kind)]
                value = get_field(msg.data, src.path, topic=topic, field=field, msgtype=msgtype)
                buf = raw[(topic, field, kind)]
                if kind == "scalar":
                    buf.append(_number(value, src, msgtype))
                else:
                    buf.extend(_components(value, src, msgtype, "xyzw"[: width[kind]]))
    empty = [t for t in by_topic if counts[t] == 0]
    if empty:
        raise SeriesError(f"{path}: topic(s) {empty} are in the log but have no messages")
    series: dict[str, Series] = {}
    for topic, srcs in by_topic.items():
        t_ns = np.frombuffer(stamps[topic], dtype=np.int64).copy()
        back = np.flatnonzero(np.diff(t_ns) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise SeriesError(
                f"topic {topic!r}: stamps go backwards ({stamp_from[topic]} stamps): message {i} "
                f"at {t_ns[i]} ns follows {t_ns[i - 1]} ns ({back.size} time(s) in all); "
                "the log is not in time order on this topic"
            )
        for src in srcs:
            values = si_values(src, np.frombuffer(raw[(topic, src.field, src.kind)], dtype=float))
            if src.kind == "quaternion" and src.channel in WRAPPED:
                values = np.unwrap(values)
            if not np.all(np.isfinite(values)):
                i = int(np.flatnonzero(~np.isfinite(values))[0])
                raise SeriesError(
                    f"topic {topic!r}: field {src.field!r} is not finite at message {i} "
                    f"({values[i]}); every sample must be a finite number"
                )
            series[src.channel] = Series(src, t_ns, values, stamp_from[topic])
    return _cut(path, log_map, series, dict(counts))


def _cut(path, log_map: LogMap, series: dict[str, Series], counts) -> LogSeries:
    t_ref = min(int(s.stamps_ns[0]) for s in series.values())
    start, end = log_map.window
    start_ns = t_ref + (0 if start is None else int(round(start * _NS)))
    end_ns = max(int(s.stamps_ns[-1]) for s in series.values()) if end is None else None
    if end is not None:
        end_ns = t_ref + int(round(end * _NS))
    where = f"window [{start or 0.0:g}, {'end' if end is None else f'{end:g}'}] s"
    inputs, outputs = [], []
    for src in log_map.inputs:
        s = series[src.channel]
        keep = (s.stamps_ns >= start_ns) & (s.stamps_ns <= end_ns)
        before = np.flatnonzero(s.stamps_ns < start_ns)
        if before.size:
            keep[before[-1]] = True  # the value held at the window start
        if not np.any(keep) or s.stamps_ns[keep][0] > end_ns:
            raise SeriesError(_empty(s, where, t_ref))
        inputs.append(Series(src, s.stamps_ns[keep], s.values[keep], s.stamp_from))
    for src in log_map.outputs:
        s = series[src.channel]
        keep = (s.stamps_ns >= start_ns) & (s.stamps_ns <= end_ns)
        if not np.any(keep):
            raise SeriesError(_empty(s, where, t_ref))
        outputs.append(Series(src, s.stamps_ns[keep], s.values[keep], s.stamp_from))
    return LogSeries(Path(path), log_map, tuple(inputs), tuple(outputs), start_ns, end_ns, counts)


def _empty(s: Series, where: str, t_ref: int) -> str:
    a = (s.stamps_ns[0] - t_ref) * 1e-9
    b = (s.stamps_ns[-1] - t_ref) * 1e-9
    return (
        f"topic {s.source.topic!r} field {s.source.field!r} ({s.source.channel}): no samples in "
        f"the {where} (from the first mapped sample); its {s.stamps_ns.size} samples span "
        f"[{a:.6g}, {b:.6g}] s"
    )
