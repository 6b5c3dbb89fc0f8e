"""Streaming readers of other tools' logs: rosbag2 folders, ROS 2 and other MCAP files.

- A **rosbag2 folder** (``metadata.yaml`` and ``.mcap`` or ``.db3`` storage files) and a
  single ``.db3`` file are read with ``rosbags`` (the optional ``[ros]`` extra); CDR
  messages decode from the bag's own message definitions (``ros2msg`` or ``ros2idl``), so
  custom messages need no installed package. A connection without a definition (an old
  sqlite3 bag) decodes where its type is a standard ROS 2 message.
- A **single** ``.mcap`` file is read with ``mcap``: per channel, CDR with a ``ros2msg`` or
  ``ros2idl`` schema (through ``rosbags`` as above), JSON (``jsonschema`` or no schema,
  parsed by :func:`auv_excite.core.documents.loads_json`), or protobuf (a ``FileDescriptorSet``
  schema, decoded with the ``protobuf`` package where it is installed).

Messages are yielded one at a time in file order, only for the topics asked for, so memory
stays bounded whatever the size of the log. Times are integer nanoseconds.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.exceptions import McapError
from mcap.reader import make_reader

from auv_excite.core.documents import DocumentError, excerpt, loads_json
from auv_excite.core.errors import AuvExciteError

__all__ = ["LogReadError", "Message", "TopicInfo", "open_log", "get_field", "header_stamp_ns"]


class LogReadError(AuvExciteError):
    """A log that cannot be read, or a message that cannot be decoded."""


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a log: its message type and encoding."""

    topic: str
    msgtype: str
    encoding: str


@dataclass(frozen=True)
class Message:
    """One decoded message: ``data`` is an object with attributes (ROS, protobuf) or a
    dict (JSON); ``log_time_ns`` the recorder's receive time [ns]."""

    topic: str
    log_time_ns: int
    data: Any


def _missing_rosbags(what: str) -> LogReadError:
    return LogReadError(
        f"{what} needs the 'rosbags' package: pip install 'auv-excite[ros]' (or rosbags>=0.10)"
    )


def _typestore_for(definitions, what: str):
    """A rosbags typestore with the types of ``definitions``: (msgtype, format, text), format
    ``"msg"``, ``"idl"`` or ``""`` (none: the standard ROS 2 definitions)."""
    try:  # optional dependency (the [ros] extra): imported only for ROS logs
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    except ImportError:
        raise _missing_rosbags(what) from None
    store = get_typestore(Stores.EMPTY)
    standard = None
    types: dict = {}
    for msgtype, fmt, text in definitions:
        try:
            if fmt == "msg":
                types.update(get_types_from_msg(text, msgtype))
            elif fmt == "idl":
                sep = "=" * 80 + "\n"
                parts = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
                for part in parts:
                    idl = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
                    types.update(get_types_from_idl(idl))
            else:
                standard = standard or get_typestore(Stores.LATEST)
                if msgtype in standard.fielddefs:
                    types.update(standard.fielddefs)
        except Exception as exc:  # rosbags' parser errors have no common base
            raise LogReadError(
                f"{what}: the message definition of {msgtype!r} does not parse: {str(exc)[:200]}"
            ) from None
    store.register(types)
    return store


def _deserialize(store, raw, msgtype: str, topic: str):
    try:
        return store.deserialize_cdr(raw, msgtype)
    except Exception as exc:  # unknown type, truncated or foreign bytes
        raise LogReadError(
            f"topic {topic!r}: a message of type {msgtype!r} does not decode "
            f"({type(exc).__name__}: {str(exc)[:200]}); the log's definition of the type "
            "is missing or does not match its data"
        ) from None


