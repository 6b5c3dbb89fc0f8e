"""The profile file: round trip, and every malformed case refused with where it is."""

import json

import numpy as np
import pytest

from auv_excite.core.errors import ProfileError, VehicleFileError
from auv_excite.models import build_model
from auv_excite.signals.profiles import FORMAT, load_profile, profile_from_input, save_profile


def _doc(n=5, channels=("delta_r",), model="sway"):
    return {
        "format": FORMAT,
        "name": "t",
        "model": model,
        "vehicle": "hydrolab300",
        "sample_period": 0.05,
        "channels": list(channels),
        "units": ["rad"] * len(channels),
        "t": [0.05 * i for i in range(n)],
        "u": [[0.01 * i] * len(channels) for i in range(n)],
    }


def _write(tmp_path, doc):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(doc))
    return path


def test_round_trip(tmp_path):
    model = build_model("6dof")
    u = np.random.default_rng(0).uniform(-0.1, 0.1, (40, 4))
    prof = profile_from_input(model, u, 0.05, name="x", design={"seed": 3})
    path = save_profile(prof, tmp_path / "sub" / "x.json")
    back = load_profile(path)
    np.testing.assert_array_equal(back.u, u)
    np.testing.assert_allclose(back.t, 0.05 * np.arange(40))
    assert back.channels == model.input_names
    assert back.units == ("rad",) * 4
    assert back.design == {"seed": 3}
    assert back.content_hash() == prof.content_hash()
    assert back.build_model().input_names == model.input_names


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d.update(format="auv-excite.profile/2"), "format tag"),
        (lambda d: d.update(model="4dof"), "model '4dof'"),
        (lambda d: d["u"].__setitem__(2, [float("nan")]), r"p\.json.*NaN.*not JSON"),
        (lambda d: d["u"].__setitem__(3, [0.0, 0.1]), r"u\[3\] has 2 values.*ragged"),
        (lambda d: d["t"].__setitem__(3, 0.1), "not increasing at index 3"),
        (lambda d: d["t"].__setitem__(4, 0.3), "uniform"),
        (lambda d: d["u"].__setitem__(1, [0.5]), r"u\[1\].*outside the actuator limits"),
        (lambda d: d.update(channels=["delta_sR"]), "not allowed for model 'sway'"),
        (lambda d: d.update(units=["deg"]), "units"),
        (lambda d: d.pop("t"), "missing key 't'"),
        (lambda d: d.update(extra=1), "unknown key"),
        (lambda d: d["u"].__setitem__(0, ["x"]), "must be a number"),
        (lambda d: d.update(sample_period=-1), "sample_period"),
        (lambda d: d.update(model=["sway"]), "'model' must be a model name"),
        (lambda d: d.update(vehicle=3), "'vehicle' must be a shipped vehicle name"),
        (lambda d: d.update(aprbs=5), "'aprbs' must be an object"),
        (lambda d: d.update(aprbs="x"), "'aprbs' must be an object"),
        (lambda d: d.update(design=[1]), "'design' must be an object"),
    ],
)
def test_malformed_profile_is_refused_with_where(tmp_path, mutate, message):
    doc = _doc()
    mutate(doc)
    with pytest.raises(ProfileError, match=message):
        load_profile(_write(tmp_path, doc))


def test_not_json_and_missing_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ProfileError, match="not valid JSON"):
        load_profile(bad)
    with pytest.raises(ProfileError, match="cannot be read"):
        load_profile(tmp_path / "none.json")


def test_thrust_channel_bounds(tmp_path):
    doc = _doc(channels=("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop"), model="6dof")
    doc["units"] = ["rad"] * 4 + ["N"]
    for row in doc["u"]:
        row[4] = 275.0
    assert load_profile(_write(tmp_path, doc)).units[-1] == "N"
    doc["u"][2][4] = 0.0
    with pytest.raises(ProfileError, match="X_prop"):
        load_profile(_write(tmp_path, doc))


