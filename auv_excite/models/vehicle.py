"""Vehicle parameter sets: loading, validation, prior box.

A vehicle file is TOML (see ``auv_excite/models/vehicles/hydrolab300.toml``). Each parameter is
``name = { value = ..., unit = "...", source = "..." }``; values are SI with radians.
The unit of every parameter is checked against :data:`EXPECTED_UNITS`, so that a file
written in, say, degrees or with a typo in a name is refused, not silently misread.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from auv_excite.core.documents import DocumentError, excerpt, is_number, loads_toml, read_toml_file
from auv_excite.core.errors import VehicleFileError
from auv_excite.core.files import is_file
from auv_excite.models.vehicles import shipped_path, shipped_vehicles

__all__ = [
    "EXPECTED_UNITS",
    "Parameter",
    "Vehicle",
    "load_vehicle",
    "loads_vehicle",
    "vehicle_file",
]

_ADDED_MASS = {
    "Xudot": "kg",
    "Yvdot": "kg",
    "Yrdot": "kg m/rad",
    "Zwdot": "kg",
    "Zqdot": "kg m/rad",
    "Kpdot": "kg m^2/rad",
    "Mwdot": "kg m",
    "Mqdot": "kg m^2/rad",
    "Nvdot": "kg m",
    "Nrdot": "kg m^2/rad",
}
_LINEAR = {
    "Xu": "kg/s",
    "Yv": "kg/s",
    "Yr": "kg m/(s rad)",
    "Zw": "kg/s",
    "Zq": "kg m/(s rad)",
    "Kp": "kg m^2/(s rad)",
    "Mw": "kg m/s",
    "Mq": "kg m^2/(s rad)",
    "Nv": "kg m/s",
    "Nr": "kg m^2/(s rad)",
}
_QUADRATIC = {
    "Xuu": "kg/m",
    "Yvv": "kg/m",
    "Yrr": "kg m/rad^2",
    "Zww": "kg/m",
    "Zqq": "kg m/rad^2",
    "Kpp": "kg m^2/rad^2",
    "Mww": "kg",
    "Mqq": "kg m^2/rad^2",
    "Nvv": "kg",
    "Nrr": "kg m^2/rad^2",
}
_KNOWN = {
    "m": "kg",
    "Ix": "kg m^2",
    "Iy": "kg m^2",
    "Iz": "kg m^2",
    "xG": "m",
    "yG": "m",
    "zG": "m",
    "xB": "m",
    "yB": "m",
    "zB": "m",
    "g": "m/s^2",
    "B": "N",
    "U": "m/s",
    "Yuudr": "kg/(m rad)",
    "Zuuds": "kg/(m rad)",
    "Nuudr": "kg/rad",
    "Muuds": "kg/rad",
    "Kuudr": "kg/rad",
    "Kuuds": "kg/rad",
    "delta_max": "rad",
    "X_prop_band": "N",
}

#: Every parameter a vehicle file must define, with the unit the models expect.
EXPECTED_UNITS: Mapping[str, str] = MappingProxyType(
    {**_ADDED_MASS, **_LINEAR, **_QUADRATIC, **_KNOWN}
)

# Physical ranges: a mass, inertia, gravity, buoyancy or fin travel must be positive, the
# cruise speed and the thrust band may be zero (a vehicle at rest, thrust held).
_POSITIVE = ("m", "Ix", "Iy", "Iz", "g", "B", "delta_max")
_NON_NEGATIVE = ("U", "X_prop_band")

#: The 30 hydrodynamic derivatives of the 6-DOF model (MODEL.md §7), in table order.
HYDRODYNAMIC_DERIVATIVES: tuple[str, ...] = (*_ADDED_MASS, *_LINEAR, *_QUADRATIC)


def _normalise_unit(unit: str) -> str:
    return unit.replace("²", "^2").replace("·", " ").replace("*", " ").replace(" ", "")


@dataclass(frozen=True)
class Parameter:
    """One vehicle parameter.

    Parameters
    ----------
    name : str
        SNAME-style name, e.g. ``"Yvv"`` for Y_{v|v|}.
    value : float
        Nominal value [in ``unit``, SI with radians].
    unit : str
        Unit as written in the file, e.g. ``"kg m/(s rad)"``.
    source : str
        Where the number comes from ("paper Table 4", "assumed ...").
    """

    name: str
    value: float
    unit: str
    source: str

    def __post_init__(self):
        if not is_number(self.value):
            raise VehicleFileError(
                f"parameter {excerpt(self.name)}: value must be a number, got {excerpt(self.value)}"
            )
        if not math.isfinite(self.value):
            raise VehicleFileError(
                f"parameter {excerpt(self.name)}: value must be finite, got {excerpt(self.value)}"
            )
        expected = EXPECTED_UNITS.get(self.name)
        if expected is not None and _normalise_unit(self.unit) != _normalise_unit(expected):
            raise VehicleFileError(
                f"parameter {excerpt(self.name)}: unit {excerpt(self.unit)} is not the expected "
                f"{expected!r} (values are SI with radians)"
            )
        object.__setattr__(self, "value", float(self.value))


@dataclass(frozen=True)
class Vehicle:
    """A complete, validated vehicle parameter set.

    Parameters
    ----------
    name : str
        Vehicle name (also the Zenoh key prefix component ``auv/<name>/...``).
    parameters : Mapping[str, Parameter]
        Every parameter of :data:`EXPECTED_UNITS`.
    identified : Mapping[str, tuple[str, ...]]
        Per model kind (``"sway"``, ``"6dof"``), the parameters to identify, in order.
    prior_fraction : float
        Half-width of the uniform prior box as a fraction of ``|nominal|`` [-].
    prior_overrides : Mapping[str, float]
        Per-parameter fractions that replace ``prior_fraction`` [-].
    description, source_path : str
        Free text; the file the set was read from ("" when built in code).
    """

    name: str
    parameters: Mapping[str, Parameter]
    identified: Mapping[str, tuple[str, ...]]
    prior_fraction: float = 0.25
    prior_overrides: Mapping[str, float] = field(default_factory=dict)
    description: str = ""
    source_path: str = ""

    def __post_init__(self):
        who = f"vehicle {excerpt(self.name)}"
        missing = [n for n in EXPECTED_UNITS if n not in self.parameters]
        if missing:
            raise VehicleFileError(
                f"{who}: missing parameter(s) {', '.join(missing)}; "
                f"every one of {', '.join(EXPECTED_UNITS)} is required"
            )
        unknown = [n for n in self.parameters if n not in EXPECTED_UNITS]
        if unknown:
            raise VehicleFileError(
                f"{who}: unknown parameter(s) {_names(unknown)}; "
                f"allowed names are {', '.join(EXPECTED_UNITS)}"
            )
        for names, zero_ok in ((_POSITIVE, False), (_NON_NEGATIVE, True)):
            for n in names:
                v = self.parameters[n].value
                if not (v >= 0 if zero_ok else v > 0):
                    raise VehicleFileError(
                        f"{who}: {n} must be {'>=' if zero_ok else '>'} 0 "
                        f"[{EXPECTED_UNITS[n]}], got {v!r}"
                    )
        if not (0.0 <= self.prior_fraction < 1.0):
            raise VehicleFileError(
                f"{who}: prior fraction must be in [0, 1), got {self.prior_fraction}"
            )
        for n, f in self.prior_overrides.items():
            if n not in self.parameters:
                raise VehicleFileError(f"{who}: prior override for unknown {excerpt(n)}")
            if not (is_number(f) and 0.0 <= f < 1.0):
                raise VehicleFileError(
                    f"{who}: prior override {_key(n)} = {excerpt(f)} must be in [0, 1)"
                )
        for kind, names in self.identified.items():
            bad = [n for n in names if n not in self.parameters]
            if bad:
                raise VehicleFileError(
                    f"{who}: [models.{_key(kind)}] identifies unknown parameter(s) {_names(bad)}"
                )
            if len(set(names)) != len(names):
                raise VehicleFileError(f"{who}: [models.{_key(kind)}] lists a parameter twice")
        object.__setattr__(self, "parameters", MappingProxyType(dict(self.parameters)))
        object.__setattr__(
            self, "identified", MappingProxyType({k: tuple(v) for k, v in self.identified.items()})
        )
        object.__setattr__(self, "prior_overrides", MappingProxyType(dict(self.prior_overrides)))

    def value(self, name: str) -> float:
        """Nominal value of parameter ``name`` [SI]."""
        try:
            return self.parameters[name].value
        except KeyError:
            raise VehicleFileError(
                f"vehicle {excerpt(self.name)} has no parameter {excerpt(name)}"
            ) from None

    def values(self, names) -> np.ndarray:
        """Nominal values of ``names`` as an array [SI]."""
        return np.array([self.value(n) for n in names], dtype=float)

    def prior_bounds(self, names) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper edges of the uniform prior box for ``names`` [SI]."""
        nominal = self.values(names)
        frac = np.array([self.prior_overrides.get(n, self.prior_fraction) for n in names])
        half = frac * np.abs(nominal)
        return nominal - half, nominal + half

    def replace(self, **values: float) -> Vehicle:
        """A copy with some parameter values replaced (units and sources kept)."""
        params = dict(self.parameters)
        for n, v in values.items():
            if n not in params:
                raise VehicleFileError(
                    f"vehicle {excerpt(self.name)} has no parameter {excerpt(n)}"
                )
            p = params[n]
            params[n] = Parameter(n, v, p.unit, p.source + " (replaced)")
        return Vehicle(
            self.name,
            params,
            self.identified,
            self.prior_fraction,
            self.prior_overrides,
            self.description,
            self.source_path,
        )


