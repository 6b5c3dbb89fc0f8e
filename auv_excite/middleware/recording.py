"""MCAP logs of a trial: the recorder the identifier writes with, and a reader that also
recovers a log whose recorder was killed.

The file is readable without this package: one channel per key, each with the key's JSON
Schema (schema encoding ``jsonschema``, message encoding ``json``); refused payloads are
kept raw on the ``errors`` channel. Message ``publish_time`` is the publisher's
``stamp_ns``, ``log_time`` the receive time, ``sequence`` the publisher's ``seq`` (all
integer nanoseconds / counts). Chunks are zstd-compressed and small, with CRCs, and the
recorder flushes a chunk at least every ``flush_period`` seconds, so that a killed recorder
loses at most that much; :func:`read_log` then recovers every complete chunk and says how
many bytes (and which time span) were lost.

A log is self-contained: the identifier attaches the profile it was told of
(``profile.json``) and the vehicle parameter file it identified with (``vehicle.toml``) as
MCAP attachments (:data:`PROFILE_ATTACHMENT`, :data:`VEHICLE_ATTACHMENT`), so a replay on
another machine needs neither file. Channels that are not the contract's (another tool's,
or Foxglove's) are read past and counted, never decoded as contract messages.

Beside the contract's channels a trial's log has Foxglove's well-known protobuf schemas,
which Foxglove and rerun's MCAP import (``rerun mcap convert``) render natively:
:data:`TF_TOPIC` (``foxglove.FrameTransform``: ``map`` (ENU, z up) → ``world_ned`` →
``base_frd`` (the vehicle, SNAME) → ``base_link`` (FLU, REP 103)), :data:`POSE_TOPIC`
(``foxglove.PoseInFrame`` of the vehicle in ``world_ned``) and :data:`EVENTS_TOPIC`
(``foxglove.Log``: trial events, estimates, refused payloads).
"""

from __future__ import annotations

import base64
import logging
import os
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware import contract
from auv_excite.middleware.contract import ContractError, ErrorReport, Keys

__all__ = [
    "RecordingError",
    "McapRecorder",
    "LogMessage",
    "LogContents",
    "read_log",
    "SequenceTracker",
    "PROFILE_ATTACHMENT",
    "VEHICLE_ATTACHMENT",
    "TF_TOPIC",
    "POSE_TOPIC",
    "EVENTS_TOPIC",
    "STATIC_FRAMES",
    "mirror_channels",
    "file_descriptor_set",
]

