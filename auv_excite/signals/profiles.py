"""The profile file: the one input format that designer, CLI and player share.

JSON, format tag ``"auv-excite.profile/1"``::

    {"format": "auv-excite.profile/1",
     "name": "sway-robust",                 # optional, default from the file name
     "model": "sway" | "6dof",
     "vehicle": "<shipped name or path>",
     "sample_period": 0.05,                 # [s]
     "channels": ["delta_r"],               # sway; 6-DOF: delta_rT, delta_rB, delta_sR,
                                            #   delta_sL, optionally X_prop
     "units": ["rad"],                      # per channel: "rad" for fins, "N" for X_prop
     "t": [0.0, 0.05, ...],                 # N sample times from 0 [s], uniform
     "u": [[...], ...],                     # N rows x channels [SI]
     "aprbs": {...},                        # optional: levels and switch times per channel
     "design": {...}}                       # optional: how the profile was made

Input row u[i] is held over [t_i, t_{i+1}); outputs are sampled at every t_i; the initial
state is rest (sway) or trim (6-DOF). A malformed profile is refused with a
:class:`~auv_excite.core.errors.ProfileError` that says where.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from auv_excite.core.documents import DocumentError, excerpt, is_number, read_json_file
from auv_excite.core.errors import AuvExciteError, ProfileError, VehicleFileError
from auv_excite.core.files import check_output_path, is_file, write_atomic
from auv_excite.models import MODEL_KINDS, Model, build_model
from auv_excite.models.vehicle import load_vehicle, vehicle_file
from auv_excite.models.vehicles import shipped_vehicles

__all__ = [
    "FORMAT",
    "Profile",
    "input_files",
    "load_profile",
    "save_profile",
    "profile_from_input",
]

FORMAT = "auv-excite.profile/1"
_UNITS = {"delta_r": "rad", "delta_rT": "rad", "delta_rB": "rad", "delta_sR": "rad",
          "delta_sL": "rad", "X_prop": "N"}  # fmt: skip
#: The input channels each model accepts.
_MODEL_CHANNELS = {"sway": ("delta_r",), "6dof": tuple(_UNITS)[1:]}
_KEYS = {"format", "name", "model", "vehicle", "sample_period", "channels", "units", "t", "u",
         "aprbs", "design"}  # fmt: skip


@dataclass(frozen=True)
class Profile:
    """A sampled multi-channel input with what it is for.

    Parameters
    ----------
    model : {"sway", "6dof"}
    vehicle : str
        Shipped vehicle name or path of a vehicle file.
    sample_period : float
        [s].
    channels : tuple of str
    t : ndarray [N]
        Sample times from 0 [s].
    u : ndarray [N, m]
        Inputs held from each sample [rad, N].
    name : str
    aprbs, design : dict
        Optional APRBS structure and design metadata (kept as written).
    """

    model: str
    vehicle: str
    sample_period: float
    channels: tuple
    t: np.ndarray
    u: np.ndarray
    name: str = "profile"
    aprbs: dict = field(default_factory=dict)
    design: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=float))
        object.__setattr__(self, "u", np.asarray(self.u, dtype=float))
        _validate(self)

    @property
    def units(self) -> tuple:
        return tuple(_UNITS[c] for c in self.channels)

    @property
    def duration(self) -> float:
        """Length of the profile, N · sample_period [s]."""
        return self.t.size * self.sample_period

    def build_model(self, **kwargs) -> Model:
        """The model this profile drives, with the profile's channels."""
        return build_model(self.model, self.vehicle, channels=self.channels, **kwargs)

    def check_bounds(self, model: Model | None = None) -> None:
        """Refuse inputs outside the actuator limits of ``model`` (default: its own)."""
        model = model or self.build_model()
        lo, hi = model.input_lower, model.input_upper
        tol = 1e-9 * np.maximum(1.0, np.abs(hi))
        for j, c in enumerate(self.channels):
            bad = np.flatnonzero((self.u[:, j] < lo[j] - tol[j]) | (self.u[:, j] > hi[j] + tol[j]))
            if bad.size:
                i = int(bad[0])
                raise ProfileError(
                    f"profile {self.name!r}: u[{i}] channel {c!r} = {self.u[i, j]:.6g} "
                    f"{_UNITS[c]} is outside the actuator limits [{lo[j]:.6g}, {hi[j]:.6g}] "
                    f"({bad.size} sample(s) out of bounds)"
                )

    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "name": self.name,
            "model": self.model,
            "vehicle": self.vehicle,
            "sample_period": self.sample_period,
            "channels": list(self.channels),
            "units": list(self.units),
            "t": self.t.tolist(),
            "u": self.u.tolist(),
            "aprbs": self.aprbs,
            "design": self.design,
        }

    def content_hash(self) -> str:
        """SHA-256 of the canonical JSON of the profile (what the player announces)."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _validate(p: Profile) -> None:
    where = f"profile {excerpt(p.name)}"
    if not isinstance(p.model, str) or p.model not in MODEL_KINDS:
        raise ProfileError(f"{where}: model {excerpt(p.model)} is not one of {list(MODEL_KINDS)}")
    dt = p.sample_period
    if not (is_number(dt) and math.isfinite(dt) and dt > 0):
        raise ProfileError(
            f"{where}: sample_period must be a positive number [s], got {excerpt(dt)}"
        )
    allowed = _MODEL_CHANNELS[p.model]
    bad = [c for c in p.channels if c not in allowed]
    if bad:
        raise ProfileError(
            f"{where}: channel(s) {excerpt(bad)} are not allowed for model {p.model!r}; "
            f"allowed: {list(allowed)}"
        )
    if not p.channels or len(set(p.channels)) != len(p.channels):
        raise ProfileError(
            f"{where}: channels {excerpt(list(p.channels))}: give one or more distinct names "
            f"from {list(allowed)}"
        )
    if p.t.ndim != 1 or p.t.size < 2:
        raise ProfileError(f"{where}: t must be a list of at least 2 times, got shape {p.t.shape}")
    if not np.all(np.isfinite(p.t)):
        i = int(np.flatnonzero(~np.isfinite(p.t))[0])
        raise ProfileError(f"{where}: t[{i}] is not finite ({p.t[i]})")
    if abs(p.t[0]) > 1e-9:
        raise ProfileError(f"{where}: t must start at 0, t[0] = {p.t[0]}")
    steps = np.diff(p.t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0])
        raise ProfileError(
            f"{where}: t is not increasing at index {i + 1} ({p.t[i]} then {p.t[i + 1]})"
        )
    off = np.abs(steps - dt) > 1e-6 * dt + 1e-9
    if np.any(off):
        i = int(np.flatnonzero(off)[0])
        raise ProfileError(
            f"{where}: t must be uniform with the sample_period {dt} s; "
            f"t[{i + 1}] - t[{i}] = {steps[i]}"
        )
    if p.u.ndim != 2 or p.u.shape != (p.t.size, len(p.channels)):
        raise ProfileError(
            f"{where}: u must be {p.t.size} rows x {len(p.channels)} channels, got shape "
            f"{p.u.shape}"
        )
    if not np.all(np.isfinite(p.u)):
        i, j = (int(k[0]) for k in np.nonzero(~np.isfinite(p.u)))
        raise ProfileError(f"{where}: u[{i}][{j}] (channel {p.channels[j]!r}) is not finite")


def _rows(value, where: str, width: int | None) -> np.ndarray:
    if not isinstance(value, list):
        raise ProfileError(f"{where}: 'u' must be a list of rows, got {type(value).__name__}")
    for i, row in enumerate(value):
        if not isinstance(row, list):
            raise ProfileError(f"{where}: u[{i}] must be a list of numbers, got {excerpt(row)}")
        if width is not None and len(row) != width:
            raise ProfileError(f"{where}: u[{i}] has {len(row)} values, expected {width} (ragged)")
        for j, v in enumerate(row):
            if not is_number(v):
                raise ProfileError(f"{where}: u[{i}][{j}] must be a number, got {excerpt(v)}")
    return np.array(value, dtype=float)


def profile_from_json(doc: dict, *, name: str = "profile", check_bounds: bool = True) -> Profile:
    """Build and validate a :class:`Profile` from its JSON object."""
    where = f"profile {excerpt(doc.get('name', name))}" if isinstance(doc, dict) else "profile"
    if not isinstance(doc, dict):
        raise ProfileError(f"{where}: the file must hold a JSON object")
    if doc.get("format") != FORMAT:
        raise ProfileError(f"{where}: format tag {excerpt(doc.get('format'))} is not {FORMAT!r}")
    unknown = set(doc) - _KEYS
    if unknown:
        raise ProfileError(
            f"{where}: unknown key(s) {excerpt(sorted(unknown))}; allowed: {sorted(_KEYS)}"
        )
    for key in ("model", "vehicle", "sample_period", "channels", "t", "u"):
        if key not in doc:
            raise ProfileError(f"{where}: missing key {key!r}")
    for key, kind, what in (
        ("model", str, f"a model name ({', '.join(MODEL_KINDS)})"),
        ("vehicle", str, "a shipped vehicle name or a vehicle TOML path"),
        ("name", str, "a name"),
        ("aprbs", dict, "an object (the APRBS levels and switch times) or null"),
        ("design", dict, "an object (how the input was made) or null"),
    ):
        value = doc.get(key)
        if value is not None and not isinstance(value, kind):
            raise ProfileError(f"{where}: {key!r} must be {what}, got {excerpt(value)}")
    channels = doc["channels"]
    if not isinstance(channels, list) or not all(isinstance(c, str) for c in channels):
        raise ProfileError(f"{where}: 'channels' must be a list of names")
    units = doc.get("units")
    # (channels of no model are left to _validate, which names the model's allowed ones)
    if units is not None and all(c in _UNITS for c in channels):
        expected = [_UNITS.get(c, "?") for c in channels]
        if units != expected:
            raise ProfileError(
                f"{where}: units {excerpt(units)} do not match channels {excerpt(channels)}; "
                f"expected {excerpt(expected)} (inputs are SI with radians)"
            )
    t = doc["t"]
    if not isinstance(t, list) or not all(is_number(v) for v in t):
        raise ProfileError(f"{where}: 't' must be a list of numbers [s]")
    prof = Profile(
        model=doc["model"],
        vehicle=str(doc["vehicle"]),
        sample_period=doc["sample_period"],
        channels=tuple(channels),
        t=np.array(t, dtype=float),
        u=_rows(doc["u"], where, len(channels)),
        name=str(doc.get("name", name)),
        aprbs=dict(doc.get("aprbs") or {}),
        design=dict(doc.get("design") or {}),
    )
    if check_bounds:
        prof.check_bounds()
    return prof


def load_profile(path, *, check_bounds: bool = True) -> Profile:
    """Read and validate a profile file (JSON, format ``auv-excite.profile/1``).

    Examples
    --------
    >>> from auv_excite.signals.designs import robust_design
    >>> p = load_profile(robust_design("sway"))
    >>> p.model, p.channels, p.u.shape, p.sample_period
    ('sway', ('delta_r',), (1200, 1), 0.05)
    """

    path = Path(path)
    try:
        doc = read_json_file(path, what=f"profile {str(path)!r}")
    except DocumentError as exc:
        hint = "; profiles are UTF-8 JSON (format auv-excite.profile/1)"
        raise ProfileError(f"{exc}{hint if exc.kind == 'utf8' else ''}") from None
    if isinstance(doc, dict) and isinstance(doc.get("vehicle"), str):
        doc["vehicle"] = _vehicle_from_file(doc["vehicle"], path.parent)
    try:
        return profile_from_json(doc, name=path.stem, check_bounds=check_bounds)
    except VehicleFileError as exc:  # the vehicle it names was moved, deleted or changed
        raise VehicleFileError(f"profile {str(path)!r}: {exc}") from None


def input_files(path, vehicle: str) -> dict[str, str]:
    """The files a command reads through the profile file ``path`` whose vehicle is
    ``vehicle`` (a loaded profile's): the profile and its vehicle file, as
    :func:`auv_excite.core.files.check_not_input` takes them."""

    return {"profile input": str(path), "vehicle file of the profile": vehicle_file(vehicle)}


def _vehicle_for_file(vehicle: str, folder: Path) -> str:
    """A vehicle file in the profile's folder (or below it) is written relative to it, so
    that the two can be moved or copied together; any other file stays absolute."""
    if _is_shipped(vehicle) or not Path(vehicle).is_absolute():
        return vehicle
    try:
        return Path(vehicle).relative_to(folder.resolve()).as_posix()
    except ValueError:
        return vehicle


def _vehicle_from_file(vehicle: str, folder: Path) -> str:
    """The vehicle a loaded profile names: a shipped name as is, a relative path looked up
    next to the profile first (as :func:`save_profile` writes it), then in the working
    folder (older profiles), and made absolute so that every node resolves it alike."""

    if _is_shipped(vehicle) or Path(vehicle).is_absolute():
        return vehicle
    for base in (folder, Path.cwd()):
        candidate = base / vehicle
        if is_file(candidate):
            return str(candidate.resolve())
    return vehicle  # build_model says that it is neither shipped nor a file


def _is_shipped(vehicle: str) -> bool:

    return vehicle in shipped_vehicles()


def save_profile(profile: Profile, path) -> Path:
    """Write ``profile`` as JSON (atomically: a temporary file, then a rename; see
    :func:`auv_excite.core.files.write_atomic`)."""

    path = check_output_path(path, "profile")
    doc = profile.to_json()
    doc["vehicle"] = _vehicle_for_file(profile.vehicle, path.parent)
    return write_atomic(path, json.dumps(doc, indent=1) + "\n", "profile")


def _vehicle_reference(vehicle) -> str:
    """What a profile writes for ``vehicle``: the shipped name or the TOML path, refused
    unless loading it gives this very vehicle back (a profile names its vehicle by file, so
    one modified in code — ``Vehicle.replace`` — or built in code would come back as
    something else, or not at all)."""

    path = vehicle.source_path
    if not path:
        raise ProfileError(
            f"vehicle {vehicle.name!r} was built in code and has no file; a profile names its "
            "vehicle by file: write it as a vehicle TOML file and build the model from that"
        )
    shipped = path == f"shipped vehicle {vehicle.name!r}"
    ref = vehicle.name if shipped else str(Path(path).resolve())
    try:
        fresh = load_vehicle(ref)
    except AuvExciteError as exc:
        raise ProfileError(f"vehicle file {ref!r} of the model no longer loads: {exc}") from None
    changed = [n for n, p in vehicle.parameters.items() if fresh.parameters[n].value != p.value]
    other = [
        what
        for what, a, b in (
            ("identified", dict(vehicle.identified), dict(fresh.identified)),
            ("prior fraction", vehicle.prior_fraction, fresh.prior_fraction),
            ("prior overrides", dict(vehicle.prior_overrides), dict(fresh.prior_overrides)),
        )
        if a != b
    ]
    if changed or other:
        raise ProfileError(
            f"the model's vehicle differs from its file {ref!r} in "
            f"{', '.join(changed + other)} (changed in code, or the file changed since it was "
            "loaded); a profile names its vehicle by file, so write the vehicle as a TOML file "
            "and build the model from that"
        )
    return ref


def profile_from_input(
    model: Model, u, dt: float, *, name: str, aprbs=None, design=None
) -> Profile:
    """A profile for ``model`` from a sampled input ``u`` [N, m] with period ``dt`` [s].

    Refused (:class:`ProfileError`) when it could not be used again: inputs outside the
    model's actuator limits, or a vehicle that its file does not reproduce.
    """
    u = np.asarray(u, dtype=float)
    prof = Profile(
        model=model.kind,
        vehicle=_vehicle_reference(model.vehicle),
        sample_period=float(dt),
        channels=model.input_names,
        t=dt * np.arange(u.shape[0]),
        u=u,
        name=name,
        aprbs=dict(aprbs or {}),
        design=dict(design or {}),
    )
    prof.check_bounds(model)
    return prof