def _parse(doc: dict, where: str) -> Vehicle:
    try:
        name = doc["name"]
    except KeyError:
        raise VehicleFileError(f"{where}: no top-level 'name'") from None
    if not isinstance(name, str) or not name.strip():
        raise VehicleFileError(
            f"{where}: 'name' must be a non-empty string (quoted, e.g. name = \"my_auv\"), "
            f"got {excerpt(name)}"
        )
    raw = doc.get("parameters")
    if not isinstance(raw, dict):
        raise VehicleFileError(f"{where}: no [parameters] table")
    params = {}
    for pname, entry in raw.items():
        if not isinstance(entry, dict) or "value" not in entry or "unit" not in entry:
            raise VehicleFileError(
                f"{where}: parameter {excerpt(pname)} must be a table with 'value', 'unit' "
                f"and 'source', got {excerpt(entry)}"
            )
        extra = set(entry) - {"value", "unit", "source"}
        if extra:
            raise VehicleFileError(
                f"{where}: parameter {excerpt(pname)} has unknown key(s) {excerpt(sorted(extra))}; "
                "allowed: value, unit, source"
            )
        try:
            params[pname] = Parameter(
                pname, entry["value"], str(entry["unit"]), str(entry.get("source", ""))
            )
        except VehicleFileError as exc:
            raise VehicleFileError(f"{where}: {exc}") from None
    prior = doc.get("prior", {})
    if not isinstance(prior, dict):
        raise VehicleFileError(f"{where}: [prior] must be a table, got {excerpt(prior)}")
    fraction = prior.get("fraction", 0.25)
    if not is_number(fraction):
        raise VehicleFileError(
            f"{where}: [prior] fraction must be a number in [0, 1), got {excerpt(fraction)}"
        )
    overrides = prior.get("overrides", {})
    if not isinstance(overrides, dict) or not all(is_number(v) for v in overrides.values()):
        raise VehicleFileError(
            f"{where}: [prior] overrides must be a table of name = fraction in [0, 1), "
            f"got {excerpt(overrides)}"
        )
    models = doc.get("models", {})
    if not isinstance(models, dict) or not all(isinstance(v, dict) for v in models.values()):
        raise VehicleFileError(
            f"{where}: [models] must hold one table per model ([models.sway], "
            f"[models.6dof]), got {excerpt(models)}"
        )
    identified = {}
    for kind, table in models.items():
        names = table.get("identified", [])  # absent: build_model says what is missing
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise VehicleFileError(
                f"{where}: [models.{_key(kind)}] identified must be a list of parameter names, "
                f"got {excerpt(names)}"
            )
        # An identified parameter with nominal 0 has an empty prior box (a fraction of |0|)
        # and no relative CRLB; refused here, where the file is known (Vehicle.replace may
        # still zero a parameter in code, e.g. to switch damping off).
        for n in names:
            entry = params.get(n)
            if entry is not None and entry.value == 0.0:
                raise VehicleFileError(
                    f"{where}: parameter {excerpt(n)} is identified in [models.{_key(kind)}] "
                    "but has nominal value 0; the prior box (a fraction of |nominal|) would be "
                    "empty and the relative CRLB undefined. Give it a non-zero nominal "
                    f"value, or leave it out of [models.{_key(kind)}] identified"
                )
        identified[kind] = tuple(names)
    try:
        return Vehicle(
            name=name,
            parameters=params,
            identified=identified,
            prior_fraction=float(fraction),
            prior_overrides=dict(overrides),
            description=str(doc.get("description", "")),
            source_path=where,
        )
    except VehicleFileError as exc:
        raise VehicleFileError(f"{where}: {exc}") from None