#: Topics of the Foxglove-native channels (not the contract's: nothing publishes them).
TF_TOPIC, POSE_TOPIC, EVENTS_TOPIC = "/tf", "/vehicle/pose", "/events"
#: Foxglove ``Log`` levels by name.
LOG_LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}
_H = 0.5**0.5
#: Fixed frames (parent, child, translation, quaternion x y z w): ENU → NED swaps x and y
#: and flips z; FRD → FLU is half a turn about x.
STATIC_FRAMES = (
    ("map", "world_ned", (0.0, 0.0, 0.0), (_H, _H, 0.0, 0.0)),
    ("base_frd", "base_link", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
)


_DESCRIPTOR_SETS: dict[str, bytes] = {}  # message type -> its FileDescriptorSet
_JSON_SCHEMAS: dict[str, tuple[str, bytes]] = {}  # kind -> (schema title, schema bytes)


def _json_schema(kind: str) -> tuple[str, bytes]:
    """The title and the JSON bytes of a contract kind's schema, serialised once."""
    if kind not in _JSON_SCHEMAS:
        _JSON_SCHEMAS[kind] = (contract.schema_of(kind)["title"], contract.schema_json(kind))
    return _JSON_SCHEMAS[kind]


def _proto_schema(message_class) -> tuple[str, bytes]:
    """The full name and the ``FileDescriptorSet`` of a protobuf type, built once."""
    name = message_class.DESCRIPTOR.full_name
    if name not in _DESCRIPTOR_SETS:
        _DESCRIPTOR_SETS[name] = file_descriptor_set(message_class)
    return name, _DESCRIPTOR_SETS[name]


def mirror_channels(keys: Keys) -> list[tuple[str, str, str, str, bytes]]:
    """Every channel a recorder for ``keys`` gives its ``mirror``, as ``(topic,
    message_encoding, schema_name, schema_encoding, schema_data)``: the contract's JSON
    channels and the Foxglove-native :data:`TF_TOPIC`, :data:`POSE_TOPIC` and
    :data:`EVENTS_TOPIC`. A live view declares them before it accepts clients."""
    out = []
    for kind in contract.KINDS:
        name, schema = _json_schema(kind)
        out.append((keys.key(kind), "json", name, "jsonschema", schema))
    for topic, cls in ((TF_TOPIC, FrameTransform), (POSE_TOPIC, PoseInFrame), (EVENTS_TOPIC, Log)):
        name, fds = _proto_schema(cls)
        out.append((topic, "protobuf", name, "protobuf", fds))
    return out


def file_descriptor_set(message_class) -> bytes:
    """The serialized ``FileDescriptorSet`` of a protobuf message type and every file it
    depends on (dependencies first): the schema data MCAP's ``protobuf`` encoding expects."""
    out, seen = FileDescriptorSet(), set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(out.file.add())

    add(message_class.DESCRIPTOR.file)
    return out.SerializeToString()


#: Attachment names of the profile and the vehicle parameter file in a trial's log.
PROFILE_ATTACHMENT = "profile.json"
VEHICLE_ATTACHMENT = "vehicle.toml"
_MEDIA_TYPES = {PROFILE_ATTACHMENT: "application/json", VEHICLE_ATTACHMENT: "application/toml"}

log = logging.getLogger(__name__)

_LIBRARY = "auv-excite recording (mcap-python)"
#: Refused payloads longer than this are kept truncated on the errors channel [bytes].
MAX_ERROR_PAYLOAD = 64 * 1024


class RecordingError(AuvExciteError):
    """An MCAP log could not be written or read."""


class SequenceTracker:
    """Counts gaps, repeats and resets in per-publisher sequence numbers.

    One stream per ``(key, publisher)``; a gap of ``n`` missing numbers adds ``n`` to
    ``gaps[stream]``; a number lower than the last adds one to ``backwards[stream]``. A
    stream first seen after 0 (the subscriber joined late) is reported in ``first`` and
    counted in ``gaps`` only if ``count_join`` is set.
    """

    def __init__(self, count_join: bool = False):
        self.count_join = count_join
        self.first: dict[Any, int] = {}
        self.last: dict[Any, int] = {}
        self.gaps: dict[Any, int] = defaultdict(int)
        self.backwards: dict[Any, int] = defaultdict(int)
        self.count: dict[Any, int] = defaultdict(int)

    def update(self, stream: Any, seq: int) -> int:
        """Record ``seq`` on ``stream``; returns how many numbers were skipped before it."""
        self.count[stream] += 1
        last = self.last.get(stream)
        self.last[stream] = seq
        if last is None:
            self.first[stream] = seq
            missing = seq if self.count_join else 0  # a stream starts at 0
        elif seq > last:
            missing = seq - last - 1
        else:
            self.backwards[stream] += 1
            missing = 0
        if missing:
            self.gaps[stream] += missing
        return missing

    def summary(self) -> dict[str, dict[str, int]]:
        """``{stream: {"received", "missing", "backwards"}}`` with streams as strings."""
        return {
            str(s): {
                "received": self.count[s],
                "first": self.first.get(s, 0),
                "missing": self.gaps.get(s, 0),
                "backwards": self.backwards.get(s, 0),
            }
            for s in self.count
        }


def free_log_stem(folder, stem: str) -> str:
    """``stem``, or ``stem-2``, ``stem-3``, … : the first whose ``.mcap`` is not yet in
    ``folder`` (a restarted identifier, or two trials started in one second, get a new log
    instead of being refused or overwriting the old one)."""
    folder = Path(folder)
    name, n = stem, 1
    while (folder / f"{name}.mcap").exists():
        n += 1
        name = f"{stem}-{n}"
    return name


class McapRecorder:
    """Writes one trial's messages to an MCAP file as they arrive.

    Parameters
    ----------
    path : str or Path
        Output file (its folder is created); refused if it exists.
    keys : Keys
        The vehicle's key expressions; a key of kind ``k`` gets ``k``'s schema.
    chunk_size : int
        Uncompressed chunk size after which a chunk is written [bytes].
    flush_period : float
        Longest time a message waits in memory before its chunk is written [s].
    clock : callable
        Wall clock in [ns] used for flush timing (tests may pass their own).
    mirror : object, optional
        Also given every message written, as ``mirror.message(topic, message_encoding,
        schema_name, schema_encoding, schema_data, data, log_time_ns)`` (a
        :class:`~auv_excite.middleware.live.LiveView`); a mirror that fails is dropped with
        one log line, the log goes on.

    Use it as a context manager, or call :meth:`close` (also from a signal handler's
    stop path); closing twice is harmless.
    """

    def __init__(
        self,
        path: str | Path,
        keys: Keys,
        *,
        chunk_size: int = 32 * 1024,
        flush_period: float = 0.5,
        clock=time.monotonic_ns,
        mirror=None,
    ):

        if chunk_size < 1024:
            raise RecordingError(f"chunk_size must be >= 1024 bytes, got {chunk_size}")
        if not flush_period > 0:
            raise RecordingError(f"flush_period must be > 0 s, got {flush_period}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.keys = keys
        try:  # "x": a recorder never overwrites a log (a trial id used twice, say)
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        except FileExistsError:
            raise RecordingError(
                f"log {str(self.path)!r} exists; a recorder never overwrites a trial's log: "
                "give another trial id (or output folder), or move the old log away"
            ) from None
        except IsADirectoryError:
            raise RecordingError(f"log {str(self.path)!r} is a directory") from None
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._writer.start(profile="", library=_LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._flush_ns = int(flush_period * 1e9)
        self._clock = clock
        self._last_flush = clock()
        self._closed = False
        self.counts: dict[str, int] = defaultdict(int)
        self._error_seq = 0
        self._proto_channels: dict[str, int] = {}
        self.mirror = mirror
        #: messages per Foxglove-native topic (``counts`` is the contract's)
        self.native_counts: dict[str, int] = defaultdict(int)

    # -- channels

    def _channel(self, topic: str, kind: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(kind)
            if sid is None:
                name, data = _json_schema(kind)
                sid = self._writer.register_schema(
                    name=name,
                    encoding="jsonschema",
                    data=data,
                )
                self._schemas[kind] = sid
            cid = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid, metadata={"kind": kind}
            )
            self._channels[topic] = cid
        return cid

    # -- writing

    def write(
        self, key: str, payload: bytes, *, log_time_ns: int, publish_time_ns: int, seq: int
    ) -> None:
        """Record a payload that has passed :func:`contract.decode` for its key's kind.

        Parameters
        ----------
        key : str
            The key it arrived on (the channel's topic).
        payload : bytes
            The payload, unchanged.
        log_time_ns : int
            Receive time [ns since epoch].
        publish_time_ns : int
            The message's ``stamp_ns`` [ns since epoch].
        seq : int
            The message's ``seq``.
        """
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")
        kind = self.keys.kind_of(key)
        if kind is None:
            raise RecordingError(f"key {key!r} is not a key of {self.keys.prefix}")
        cid = self._channel(key, kind)
        self._writer.add_message(
            channel_id=cid,
            log_time=int(log_time_ns),
            data=bytes(payload),
            publish_time=int(publish_time_ns),
            sequence=int(seq) & 0xFFFFFFFF,
        )
        self.counts[key] += 1
        self._mirror_json(key, kind, payload, log_time_ns)
        self.maybe_flush()

    def _mirror_json(self, topic: str, kind: str, data: bytes, log_time_ns: int) -> None:
        if self.mirror is not None:
            name, schema = _json_schema(kind)
            self._mirror(topic, "json", name, "jsonschema", schema, data, log_time_ns)

    def _mirror(self, *args) -> None:
        try:
            self.mirror.message(*args)
        except Exception:  # the live view is a convenience: the log must go on
            log.exception("recording: the mirror failed and is dropped")
            self.mirror = None

    def write_refused(
        self,
        key: str,
        payload: bytes,
        *,
        reason: str,
        detail: str,
        node: str,
        log_time_ns: int,
    ) -> ErrorReport:
        """Keep a refused payload raw (base64) on the ``errors`` channel.

        Parameters
        ----------
        key : str
            Key it arrived on.
        payload : bytes
            The refused payload; kept up to 64 KiB.
        reason, detail : str
            Which check failed and how (:class:`ContractError` ``kind`` and message).
        node : str
            Node that refused it.
        log_time_ns : int
            Receive time [ns since epoch].

        Returns
        -------
        ErrorReport
            The record written.
        """
        report = ErrorReport(
            seq=self._error_seq,
            stamp_ns=int(log_time_ns),
            node=node,
            key=str(key)[:1024],
            reason=reason[:32],
            detail=detail[:4096],
            payload_b64=base64.b64encode(bytes(payload[:MAX_ERROR_PAYLOAD])).decode(),
            payload_len=len(payload),
        )
        self._error_seq += 1
        self.write_report(report, log_time_ns=log_time_ns)
        return report

    def write_report(self, report: ErrorReport, *, log_time_ns: int) -> None:
        """Record an :class:`ErrorReport` on the ``errors`` channel of this recorder."""
        topic = self.keys.errors
        cid = self._channel(topic, "errors")
        data = contract.encode(report)
        self._writer.add_message(
            channel_id=cid,
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(report.stamp_ns),
            sequence=report.seq & 0xFFFFFFFF,
        )
        self.counts[topic] += 1
        self._mirror_json(topic, "errors", data, log_time_ns)
        self.maybe_flush()

    def _proto_channel(self, topic: str, message_class) -> int:
        cid = self._proto_channels.get(topic)
        if cid is None:
            name, fds = _proto_schema(message_class)
            sid = self._writer.register_schema(name=name, encoding="protobuf", data=fds)
            cid = self._writer.register_channel(topic=topic, message_encoding="protobuf",
                                                schema_id=sid)  # fmt: skip
            self._proto_channels[topic] = cid
        return cid

    def _write_proto(self, topic: str, message, log_time_ns: int, stamp_ns: int) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")
        data = message.SerializeToString()
        self._writer.add_message(
            channel_id=self._proto_channel(topic, type(message)),
            log_time=int(log_time_ns),
            data=data,
            publish_time=int(stamp_ns),
            sequence=self.native_counts[topic] & 0xFFFFFFFF,
        )
        self.native_counts[topic] += 1
        if self.mirror is not None:
            name, fds = _proto_schema(type(message))
            self._mirror(topic, "protobuf", name, "protobuf", fds, data, log_time_ns)
        self.maybe_flush()

    def write_static_frames(self, *, log_time_ns: int) -> None:
        """Write the fixed transforms of :data:`STATIC_FRAMES` on :data:`TF_TOPIC`."""
        for parent, child, xyz, q in STATIC_FRAMES:
            self._write_transform(parent, child, xyz, q, log_time_ns, log_time_ns)

    def _write_transform(self, parent, child, xyz, q, log_time_ns, stamp_ns) -> None:
        m = FrameTransform(parent_frame_id=parent, child_frame_id=child)
        m.timestamp.FromNanoseconds(int(stamp_ns))
        m.translation.x, m.translation.y, m.translation.z = (float(v) for v in xyz)
        m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w = (float(v) for v in q)
        self._write_proto(TF_TOPIC, m, log_time_ns, stamp_ns)

    def write_pose(self, position, quaternion, *, log_time_ns: int, stamp_ns: int) -> None:
        """Write the vehicle's pose: ``world_ned`` → ``base_frd`` on :data:`TF_TOPIC` and
        the same pose as a ``foxglove.PoseInFrame`` on :data:`POSE_TOPIC`.

        Parameters
        ----------
        position : sequence of 3 float
            NED position [m].
        quaternion : sequence of 4 float
            Attitude, body FRD to NED, as (x, y, z, w).
        log_time_ns, stamp_ns : int
            Receive time and the sample's own time [ns since epoch].
        """
        self._write_transform("world_ned", "base_frd", position, quaternion, log_time_ns,
                              stamp_ns)  # fmt: skip
        m = PoseInFrame(frame_id="world_ned")
        m.timestamp.FromNanoseconds(int(stamp_ns))
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in position)
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quaternion)
        self._write_proto(POSE_TOPIC, m, log_time_ns, stamp_ns)

    def write_event(self, message: str, *, level: str = "info", name: str, log_time_ns: int,
                    stamp_ns: int | None = None) -> None:  # fmt: skip
        """Write a ``foxglove.Log`` on :data:`EVENTS_TOPIC`.

        Parameters
        ----------
        message : str
            The event, for people.
        level : {"debug", "info", "warning", "error"}
        name : str
            Who reports it (a node).
        log_time_ns, stamp_ns : int
            Receive time and the event's own time (default the receive time) [ns].
        """
        if level not in LOG_LEVELS:
            raise RecordingError(f"event level {level!r} is not one of {sorted(LOG_LEVELS)}")
        stamp = log_time_ns if stamp_ns is None else stamp_ns
        m = Log(level=LOG_LEVELS[level], message=str(message)[:4096], name=str(name)[:64])
        m.timestamp.FromNanoseconds(int(stamp))
        self._write_proto(EVENTS_TOPIC, m, log_time_ns, stamp)

    def add_attachment(self, name: str, data: bytes, *, log_time_ns: int) -> None:
        """Attach a file to the log (:data:`PROFILE_ATTACHMENT`, :data:`VEHICLE_ATTACHMENT`
        or any other name), whole, with its media type.

        Parameters
        ----------
        name : str
            Attachment name.
        data : bytes
            The file's bytes.
        log_time_ns : int
            When it was attached [ns since epoch].
        """
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")
        self._writer.add_attachment(
            create_time=int(log_time_ns),
            log_time=int(log_time_ns),
            name=str(name),
            media_type=_MEDIA_TYPES.get(name, "application/octet-stream"),
            data=bytes(data),
        )
        self.flush()

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Write an MCAP metadata record; values are converted to strings."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self.flush()

    def maybe_flush(self) -> None:
        """Write the open chunk if it has waited longer than ``flush_period``."""
        now = self._clock()
        if now - self._last_flush >= self._flush_ns:
            self.flush()

    def flush(self) -> None:
        """Write the open chunk and flush the file to the OS."""
        if self._closed:
            return
        self._writer.flush()
        self._last_flush = self._clock()

    def close(self) -> None:
        """Finish the file (summary, indexes, footer) and close it."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class LogMessage:
    """One message read back from a log.

    Attributes
    ----------
    topic : str
        Channel topic (the key).
    kind : str
        Message kind (from the channel metadata or the key).
    log_time_ns, publish_time_ns : int
        Receive and publication times [ns since epoch].
    data : bytes
        The raw payload.
    """

    topic: str
    kind: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    def decode(self) -> Any:
        """The contract message (raises :class:`ContractError` if it does not validate)."""
        return contract.decode(self.kind, self.data)


@dataclass
class LogContents:
    """What a log holds, and how complete it is.

    Attributes
    ----------
    path : Path
        The file.
    finished : bool
        True if the file ends with a footer (the recorder finished it).
    messages : list of LogMessage
        Every recovered message in file order (receive order).
    metadata : dict
        MCAP metadata records by name.
    schemas : dict
        Schema encoding per topic (every channel must have ``jsonschema``).
    attachments : dict
        Attachment bytes by name (the last one of a name wins).
    other_channels : dict
        Messages per topic of channels that are not the contract's (read past).
    size_bytes, recovered_bytes : int
        File size, and the bytes up to the end of the last complete record.
    problem : str
        What stopped reading early ('' for a finished file).
    """

    path: Path
    finished: bool
    messages: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    schemas: dict = field(default_factory=dict)
    attachments: dict = field(default_factory=dict)
    other_channels: dict = field(default_factory=dict)
    size_bytes: int = 0
    recovered_bytes: int = 0
    problem: str = ""

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last complete record (a chunk cut short by a kill) [bytes]."""
        return self.size_bytes - self.recovered_bytes

    def counts(self) -> dict[str, int]:
        """Messages per topic."""
        out: dict[str, int] = defaultdict(int)
        for m in self.messages:
            out[m.topic] += 1
        return dict(out)

    def sequence_gaps(self) -> dict[str, dict[str, int]]:
        """Per-publisher sequence gaps per topic (errors: per refusing node)."""
        tracker = SequenceTracker()
        for m in self.messages:
            if m.kind == "errors":
                continue  # the recorder's own numbering; checked by count instead
            tracker.update(m.topic, m.sequence)
        return tracker.summary()

    def decoded(self, kind: str) -> list[Any]:
        """Every message of ``kind`` decoded, in file order."""
        return [m.decode() for m in self.messages if m.kind == kind]

    def decoded_messages(self, kinds=None) -> list[tuple[str, Any]]:
        """``(kind, message)`` in file order for the messages of ``kinds`` (default every kind
        but the error reports, which no reader of a log replays)."""
        keep = (lambda k: k != "errors") if kinds is None else (lambda k: k in kinds)
        return [(m.kind, m.decode()) for m in self.messages if keep(m.kind)]

    def report(self) -> str:
        """A one-paragraph account of completeness, for people."""
        if self.finished:
            return f"{self.path}: finished, {len(self.messages)} messages"
        t = [m.log_time_ns for m in self.messages]
        span = f", last message at {(t[-1] - t[0]) / 1e9:.3f} s after the first" if t else ""
        return (
            f"{self.path}: not finished (recorder stopped early); recovered "
            f"{len(self.messages)} messages in {self.recovered_bytes} of {self.size_bytes} "
            f"bytes, {self.lost_bytes} bytes lost at the end{span} ({self.problem})"
        )


_MCAP_MAGIC = b"\x89MCAP0\r\n"  # the MCAP specification's file magic


def read_log(path: str | Path, *, validate_crcs: bool = True) -> LogContents:
    """Read every recoverable message of an MCAP log, finished or not.

    A finished file is read whole with chunk and data-section CRCs checked. A file whose
    recorder was killed has no summary or footer: it is read sequentially (as the
    non-seeking reader does) up to the last complete record; the rest is reported as lost.

    Parameters
    ----------
    path : str or Path
        The log.
    validate_crcs : bool
        Check chunk CRCs (and the data-section CRC when the file is finished).

    Returns
    -------
    LogContents

    Examples
    --------
    >>> import pathlib, tempfile
    >>> from auv_excite.middleware.contract import Keys, Measurement, encode
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "t.mcap"
    >>> with McapRecorder(path, Keys()) as rec:
    ...     m = Measurement(0, 1, "t", 0, 0.0, 0.05, {"v": 0.0}, {"delta_r": 0.0})
    ...     rec.write(Keys().meas, encode(m), log_time_ns=1, publish_time_ns=1, seq=0)
    >>> log = read_log(path)
    >>> log.finished, log.counts()
    (True, {'auv/hydrolab300/meas': 1})
    """

    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"log {str(path)!r} does not exist")
    with open(path, "rb") as f:
        head = f.read(len(_MCAP_MAGIC))
    # A killed recorder may leave a file cut inside the magic; any other start is not MCAP.
    if not head:
        raise RecordingError(f"log {str(path)!r} is empty (its recorder wrote nothing)")
    if not _MCAP_MAGIC.startswith(head):
        raise RecordingError(
            f"log {str(path)!r} is not an MCAP file (it starts with {head[:8]!r}, an MCAP "
            f"file with {_MCAP_MAGIC!r})"
        )
    out = LogContents(path=path, finished=False, size_bytes=path.stat().st_size)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=validate_crcs)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                    sch = schemas.get(rec.schema_id)
                    out.schemas[rec.topic] = sch.encoding if sch is not None else ""
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise RecordingError(f"message on unknown channel {rec.channel_id}")
                    kind = _contract_kind(ch, schemas.get(ch.schema_id))
                    if kind is None:
                        out.other_channels[ch.topic] = out.other_channels.get(ch.topic, 0) + 1
                        out.recovered_bytes = f.tell()
                        continue
                    out.messages.append(
                        LogMessage(
                            ch.topic, kind, rec.log_time, rec.publish_time, rec.sequence, rec.data
                        )
                    )
                elif isinstance(rec, Metadata):
                    out.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    out.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    out.finished = True
                out.recovered_bytes = f.tell()
        except CRCValidationError as exc:
            if out.finished or validate_crcs:
                out.problem = f"CRC mismatch: {exc}"
        except Exception as exc:  # a record cut short: struct, zstd, EndOfFile ...
            out.problem = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    if out.finished:
        out.recovered_bytes = out.size_bytes
    elif not out.problem:
        out.problem = "no footer"
    return out


def _contract_kind(channel, schema) -> str | None:
    """The contract kind of a channel: its ``kind`` metadata, else (a log written before
    that metadata) the last part of a JSON channel's topic when it is a contract kind;
    ``None`` for any other channel."""
    kind = channel.metadata.get("kind")
    if kind in contract.KINDS:
        return kind
    last = channel.topic.rpartition("/")[2]
    is_json = channel.message_encoding == "json" and (schema is None or schema.encoding in
                                                      ("jsonschema", ""))  # fmt: skip
    return last if kind is None and is_json and last in contract.KINDS else None


def refused(exc: ContractError) -> tuple[str, str]:
    """``(reason, detail)`` of a :class:`ContractError` for :meth:`McapRecorder.write_refused`."""
    return exc.kind, str(exc)
