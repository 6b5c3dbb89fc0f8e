"""The wire contract: key expressions, message types and their JSON Schemas.

Every node, the MCAP recorder and the replay import this module and nothing else to talk
to each other; a real vehicle's driver would implement the same contract instead of the
simulator (commands in on ``cmd``, measurements with fin feedback out on ``meas``).

Conventions, stated once:

- Keys live under one prefix per vehicle: ``auv/<vehicle>/<kind>`` with ``kind`` one of
  :data:`KINDS`; a node's liveliness token is ``auv/<vehicle>/@node/<name>``.
- Payloads are UTF-8 JSON objects. Each kind has a JSON Schema (:func:`schema_of`), also
  registered in the MCAP files (schema encoding ``jsonschema``, message encoding ``json``).
- Every message carries ``seq`` (per publisher, from 0) and ``stamp_ns`` (the publisher's
  wall clock, ``time.time_ns()``, integer nanoseconds since the Unix epoch).
- Values are SI units and radians; maps are keyed by the quantity's name (``delta_rT``,
  ``v``, ``vdot``), as the model names its channels, states and outputs.
- Non-finite numbers (NaN, inf) are not JSON and are refused on both sides.
- Messages are frozen msgspec structs (positional or keyword construction, ``==``,
  ``msgspec.structs.asdict``); :func:`decode` reads a payload into one in a single pass of
  msgspec's typed decoder, and falls back to a reference path (the document rules of
  :mod:`auv_excite.core.documents`, then :func:`validate`) for what that pass refuses, so
  a refusal says which check failed. :func:`encode` writes the bytes of
  ``json.dumps(d, separators=(",", ":"))`` (ASCII only), fields in declaration order.
- On Zenoh, each kind's payloads carry the encoding :data:`ENCODINGS` names
  (``application/json;auv-excite.<kind>/1``); :func:`publisher_options` gives the
  ``declare_publisher`` arguments, commands express at ``Priority.INTERACTIVE_HIGH``.

A payload that does not parse or does not match its schema raises :class:`ContractError`
whose ``kind`` says which check failed (``size``, ``utf8``, ``json``, ``schema``); nodes
count these, record them raw on the ``errors`` key and carry on.

``python bench/bench_contract.py`` times :func:`decode` against the dataclass contract's
decoder it replaced.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

import msgspec
import zenoh
from msgspec import Meta, Struct

from auv_excite.core.documents import DocumentError, loads_json
from auv_excite.core.errors import AuvExciteError

__all__ = [
    "KINDS",
    "MAX_PAYLOAD_BYTES",
    "ContractError",
    "Keys",
    "check_trial_id",
    "Command",
    "Measurement",
    "Truth",
    "Trial",
    "ParameterEstimate",
    "Estimate",
    "ErrorReport",
    "MESSAGE_TYPES",
    "schema_of",
    "schema_json",
    "encode",
    "decode",
    "validate",
    "SCHEMA_VERSION",
    "ENCODINGS",
    "QOS",
    "publisher_options",
]

#: The message kinds, one key per kind under the vehicle prefix.
KINDS = ("cmd", "meas", "truth", "trial", "estimate", "errors")

#: Largest payload accepted [bytes]; a trial-start message embeds its profile (~0.2 MB for
#: a 60 s, 5-channel, 20 Hz profile), so this leaves room without inviting memory abuse.
MAX_PAYLOAD_BYTES = 4 * 2**20

#: A quantity name. ``(?!\n)`` before ``$`` makes Python's ``re`` (which lets ``$`` match
#: before a final newline) refuse ``"a\n"`` as ECMA-262 regular expressions do.
_NAME = r"^[A-Za-z][A-Za-z0-9_]{0,63}(?!\n)$"
_NAME_RE = re.compile(_NAME)
_VEHICLE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_\-]{0,63}(?!\n)$")
_INT64_MAX = 2**63 - 1
#: Deepest nesting of a payload [levels]; the deepest message (an estimate) has 3.
_MAX_DEPTH = 8


class ContractError(AuvExciteError):
    """A payload or message that breaks the wire contract.

    Attributes
    ----------
    kind : str
        Which check failed: ``"size"``, ``"utf8"``, ``"json"``, ``"schema"`` or ``"key"``.
    """

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


# --------------------------------------------------------------------------------------
# Key expressions


@dataclass(frozen=True)
class Keys:
    """The key expressions of one vehicle.

    Parameters
    ----------
    vehicle : str
        Vehicle name used as the key prefix ``auv/<vehicle>``: letters, digits, ``_`` and
        ``-``, at most 64 characters, no ``/`` or wildcard.
    """

    vehicle: str = "hydrolab300"
    root: ClassVar[str] = "auv"

    def __post_init__(self):
        if not isinstance(self.vehicle, str) or not _VEHICLE_RE.match(self.vehicle):
            raise ContractError(
                "key",
                f"vehicle name {self.vehicle!r} is not allowed in a key expression; use "
                "1-64 letters, digits, '_' or '-', starting with a letter or digit",
            )

    @property
    def prefix(self) -> str:
        """``auv/<vehicle>``."""
        return f"{self.root}/{self.vehicle}"

    def key(self, kind: str) -> str:
        """The key of message kind ``kind`` (one of :data:`KINDS`)."""
        if kind not in KINDS:
            raise ContractError("key", f"unknown message kind {kind!r}; allowed: {KINDS}")
        return f"{self.prefix}/{kind}"

    @property
    def cmd(self) -> str:
        return self.key("cmd")

    @property
    def meas(self) -> str:
        return self.key("meas")

    @property
    def truth(self) -> str:
        return self.key("truth")

    @property
    def trial(self) -> str:
        return self.key("trial")

    @property
    def estimate(self) -> str:
        return self.key("estimate")

    @property
    def errors(self) -> str:
        return self.key("errors")

    @property
    def all(self) -> str:
        """Every data key of the vehicle (liveliness tokens are not data)."""
        return f"{self.prefix}/*"

    def node(self, name: str) -> str:
        """Liveliness token of node ``name``: ``auv/<vehicle>/@node/<name>``."""
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ContractError("key", f"node name {name!r} must match {_NAME}")
        return f"{self.prefix}/@node/{name}"

    @property
    def nodes(self) -> str:
        """Selector of every node token of the vehicle."""
        return f"{self.prefix}/@node/*"

    def kind_of(self, key: str) -> str | None:
        """The message kind of a concrete key, or None if the key is not one of ours."""
        head, _, tail = str(key).rpartition("/")
        if head == self.prefix and tail in KINDS:
            return tail
        return None


# --------------------------------------------------------------------------------------
# A small JSON Schema validator for the subset the schemas below use

_TYPES: dict[str, Any] = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    # JSON Schema 2020-12: a number with a zero fractional part is an integer (1.0 too)
    "integer": lambda v: (
        (isinstance(v, int) and not isinstance(v, bool))
        or (isinstance(v, float) and v.is_integer())
    ),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
}


def validate(instance: Any, schema: Mapping[str, Any], path: str = "$") -> None:
    """Check ``instance`` against ``schema``, raising :class:`ContractError` on the first fault.

    Supports the JSON Schema (2020-12) keywords used by this contract: ``type`` (a name or
    a list), ``enum``, ``const``, ``properties``, ``required``, ``additionalProperties``
    (bool or schema), ``propertyNames``, ``maxProperties``, ``items``, ``minItems``,
    ``maxItems``, ``minimum``, ``maximum``, ``minLength``, ``maxLength``, ``pattern``.
    Numbers must also be finite (JSON has no NaN or infinity).

    Parameters
    ----------
    instance : any
        A decoded JSON value.
    schema : mapping
        The schema.
    path : str
        Where ``instance`` sits in the document, for the message (JSONPath-like).
    """
    t = schema.get("type")
    if t is not None:
        names = [t] if isinstance(t, str) else list(t)
        if not any(_TYPES[n](instance) for n in names):
            raise ContractError(
                "schema", f"{path}: expected {' or '.join(names)}, got {_describe(instance)}"
            )
    if isinstance(instance, float) and not math.isfinite(instance):
        raise ContractError("schema", f"{path}: number {instance} is not finite")
    if "const" in schema and instance != schema["const"]:
        raise ContractError("schema", f"{path}: must be {schema['const']!r}")
    if "enum" in schema and not any(
        instance == e and type(instance) is type(e) for e in schema["enum"]
    ):
        raise ContractError("schema", f"{path}: {instance!r} is not one of {schema['enum']}")
    if _TYPES["number"](instance):
        if "minimum" in schema and instance < schema["minimum"]:
            raise ContractError("schema", f"{path}: {instance} < minimum {schema['minimum']}")
        if "maximum" in schema and instance > schema["maximum"]:
            raise ContractError("schema", f"{path}: {instance} > maximum {schema['maximum']}")
    if isinstance(instance, str):
        if len(instance) < schema.get("minLength", 0):
            raise ContractError("schema", f"{path}: string shorter than {schema['minLength']}")
        if "maxLength" in schema and len(instance) > schema["maxLength"]:
            raise ContractError("schema", f"{path}: string longer than {schema['maxLength']}")
        if "pattern" in schema and not re.search(schema["pattern"], instance):
            raise ContractError(
                "schema", f"{path}: {instance!r} does not match {schema['pattern']}"
            )
    if isinstance(instance, list):
        if len(instance) < schema.get("minItems", 0):
            raise ContractError("schema", f"{path}: fewer than {schema['minItems']} items")
        if "maxItems" in schema and len(instance) > schema["maxItems"]:
            raise ContractError("schema", f"{path}: more than {schema['maxItems']} items")
        if "items" in schema:
            for i, item in enumerate(instance):
                validate(item, schema["items"], f"{path}[{i}]")
    if isinstance(instance, dict):
        if "maxProperties" in schema and len(instance) > schema["maxProperties"]:
            raise ContractError("schema", f"{path}: more than {schema['maxProperties']} properties")
        for name in schema.get("required", ()):
            if name not in instance:
                raise ContractError("schema", f"{path}: missing required property {name!r}")
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        names_schema = schema.get("propertyNames")
        for name, value in instance.items():
            if names_schema is not None:
                validate(name, names_schema, f"{path}.<name {name!r}>")
            if name in props:
                validate(value, props[name], f"{path}.{name}")
            elif extra is False:
                raise ContractError(
                    "schema",
                    f"{path}: unexpected property {name!r}; allowed: {sorted(props)}",
                )
            elif isinstance(extra, Mapping):
                validate(value, extra, f"{path}.{name}")


def _describe(v: Any) -> str:
    if isinstance(v, bool):
        return "boolean"
    if v is None:
        return "null"
    return type(v).__name__


# --------------------------------------------------------------------------------------
# Schema building blocks

_SEQ = {
    "type": "integer",
    "minimum": 0,
    "maximum": _INT64_MAX,
    "description": "per publisher, from 0",
}
_STAMP = {
    "type": "integer",
    "minimum": 0,
    "maximum": _INT64_MAX,
    "description": "publisher wall clock [ns since Unix epoch]",
}
_NUMBER = {"type": "number"}
_TIME = {"type": "number", "minimum": 0, "description": "[s]"}
_TRIAL_ID = {"type": "string", "maxLength": 128, "description": "'' before any trial"}
#: What a trial id given to a node may be: it is also the stem of the trial's log files, so
#: no path separators and no leading dot (``../x`` would put the logs outside ``--out``).
TRIAL_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"


def check_trial_id(trial_id, what: str = "trial id") -> None:
    """Refuse a trial id that cannot be a log file's stem (see :data:`TRIAL_ID_PATTERN`)."""

    if not (isinstance(trial_id, str) and re.match(TRIAL_ID_PATTERN, trial_id)):
        raise AuvExciteError(
            f"{what} {trial_id!r}: use 1–128 letters, digits, '.', '_' or '-', starting with a "
            "letter or digit (it names the log files, so no '/' and no leading '.')"
        )


