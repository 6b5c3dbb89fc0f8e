"""ROS 2 on Zenoh without a ROS install: rmw_zenoh's key expressions, attachments and
liveliness tokens, and CDR messages through ``rosbags`` (the optional ``[ros]`` extra).

The format follows rmw_zenoh's source (``ros2/rmw_zenoh``, branch ``rolling``, zenoh 1.x
through zenoh-cpp), at the commits in :data:`RMW_ZENOH_SOURCE`:

- a topic's data key (``TopicInfo::TopicInfo``, ``liveliness_utils.cpp``):
  ``<domain_id>/<topic without its leading and trailing '/'>/<type>/<type hash>``, with the
  type as rosidl's DDS name (``geometry_msgs::msg::dds_::TwistStamped_``) and the hash as
  ``rosidl_stringify_type_hash`` writes it (``RIHS01_<64 hex digits>``);
- the attachment of every sample (``AttachmentData::serialize_to_zbytes``,
  ``attachment_helpers.cpp``): zenoh-cpp's ``ext::Serializer`` of the sequence number
  (int64, little-endian), the source timestamp (int64 ns since the epoch, little-endian)
  and the 16-byte gid as a ``std::array``, which that serializer writes as a sequence:
  its length as a LEB128 varint (``0x10``) then the 16 bytes, 33 bytes in all; a
  publisher's sequence numbers start at 1 (``PublisherData::PublisherData``);
- liveliness tokens (``Entity::Entity``): ``@ros2_lv/<domain>/<zid>/<nid>/<id>/<entity>/
  <enclave>/<namespace>/<node>`` and, for a publisher (``MP``) or subscription (``MS``),
  ``/<topic>/<type>/<type hash>/<qos>``, names mangled with ``/`` → ``%``; the QoS part
  writes only what differs from rmw_zenoh's defaults (reliable, volatile, keep-last 42,
  infinite deadline, lifespan and lease: ``qos_to_keyexpr``, ``qos.cpp``), so keep-last
  10 is ``::,10:,:,:,,``;
- the gid of an entity: XXH3-128 of its liveliness key expression, the low 64 bits then
  the high 64 bits, each in the machine's (little-endian) order (``Entity::Entity``).

``layout = "zenoh-bridge-ros2dds"`` gives zenoh-bridge-ros2dds's plain keys instead: the
topic without its leading ``/``, no domain, type or hash, and no attachment.

``python -m pytest tests/test_ros2_bridge.py -k format`` checks these against golden
values written out from that source.
"""

from __future__ import annotations

import struct

import numpy as np

from auv_excite.core.errors import AuvExciteError

try:  # the gid hash of rmw_zenoh (the [ros] extra); refused by Ros2Types when missing
    import xxhash
except ImportError:  # pragma: no cover - the [ros] extra installs it
    xxhash = None

__all__ = [
    "LAYOUTS",
    "RMW_ZENOH_SOURCE",
    "Ros2Error",
    "Ros2Types",
    "attachment",
    "dds_type_name",
    "entity_gid",
    "entity_token",
    "header",
    "mangle",
    "node_token",
    "parse_attachment",
    "qos_keyexpr",
    "set_field",
    "stamp",
    "topic_key",
]

#: Key layouts: rmw_zenoh's (domain/topic/type/hash, attachments, liveliness tokens) and
#: zenoh-bridge-ros2dds's plain topic keys.
LAYOUTS = ("rmw_zenoh", "zenoh-bridge-ros2dds")

#: The rmw_zenoh files this module follows, at the commits read (github.com/ros2/rmw_zenoh).
RMW_ZENOH_SOURCE = {
    "rmw_zenoh_cpp/src/detail/attachment_helpers.cpp": "534747dca92adf15e1b1b975123037ca278db5ba",
    "rmw_zenoh_cpp/src/detail/liveliness_utils.cpp": "3411fdec149fe0c932f24d4d79ef908eb81d7482",
    "rmw_zenoh_cpp/src/detail/rmw_publisher_data.cpp": "3e19ec730c529035a648aec80c0ae0a056943b8c",
    "rmw_zenoh_cpp/src/detail/qos.cpp": "1322545421bb9f937c9e91bb0d1edceb2d52186f",
}

_ADMIN_SPACE = "@ros2_lv"
_GID_SIZE = 16
#: rmw_zenoh's default QoS (qos.cpp): keep-last 42, reliable, volatile, infinite times.
_DEFAULT_DEPTH = 42
_NUMERIC = {
    "float64": np.float64, "float32": np.float32, "double": np.float64, "float": np.float32,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "byte": np.uint8, "char": np.uint8, "octet": np.uint8, "bool": np.bool_,
    "boolean": np.bool_,
}  # fmt: skip