class _RosbagsLog:
    """A rosbag2 folder or a .db3 file, through rosbags."""

    def __init__(self, path: Path):
        try:  # optional dependency (the [ros] extra): imported only for ROS logs
            from rosbags.interfaces import MessageDefinitionFormat
            from rosbags.rosbag2 import Reader
        except ImportError:
            raise _missing_rosbags(f"log {str(path)!r}") from None
        self.path = path
        try:
            self._reader = Reader(path)
            self._reader.open()
        except Exception as exc:  # ReaderError, YAML errors, sqlite errors
            raise LogReadError(f"log {str(path)!r} is not a readable rosbag2 bag: {exc}") from None
        fmt = {MessageDefinitionFormat.MSG: "msg", MessageDefinitionFormat.IDL: "idl"}
        conns = self._reader.connections
        self._store = _typestore_for(
            [(c.msgtype, fmt.get(c.msgdef.format, ""), c.msgdef.data) for c in conns],
            f"log {str(path)!r}",
        )
        self.topics = {
            c.topic: TopicInfo(c.topic, c.msgtype, getattr(c.ext, "serialization_format", "cdr"))
            for c in conns
        }
        self._connections = conns

    def messages(self, topics) -> Iterator[Message]:
        conns = [c for c in self._connections if c.topic in topics]
        try:
            for conn, t_ns, raw in self._reader.messages(connections=conns):
                data = _deserialize(self._store, raw, conn.msgtype, conn.topic)
                yield Message(conn.topic, int(t_ns), data)
        except AuvExciteError:
            raise
        except Exception as exc:  # rosbags' storage errors (a truncated file, a bad chunk)
            raise LogReadError(f"log {str(self.path)!r} cannot be read further: {exc}") from None

    def close(self):
        self._reader.close()