_NAME_SCHEMA = {"type": "string", "pattern": _NAME}


def _map(description: str) -> dict:
    """An object from quantity names to finite numbers."""
    return {
        "type": "object",
        "propertyNames": _NAME_SCHEMA,
        "maxProperties": 64,
        "additionalProperties": _NUMBER,
        "description": description,
    }


def _object(title: str, description: str, props: dict, required: list[str]) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": {"seq": _SEQ, "stamp_ns": _STAMP, **props},
        "required": ["seq", "stamp_ns", *required],
        "additionalProperties": False,
    }


def _floats(d: Mapping[str, Any]) -> dict[str, float]:
    return {str(k): float(v) for k, v in d.items()}


# --------------------------------------------------------------------------------------
# Field types of the message structs: the schemas above, as msgspec constraints
#
# Every constraint mirrors its schema keyword (``minimum`` → ``ge``, ``maxLength`` →
# ``max_length``, ``additionalProperties: false`` → ``forbid_unknown_fields``), with two
# differences:
#
# - a number field also takes only values of magnitude below 2^63 (:data:`_FAST_FLOAT`).
#   msgspec reads an integer literal beyond ±2^63 in a number field as a float, where the
#   contract refuses it; the bound sends such a payload, and any float of that size (1e30,
#   which the contract accepts), to the reference path;
# - the quantity names (the ``_NAME`` pattern: map keys, ``clipped``, ``channels``, a
#   parameter's ``name``) are checked after the decoder, against the names already seen
#   (:func:`_names_match`): msgspec's ``pattern`` runs Python's ``re`` once per string,
#   which made a 6-DOF measurement (14 names) cost 3x its decoding.
#
# tests/test_contract_schema.py checks the structs against the schemas.

