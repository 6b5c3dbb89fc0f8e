"""The mapping file (TOML): where each model input and output lives in a log.

A map names the model and vehicle and, for each model channel, the topic, the field path
into the message, its unit and an optional scale (applied after the unit conversion)::

    model = "sway"                 # or "6dof"; optional when given on the command line
    vehicle = "hydrolab300"        # shipped name or TOML path, relative to this file
    [inputs.delta_r]
    topic = "/fins/rudder"
    field = "data"                 # dotted path into the message; list items as name[0]
    unit = "deg"                   # converted to the model's SI unit (rad)
    scale = -1.0                   # applied after unit conversion (sign/frame flips)
    [outputs.v]
    topic = "/dvl/twist"
    field = "twist.linear.y"
    frame = "flu"                  # the field is the y axis of a FLU vector: v = −y

A ``[vectors.NAME]`` table maps a whole vector or orientation at once: ``frame = "flu"`` or
``"frd"`` for a body vector (``field`` names a ``geometry_msgs/Vector3``: x, y, z) whose
FRD components become ``outputs`` (three names, ``""`` to skip one); ``frame = "enu"`` or
``"ned"`` for an orientation quaternion (x, y, z, w; ``enu`` is ROS's q_ENU←FLU) whose ZYX
Euler angles in NED/FRD become ``outputs`` (``["phi", "theta", "psi"]``). A body vector
mapped to the 6-DOF model's ``f_x, f_y, f_z`` is specific force at the accelerometer, whose
``position`` [m] (in the table's body frame) the table may give.

Other keys: ``identified`` (the parameters to estimate; default the vehicle file's list),
``stamp = "auto" | "header" | "log"`` per table (``auto``: ``header.stamp`` when the
message has one, else the log time), ``rate`` [Hz] per output (a planned sensor suite for
``crlb --map``), ``offsets`` (outputs with an unknown constant offset, estimated: ``["psi"]``
for a log that does not start heading north) and ``[window]`` with ``start`` and ``end`` [s]
from the first mapped sample.

Every refusal is a :class:`MappingError` naming the table and key and what is allowed.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from auv_excite.core.documents import excerpt, is_number, loads_toml, read_toml_file
from auv_excite.core.errors import AuvExciteError
from auv_excite.ingest.frames import BODY_FRAMES, QUATERNION_FRAMES, body_vector_to_frd, unit_factor
from auv_excite.models import build_model
from auv_excite.models.accelerometer import SPECIFIC_FORCE_OUTPUTS, SixDofAccelerometerModel
from auv_excite.models.sixdof import SixDofModel
from auv_excite.models.sway import SwayModel
from auv_excite.models.vehicle import load_vehicle

__all__ = ["ChannelSource", "LogMap", "MappingError", "load_map", "parse_map"]

#: The channels a map may name, per model kind.
_MODELS = {
    "sway": {"inputs": SwayModel.all_channels, "outputs": SwayModel.output_names},
    "6dof": {
        "inputs": SixDofModel.all_channels,
        "outputs": SixDofAccelerometerModel.output_names,
    },
}
#: The states an ``[initial]`` table may set, per model kind (the 6-DOF model's without
#: position, which no output sees).
_STATES = {
    "sway": SwayModel.state_names,
    "6dof": ("phi", "theta", "psi", "u", "v", "w", "p", "q", "r"),
}
_UNITS_OF = {
    "sway": {
        "inputs": SwayModel.channel_units,
        "outputs": dict(zip(SwayModel.output_names, SwayModel.output_units)),
    },
    "6dof": {
        "inputs": SixDofModel.channel_units,
        "outputs": dict(
            zip(SixDofAccelerometerModel.output_names, SixDofAccelerometerModel.output_units)
        ),
    },
}
_TOP_KEYS = (
    "model", "vehicle", "identified", "offsets", "inputs", "outputs", "vectors", "window",
    "initial",
)  # fmt: skip
_CHANNEL_KEYS = ("topic", "field", "unit", "scale", "frame", "stamp", "rate", "bias")
_VECTOR_KEYS = ("topic", "field", "frame", "outputs", "unit", "scale", "stamp", "rate", "position")
_STAMPS = ("auto", "header", "log")
_ANGLES = ("phi", "theta", "psi")
_FIELD = re.compile(r"[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*\Z")
_AXES = {"x": 0, "y": 1, "z": 2}


class MappingError(AuvExciteError):
    """A mapping file that cannot be used: a key, value, unit or channel not allowed."""


@dataclass(frozen=True)
class ChannelSource:
    """Where one model channel lives in a log.

    Attributes
    ----------
    channel : str
        Model input or output name.
    role : {"input", "output"}
    topic : str
        Topic (channel) in the log.
    field : str
        Dotted path into the decoded message; list items as ``name[0]``.
    unit : str
        Unit of the logged value (``""`` for an orientation).
    factor : float
        SI value = ``factor`` × logged value (unit conversion, frame sign and scale).
    kind : {"scalar", "vector", "quaternion"}
        A number; the FRD component ``component`` of a body vector in ``frame``; or the
        Euler angle ``component`` (φ, θ, ψ) of an orientation in ``frame``.
    frame : str
        ``""``, a body frame (``flu``, ``frd``) or a quaternion frame (``enu``, ``ned``).
    component : int
        Axis or Euler angle index (0, 1, 2).
    stamp : {"auto", "header", "log"}
        Where the sample time comes from.
    rate : float or None
        Planned sample rate [Hz] (``crlb --map``).
    table : str
        The map table it came from, for messages (``[outputs.v]``).
    bias : float
        A known sensor bias subtracted from every value [SI, in the model's frame, after
        unit and scale] (``bias = NUMBER`` in the map; ``bias = "estimate"`` puts the
        output in the map's ``offsets`` instead).
    """

    channel: str
    role: str
    topic: str
    field: str
    unit: str
    factor: float
    kind: str = "scalar"
    frame: str = ""
    component: int = 0
    stamp: str = "auto"
    rate: float | None = None
    table: str = ""
    bias: float = 0.0

    @property
    def path(self) -> tuple:
        """The field as steps: attribute names (str) and list indexes (int)."""
        steps: list = []
        for part in self.field.split("."):
            name, *idx = part.split("[")
            steps.append(name)
            steps.extend(int(i.rstrip("]")) for i in idx)
        return tuple(steps)


@dataclass(frozen=True)
class LogMap:
    """A parsed, validated mapping file.

    Attributes
    ----------
    path : Path or None
        The file it was read from.
    model_kind : str
        ``"sway"`` or ``"6dof"``.
    vehicle : str
        Shipped vehicle name or resolved TOML path.
    identified : tuple of str or None
        Parameters to estimate (None: the vehicle file's list).
    inputs, outputs : tuple of ChannelSource
        Model inputs and outputs, in the model's channel order.
    window : tuple of (float or None, float or None)
        Start and end [s] from the first mapped sample.
    imu_position : tuple of 3 floats or None
        Accelerometer position [m], body FRD, when specific force is mapped.
    offsets : tuple of str
        Outputs with an unknown constant offset, estimated with the parameters (a heading
        that does not start at the model's ψ = 0, a sensor bias): the ``offsets`` list and
        every output with ``bias = "estimate"``.
    initial : dict of str to float, "measured" or "estimate"
        ``[initial]``: the state at the simulation start [SI], ``"measured"`` (the first
        sample of the output of that name), or ``"estimate"`` (estimated with the
        parameters); states not named start at rest (sway) or trim.
    """

    path: Path | None
    model_kind: str
    vehicle: str
    identified: tuple[str, ...] | None
    inputs: tuple[ChannelSource, ...]
    outputs: tuple[ChannelSource, ...]
    window: tuple[float | None, float | None] = (None, None)
    imu_position: tuple[float, float, float] | None = None
    offsets: tuple[str, ...] = ()
    initial: dict = field(default_factory=dict)

    @property
    def sources(self) -> tuple[ChannelSource, ...]:
        return self.inputs + self.outputs

    @property
    def topics(self) -> tuple[str, ...]:
        """The topics the map reads, each once, in order of first mention."""
        return tuple(dict.fromkeys(s.topic for s in self.sources))

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(s.channel for s in self.inputs)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(s.channel for s in self.outputs)

    def build_model(self):
        """The model the map describes: its inputs as channels; the accelerometer variant of
        the 6-DOF model when specific force is mapped."""
        identified = list(self.identified) if self.identified else None
        model = build_model(
            self.model_kind, self.vehicle, channels=self.input_names, identified=identified
        )
        if self.imu_position is None:
            return model
        return SixDofAccelerometerModel(
            model.vehicle, model.channels, model.identified, imu_position=self.imu_position
        )


def load_map(path, *, model: str | None = None) -> LogMap:
    """Read and validate a mapping file; ``model`` (from the command line) is used where the
    file names none, and must agree with it where it does."""
    path = Path(path)
    doc = read_toml_file(path, what=f"map {path}")
    return parse_map(doc, where=str(path), base=path.parent, model=model, path=path)


def loads_map(text: str, *, model: str | None = None, base=None) -> LogMap:
    """:func:`load_map` of TOML text (``base``: the folder vehicle paths are relative to)."""
    doc = loads_toml(text, what="map")
    return parse_map(doc, where="map", base=Path(base) if base else None, model=model)


def _fail(where: str, table: str, message: str):
    raise MappingError(f"{where} {table}: {message}" if table else f"{where}: {message}")


def _keys(where, table, d, allowed):
    if not isinstance(d, dict):
        _fail(where, table, f"expected a table, got {type(d).__name__}")
    bad = [k for k in d if k not in allowed]
    if bad:
        _fail(where, table, f"unknown key(s) {bad}; allowed: {list(allowed)}")


def _string(where, table, d, key, *, default=None):
    value = d.get(key, default)
    if value is None:
        _fail(where, table, f"{key!r} is missing (a string)")
    if not isinstance(value, str) or not value:
        _fail(where, table, f"{key!r} must be a non-empty string, got {excerpt(value)}")
    return value


def _number(where, table, d, key, default, *, positive=False):
    value = d.get(key, default)
    if value is None:
        return None
    if not is_number(value) or not math.isfinite(value) or value == 0 and key == "scale":
        _fail(where, table, f"{key!r} must be a finite non-zero number, got {excerpt(value)}")
    if positive and value <= 0:
        _fail(where, table, f"{key!r} must be positive, got {value}")
    return float(value)


def _field(where, table, d):
    field = _string(where, table, d, "field")
    if not _FIELD.match(field):
        _fail(
            where,
            table,
            f"field {excerpt(field)} is not a path: names joined by '.', list items as "
            "name[0] (e.g. 'twist.linear.y', 'position[2]')",
        )
    return field


def _stamp(where, table, d):
    stamp = d.get("stamp", "auto")
    if stamp not in _STAMPS:
        _fail(where, table, f"stamp {excerpt(stamp)} is not allowed; choose one of {list(_STAMPS)}")
    return stamp


def _channel_name(where, table, kind, role, name):
    allowed = _MODELS[kind][role]
    if name not in allowed:
        hint = ""
        if kind == "6dof" and name in ("udot", "vdot", "wdot"):
            hint = (
                "; an accelerometer measures specific force, not ν̇: map it to "
                f"{list(SPECIFIC_FORCE_OUTPUTS)}"
            )
        _fail(
            where,
            table,
            f"the {kind} model has no {role[:-1]} {name!r}; it has {list(allowed)}{hint}",
        )


def _scalar(where, kind, role, name, d) -> tuple[ChannelSource, bool]:
    """The channel of a ``[inputs.NAME]`` or ``[outputs.NAME]`` table, and whether its bias
    is to be estimated."""
    table = f"[{role}.{name}]"
    _keys(where, table, d, _CHANNEL_KEYS)
    _channel_name(where, table, kind, role, name)
    topic = _string(where, table, d, "topic")
    field = _field(where, table, d)
    si = _UNITS_OF[kind][role][name]
    unit = d.get("unit", si)
    if not isinstance(unit, str):
        _fail(where, table, f"unit must be a string, got {excerpt(unit)}")
    try:
        factor = unit_factor(unit, si, f"{where} {table}")
    except AuvExciteError as exc:
        raise MappingError(str(exc)) from None
    factor *= _number(where, table, d, "scale", 1.0)
    frame = d.get("frame", "")
    if frame:
        if frame not in BODY_FRAMES:
            _fail(
                where,
                table,
                f"frame {excerpt(frame)} is not allowed on one component; choose one of "
                f"{list(BODY_FRAMES)} (an orientation goes in a [vectors.*] table)",
            )
        axis = _AXES.get(field.rsplit(".", 1)[-1])
        if axis is None:
            _fail(where, table, f"with frame = {frame!r} the field must end in .x, .y or .z")
        factor *= float(body_vector_to_frd([1.0, 1.0, 1.0], frame)[axis])
    rate = _number(where, table, d, "rate", None, positive=True)
    if rate is not None and role == "inputs":
        _fail(where, table, "'rate' is for outputs (a planned sensor rate)")
    bias = d.get("bias", 0.0)
    if role == "inputs" and "bias" in d:
        _fail(where, table, "'bias' is for outputs (a sensor's offset)")
    if bias != "estimate" and not (is_number(bias) and math.isfinite(bias)):
        _fail(where, table, f"'bias' must be a finite number [SI] or \"estimate\", got "
                            f"{excerpt(bias)}")  # fmt: skip
    return ChannelSource(
        name, role[:-1], topic, field, unit, factor, stamp=_stamp(where, table, d),
        rate=rate, table=table, bias=0.0 if bias == "estimate" else float(bias),
    ), bias == "estimate"  # fmt: skip


def _vector(where, kind, name, d) -> tuple[list[ChannelSource], tuple | None]:
    table = f"[vectors.{name}]"
    _keys(where, table, d, _VECTOR_KEYS)
    topic = _string(where, table, d, "topic")
    field = _field(where, table, d)
    frame = d.get("frame")
    allowed = BODY_FRAMES + QUATERNION_FRAMES
    if frame not in allowed:
        _fail(
            where,
            table,
            f"frame {excerpt(frame)} is not allowed; choose a body frame {list(BODY_FRAMES)} "
            f"(a vector) or a world frame {list(QUATERNION_FRAMES)} (an orientation)",
        )
    names = d.get("outputs")
    if (
        not isinstance(names, list)
        or len(names) != 3
        or not all(isinstance(n, str) for n in names)
        or not any(names)
    ):
        _fail(
            where,
            table,
            "'outputs' must list 3 output names, one per component ('' to skip one), "
            f"got {excerpt(names)}",
        )
    used = [n for n in names if n]
    for n in used:
        _channel_name(where, table, kind, "outputs", n)
    quaternion = frame in QUATERNION_FRAMES
    stamp = _stamp(where, table, d)
    rate = _number(where, table, d, "rate", None, positive=True)
    scale = _number(where, table, d, "scale", 1.0)
    units = _UNITS_OF[kind]["outputs"]
    if quaternion:
        if any(n not in _ANGLES for n in used):
            _fail(where, table, f"an orientation gives {list(_ANGLES)}; got outputs {used}")
        for key in ("unit", "scale", "position"):
            if key in d:
                _fail(where, table, f"{key!r} does not apply to an orientation")
        unit, factor = "", 1.0
    else:
        sis = {units[n] for n in used}
        if len(sis) != 1 or any(n in _ANGLES for n in used):
            _fail(where, table, f"a vector's outputs must share one unit; got {used}")
        si = sis.pop()
        unit = d.get("unit", si)
        if not isinstance(unit, str):
            _fail(where, table, f"unit must be a string, got {excerpt(unit)}")
        try:
            factor = unit_factor(unit, si, f"{where} {table}") * scale
        except AuvExciteError as exc:
            raise MappingError(str(exc)) from None
    position = None
    if "position" in d:
        pos = d["position"]
        if not set(used) <= set(SPECIFIC_FORCE_OUTPUTS):
            _fail(where, table, f"'position' is the accelerometer's; outputs {used} are not "
                  f"specific force {list(SPECIFIC_FORCE_OUTPUTS)}")  # fmt: skip
        if not (isinstance(pos, list) and len(pos) == 3 and all(is_number(p) for p in pos)):
            _fail(where, table, f"'position' must be 3 numbers [m], got {excerpt(pos)}")
        if not all(math.isfinite(p) for p in pos):
            _fail(where, table, f"'position' must be finite, got {pos}")
        position = tuple(float(c) for c in body_vector_to_frd(pos, frame))
    out = [
        ChannelSource(
            n,
            "output",
            topic,
            field,
            unit,
            factor,
            "quaternion" if quaternion else "vector",
            frame,
            i,
            stamp,
            rate,
            table,
        )  # fmt: skip
        for i, n in enumerate(names)
        if n
    ]
    return out, position


def parse_map(doc: dict, *, where: str = "map", base=None, model=None, path=None) -> LogMap:
    """Validate a parsed mapping document (see the module docstring)."""
    _keys(where, "", doc, _TOP_KEYS)
    kind = doc.get("model", model)
    if kind is None:
        _fail(where, "", f"no model: give model = one of {list(_MODELS)} (or --model)")
    if kind not in _MODELS:
        _fail(where, "", f"model {excerpt(kind)} is not known; choose one of {list(_MODELS)}")
    if model is not None and kind != model:
        _fail(where, "", f"the map is for the {kind!r} model, not {model!r}")
    vehicle = doc.get("vehicle", "hydrolab300")
    if not isinstance(vehicle, str) or not vehicle:
        _fail(where, "", f"vehicle must be a shipped name or a TOML path, got {excerpt(vehicle)}")
    if base is not None and (vehicle.endswith(".toml") or "/" in vehicle):
        vehicle = str((Path(base) / vehicle).resolve())
    try:
        load_vehicle(vehicle)
    except AuvExciteError as exc:
        _fail(where, "", f"vehicle: {exc}")
    identified = doc.get("identified")
    if identified is not None and not (
        isinstance(identified, list) and identified and all(isinstance(n, str) for n in identified)
    ):
        _fail(where, "", f"identified must be a list of parameter names, got {excerpt(identified)}")
    by_name: dict[str, ChannelSource] = {}
    inputs: dict[str, ChannelSource] = {}
    bias_estimated: list[str] = []
    position = None
    for role in ("inputs", "outputs"):
        tables = doc.get(role, {})
        _keys(where, f"[{role}]", tables, tuple(tables) if isinstance(tables, dict) else ())
        for name, d in tables.items():
            src, estimated = _scalar(where, kind, role, name, d)
            (inputs if role == "inputs" else by_name)[name] = src
            if estimated:
                bias_estimated.append(name)
    vectors = doc.get("vectors", {})
    _keys(where, "[vectors]", vectors, tuple(vectors) if isinstance(vectors, dict) else ())
    for name, d in vectors.items():
        srcs, pos = _vector(where, kind, name, d)
        for s in srcs:
            if s.channel in by_name:
                _fail(
                    where,
                    s.table,
                    f"output {s.channel!r} is also mapped in {by_name[s.channel].table}",
                )
            by_name[s.channel] = s
        position = pos if pos is not None else position
    if not inputs:
        _fail(
            where,
            "",
            f"no [inputs.*] table; the {kind} model's inputs are {list(_MODELS[kind]['inputs'])}",
        )
    if not by_name:
        _fail(
            where,
            "",
            f"no outputs mapped; the {kind} model's outputs are {list(_MODELS[kind]['outputs'])}",
        )
    if any(n in SPECIFIC_FORCE_OUTPUTS for n in by_name) and position is None:
        position = (0.0, 0.0, 0.0)
    offsets = doc.get("offsets", [])
    if not (isinstance(offsets, list) and all(isinstance(n, str) for n in offsets)):
        _fail(where, "", f"offsets must be a list of output names, got {excerpt(offsets)}")
    unmapped = [n for n in offsets if n not in by_name]
    if unmapped:
        _fail(where, "", f"offsets {unmapped} are not mapped outputs; mapped: {list(by_name)}")
    offsets = [*offsets, *bias_estimated]
    initial = doc.get("initial", {})
    if not isinstance(initial, dict):
        _fail(where, "[initial]", f"expected a table of STATE = value, got {excerpt(initial)}")
    states = _STATES[kind]
    for state, value in initial.items():
        if state not in states:
            _fail(where, "[initial]", f"the {kind} model has no state {state!r}; its states "
                                      f"are {list(states)}")  # fmt: skip
        if value == "estimate":
            continue
        if value == "measured":
            if state not in by_name:
                _fail(where, "[initial]", f"{state} = \"measured\" needs output {state!r} "
                                          f"mapped; mapped: {list(by_name)}")  # fmt: skip
        elif not (is_number(value) and math.isfinite(value)):
            _fail(where, "[initial]", f"{state} must be a finite number [SI], \"measured\" or "
                                      f"\"estimate\", "
                                      f"got {excerpt(value)}")  # fmt: skip
    window = doc.get("window", {})
    _keys(where, "[window]", window, ("start", "end"))
    start = _number(where, "[window]", {"start": window.get("start")}, "start", None)
    end = _number(where, "[window]", {"end": window.get("end")}, "end", None)
    for key, value in (("start", start), ("end", end)):
        if value is not None and value < 0:
            _fail(where, "[window]", f"{key} must be >= 0 [s], got {value}")
    if start is not None and end is not None and not end > start:
        _fail(where, "[window]", f"end ({end} s) must be after start ({start} s)")
    order = _MODELS[kind]
    return LogMap(
        path=Path(path) if path else None,
        model_kind=kind,
        vehicle=vehicle,
        identified=tuple(identified) if identified else None,
        inputs=tuple(inputs[n] for n in order["inputs"] if n in inputs),
        outputs=tuple(by_name[n] for n in order["outputs"] if n in by_name),
        window=(start, end),
        imu_position=position,
        offsets=tuple(dict.fromkeys(offsets)),
        initial={k: (v if isinstance(v, str) else float(v)) for k, v in initial.items()},
    )
