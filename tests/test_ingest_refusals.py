"""Every refusal of a log and its map: exit 2, a message naming the topic/field/key and what
was found, and the log left as it was."""

import hashlib

import numpy as np
import pytest
from ingest_trials import SWAY_MAP, sway_trial, typestore, write_bag
from rosbags.rosbag2 import StoragePlugin, Writer

from auv_excite.cli.main import main
from auv_excite.ingest.mapping import MappingError, loads_map
from auv_excite.ingest.reader import LogReadError
from auv_excite.ingest.series import SeriesError, read_series


@pytest.fixture(scope="module")
def trial(sway):
    return sway_trial(sway, np.random.default_rng(2), duration=5.0)


@pytest.fixture(scope="module")
def bag(trial, tmp_path_factory):
    return write_bag(trial, tmp_path_factory.mktemp("bag") / "sway")


def _digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def _cli(bag, text, tmp_path, capsys):
    m = tmp_path / "map.toml"
    m.write_text(text)
    before = _digest(bag)
    rc = main(["estimate", "--log", str(bag), "--map", str(m)])
    err = capsys.readouterr().err
    assert _digest(bag) == before  # the log is never modified
    return rc, err


def test_a_topic_missing_from_the_log(bag, tmp_path, capsys):
    rc, err = _cli(bag, SWAY_MAP.replace('"/dvl/twist"', '"/dvl/vel"'), tmp_path, capsys)
    assert rc == 2 and "'/dvl/vel'" in err and "not in the log" in err and "/dvl/twist" in err
    with pytest.raises(SeriesError, match="not in the log"):
        read_series(bag, loads_map(SWAY_MAP.replace('"/imu/data"', '"/imu"')))


def test_a_field_that_does_not_exist(bag, tmp_path, capsys):
    text = SWAY_MAP.replace('"twist.linear.y"', '"twist.linaer.y"')
    rc, err = _cli(bag, text, tmp_path, capsys)
    assert rc == 2 and "'/dvl/twist'" in err and "'twist.linaer.y'" in err
    assert "does not exist" in err and "linear" in err  # what the message has instead
    text = SWAY_MAP.replace('field = "data"', 'field = "data[2]"')
    with pytest.raises(LogReadError, match="'/fins/rudder'.*data\\[2\\].*no list"):
        read_series(bag, loads_map(text))


def test_a_field_that_is_no_number(bag):
    text = SWAY_MAP.replace('"twist.linear.y"', '"header.frame_id"')
    with pytest.raises(SeriesError, match="'/dvl/twist'.*header.frame_id.*not a number"):
        read_series(bag, loads_map(text))


def test_a_message_that_does_not_decode(tmp_path, capsys):
    ts = typestore()
    path = tmp_path / "bad"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/fins/rudder", "std_msgs/msg/Float64", typestore=ts)
        for k in range(10):
            w.write(c, 10**18 + k * 50_000_000, b"\x00\x01\x00\x00\x01")  # truncated CDR
    m = tmp_path / "map.toml"
    m.write_text(SWAY_MAP)
    rc = main(["estimate", "--log", str(path), "--map", str(m)])
    err = capsys.readouterr().err
    assert rc == 2 and "'/dvl/twist'" in err  # missing topics first
    only_fins = SWAY_MAP.split("[outputs.v]")[0] + (
        '[outputs.v]\ntopic = "/fins/rudder"\nfield = "data"\n'
    )
    m.write_text(only_fins)
    rc = main(["estimate", "--log", str(path), "--map", str(m)])
    err = capsys.readouterr().err
    assert rc == 2 and "'/fins/rudder'" in err and "does not decode" in err
    assert "std_msgs/msg/Float64" in err


def test_an_unknown_unit(bag, tmp_path, capsys):
    rc, err = _cli(bag, SWAY_MAP.replace('unit = "deg"', 'unit = "degree"'), tmp_path, capsys)
    assert rc == 2 and "[inputs.delta_r]" in err and "'degree'" in err and "'deg'" in err
    refusal = r"\[outputs.v\]: unit 'm/s\^2' is not known for .* m/s; allowed: .*knot"
    with pytest.raises(MappingError, match=refusal):
        loads_map(SWAY_MAP.replace('unit = "m/s"', 'unit = "m/s^2"'))