#: Largest magnitude of a number decoded on msgspec's path [-]; beyond it, the reference path.
_FAST_FLOAT = 2.0**63

_Float = Annotated[float, Meta(gt=-_FAST_FLOAT, lt=_FAST_FLOAT)]
_Time = Annotated[float, Meta(ge=0, lt=_FAST_FLOAT)]
_Count = Annotated[int, Meta(ge=0, le=_INT64_MAX)]
_Int64 = Annotated[int, Meta(ge=-_INT64_MAX - 1, le=_INT64_MAX)]
_Name = str  # the _NAME pattern: checked by _names_match, see above
_Names64 = Annotated[list[_Name], Meta(max_length=64)]
_Names256 = Annotated[list[_Name], Meta(max_length=256)]
_Map = Annotated[dict[_Name, _Float], Meta(max_length=64)]
_TrialId = Annotated[str, Meta(max_length=128)]
_Str64 = Annotated[str, Meta(max_length=64)]
_Str128 = Annotated[str, Meta(max_length=128)]
_Str256 = Annotated[str, Meta(max_length=256)]
_Str4096 = Annotated[str, Meta(max_length=4096)]


class _Message(Struct, frozen=True, forbid_unknown_fields=True):
    """Base of the message structs: frozen, no fields beyond the schema's."""

    #: Fields that hold quantity names (:data:`_NAME`): map keys, lists of names, or the
    #: parameters' names.
    _named: ClassVar[tuple[str, ...]] = ()

    def _dict(self) -> dict:
        """The JSON object of the message, fields in declaration order."""
        return msgspec.structs.asdict(self)


# --------------------------------------------------------------------------------------
# Message types


class Command(_Message):
    """Actuator command from the player (key ``cmd``).

    Parameters
    ----------
    seq : int
        Per-publisher sequence number, from 0.
    stamp_ns : int
        Publication time [ns since Unix epoch].
    trial_id : str
        The trial this command belongs to.
    t : float
        Profile time of this sample [s].
    u : dict of str to float
        Commanded value per input channel [rad] for fins, [N] for ``X_prop``.
    neutral : bool
        True for the neutral command sent at the end or on an abort.
    """

    seq: _Count
    stamp_ns: _Count
    trial_id: _TrialId
    t: _Time
    u: _Map
    neutral: bool = False

    kind: ClassVar[str] = "cmd"
    _named: ClassVar[tuple[str, ...]] = ("u",)
    schema: ClassVar[dict] = _object(
        "auv_excite.Command",
        "Actuator command; u in SI units and radians, keyed by channel name.",
        {
            "trial_id": _TRIAL_ID,
            "t": _TIME,
            "u": _map("commanded input per channel [rad] or [N]"),
            "neutral": {"type": "boolean"},
        },
        ["trial_id", "t", "u"],
    )

    @classmethod
    def _from(cls, d: dict) -> Command:
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["trial_id"],
            float(d["t"]),
            _floats(d["u"]),
            bool(d.get("neutral", False)),
        )


