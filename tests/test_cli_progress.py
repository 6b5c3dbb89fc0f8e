"""The progress bar every command uses (auv_excite.core.progress): tqdm's bar on a terminal,
plain lines elsewhere, nothing when quiet."""

import doctest
import io

import auv_excite.core.progress as progress
from auv_excite.core.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_not_a_terminal_gets_a_line_per_tenth_and_no_carriage_return():
    log = io.StringIO()
    with progress_bar(20, desc="evaluate", unit="run", stream=log) as bar:
        for _ in range(20):
            bar.set_postfix("best 1.5")
            bar.update()
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert [ln.split("|")[0] for ln in lines] == [f"evaluate: {p:3d}%" for p in range(10, 101, 10)]
    assert lines[-1].split("|")[2].strip().startswith("20/20 [")
    assert all(ln.endswith("best 1.5]") for ln in lines)


def test_a_job_that_stops_early_writes_where_it_got_to_on_close():
    log = io.StringIO()
    with progress_bar(200, desc="design", stream=log) as bar:
        bar.update_to(15)  # 7.5 %: no tenth yet
    assert log.getvalue().splitlines()[-1].split("|")[0] == "design:   8%"
    assert " 15/200 " in log.getvalue()


def test_a_resumed_job_starts_at_its_initial_count():
    log = io.StringIO()
    with progress_bar(10, desc="design", initial=5, stream=log) as bar:
        bar.update_to(6)
    assert [ln.split("|")[0] for ln in log.getvalue().splitlines()] == ["design:  60%"]


def test_a_terminal_gets_tqdms_bar_redrawn_in_place_and_a_final_newline():
    tty = _Terminal()
    with progress_bar(3, desc="evaluate", unit="run", stream=tty) as bar:
        bar.update(3)
    text = tty.getvalue()
    assert text.startswith("\revaluate:   0%") and "\revaluate: 100%" in text
    assert text.endswith("\n") and text.count("\n") == 1


def test_quiet_writes_nothing_and_still_counts():
    for stream in (io.StringIO(), _Terminal()):
        with progress_bar(5, desc="x", enabled=False, stream=stream) as bar:
            bar.update(5)
        assert stream.getvalue() == "" and bar.n == 5


def test_the_default_stream_is_stderr(capsys):
    with progress_bar(1, desc="evaluate") as bar:
        bar.update()
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err.startswith("evaluate: 100%")


def test_the_module_examples():
    assert doctest.testmod(progress).failed == 0