def _key(key: str) -> str:
    """A table or key name of the file as written in a message: as is when short and
    printable, else as :func:`~auv_excite.core.documents.excerpt` shows it."""
    return key if key.isprintable() and len(key) <= 40 else excerpt(key)


def _names(names) -> str:
    """Names of the file, comma separated, the first 10 of them."""
    names = list(names)
    more = f" and {len(names) - 10} more" if len(names) > 10 else ""
    return ", ".join(_key(n) for n in names[:10]) + more


def vehicle_file(name_or_path: str | Path) -> str:
    """The file :func:`load_vehicle` reads for ``name_or_path``: a shipped vehicle's own
    file, or the path itself (an input no command may write over)."""

    text = str(name_or_path)
    return str(shipped_path(text)) if text in shipped_vehicles() else text


def loads_vehicle(data: bytes | str, *, where: str = "vehicle document") -> Vehicle:
    """Parse a vehicle parameter set from the text of a TOML file (a log's attachment, say).

    Parameters
    ----------
    data : bytes or str
        The TOML document, written like the shipped vehicles' files (UTF-8).
    where : str
        What the document is, for error messages.

    Raises
    ------
    VehicleFileError
        As :func:`load_vehicle`.

    Examples
    --------
    >>> text = open(vehicle_file("hydrolab300"), "rb").read()
    >>> loads_vehicle(text, where="a copy").name
    'hydrolab300'
    """
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    try:
        doc = loads_toml(raw, what=where)
    except DocumentError as exc:
        hint = "; vehicle files are UTF-8 TOML" if exc.kind == "utf8" else ""
        raise VehicleFileError(f"{exc}{hint}") from None
    return _parse(doc, where)