class Measurement(_Message):
    """Noisy outputs and fin feedback from the vehicle (key ``meas``).

    Parameters
    ----------
    seq, stamp_ns : int
        Sequence number and publication time [ns].
    trial_id : str
        Trial the vehicle was in when sampling ('' before any trial).
    k : int
        Sample index since the trial start (or since power-on before any trial).
    t : float
        Vehicle time of the sample since the trial start [s].
    dt : float
        Sample period of the measurement stream [s].
    y : dict of str to float
        Measured outputs, noise included [SI].
    u_applied : dict of str to float
        Actuator positions actually applied during this sample (fin feedback) [rad], [N].
    clipped : list of str
        Channels whose command was clipped to the actuator or rate limits in this sample.
    cmd_seq : int
        ``seq`` of the command being applied, -1 if none yet.
    cmd_stamp_ns, cmd_recv_ns : int
        That command's publication time and the vehicle's receive time [ns]; 0 if none.
    """

    seq: _Count
    stamp_ns: _Count
    trial_id: _TrialId
    k: _Count
    t: _Time
    dt: Annotated[float, Meta(ge=1e-6, le=10.0)]
    y: _Map
    u_applied: _Map
    clipped: _Names64 = []
    cmd_seq: Annotated[int, Meta(ge=-1, le=_INT64_MAX)] = -1
    cmd_stamp_ns: _Count = 0
    cmd_recv_ns: _Count = 0

    kind: ClassVar[str] = "meas"
    _named: ClassVar[tuple[str, ...]] = ("y", "u_applied", "clipped")
    schema: ClassVar[dict] = _object(
        "auv_excite.Measurement",
        "Measured outputs (noise included) and the actuator positions applied.",
        {
            "trial_id": _TRIAL_ID,
            "k": {"type": "integer", "minimum": 0, "maximum": _INT64_MAX},
            "t": _TIME,
            "dt": {"type": "number", "minimum": 1e-6, "maximum": 10.0, "description": "[s]"},
            "y": _map("measured outputs [SI]"),
            "u_applied": _map("applied inputs (fin feedback) [rad] or [N]"),
            "clipped": {"type": "array", "items": _NAME_SCHEMA, "maxItems": 64},
            "cmd_seq": {"type": "integer", "minimum": -1, "maximum": _INT64_MAX},
            "cmd_stamp_ns": _STAMP,
            "cmd_recv_ns": _STAMP,
        },
        ["trial_id", "k", "t", "dt", "y", "u_applied"],
    )

    @classmethod
    def _from(cls, d: dict) -> Measurement:
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["trial_id"],
            int(d["k"]),
            float(d["t"]),
            float(d["dt"]),
            _floats(d["y"]),
            _floats(d["u_applied"]),
            list(d.get("clipped", [])),
            int(d.get("cmd_seq", -1)),
            int(d.get("cmd_stamp_ns", 0)),
            int(d.get("cmd_recv_ns", 0)),
        )


class Truth(_Message):
    """The simulator's hidden truth (key ``truth``); the identifier never uses it.

    Parameters
    ----------
    seq, stamp_ns : int
        Sequence number and publication time [ns].
    trial_id : str
        As in :class:`Measurement`.
    k : int
        Sample index, equal to the matching measurement's ``k``.
    t : float
        Vehicle time [s].
    x : dict of str to float
        True state [SI].
    y : dict of str to float
        Noise-free outputs [SI].
    theta : dict of str to float or None
        True parameter values [SI], sent once per trial (and at power-on). None when the
        message has none: the field is then left out of the payload (``null`` is refused).
    sigma : dict of str to float or None
        Standard deviation of the measurement noise per output [SI], sent with ``theta``.
    """

    seq: _Count
    stamp_ns: _Count
    trial_id: _TrialId
    k: _Count
    t: _Time
    x: _Map
    y: _Map
    # typed without None so that the decoder refuses ``null`` (not in the schema); the
    # default None stands for "left out"
    theta: _Map = None
    sigma: _Map = None

    kind: ClassVar[str] = "truth"
    _named: ClassVar[tuple[str, ...]] = ("x", "y", "theta", "sigma")
    schema: ClassVar[dict] = _object(
        "auv_excite.Truth",
        "Simulator truth: state, noise-free outputs, and once per trial the true parameters.",
        {
            "trial_id": _TRIAL_ID,
            "k": {"type": "integer", "minimum": 0, "maximum": _INT64_MAX},
            "t": _TIME,
            "x": _map("true state [SI]"),
            "y": _map("noise-free outputs [SI]"),
            "theta": _map("true parameter values [SI]"),
            "sigma": _map("measurement noise standard deviation per output [SI]"),
        },
        ["trial_id", "k", "t", "x", "y"],
    )

    @classmethod
    def _from(cls, d: dict) -> Truth:
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["trial_id"],
            int(d["k"]),
            float(d["t"]),
            _floats(d["x"]),
            _floats(d["y"]),
            _floats(d["theta"]) if "theta" in d else None,
            _floats(d["sigma"]) if "sigma" in d else None,
        )

    def _dict(self) -> dict:
        d = msgspec.structs.asdict(self)
        for name in ("theta", "sigma"):
            if d[name] is None:
                del d[name]
        return d