def test_a_profile_is_refused_when_it_could_not_be_used_again(tmp_path):
    from auv_excite.models.vehicle import Vehicle, load_vehicle

    u = np.zeros((20, 1))
    v = load_vehicle("hydrolab300")
    # A vehicle changed in code would come back from its file unchanged.
    with pytest.raises(ProfileError, match="differs from its file 'hydrolab300' in m, delta_max"):
        profile_from_input(
            build_model("sway", v.replace(delta_max=0.5, m=200.0)), u, 0.05, name="x"
        )
    # One built in code has no file to come back from.
    bare = Vehicle("bare", dict(v.parameters), dict(v.identified))
    with pytest.raises(ProfileError, match="built in code and has no file"):
        profile_from_input(build_model("sway", bare), u, 0.05, name="x")
    # Inputs beyond the actuator limits would be refused by every later load.
    with pytest.raises(ProfileError, match="outside the actuator limits"):
        profile_from_input(build_model("sway"), np.full((20, 1), 0.3), 0.05, name="x")
    # A vehicle file that reproduces the vehicle is named by its path and loads back.
    path = tmp_path / "copy.toml"
    path.write_text(_shipped_toml(), encoding="utf-8")
    prof = profile_from_input(build_model("sway", str(path)), u, 0.05, name="x")
    assert prof.vehicle == str(path)
    assert save_profile(prof, tmp_path / "p.json") and load_profile(tmp_path / "p.json").vehicle


def _shipped_toml() -> str:
    from auv_excite.models.vehicles import shipped_path

    return shipped_path("hydrolab300").read_text(encoding="utf-8")


def test_a_vehicle_file_in_a_folder_named_shipped_is_named_by_its_path(tmp_path):
    folder = tmp_path / "shipped_vehicles"
    folder.mkdir()
    path = folder / "mine.toml"
    path.write_text(_shipped_toml(), encoding="utf-8")
    import os

    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        prof = profile_from_input(build_model("sway", "shipped_vehicles/mine.toml"),
                                  np.zeros((20, 1)), 0.05, name="x")  # fmt: skip
    finally:
        os.chdir(here)
    assert prof.vehicle == str(path.resolve())


def test_a_profile_and_its_vehicle_file_move_together(tmp_path, monkeypatch):
    # Written next to the profile, the vehicle file is named relative to it, so the folder
    # can be copied elsewhere (another machine, say) and loaded from any working folder.
    import shutil

    bundle = tmp_path / "trial1"
    bundle.mkdir()
    (bundle / "boat.toml").write_text(_shipped_toml(), encoding="utf-8")
    model = build_model("sway", str(bundle / "boat.toml"))
    save_profile(profile_from_input(model, np.zeros((20, 1)), 0.05, name="x"), bundle / "p.json")
    assert json.loads((bundle / "p.json").read_text())["vehicle"] == "boat.toml"
    moved = shutil.copytree(bundle, tmp_path / "elsewhere" / "trial1")
    shutil.rmtree(bundle)
    monkeypatch.chdir(tmp_path)
    prof = load_profile(moved / "p.json")
    assert prof.vehicle == str((moved / "boat.toml").resolve())
    assert prof.build_model().vehicle.value("m") == model.vehicle.value("m")
    # A vehicle file elsewhere stays absolute.
    other = tmp_path / "vehicles"
    other.mkdir()
    (other / "v.toml").write_text(_shipped_toml(), encoding="utf-8")
    m2 = build_model("sway", str(other / "v.toml"))
    save_profile(profile_from_input(m2, np.zeros((20, 1)), 0.05, name="y"), moved / "q.json")
    assert json.loads((moved / "q.json").read_text())["vehicle"] == str(
        (other / "v.toml").resolve()
    )


@pytest.mark.parametrize(
    "channels, model, allowed",
    [
        (["delta_s"], "sway", "['delta_r']"),
        (["delta_sR"], "sway", "['delta_r']"),
        (
            ["delta_rT", "delta_r"],
            "6dof",
            "'delta_rT', 'delta_rB', 'delta_sR', 'delta_sL', 'X_prop'",
        ),
    ],
)
def test_an_unknown_channel_is_named_with_the_allowed_ones(tmp_path, channels, model, allowed):
    doc = _doc(channels=channels, model=model)
    with pytest.raises(ProfileError, match=r"channel\(s\) \[.*\] are not allowed") as info:
        load_profile(_write(tmp_path, doc))
    msg = str(info.value)
    assert repr(channels[-1]) in msg and allowed in msg and "units" not in msg


def test_a_profile_that_is_not_utf8_is_refused_by_name(tmp_path):
    path = tmp_path / "p_bin.json"
    path.write_bytes(b'{"format": "\xff\xfe\x00"}')
    with pytest.raises(ProfileError, match=r"p_bin\.json.*not UTF-8.*profiles are UTF-8 JSON"):
        load_profile(path)


def test_a_profile_whose_vehicle_file_is_gone_is_named_in_the_error(tmp_path):
    doc = _doc()
    doc["vehicle"] = "myveh.toml"  # written next to it once, deleted since
    path = _write(tmp_path, doc)
    with pytest.raises(VehicleFileError, match=r"profile '.*p\.json': vehicle 'myveh\.toml'"):
        load_profile(path)