def load_vehicle(name_or_path: str | Path | Vehicle = "hydrolab300") -> Vehicle:
    """Load a vehicle parameter set.

    Parameters
    ----------
    name_or_path : str, Path or Vehicle
        The name of a shipped vehicle (``"hydrolab300"``), or the path of a TOML file
        written like it. A :class:`Vehicle` is returned unchanged.

    Raises
    ------
    VehicleFileError
        If the file is not found, is not TOML, or has a missing, unknown or non-finite
        parameter, or a unit other than the expected one; the message names it.

    Examples
    --------
    >>> v = load_vehicle("hydrolab300")
    >>> v.name
    'hydrolab300'
    """

    if isinstance(name_or_path, Vehicle):
        return name_or_path
    text = str(name_or_path)
    try:
        if text in shipped_vehicles():
            where = f"shipped vehicle {excerpt(text)}"
            doc = loads_toml(shipped_path(text).read_bytes(), what=where)
        else:
            path = Path(text)
            if not is_file(path):
                raise VehicleFileError(
                    f"vehicle {excerpt(text)} is neither a shipped vehicle "
                    f"({', '.join(shipped_vehicles())}) nor an existing file"
                )
            where = str(path)
            doc = read_toml_file(path, what=where)
    except DocumentError as exc:
        hint = "; vehicle files are UTF-8 TOML" if exc.kind == "utf8" else ""
        raise VehicleFileError(f"{exc}{hint}") from None
    return _parse(doc, where)