TRIAL_EVENTS = ("start", "end", "aborted")


class Trial(_Message):
    """Trial announcement from the player (key ``trial``).

    Parameters
    ----------
    seq, stamp_ns : int
        Sequence number and publication time [ns].
    trial_id : str
        Unique name of the trial (also the stem of its log files).
    event : str
        ``"start"``, ``"end"`` or ``"aborted"``.
    profile_name : str
        Name of the profile played.
    profile_hash : str
        SHA-256 of the profile file's canonical JSON, hex.
    model : str
        Model kind (``"sway"``, ``"6dof"``).
    vehicle : str
        Vehicle name.
    channels : list of str
        Input channels the profile drives, in order.
    identified : list of str
        Parameters to identify, in order.
    sample_period : float
        Profile sample period [s].
    duration : float
        Length of the trial's data window from the vehicle's trial start [s]: the lead
        time plus the profile's length.
    lead : float
        Time from the start announcement to the first command, in vehicle time [s].
    rate_factor : float
        Playback speed relative to real time [-].
    n_commands : int
        Commands in the profile (start) or sent (end, aborted).
    reason : str
        Why the trial was aborted ('' otherwise).
    design : dict
        Design metadata carried by the profile (criterion, seed, ...): string, number or
        boolean values.
    profile : str
        The profile document itself (JSON text) on ``start``, so a log is self-contained;
        '' on other events.
    """

    seq: _Count
    stamp_ns: _Count
    trial_id: Annotated[str, Meta(min_length=1, max_length=128)]
    event: Literal["start", "end", "aborted"]
    profile_name: _Str256 = ""
    profile_hash: _Str128 = ""
    model: _Str64 = ""
    vehicle: _Str256 = ""
    channels: _Names64 = []
    identified: _Names256 = []
    sample_period: _Time = 0.0
    duration: _Time = 0.0
    lead: _Time = 0.0
    rate_factor: Annotated[float, Meta(ge=1e-3, le=1e3)] = 1.0
    n_commands: _Count = 0
    reason: _Str4096 = ""
    design: Annotated[dict[str, str | _Int64 | _Float | bool], Meta(max_length=256)] = {}
    profile: str = ""

    kind: ClassVar[str] = "trial"
    _named: ClassVar[tuple[str, ...]] = ("channels", "identified")
    schema: ClassVar[dict] = _object(
        "auv_excite.Trial",
        "Trial start, end or abort, with what is played and how.",
        {
            "trial_id": {"type": "string", "minLength": 1, "maxLength": 128},
            "event": {"type": "string", "enum": list(TRIAL_EVENTS)},
            "profile_name": {"type": "string", "maxLength": 256},
            "profile_hash": {"type": "string", "maxLength": 128},
            "model": {"type": "string", "maxLength": 64},
            "vehicle": {"type": "string", "maxLength": 256},
            "channels": {"type": "array", "items": _NAME_SCHEMA, "maxItems": 64},
            "identified": {"type": "array", "items": _NAME_SCHEMA, "maxItems": 256},
            "sample_period": {"type": "number", "minimum": 0, "description": "[s]"},
            "duration": {"type": "number", "minimum": 0, "description": "[s]"},
            "lead": {"type": "number", "minimum": 0, "description": "[s]"},
            "rate_factor": {"type": "number", "minimum": 1e-3, "maximum": 1e3},
            "n_commands": {"type": "integer", "minimum": 0, "maximum": _INT64_MAX},
            "reason": {"type": "string", "maxLength": 4096},
            "design": {
                "type": "object",
                "maxProperties": 256,
                "additionalProperties": {"type": ["string", "number", "boolean"]},
            },
            "profile": {"type": "string"},
        },
        ["trial_id", "event"],
    )

    @classmethod
    def _from(cls, d: dict) -> Trial:
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["trial_id"],
            d["event"],
            d.get("profile_name", ""),
            d.get("profile_hash", ""),
            d.get("model", ""),
            d.get("vehicle", ""),
            list(d.get("channels", [])),
            list(d.get("identified", [])),
            float(d.get("sample_period", 0.0)),
            float(d.get("duration", 0.0)),
            float(d.get("lead", 0.0)),
            float(d.get("rate_factor", 1.0)),
            int(d.get("n_commands", 0)),
            d.get("reason", ""),
            dict(d.get("design", {})),
            d.get("profile", ""),
        )


class ParameterEstimate(Struct, frozen=True, forbid_unknown_fields=True):
    """One parameter's estimate.

    Parameters
    ----------
    name : str
        Parameter name (``Yv`` ...).
    estimate : float
        Estimated value [the parameter's unit].
    crlb_std : float
        Cramér-Rao lower bound standard deviation at the estimate [same unit]; may be
        ``inf`` inside Python when not identifiable, sent as ``null`` (and ``None`` given
        here is read as ``inf``).
    """

    name: _Name
    estimate: _Float
    crlb_std: Annotated[float, Meta(ge=0, lt=_FAST_FLOAT)] | None

    def __post_init__(self):
        if self.crlb_std is None:  # the wire's null
            msgspec.structs.force_setattr(self, "crlb_std", math.inf)


