"""Vehicle files: the shipped set matches MODEL.md, and bad files are refused by name."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from auv_excite.core.errors import VehicleFileError
from auv_excite.models.vehicle import EXPECTED_UNITS, HYDRODYNAMIC_DERIVATIVES, load_vehicle
from auv_excite.models.vehicles import shipped_path

# MODEL.md §7 table (paper Table 4, rounded) and the assumed constants of §6-7.
TABLE4 = {
    "Xudot": -4.18, "Xu": -176.8, "Xuu": -4.42,
    "Yvdot": -189.9, "Yv": -1936.0, "Yvv": -2067.0,
    "Yrdot": 12.89, "Yr": 1984.5, "Yrr": 1.70,
    "Zwdot": -189.9, "Zw": -1936.0, "Zww": -2067.0,
    "Zqdot": -12.89, "Zq": -1984.5, "Zqq": -1.70,
    "Kpdot": 0.1354, "Kp": -33.04, "Kpp": 0.0661,
    "Mwdot": -12.89, "Mw": 935.9, "Mww": 2807.0,
    "Mqdot": -92.56, "Mq": -2322.8, "Mqq": -160.5,
    "Nvdot": 12.89, "Nv": -935.9, "Nvv": -2806.0,
    "Nrdot": -92.56, "Nr": -2322.8, "Nrr": -160.5,
}  # fmt: skip
ASSUMED = {"m": 185.0, "Ix": 2.8, "Iy": 90.0, "Iz": 90.0, "zG": 0.03, "U": 1.5,
           "Yuudr": 62.5, "Zuuds": -62.5, "Nuudr": -68.75, "Muuds": -68.75,
           "Kuudr": 15.6, "Kuuds": -15.6, "g": 9.81}  # fmt: skip

SHIPPED = shipped_path("hydrolab300").read_text(encoding="utf-8")


def _write(tmp_path, text: str):
    path = tmp_path / "vehicle.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _line_of(name: str) -> str:
    (line,) = [ln for ln in SHIPPED.splitlines() if re.match(rf"^{name}\s*=", ln)]
    return line


def test_shipped_vehicle_matches_model_md():
    v = load_vehicle("hydrolab300")
    for name, value in {**TABLE4, **ASSUMED}.items():
        assert v.value(name) == pytest.approx(value, rel=1e-12), name
    # Neutrally buoyant so that the trim is an exact equilibrium (MODEL.md §7).
    assert v.value("B") == pytest.approx(v.value("m") * v.value("g"), rel=1e-12)
    assert set(v.identified["6dof"]) == set(HYDRODYNAMIC_DERIVATIVES)
    assert len(v.identified["6dof"]) == 30
    assert v.identified["sway"] == ("Yvdot", "Yv", "Yvv")
    assert v.prior_fraction == 0.25
    for name, p in v.parameters.items():
        assert p.source, f"{name} has no source"
        if name in ASSUMED and name != "g":
            assert "assumed" in p.source, name


def test_prior_box_is_25_percent_of_nominal():
    v = load_vehicle()
    names = ("Yv", "Kpdot", "Mw")
    lo, hi = v.prior_bounds(names)
    nom = v.values(names)
    np.testing.assert_allclose(hi - lo, 0.5 * np.abs(nom))
    np.testing.assert_allclose(0.5 * (hi + lo), nom)


def test_user_file_round_trip(tmp_path):
    v = load_vehicle(_write(tmp_path, SHIPPED.replace("value = -1936.0", "value = -2000.0", 1)))
    assert v.value("Yv") == -2000.0
    assert v.source_path.endswith("vehicle.toml")


def test_missing_parameter_is_named(tmp_path):
    text = SHIPPED.replace(_line_of("Mqq") + "\n", "")
    with pytest.raises(VehicleFileError, match=r"missing parameter\(s\) Mqq"):
        load_vehicle(_write(tmp_path, text))


def test_unknown_parameter_is_named(tmp_path):
    text = SHIPPED + '\nYvvv = { value = 1.0, unit = "kg", source = "typo" }\n'
    with pytest.raises(VehicleFileError, match=r"unknown parameter\(s\) Yvvv"):
        load_vehicle(_write(tmp_path, text))


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_non_finite_parameter_is_named(tmp_path, bad):
    line = _line_of("Nrdot")
    text = SHIPPED.replace(line, line.replace("value = -92.56", f"value = {bad}"))
    with pytest.raises(VehicleFileError, match=rf"number {bad};.*finite"):
        load_vehicle(_write(tmp_path, text))


def test_non_numeric_parameter_is_named(tmp_path):
    line = _line_of("Kp")
    text = SHIPPED.replace(line, line.replace("value = -33.04", 'value = "-33.04"'))
    with pytest.raises(VehicleFileError, match=r"'Kp'.*number"):
        load_vehicle(_write(tmp_path, text))


def test_wrong_unit_is_named(tmp_path):
    # A quadratic derivative given the linear unit: refused, not silently misread.
    line = _line_of("Yvv")
    text = SHIPPED.replace(line, line.replace('unit = "kg/m"', 'unit = "kg/s"'))
    with pytest.raises(VehicleFileError, match=r"'Yvv'.*'kg/s'.*'kg/m'"):
        load_vehicle(_write(tmp_path, text))


def test_degrees_instead_of_radians_is_refused(tmp_path):
    line = _line_of("delta_max")
    text = SHIPPED.replace(line, 'delta_max = { value = 10.0, unit = "deg", source = "x" }')
    with pytest.raises(VehicleFileError, match="delta_max"):
        load_vehicle(_write(tmp_path, text))


def test_equivalent_unit_spellings_are_accepted(tmp_path):
    line = _line_of("Kpdot")
    text = SHIPPED.replace(line, line.replace('unit = "kg m^2/rad"', 'unit = "kg·m²/rad"'))
    assert load_vehicle(_write(tmp_path, text)).value("Kpdot") == 0.1354


def test_not_toml_and_not_found(tmp_path):
    with pytest.raises(VehicleFileError, match="not valid TOML"):
        load_vehicle(_write(tmp_path, "name = \n"))
    with pytest.raises(VehicleFileError, match="neither a shipped vehicle"):
        load_vehicle(tmp_path / "nope.toml")


def test_identified_list_with_unknown_name_is_refused(tmp_path):
    text = SHIPPED.replace('identified = ["Yvdot", "Yv", "Yvv"]', 'identified = ["Yvdot", "Yw"]')
    with pytest.raises(VehicleFileError, match=r"models\.sway.*Yw"):
        load_vehicle(_write(tmp_path, text))


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("fraction = 0.25", 'fraction = "a quarter"', r"\[prior\] fraction must be a number"),
        ("overrides = {}", 'overrides = { Yv = "x" }', r"\[prior\] overrides must be a table"),
        ('identified = ["Yvdot", "Yv", "Yvv"]', 'identified = "Yv"',
         r"\[models.sway\] identified must be a list of parameter names"),
    ],
)  # fmt: skip
def test_tables_of_the_wrong_type_are_named(tmp_path, old, new, message):
    assert old in SHIPPED
    with pytest.raises(VehicleFileError, match=message):
        load_vehicle(_write(tmp_path, SHIPPED.replace(old, new, 1)))


def test_a_prior_that_is_not_a_table_is_named(tmp_path):
    start = SHIPPED.index("[prior]")
    end = SHIPPED.index("[models.sway]")
    text = "prior = 0.25\n" + SHIPPED[:start] + SHIPPED[end:]  # a value, not a table
    with pytest.raises(VehicleFileError, match=r"\[prior\] must be a table, got 0.25"):
        load_vehicle(_write(tmp_path, text))


@pytest.mark.parametrize("name, value", [("delta_max", -0.17), ("m", 0.0), ("Iz", -1.0)])
def test_physical_ranges_are_checked(name, value):
    with pytest.raises(VehicleFileError, match=rf"{name} must be > 0"):
        load_vehicle().replace(**{name: value})


def test_a_file_that_is_not_utf8_is_named(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b"name = '\xe4'\n" + SHIPPED.encode())
    with pytest.raises(VehicleFileError, match=r"latin1\.toml.*not UTF-8 text.*UTF-8 TOML"):
        load_vehicle(path)


def test_replace_keeps_units_and_validates():
    v = load_vehicle()
    w = v.replace(Yv=-1000.0, zG=0.0)
    assert w.value("Yv") == -1000.0 and w.value("zG") == 0.0
    assert w.parameters["Yv"].unit == v.parameters["Yv"].unit
    assert v.value("Yv") == -1936.0  # the original is untouched
    with pytest.raises(VehicleFileError, match="Yw"):
        v.replace(Yw=1.0)
    with pytest.raises(VehicleFileError, match="'Yv'.*finite"):
        v.replace(Yv=math.nan)


def test_every_expected_unit_is_in_the_shipped_file():
    v = load_vehicle()
    assert set(v.parameters) == set(EXPECTED_UNITS)


def test_a_models_table_without_an_identified_list_still_loads(tmp_path):
    # Only the model without a list is refused, when it is built.
    from auv_excite.core.errors import AuvExciteError
    from auv_excite.models import build_model

    start = SHIPPED.index("identified = [\n")
    end = SHIPPED.index("]\n", start) + 2
    v = load_vehicle(_write(tmp_path, SHIPPED[:start] + SHIPPED[end:]))
    assert v.identified["6dof"] == () and build_model("sway", v)
    with pytest.raises(AuvExciteError, match="identified"):
        build_model("6dof", v)


def test_an_identified_parameter_with_nominal_zero_is_refused(tmp_path):
    line = _line_of("Yvv")
    text = SHIPPED.replace(line, line.replace("-2067.0", "0.0"))
    path = _write(tmp_path, text)
    with pytest.raises(VehicleFileError, match=r"vehicle\.toml.*'Yvv'.*nominal value 0.*non-zero"):
        load_vehicle(path)


def test_a_zero_parameter_that_is_not_identified_still_loads(tmp_path):
    line = _line_of("Yrr")  # identified by the 6-DOF model only: drop that list
    start = SHIPPED.index("identified = [\n")
    end = SHIPPED.index("]\n", start) + 2
    text = (SHIPPED[:start] + SHIPPED[end:]).replace(line, line.replace("1.70", "0.0"))
    assert load_vehicle(_write(tmp_path, text)).value("Yrr") == 0.0


@pytest.mark.parametrize("value", ["3", "true", '""', '["a"]'])
def test_a_non_string_name_is_refused(tmp_path, value):
    text = SHIPPED.replace('name = "hydrolab300"', f"name = {value}", 1)
    with pytest.raises(VehicleFileError, match=r"vehicle\.toml.*'name' must be a non-empty string"):
        load_vehicle(_write(tmp_path, text))
