"""Outputs never overwrite inputs: every command refuses, before any work (exit 2), an output
path that is one of its input files, also through a symbolic or a hard link; the input's
bytes are unchanged afterwards."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from auv_excite.cli.main import main
from auv_excite.core.files import OutputPathError, check_not_input, same_file
from auv_excite.models.vehicles import shipped_path
from auv_excite.signals.profiles import FORMAT

N = 20  # samples of the test profile


def _profile(folder: Path, name: str = "P.json", vehicle: str = "hydrolab300") -> Path:
    doc = {
        "format": FORMAT,
        "model": "sway",
        "vehicle": vehicle,
        "sample_period": 0.05,
        "channels": ["delta_r"],
        "units": ["rad"],
        "t": [0.05 * i for i in range(N)],
        "u": [[0.02 * (i % 2)] for i in range(N)],
    }
    path = folder / name
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def _vehicle(folder: Path, name: str = "V.toml") -> Path:
    path = folder / name
    path.write_text(shipped_path("hydrolab300").read_text(encoding="utf-8"), encoding="utf-8")
    return path


def _link(target: Path, kind: str) -> Path:
    """``target`` itself, or a symbolic or hard link to it beside it."""
    if kind == "same":
        return target
    link = target.with_name(f"{kind}-{target.name}")
    (os.symlink if kind == "symlink" else os.link)(target, link)
    return link


def _refused(capsys, argv, inputs, *, message):
    """Run ``auv-excite argv``: exit 2, one line naming the clash, the inputs unchanged."""
    before = {p: p.read_bytes() for p in inputs}
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is the same file as the" in err, err
    assert message in err and "write the result to another file" in err, err
    for p, data in before.items():
        assert p.read_bytes() == data, p
    return err


LINKS = ["same", "symlink", "hardlink"]


# --- evaluate, estimate: --json ------------------------------------------------------------


@pytest.mark.parametrize("kind", LINKS)
def test_evaluate_json_over_its_profile_is_refused(tmp_path, capsys, kind):
    p = _profile(tmp_path)
    out = _link(p, kind)
    err = _refused(capsys, ["evaluate", p, "--runs", "2", "--json", out], [p],
                   message="the profile input")  # fmt: skip
    assert ("(a link to it)" in err) == (kind != "same")


def test_evaluate_json_over_the_profiles_vehicle_file_is_refused(tmp_path, capsys):
    v = _vehicle(tmp_path)
    p = _profile(tmp_path, vehicle="V.toml")
    _refused(capsys, ["evaluate", p, "--runs", "2", "--json", v], [p, v],
             message="the vehicle file of the profile")  # fmt: skip


@pytest.mark.parametrize("kind", LINKS)
def test_estimate_json_over_its_profile_is_refused(tmp_path, capsys, kind):
    p = _profile(tmp_path)
    out = _link(p, kind)
    _refused(capsys, ["estimate", p, "--synthetic", "1", "--json", out], [p],
             message="the profile input")  # fmt: skip


@pytest.mark.parametrize("kind", LINKS)
def test_estimate_json_over_its_measurement_file_is_refused(tmp_path, capsys, kind):
    p = _profile(tmp_path)
    m = tmp_path / "M.csv"
    m.write_text("t,v,vdot\n" + "".join(f"{0.05 * i},0,0\n" for i in range(N)), encoding="utf-8")
    _refused(capsys, ["estimate", p, m, "--json", _link(m, kind)], [p, m],
             message="the measurement input")  # fmt: skip


# --- replay: --rrd ------------------------------------------------------------------------


@pytest.mark.parametrize("kind", LINKS)
def test_replay_rrd_over_the_trial_log_is_refused(tmp_path, capsys, kind):
    log = tmp_path / "L.mcap"
    log.write_bytes(b"\x89MCAP0\r\n the only log of the trial")
    _refused(capsys, ["replay", log, "--rrd", _link(log, kind)], [log],
             message="the trial log")  # fmt: skip


# --- signal, design: --out, --checkpoint --------------------------------------------------


@pytest.mark.parametrize("kind", LINKS)
def test_signal_out_over_its_vehicle_file_is_refused(tmp_path, capsys, kind):
    v = _vehicle(tmp_path)
    out = _link(v, kind)
    _refused(capsys, ["signal", "aprbs", "--model", "sway", "--vehicle", v, "--out", out], [v],
             message="the --vehicle file")  # fmt: skip


@pytest.mark.parametrize("kind", LINKS)
def test_design_out_over_a_warm_start_profile_is_refused(tmp_path, capsys, kind):
    w = _profile(tmp_path, "W.json")
    argv = ["design", "--warm-start", w, "--iterations", "1", "--quiet", "--out", _link(w, kind)]
    _refused(capsys, argv, [w], message="the --warm-start profile")


def test_design_out_over_its_vehicle_file_is_refused(tmp_path, capsys):
    v = _vehicle(tmp_path)
    argv = ["design", "--vehicle", v, "--iterations", "1", "--quiet", "--out", v]
    _refused(capsys, argv, [v], message="the --vehicle file")


@pytest.mark.parametrize("kind", LINKS)
def test_design_checkpoint_over_its_vehicle_file_is_refused(tmp_path, capsys, kind):
    v = _vehicle(tmp_path)
    out = tmp_path / "out.json"
    argv = ["design", "--vehicle", v, "--iterations", "1", "--quiet", "--out", out,
            "--checkpoint", _link(v, kind), "--resume"]  # fmt: skip
    _refused(capsys, argv, [v], message="the --vehicle file")
    assert not out.exists()


def test_design_out_and_checkpoint_in_one_file_are_refused(tmp_path, capsys):
    ck = tmp_path / "ck.npz"
    ck.write_bytes(b"an earlier run's state")
    argv = ["design", "--iterations", "1", "--quiet", "--out", ck, "--checkpoint", ck, "--resume"]
    _refused(capsys, argv, [ck], message="the --checkpoint file")


# --- reproduce: the --out folder's files vs the --designs profiles ------------------------


@pytest.mark.parametrize("kind", ["same-folder", "symlink", "hardlink"])
def test_reproduce_out_over_its_designs_is_refused(tmp_path, capsys, kind):
    designs = tmp_path / "designs-in"
    designs.mkdir()
    robust = designs / "sway-robust.json"
    shutil.copyfile(
        Path(__file__).parents[1] / "auv_excite/signals/designs/sway-robust.json", robust
    )
    out = tmp_path / "report"
    if kind == "same-folder":  # --out DIR with DIR/designs the --designs folder itself
        out.mkdir()
        os.symlink(designs, out / "designs")
    else:
        (out / "designs").mkdir(parents=True)
        _link_into(robust, out / "designs" / "sway-robust.json", kind)
    argv = ["reproduce", "--quick", "--designs", designs, "--out", out]
    _refused(capsys, argv, [robust], message="the --designs profile")
    assert not (out / "results.json").exists()


def _link_into(target: Path, link: Path, kind: str) -> None:
    (os.symlink if kind == "symlink" else os.link)(target, link)


# --- trial: the files of the trial in --out vs its profile --------------------------------


def test_trial_files_over_its_profile_are_refused(tmp_path):
    # in a process of its own: `trial` installs signal handlers
    p = _profile(tmp_path, "t1.sim.out")  # where the simulator's output of trial t1 goes
    before = p.read_bytes()
    exe = Path(sys.executable).with_name("auv-excite")
    argv = [exe, "trial", "--profile", p, "--trial-id", "t1", "--out", tmp_path]
    res = subprocess.run([str(a) for a in argv], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "trial file" in res.stderr and "is the same file as the profile input" in res.stderr
    assert p.read_bytes() == before and not (tmp_path / "t1.mcap").exists()


# --- the helper ---------------------------------------------------------------------------


def test_stdout_and_devices_are_never_inputs(tmp_path):
    p = _profile(tmp_path)
    for out in ("-", "/dev/stdout", "/dev/fd/1", "/dev/null", None, ""):
        check_not_input(out, {"profile input": p, "input": out}, "--json")
    check_not_input(tmp_path / "new.json", {"profile input": p, "none": None}, "--json")


def test_paths_that_do_not_exist_yet_compare_by_their_real_path(tmp_path):
    a = tmp_path / "sub" / ".." / "x.json"
    assert same_file(a, tmp_path / "x.json") and not same_file(a, tmp_path / "y.json")
    with pytest.raises(OutputPathError, match=r"--out 'a' is the same file as the input 'a'"):
        check_not_input("a", {"input": ["b", "a"]}, "--out")


def test_a_different_file_with_the_same_bytes_is_no_clash(tmp_path):
    p = _profile(tmp_path)
    copy = tmp_path / "copy.json"
    shutil.copyfile(p, copy)
    check_not_input(copy, {"profile input": p}, "--json")
    assert not same_file(copy, p)


def test_a_regular_file_under_dev_shm_is_still_compared():
    import tempfile

    from auv_excite.core.errors import AuvExciteError
    from auv_excite.core.files import check_not_input

    if not Path("/dev/shm").is_dir():
        pytest.skip("no /dev/shm here")
    with tempfile.NamedTemporaryFile(dir="/dev/shm", suffix=".json") as f:
        with pytest.raises(AuvExciteError, match="same file"):
            check_not_input(f.name, {"profile input": f.name}, "--json")