_PARAM_SCHEMA = {
    "type": "object",
    "properties": {
        "name": _NAME_SCHEMA,
        "estimate": _NUMBER,
        "crlb_std": {"type": ["number", "null"], "minimum": 0},
    },
    "required": ["name", "estimate", "crlb_std"],
    "additionalProperties": False,
}


class Estimate(_Message):
    """Parameter estimates from the identifier or the replay (key ``estimate``).

    The same shape is printed by ``auv-excite replay --json``.

    Parameters
    ----------
    seq, stamp_ns : int
        Sequence number and publication time [ns].
    trial_id : str
        Trial the data came from.
    final : bool
        True for the estimate on the whole trial, False for a rolling one.
    t_start, t_end : float
        Vehicle-time window of the data used [s].
    n_samples : int
        Measurement samples used.
    parameters : list of ParameterEstimate
        One entry per identified parameter, in the model's order.
    converged : bool
        Whether the estimator reported convergence.
    message : str
        The estimator's message.
    source : str
        ``"live"`` (identifier) or ``"replay"``.
    nuisances : list of ParameterEstimate
        The nuisances estimated with the parameters (``x0_<state>`` [SI], ``bias_<output>``
        [output unit], ``current_<component>`` [m/s], ``switch_<input>_<k>`` [s],
        ``process_variance_Y_w`` [N²]) with their CRLB; empty (and left out of the
        payload) when none.
    """

    seq: _Count
    stamp_ns: _Count
    trial_id: _TrialId
    final: bool
    t_start: _Time
    t_end: _Time
    n_samples: _Count
    parameters: Annotated[list[ParameterEstimate], Meta(max_length=256)]
    converged: bool
    message: _Str4096 = ""
    source: Literal["live", "replay"] = "live"
    nuisances: Annotated[list[ParameterEstimate], Meta(max_length=256)] = []

    kind: ClassVar[str] = "estimate"
    _named: ClassVar[tuple[str, ...]] = ("parameters", "nuisances")
    schema: ClassVar[dict] = _object(
        "auv_excite.Estimate",
        "Output-error estimates with their CRLB standard deviations.",
        {
            "trial_id": _TRIAL_ID,
            "final": {"type": "boolean"},
            "t_start": _TIME,
            "t_end": _TIME,
            "n_samples": {"type": "integer", "minimum": 0, "maximum": _INT64_MAX},
            "parameters": {"type": "array", "items": _PARAM_SCHEMA, "maxItems": 256},
            "converged": {"type": "boolean"},
            "message": {"type": "string", "maxLength": 4096},
            "source": {"type": "string", "enum": ["live", "replay"]},
            "nuisances": {"type": "array", "items": _PARAM_SCHEMA, "maxItems": 256},
        },
        ["trial_id", "final", "t_start", "t_end", "n_samples", "parameters", "converged"],
    )

    @classmethod
    def _from(cls, d: dict) -> Estimate:
        def entries(items):
            return [
                ParameterEstimate(
                    p["name"],
                    float(p["estimate"]),
                    math.inf if p["crlb_std"] is None else float(p["crlb_std"]),
                )
                for p in items
            ]

        params = entries(d["parameters"])
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["trial_id"],
            d["final"],
            float(d["t_start"]),
            float(d["t_end"]),
            int(d["n_samples"]),
            params,
            d["converged"],
            d.get("message", ""),
            d.get("source", "live"),
            entries(d.get("nuisances", [])),
        )

    def _dict(self) -> dict:
        d = msgspec.structs.asdict(self)
        for field_name in ("parameters", "nuisances"):
            out = []
            for p in d[field_name]:
                p = msgspec.structs.asdict(p) if isinstance(p, Struct) else dict(p)
                if not math.isfinite(p["crlb_std"]):
                    p["crlb_std"] = None
                out.append(p)
            d[field_name] = out
        if not d["nuisances"]:  # the payload of a fit without nuisances, as before
            del d["nuisances"]
        return d

    def as_dict(self) -> dict:
        """The JSON shape shared with ``replay --json`` (``crlb_std`` null when infinite)."""
        return self._dict()


class ErrorReport(_Message):
    """A payload a node refused, recorded raw (key ``errors`` and the MCAP ``errors`` channel).

    Parameters
    ----------
    seq, stamp_ns : int
        Sequence number and time the payload was refused [ns].
    node : str
        Node that refused it.
    key : str
        Key it arrived on.
    reason : str
        Which check failed (``size``, ``utf8``, ``json``, ``schema``, ``semantic``, ``key``).
    detail : str
        What exactly was wrong.
    payload_b64 : str
        The payload, base64 (truncated to 64 KiB).
    payload_len : int
        The payload's full length [bytes].
    """

    seq: _Count
    stamp_ns: _Count
    node: _Str64
    key: Annotated[str, Meta(max_length=1024)]
    reason: Annotated[str, Meta(max_length=32)]
    detail: _Str4096
    payload_b64: str
    payload_len: _Count

    kind: ClassVar[str] = "errors"
    schema: ClassVar[dict] = _object(
        "auv_excite.ErrorReport",
        "A refused payload, kept raw (base64) with the reason it was refused.",
        {
            "node": {"type": "string", "maxLength": 64},
            "key": {"type": "string", "maxLength": 1024},
            "reason": {"type": "string", "maxLength": 32},
            "detail": {"type": "string", "maxLength": 4096},
            "payload_b64": {"type": "string"},
            "payload_len": {"type": "integer", "minimum": 0, "maximum": _INT64_MAX},
        },
        ["node", "key", "reason", "detail", "payload_b64", "payload_len"],
    )

    @classmethod
    def _from(cls, d: dict) -> ErrorReport:
        return cls(
            int(d["seq"]),
            int(d["stamp_ns"]),
            d["node"],
            d["key"],
            d["reason"],
            d["detail"],
            d["payload_b64"],
            int(d["payload_len"]),
        )