class Ros2Error(AuvExciteError):
    """A ROS 2 type, topic, field or payload that cannot be used."""


def dds_type_name(msgtype: str) -> str:
    """rosidl's DDS type name: ``geometry_msgs/msg/TwistStamped`` →
    ``geometry_msgs::msg::dds_::TwistStamped_``."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise Ros2Error(f"message type {msgtype!r} is not PACKAGE/msg/NAME")
    pkg, sub, name = parts
    return f"{pkg}::{sub}::dds_::{name}_"


def _strip(topic: str) -> str:
    return topic.strip("/")


def topic_key(
    topic: str, msgtype: str, type_hash: str, *, domain: int = 0, layout: str = "rmw_zenoh"
) -> str:
    """The Zenoh key of a ROS 2 topic's data (see the module docstring).

    Parameters
    ----------
    topic : str
        ROS topic name (``/dvl/twist``).
    msgtype : str
        ``package/msg/Name``.
    type_hash : str
        ``RIHS01_…`` (:meth:`Ros2Types.type_hash`).
    domain : int
        ROS domain id [-].
    layout : str
        One of :data:`LAYOUTS`.
    """
    if layout == "zenoh-bridge-ros2dds":
        return _strip(topic)
    if layout != "rmw_zenoh":
        raise Ros2Error(f"layout {layout!r} is not known; choose one of {list(LAYOUTS)}")
    return f"{int(domain)}/{_strip(topic)}/{dds_type_name(msgtype)}/{type_hash}"


def mangle(name: str) -> str:
    """``/`` → ``%`` (``mangle_name``): a ROS name as one key chunk."""
    return name.replace("/", "%")


def qos_keyexpr(depth: int = 10) -> str:
    """The QoS chunk of a reliable, volatile, keep-last ``depth`` entity with infinite
    deadline, lifespan and liveliness lease (``qos_to_keyexpr``: a field equal to
    rmw_zenoh's default is left empty)."""
    d = "" if depth == _DEFAULT_DEPTH else str(int(depth))
    return f"::,{d}:,:,:,,"


def node_token(domain: int, zid: str, nid: int, name: str, namespace: str = "/",
               enclave: str = "/") -> str:  # fmt: skip
    """The liveliness key of a node (entity ``NN``, whose id is its node id)."""
    return "/".join([_ADMIN_SPACE, str(int(domain)), zid, str(nid), str(nid), "NN",
                     mangle(enclave), mangle(namespace), mangle(name)])  # fmt: skip


def entity_token(
    kind: str, domain: int, zid: str, nid: int, eid: int, node: str, topic: str,
    dds_type: str, type_hash: str, *, namespace: str = "/", enclave: str = "/", depth: int = 10,
) -> str:  # fmt: skip
    """The liveliness key of a publisher (``kind = "MP"``) or subscription (``"MS"``).

    ``dds_type`` is :func:`dds_type_name` of the message type; the topic name keeps its
    leading ``/`` (mangled to ``%``) as rmw_zenoh's ``TopicInfo::name_`` does.
    """
    if kind not in ("MP", "MS"):
        raise Ros2Error(f"entity kind {kind!r}: a publisher is 'MP', a subscription 'MS'")
    return "/".join([
        _ADMIN_SPACE, str(int(domain)), zid, str(nid), str(eid), kind, mangle(enclave),
        mangle(namespace), mangle(node), mangle(topic), mangle(dds_type), mangle(type_hash),
        qos_keyexpr(depth),
    ])  # fmt: skip


def entity_gid(token: str) -> bytes:
    """The 16-byte gid rmw_zenoh gives the entity of liveliness key ``token``: XXH3-128 of
    the key, low 64 bits then high 64 bits, little-endian."""
    if xxhash is None:
        raise Ros2Error("the rmw_zenoh gid needs xxhash: pip install 'auv-excite[ros]'")
    return xxhash.xxh3_128_intdigest(token.encode("utf-8")).to_bytes(16, "little")


def attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of an rmw_zenoh sample (see the module docstring)."""
    if len(gid) != _GID_SIZE:
        raise Ros2Error(f"a gid has {_GID_SIZE} bytes, got {len(gid)}")
    return struct.pack("<qqB", int(seq), int(source_timestamp_ns), _GID_SIZE) + bytes(gid)


def parse_attachment(raw: bytes) -> tuple[int, int, bytes]:
    """``(sequence number, source timestamp [ns], gid)`` of an rmw_zenoh attachment;
    :class:`Ros2Error` for anything but exactly that layout."""
    raw = bytes(raw)
    if len(raw) != 33 or raw[16] != _GID_SIZE:
        raise Ros2Error(
            f"an rmw_zenoh attachment is 33 bytes (int64, int64, 0x10 and a 16-byte gid); got "
            f"{len(raw)} bytes"
        )
    seq, ts = struct.unpack_from("<qq", raw)
    return seq, ts, raw[17:]


class Ros2Types:
    """The ROS 2 message types of ``rosbags``' newest typestore: RIHS01 hashes, default
    messages, fields, CDR.

    Parameters
    ----------
    definitions : dict of str to str, optional
        A vehicle's own types: ``package/msg/Name`` → its ``.msg`` text (ROS 2 syntax;
        the standard types it uses need no definition).
    """

    def __init__(self, definitions: dict | None = None):
        try:  # the optional [ros] extra: only the bridge and the exports need it
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        except ImportError:
            raise Ros2Error("ROS 2 messages need rosbags: pip install 'auv-excite[ros]'") from None
        self.store = get_typestore(Stores.LATEST)
        types: dict = {}
        for name, text in (definitions or {}).items():
            dds_type_name(name)  # package/msg/Name
            try:
                types.update(get_types_from_msg(text, name))
            except Exception as exc:  # rosbags' parser errors have no common base
                raise Ros2Error(
                    f"the message definition of {name!r} does not parse: {str(exc)[:200]}"
                ) from None
        try:
            self.store.register(types)
        except Exception as exc:  # a field of a type nobody defined, a clash with a standard
            raise Ros2Error(f"message definitions {sorted(types)}: {str(exc)[:200]}") from None

    def check(self, msgtype: str) -> None:
        """Refuse a type the typestore does not know, naming a few it does."""
        if msgtype not in self.store.fielddefs:
            near = sorted(t for t in self.store.fielddefs if t.rsplit("/", 1)[-1]
                          == msgtype.rsplit("/", 1)[-1])  # fmt: skip
            hint = f"; did you mean {near}?" if near else ""
            raise Ros2Error(
                f"message type {msgtype!r} is not a ROS 2 type rosbags knows (standard "
                f"messages as package/msg/Name, e.g. 'std_msgs/msg/Float64'; give a "
                f"vehicle's own type its .msg definition){hint}"
            )

    def type_hash(self, msgtype: str) -> str:
        """``RIHS01_<sha256 hex>`` of ``msgtype`` (REP 2011)."""
        self.check(msgtype)
        return self.store.hash_rihs01(msgtype)

    def default(self, msgtype: str):
        """A message of ``msgtype`` with every field zero, empty or default."""
        self.check(msgtype)
        cls = self.store.types[msgtype]
        _, fields = self.store.fielddefs[msgtype]
        return cls(**{name: self._value(desc) for name, desc in fields})

    def _value(self, desc):
        node, args = desc
        kind = int(node)
        if kind == 1:  # base type
            name = args[0]
            if name == "string" or name == "wstring":
                return ""
            return _NUMERIC[name](0).item() if name in _NUMERIC else 0
        if kind == 2:  # another message
            return self.default(args)
        sub, n = args
        if int(sub[0]) == 1 and sub[1][0] in _NUMERIC:
            return np.zeros(n if kind == 3 else 0, dtype=_NUMERIC[sub[1][0]])
        return [self._value(sub) for _ in range(n if kind == 3 else 0)]

    def encode(self, msg, msgtype: str) -> bytes:
        """CDR (little-endian, with its 4-byte encapsulation header) of ``msg``."""
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def decode(self, raw: bytes, msgtype: str):
        """The message of CDR bytes ``raw``; :class:`Ros2Error` when they do not decode."""
        try:
            return self.store.deserialize_cdr(bytes(raw), msgtype)
        except Exception as exc:  # truncated or foreign bytes: rosbags has no common base
            raise Ros2Error(
                f"a payload of {len(raw)} bytes does not decode as {msgtype} "
                f"({type(exc).__name__}: {str(exc)[:160]})"
            ) from None


def set_field(msg, path: tuple, value: float) -> None:
    """Set the number at ``path`` (names and list indexes) in a message built by
    :meth:`Ros2Types.default`."""
    cur = msg
    for step in path[:-1]:
        cur = cur[step] if isinstance(step, int) else getattr(cur, step)
    last = path[-1]
    if isinstance(last, int):
        cur[last] = value
    else:
        old = getattr(cur, last)
        setattr(cur, last, type(old)(value) if isinstance(old, (int, float)) else value)


def stamp(store, ns: int):
    """``builtin_interfaces/msg/Time`` of ``ns`` [ns since the epoch]."""
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9))


def header(store, ns: int, frame: str = ""):
    """``std_msgs/msg/Header`` stamped ``ns`` [ns] in ``frame``."""
    return store.types["std_msgs/msg/Header"](stamp=stamp(store, ns), frame_id=frame)
