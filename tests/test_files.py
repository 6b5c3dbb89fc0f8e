"""Result files are written whole or not at all, and never over a directory or a device."""

from __future__ import annotations

import os

import pytest

from auv_excite.core.files import (
    OutputPathError,
    check_output_path,
    write_atomic,
    write_json_result,
)


def test_write_atomic_writes_and_replaces_keeping_the_files_mode(tmp_path):
    path = tmp_path / "sub" / "r.json"
    write_atomic(path, "first\n")
    assert path.read_text() == "first\n"
    os.chmod(path, 0o640)
    write_atomic(path, b"second\n")
    assert path.read_bytes() == b"second\n"
    assert path.stat().st_mode & 0o777 == 0o640
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]  # no temporary left


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    path.write_text("good")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_atomic(path, "new")
    assert path.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


@pytest.mark.parametrize("target", ["dir", "/dev/null", ""])
def test_directories_devices_and_empty_paths_are_refused(tmp_path, target):
    path = {"dir": tmp_path, "/dev/null": "/dev/null", "": ""}[target]
    with pytest.raises(OutputPathError, match="directory|not a regular file|empty path"):
        write_atomic(path, "x", "profile")
    if target == "/dev/null":
        assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    assert [p.name for p in tmp_path.iterdir()] == []


def test_parent_that_is_a_file_or_read_only_is_refused(tmp_path, monkeypatch):
    (tmp_path / "f").write_text("")
    with pytest.raises(OutputPathError, match="is not a folder"):
        check_output_path(tmp_path / "f" / "x.json")
    # a folder the user may not write to (os.access decides: root may write anywhere)
    monkeypatch.setattr(os, "access", lambda p, mode: str(p) != str(tmp_path / "ro"))
    (tmp_path / "ro").mkdir()
    with pytest.raises(OutputPathError, match="is not writable"):
        check_output_path(tmp_path / "ro" / "x.json")
    check_output_path(tmp_path / "x.json")


def test_a_symbolic_link_is_written_through_not_replaced(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_atomic(link, "new")
    assert link.is_symlink() and target.read_text() == "new"


def test_json_results_go_into_devices_and_pipes_but_not_over_directories(tmp_path, capsys):
    write_json_result("/dev/null", {"a": 1})  # written into, not renamed over
    assert os.path.exists("/dev/null") and not os.path.isfile("/dev/null")
    write_json_result("-", {"a": 1})
    assert capsys.readouterr().out == '{\n  "a": 1\n}\n'
    with pytest.raises(OutputPathError, match="is a directory"):
        write_json_result(tmp_path, {"a": 1})
    write_json_result(tmp_path / "r.json", {"a": 1})
    assert (tmp_path / "r.json").read_text() == '{\n  "a": 1\n}\n'