#: Message class per kind.
MESSAGE_TYPES: dict[str, type] = {
    c.kind: c for c in (Command, Measurement, Truth, Trial, Estimate, ErrorReport)
}

#: msgspec's typed JSON decoder per kind: parse and check in one pass.
_DECODERS = {kind: msgspec.json.Decoder(cls) for kind, cls in MESSAGE_TYPES.items()}

#: Quantity names that matched :data:`_NAME`, kept to check a name once, not per message
#: (at most :data:`_KNOWN_NAMES_MAX`; a name beyond is matched each time it comes).
_KNOWN_NAMES: set[str] = set()
_KNOWN_NAMES_MAX = 4096


def _names_match(msg: _Message) -> bool:
    """Whether every quantity name in ``msg`` matches :data:`_NAME` (``propertyNames`` of
    the maps, ``items`` of the name lists, a parameter's ``name``)."""
    for attr in msg._named:
        names = getattr(msg, attr)
        if attr in ("parameters", "nuisances"):
            names = [p.name for p in names]
        if not names or _KNOWN_NAMES.issuperset(names):
            continue
        for name in names:
            if name not in _KNOWN_NAMES:
                if not _NAME_RE.search(name):  # re.search, as validate and jsonschema do
                    return False
                if len(_KNOWN_NAMES) < _KNOWN_NAMES_MAX:
                    _KNOWN_NAMES.add(name)
    return True


#: The encoder of every payload: compact, ASCII-only (``\uXXXX`` escapes), NaN refused; the
#: bytes are those of ``json.dumps(d, separators=(",", ":"), allow_nan=False)``.
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def schema_of(kind: str) -> dict:
    """The JSON Schema of message kind ``kind`` (one of :data:`KINDS`)."""
    if kind not in MESSAGE_TYPES:
        raise ContractError("key", f"unknown message kind {kind!r}; allowed: {KINDS}")
    return MESSAGE_TYPES[kind].schema


def schema_json(kind: str) -> bytes:
    """The schema of ``kind`` as UTF-8 JSON bytes (what MCAP registers)."""
    return json.dumps(schema_of(kind), sort_keys=True).encode()


def encode(msg: Any) -> bytes:
    """Serialise a message to its JSON payload, refusing one that :func:`decode` would refuse.

    The payload is checked as a receiver checks it (:func:`decode` without its size limit,
    which is the transport's), so a message whose fields do not fit the schema, a number
    that is not finite or an integer beyond ±2^63 raises here instead of being sent.

    Parameters
    ----------
    msg : Command, Measurement, Truth, Trial, Estimate or ErrorReport
        The message.

    Returns
    -------
    bytes
        Compact UTF-8 JSON (ASCII only), fields in declaration order.

    Raises
    ------
    ContractError
        ``kind`` ``"key"`` for an object that is no contract message, else ``"schema"``.
    """
    kind = getattr(type(msg), "kind", None)
    if kind not in MESSAGE_TYPES or not isinstance(msg, MESSAGE_TYPES[kind]):
        raise ContractError("key", f"cannot encode {type(msg).__name__}; not a contract message")
    d = msg._dict()
    try:
        data = _JSON.encode(d).encode()
    except (TypeError, ValueError) as exc:  # NaN, or a value JSON has no form for
        validate(d, MESSAGE_TYPES[kind].schema, kind)  # says which field, if it can
        raise ContractError("schema", f"{kind}: {exc}") from None
    try:
        fast = _names_match(_DECODERS[kind].decode(data))
    except MemoryError:
        raise
    except Exception:  # refused or beyond the fast path
        fast = False
    if not fast:  # the reference path decides
        _decode_reference(kind, data, max(len(data), MAX_PAYLOAD_BYTES))
    return data