def test_an_output_the_model_does_not_have(bag, tmp_path, capsys):
    text = SWAY_MAP + '[outputs.r]\ntopic = "/imu/data"\nfield = "angular_velocity.z"\n'
    rc, err = _cli(bag, text, tmp_path, capsys)
    assert rc == 2 and "[outputs.r]" in err and "no output 'r'" in err and "'vdot'" in err
    six = 'model = "6dof"\n[inputs.delta_rT]\ntopic = "/f"\nfield = "a"\n'
    six += '[outputs.vdot]\ntopic = "/imu"\nfield = "linear_acceleration.y"\n'
    with pytest.raises(MappingError, match="specific force.*f_x"):
        loads_map(six)
    with pytest.raises(MappingError, match=r"no input 'delta_x'"):
        loads_map(SWAY_MAP.replace("[inputs.delta_r]", "[inputs.delta_x]"))


def test_a_window_with_no_samples(bag, tmp_path, capsys):
    text = SWAY_MAP + "[window]\nstart = 100.0\nend = 200.0\n"
    rc, err = _cli(bag, text, tmp_path, capsys)
    assert rc == 2 and "no samples in the window [100, 200] s" in err and "'/dvl/twist'" in err
    assert "its 29 samples span" in err
    with pytest.raises(MappingError, match="end .* must be after start"):
        loads_map(SWAY_MAP + "[window]\nstart = 3.0\nend = 2.0\n")


def test_stamps_going_backwards(trial, tmp_path, capsys):
    s = trial.streams["/dvl/twist"]
    t, delay = s.t.copy(), s.delay.copy()
    # header stamps 5 and 6 swapped, the log (receive) times still in order
    s.t[5], s.t[6] = t[6], t[5]
    s.delay[5], s.delay[6] = t[5] - t[6] + delay[5], t[6] - t[5] + delay[6]
    try:
        bag = write_bag(trial, tmp_path / "back")
    finally:
        s.t[:], s.delay[:] = t, delay
    rc, err = _cli(bag, SWAY_MAP, tmp_path, capsys)
    assert rc == 2 and "'/dvl/twist'" in err and "stamps go backwards" in err
    assert "header stamps" in err


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (("scale = -1.0", "scale = 0.0"), "'scale' must be a finite non-zero number"),
        (('field = "data"', 'field = "data..x"'), "is not a path"),
        (('frame = "flu"', 'frame = "nwu"'), "frame 'nwu' is not allowed"),
        (('model = "sway"', 'model = "surge"'), "model 'surge' is not known"),
        (('vehicle = "hydrolab300"', 'vehicle = "nosuch"'), "vehicle"),
        (('unit = "deg"', 'unit = "deg"\nrate = 5'), "'rate' is for outputs"),
        (('unit = "deg"', 'unit = "deg"\ncolour = 1'), r"unknown key\(s\) \['colour'\]"),
        (('unit = "deg"', 'unit = "deg"\nstamp = "arrival"'), "stamp 'arrival' is not allowed"),
        (('model = "sway"', 'model = "sway"\noffsets = ["psi"]'), "offsets \\['psi'\\] are not"),
    ],
)
def test_map_refusals_name_the_table_and_what_is_allowed(edit, match):
    with pytest.raises(MappingError, match=match):
        loads_map(SWAY_MAP.replace(*edit))


def test_logs_that_are_not_logs(tmp_path, capsys):
    m = tmp_path / "map.toml"
    m.write_text(SWAY_MAP)
    for log, what in ((tmp_path / "nothing", "does not exist"), (tmp_path, "metadata.yaml")):
        assert main(["estimate", "--log", str(log), "--map", str(m)]) == 2
        assert what in capsys.readouterr().err
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    assert main(["estimate", "--log", str(tmp_path / "x.mcap"), "--map", str(m)]) == 2
    assert "not a readable MCAP file" in capsys.readouterr().err
    assert main(["replay", str(tmp_path)]) == 2
    assert "give --map MAP.toml" in capsys.readouterr().err


def test_the_json_result_is_never_written_into_the_log_or_over_the_map(bag, tmp_path, capsys):
    m = tmp_path / "map.toml"
    m.write_text(SWAY_MAP)
    before = _digest(bag)
    for dest in (bag / "result.json", m):
        assert main(["estimate", "--log", str(bag), "--map", str(m), "--json", str(dest)]) == 2
        assert "--json" in capsys.readouterr().err
    assert _digest(bag) == before and not (bag / "result.json").exists()
    assert m.read_text() == SWAY_MAP