class _McapLog:
    """A single MCAP file: CDR (ROS 2), JSON or protobuf channels."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self._file = open(path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise LogReadError(f"log {str(path)!r} cannot be read: {exc}") from None
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
        except (McapError, ValueError, OSError) as exc:
            self._file.close()
            raise LogReadError(f"log {str(path)!r} is not a readable MCAP file: {exc}") from None
        if summary is None:
            self._file.close()
            raise LogReadError(
                f"log {str(path)!r}: the MCAP file has no summary (a recorder killed before it "
                "finished); this project's own logs of that kind are read by `replay` with no map"
            )
        self._channels = summary.channels
        self._schemas = summary.schemas
        self.topics = {}
        for ch in self._channels.values():
            schema = self._schemas.get(ch.schema_id)
            self.topics[ch.topic] = TopicInfo(
                ch.topic, schema.name if schema else "", ch.message_encoding
            )
        self._decoders: dict[int, Any] = {}

    def _decoder(self, channel, schema):
        dec = self._decoders.get(channel.id)
        if dec is not None:
            return dec
        enc = channel.message_encoding
        topic = channel.topic
        if enc == "cdr":
            if schema is None or schema.encoding not in ("ros2msg", "ros2idl"):
                raise LogReadError(
                    f"topic {topic!r}: CDR messages without a ros2msg or ros2idl schema cannot "
                    "be decoded"
                )
            fmt = "msg" if schema.encoding == "ros2msg" else "idl"
            store = _typestore_for(
                [(schema.name, fmt, schema.data.decode("utf-8", "replace"))], f"topic {topic!r}"
            )
            name = schema.name

            def dec(data):
                return _deserialize(store, data, name, topic)

        elif enc == "json":
            what = f"topic {topic!r}: a JSON message"

            def dec(data):
                try:
                    return loads_json(data, what=what)
                except DocumentError as exc:
                    raise LogReadError(str(exc)) from None

        elif enc == "protobuf":
            dec = _protobuf_decoder(schema, topic)
        else:
            raise LogReadError(
                f"topic {topic!r}: message encoding {enc!r} is not supported; supported: "
                "cdr (ROS 2), json, protobuf"
            )
        self._decoders[channel.id] = dec
        return dec

    def messages(self, topics) -> Iterator[Message]:
        try:
            for schema, channel, msg in self._reader.iter_messages(
                topics=list(topics), log_time_order=False
            ):
                data = self._decoder(channel, schema)(msg.data)
                yield Message(channel.topic, int(msg.log_time), data)
        except (McapError, ValueError, OSError) as exc:
            if isinstance(exc, AuvExciteError):
                raise
            raise LogReadError(f"log {str(self.path)!r}: {exc}") from None

    def close(self):
        self._file.close()


def _protobuf_decoder(schema, topic: str):
    if schema is None or schema.encoding != "protobuf":
        raise LogReadError(f"topic {topic!r}: protobuf messages need a protobuf schema")
    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    except Exception as exc:  # protobuf's own errors
        raise LogReadError(
            f"topic {topic!r}: protobuf schema {schema.name!r} does not load: {str(exc)[:200]}"
        ) from None

    def dec(data):
        try:
            return cls.FromString(data)
        except Exception as exc:  # DecodeError
            raise LogReadError(
                f"topic {topic!r}: a message of type {schema.name!r} does not decode: {exc}"
            ) from None

    return dec


class LogFile:
    """An open log: ``topics`` (name → :class:`TopicInfo`) and ``messages(topics)``.

    Use as a context manager (:func:`open_log`).
    """

    def __init__(self, impl):
        self._impl = impl
        self.path = impl.path
        self.topics: dict[str, TopicInfo] = impl.topics

    def messages(self, topics) -> Iterator[Message]:
        """The messages of ``topics`` in file order, decoded one at a time."""
        return self._impl.messages(set(topics))

    def __enter__(self) -> LogFile:
        return self

    def __exit__(self, *exc) -> None:
        self._impl.close()


def open_log(path) -> LogFile:
    """Open a rosbag2 folder, a ``.db3`` or an ``.mcap`` file for reading (never writing)."""
    path = Path(path)
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise LogReadError(
                f"log {str(path)!r} is a folder without metadata.yaml: not a rosbag2 bag "
                "(give the bag folder, or one .mcap file)"
            )
        return LogFile(_RosbagsLog(path))
    if not path.is_file():
        raise LogReadError(f"log {str(path)!r} does not exist")
    if path.suffix == ".db3":
        return LogFile(_RosbagsLog(path))
    if path.suffix == ".mcap":
        return LogFile(_McapLog(path))
    raise LogReadError(
        f"log {str(path)!r}: expected a rosbag2 folder, a .mcap or a .db3 file, "
        f"got the suffix {path.suffix!r}"
    )


_MISSING = object()


def _step(obj, step):
    if isinstance(step, int):
        try:
            return obj[step]
        except (IndexError, TypeError, KeyError):
            return _MISSING
    if isinstance(obj, dict):
        return obj.get(step, _MISSING)
    if step.startswith("_"):
        return _MISSING
    return getattr(obj, step, _MISSING)


def fields_of(obj) -> list[str]:
    """The field names of a decoded message (for messages that name what is there)."""
    if isinstance(obj, dict):
        return list(obj)
    fields = getattr(obj, "__dataclass_fields__", None)
    if fields is not None:
        return [f for f in fields if f != "__msgtype__"]
    desc = getattr(obj, "DESCRIPTOR", None)
    if desc is not None:
        return [f.name for f in desc.fields]
    return []


def get_field(obj, path: tuple, *, topic: str, field: str, msgtype: str = ""):
    """The value at ``path`` (names and list indexes) in a decoded message.

    Raises :class:`LogReadError` naming the topic, the field and what the message has at
    the first step that does not exist.
    """
    cur = obj
    for i, step in enumerate(path):
        nxt = _step(cur, step)
        if nxt is _MISSING:
            done = ".".join(str(s) for s in path[:i]) or "the message"
            if isinstance(step, int):
                try:
                    n = len(cur)
                except TypeError:
                    n = None
                found = f"{done} has {n} items" if n is not None else f"{done} is no list"
            else:
                found = f"{done} has fields {excerpt(fields_of(cur), 300)}"
            kind = f" ({msgtype})" if msgtype else ""
            raise LogReadError(f"topic {topic!r}{kind}: field {field!r} does not exist: {found}")
        cur = nxt
    return cur


def header_stamp_ns(obj) -> int | None:
    """``header.stamp`` (ROS: sec, nanosec) or a top-level ``timestamp`` (Foxglove: sec and
    nsec, or protobuf's seconds and nanos) as integer nanoseconds; None if there is none or it
    is zero (unset)."""
    for path in (("header", "stamp"), ("timestamp",)):
        cur = obj
        for step in path:
            cur = _step(cur, step)
            if cur is _MISSING:
                break
        if cur is _MISSING:
            continue
        sec = next((v for k in ("sec", "seconds") if (v := _step(cur, k)) is not _MISSING), None)
        ns = next(
            (v for k in ("nanosec", "nsec", "nanos") if (v := _step(cur, k)) is not _MISSING), None
        )
        if sec is not None and ns is not None:
            try:
                stamp = int(sec) * 1_000_000_000 + int(ns)
            except (TypeError, ValueError):
                return None
            return stamp or None  # a zero stamp is a header a driver left unset
    return None