def decode(kind: str, payload: bytes | bytearray | memoryview | str) -> Any:
    """Parse and validate a payload of message kind ``kind``: the wire's decoding boundary.

    Nothing a payload contains raises past this function except :class:`ContractError`.
    A payload is read in one pass by msgspec's typed decoder into the message struct, then
    its quantity names are matched (against those seen before, else :data:`_NAME`). One
    that the decoder refuses, with a name that does not match, a number of magnitude 2^63
    or more, or an integer written as a float (``"seq": 1.0``, an integer in JSON Schema
    2020-12), is read again by the reference path: the text rules of
    :mod:`auv_excite.core.documents` (size, UTF-8, JSON without NaN/Infinity, nesting
    depth, integers within ±2^63, finite numbers), then :func:`validate` against the
    schema, which accepts it or says what is wrong. Both paths accept the same payloads
    and give the same message (tests/test_contract_schema.py).

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    payload : bytes or str
        The raw payload.

    Returns
    -------
    The message struct of ``kind``.

    Raises
    ------
    ContractError
        With ``kind`` ``"size"`` (over :data:`MAX_PAYLOAD_BYTES`), ``"utf8"``, ``"json"``
        (not JSON, NaN/Infinity, or nested too deeply) or ``"schema"`` (not the schema, an
        integer beyond ±2^63 or a number beyond the floats included); ``"key"`` for an
        unknown ``kind``.

    Examples
    --------
    >>> decode("cmd", b'{"seq":0,"stamp_ns":5,"trial_id":"t","t":0.5,"u":{"delta_r":0.1}}')
    Command(seq=0, stamp_ns=5, trial_id='t', t=0.5, u={'delta_r': 0.1}, neutral=False)
    >>> decode("cmd", b'{"seq":1.0,"stamp_ns":5,"trial_id":"t","t":0.5,"u":{}}').seq
    1
    >>> try:
    ...     decode("cmd", b'{"seq":-1,"stamp_ns":5,"trial_id":"t","t":0.5,"u":{}}')
    ... except ContractError as exc:
    ...     print(exc.kind, "|", exc)
    schema | cmd.seq: -1 < minimum 0
    """
    decoder = _DECODERS.get(kind)
    if decoder is None:
        raise ContractError("key", f"unknown message kind {kind!r}; allowed: {KINDS}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ContractError(
            "size", f"{kind}: {len(payload)} bytes exceeds the limit of {MAX_PAYLOAD_BYTES}"
        )
    try:
        msg = decoder.decode(payload)
    except MemoryError:
        raise
    except Exception:  # refused or beyond the fast path: the reference path decides
        msg = None
    if msg is not None and _names_match(msg):
        return msg
    return _decode_reference(kind, payload)


def _decode_reference(
    kind: str, payload: bytes | bytearray | memoryview | str, max_bytes: int = MAX_PAYLOAD_BYTES
) -> Any:
    """:func:`decode` by the reference path: :func:`~auv_excite.core.documents.loads_json`,
    :func:`validate`, then the struct built field by field (``int()`` of an integral float)."""
    cls = MESSAGE_TYPES[kind]
    try:
        doc = loads_json(payload, what=kind, max_bytes=max_bytes, max_depth=_MAX_DEPTH)
    except DocumentError as exc:
        # the contract's refusal kinds: too deep is not JSON we read, and a number beyond
        # the range of its type breaks the schema
        reason = {"depth": "json", "number": "schema"}.get(exc.kind, exc.kind)
        raise ContractError(reason, str(exc)) from None
    try:
        validate(doc, cls.schema, f"{kind}")
        return cls._from(doc)
    except ContractError:
        raise
    except RecursionError:
        raise ContractError("depth", f"{kind}: payload is nested too deeply") from None
    except MemoryError:
        raise
    except Exception as exc:  # a value the schema let through that the message cannot hold
        raise ContractError("schema", f"{kind}: {type(exc).__name__}: {str(exc)[:200]}") from None


# --------------------------------------------------------------------------------------
# Zenoh: payload encoding and QoS per kind

#: Version of the message schemas, named in each payload's Zenoh encoding [-].
SCHEMA_VERSION = 1

#: Zenoh encoding of each kind's payloads: JSON with the kind's schema named, e.g.
#: ``application/json;auv-excite.meas/1`` (what zenoh-python 1.x writes for
#: ``zenoh.Encoding.APPLICATION_JSON.with_schema("auv-excite.meas/1")``).
ENCODINGS: dict[str, str] = {
    kind: f"application/json;auv-excite.{kind}/{SCHEMA_VERSION}" for kind in KINDS
}

#: Zenoh QoS per kind, by zenoh-python 1.x names (``zenoh.Priority`` members): commands go
#: out express (not batched) at a priority above the data's; every other kind takes Zenoh's
#: defaults (priority ``DATA``, congestion control ``DROP``, not express).
QOS: dict[str, dict[str, Any]] = {
    kind: (
        {"priority": "INTERACTIVE_HIGH", "express": True}
        if kind == "cmd"
        else {"priority": "DATA_HIGH"}  # a trial's start, end and abort ahead of the data
        if kind == "trial"
        else {}
    )
    for kind in KINDS
}


def publisher_options(kind: str) -> dict[str, Any]:
    """Keyword arguments of ``session.declare_publisher(key, **publisher_options(kind))``.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.

    Returns
    -------
    dict
        ``encoding`` (a ``zenoh.Encoding`` of :data:`ENCODINGS`); for ``cmd``
        ``priority`` (``zenoh.Priority.INTERACTIVE_HIGH``) and ``express`` (True), for
        ``trial`` ``priority`` (``zenoh.Priority.DATA_HIGH``: start, end and abort ahead
        of the measurements).

    Examples
    --------
    >>> sorted(publisher_options("cmd"))
    ['encoding', 'express', 'priority']
    >>> str(publisher_options("meas")["encoding"])
    'application/json;auv-excite.meas/1'
    """
    if kind not in KINDS:
        raise ContractError("key", f"unknown message kind {kind!r}; allowed: {KINDS}")
    qos = QOS[kind]
    opts: dict[str, Any] = {"encoding": zenoh.Encoding(ENCODINGS[kind])}
    if "priority" in qos:
        opts["priority"] = getattr(zenoh.Priority, qos["priority"])
    if "express" in qos:
        opts["express"] = bool(qos["express"])
    return opts
