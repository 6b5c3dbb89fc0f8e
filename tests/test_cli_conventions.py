"""One command-line convention on every command (docs/CLI.md): ``--json [PATH|-]``,
``-q``/``--quiet``, every default in ``--help``, logging of the ``auv_excite`` loggers
only, shell completion.

Slow back ends are replaced where the convention, not the computation, is under test:
``design`` (PSO), ``trial`` (three node processes) and ``run`` (the trial and the
comparison); ``evaluate`` runs its campaign on a thread instead of worker processes.
"""

import argparse
import json
import logging
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import pytest
from synthetic_logs import synthetic_sway_log

import auv_excite.cli.design as cli_design
import auv_excite.cli.evaluation as cli_evaluation
import auv_excite.cli.run as cli_run
import auv_excite.cli.trial as cli_trial
from auv_excite.cli.common import HelpFormatter, setup_logging, shown_default
from auv_excite.cli.main import build_parser, main
from auv_excite.middleware.trial import TrialOutcome

# a progress line of auv_excite.core.progress: "design:  50%|#####     | 1/2 [...]"
PROGRESS = re.compile(r"\d+%\|")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A 10 s sway profile and a recorded trial log."""
    d = tmp_path_factory.mktemp("inputs")
    profile = d / "p.json"
    assert main(["signal", "aprbs", "--model", "sway", "--duration", "10", "--seed", "2",
                 "--out", str(profile)]) == 0  # fmt: skip
    log = d / "syn.mcap"
    synthetic_sway_log(log)
    return SimpleNamespace(profile=str(profile), log=str(log))


def _fake_design(calls):
    def design(problem, **kwargs):
        calls.append(kwargs)
        pso = SimpleNamespace(success=True, maxcv=0.0)
        return SimpleNamespace(pso=pso, criterion_expected=0.0149, criterion_nominal=0.0112,
                               constraint_satisfaction=1.0, wall_time=0.5)  # fmt: skip

    return design


def _fake_save(result, out):
    Path(out).write_text("{}", encoding="utf-8")
    return Path(out)


def _outcome(spec, stop):
    return TrialOutcome(exit_code=0, trial_id="t1", mcap="", codes={"sim": 0},
                        summaries={"identify": {"final": {"n_samples": 3}}},
                        table="Yv  -1936", message="finished")  # fmt: skip


@pytest.fixture
def backends(monkeypatch):
    """design, trial and run without their slow back ends; evaluate on a thread.
    ``backends.design`` lists the keyword arguments each design call got."""
    calls = []
    monkeypatch.setattr(cli_design, "design", _fake_design(calls))
    monkeypatch.setattr(cli_design, "save_design_profile", _fake_save)
    monkeypatch.setattr(cli_trial, "launch_trial", _outcome)
    monkeypatch.setattr(cli_run, "launch_trial", _outcome)
    monkeypatch.setattr(cli_run, "compare_inputs", lambda kind, seed: f"{kind} comparison")
    real = cli_evaluation.monte_carlo

    def on_a_thread(experiment, config, workers=None, progress=True):
        with ThreadPoolExecutor(1) as ex:
            return real(experiment, config, executor=ex, progress=progress)

    monkeypatch.setattr(cli_evaluation, "monte_carlo", on_a_thread)
    return SimpleNamespace(design=calls)


def _argv(command, inputs, tmp_path):
    """A quick run of ``command`` (without --json and --quiet)."""
    return {
        "crlb": ["crlb", inputs.profile],
        "signal": ["signal", "prbs", "--model", "sway", "--duration", "5",
                   "--out", str(tmp_path / "s.json")],
        "estimate": ["estimate", inputs.profile, "--synthetic", "1"],
        "evaluate": ["evaluate", inputs.profile, "--runs", "2", "--uncertainty", "0"],
        "design": ["design", "--iterations", "2", "--out", str(tmp_path / "d.json")],
        "replay": ["replay", inputs.log],
        "trial": ["trial", "--out", str(tmp_path / "logs")],
        "run": ["run", "--out", str(tmp_path / "logs")],
    }[command]  # fmt: skip


def _stable(doc: dict) -> dict:
    """``doc`` without the times that differ from run to run."""
    return {k: v for k, v in doc.items() if k not in ("stamp_ns", "wall_time_s")}


JSON_COMMANDS = ["crlb", "signal", "estimate", "evaluate", "design", "replay", "trial"]
QUIET_COMMANDS = [*JSON_COMMANDS, "run"]
PROGRESS_COMMANDS = ["evaluate"]  # design's bar: test_design_progress_* below


# --- --json [PATH|-] ----------------------------------------------------------------------


@pytest.mark.parametrize("dash", [["--json", "-"], ["--json"]], ids=["json-dash", "json-bare"])
@pytest.mark.parametrize("command", JSON_COMMANDS)
def test_json_on_stdout_parses_and_the_table_goes_to_stderr(
    command, dash, inputs, tmp_path, capsys, backends
):
    assert main([*_argv(command, inputs, tmp_path), *dash]) == 0
    out, err = capsys.readouterr()
    doc = json.loads(out)  # stdout is the JSON alone
    assert isinstance(doc, dict) and doc
    assert err.strip()  # the table (or summary) went to stderr


@pytest.mark.parametrize("command", JSON_COMMANDS)
def test_json_path_writes_the_file_and_prints_the_table(
    command, inputs, tmp_path, capsys, backends
):
    argv = _argv(command, inputs, tmp_path)
    assert main([*argv, "--json", "-"]) == 0
    on_stdout = json.loads(capsys.readouterr().out)
    out = tmp_path / "result.json"
    assert main([*argv, "--json", str(out)]) == 0
    cap = capsys.readouterr()
    written = json.loads(out.read_text(encoding="utf-8"))
    assert _stable(written) == _stable(on_stdout)  # the same document
    assert cap.out.strip() and not cap.out.lstrip().startswith("{")  # the table, not JSON
    assert not list(tmp_path.glob(".result.json.*"))  # no temporary file left (atomic)


@pytest.mark.parametrize("command", JSON_COMMANDS)
def test_json_path_that_is_a_folder_is_refused_before_the_work(
    command, inputs, tmp_path, capsys, backends
):
    argv = _argv(command, inputs, tmp_path)
    assert main([*argv, "--json", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert backends.design == []  # design refused it before designing


def test_bare_json_before_the_positional_still_means_stdout(inputs, capsys):
    # `--json` took no value before it took PATH: `crlb --json PROFILE` keeps its meaning
    assert main(["crlb", "--json", inputs.profile]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [p["name"] for p in doc["parameters"]] == ["Yvdot", "Yv", "Yvv"]
    assert main(["replay", "--json", inputs.log, "-q"]) == 0
    assert json.loads(capsys.readouterr().out)["source"] == "replay"


def test_a_command_line_that_parses_neither_way_reports_the_first_error(inputs, capsys):
    with pytest.raises(SystemExit) as info:
        main(["crlb", inputs.profile, "--json", "out.json", "--snr", "x"])
    assert info.value.code == 2
    assert "invalid float value: 'x'" in capsys.readouterr().err


def test_design_writes_its_summary_to_stdout_by_default(inputs, tmp_path, capsys, backends):
    # as before --json existed: the JSON summary on stdout, now with a table on stderr
    assert main(_argv("design", inputs, tmp_path)) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert set(doc) == {"profile", "criterion_expected", "criterion_nominal",
                        "constraint_satisfaction", "maxcv", "success", "wall_time_s",
                        "method"}  # fmt: skip
    assert "design succeeded" in cap.err


# --- -q / --quiet -------------------------------------------------------------------------


@pytest.mark.parametrize("command", QUIET_COMMANDS)
def test_quiet_prints_no_progress_and_with_json_no_table(
    command, inputs, tmp_path, capsys, backends
):
    argv = _argv(command, inputs, tmp_path)
    out = tmp_path / "result.json"
    if command == "run":  # no --json: its tables are its result; quiet drops the chatter
        assert main([*argv, "-q"]) == 0
        cap = capsys.readouterr()
        assert "sway comparison" in cap.out and "trial:" not in cap.err
        return
    assert main([*argv, "--quiet", "--json", str(out)]) == 0
    cap = capsys.readouterr()
    assert cap.out == ""
    assert not PROGRESS.search(cap.err) and "\r" not in cap.err
    assert json.loads(out.read_text(encoding="utf-8"))
    if command == "design":
        assert backends.design[-1]["progress"] is False


@pytest.mark.parametrize("command", PROGRESS_COMMANDS)
def test_progress_is_plain_lines_on_stderr_that_is_not_a_terminal(
    command, inputs, tmp_path, capsys, backends
):
    assert main(_argv(command, inputs, tmp_path)) == 0
    err = capsys.readouterr().err
    assert PROGRESS.search(err) and "\r" not in err
    assert main([*_argv(command, inputs, tmp_path), "-q"]) == 0
    assert not PROGRESS.search(capsys.readouterr().err)


def test_design_asks_for_its_progress_bar_unless_quiet(inputs, tmp_path, backends):
    assert main(_argv("design", inputs, tmp_path)) == 0
    assert main([*_argv("design", inputs, tmp_path), "-q"]) == 0
    assert [k["progress"] for k in backends.design] == [True, False]


def test_design_progress_is_one_plain_line_per_tenth(capsys):
    from auv_excite.design.problem import DesignProblem, design
    from auv_excite.design.pso import PSOOptions

    problem = DesignProblem(model="sway", robustness="none", horizon=20.0,
                            rescore_samples=10, check_samples=10)  # fmt: skip
    design(problem, pso=PSOOptions(particles=4, iterations=2), rng=0, progress=True)
    lines = capsys.readouterr().err.splitlines()
    assert [ln.split("|")[0] for ln in lines] == ["design:  50%", "design: 100%"]
    assert "best cost" in lines[-1] and "violation" in lines[-1]
    design(problem, pso=PSOOptions(particles=4, iterations=2), rng=0, progress=False)
    assert capsys.readouterr().err == ""


def test_evaluate_keeps_no_progress_as_a_hidden_alias(inputs, tmp_path, capsys, backends):
    assert "--no-progress" not in _help(["evaluate"])
    assert main([*_argv("evaluate", inputs, tmp_path), "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert not PROGRESS.search(cap.err) and "Yvv" in cap.out  # the bar off, the table kept


# --- --help -------------------------------------------------------------------------------


def _parsers(parser, path=("auv-excite",)):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _help(path) -> str:
    for p, parser in _parsers(build_parser()):
        if list(p[1:]) == list(path):
            return " ".join(parser.format_help().split())  # wrapping undone
    raise KeyError(path)


ALL_PARSERS = [p[1:] for p, _ in _parsers(build_parser())]


@pytest.mark.parametrize("path", ALL_PARSERS, ids=lambda p: " ".join(p) or "auv-excite")
def test_help_shows_every_default_once(path):
    """Every option that takes a value and is not required shows its default, and only
    the formatter writes "(default: ...)": no hand-written duplicate beside it."""
    parser = dict((p[1:], q) for p, q in _parsers(build_parser()))[path]
    assert parser.formatter_class is HelpFormatter
    text = _help(path)
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS or action.nargs == 0:
            continue
        if action.required or isinstance(action, argparse._HelpAction):
            continue
        own = " ".join((action.help or "").split())
        assert own, f"{action.option_strings} has no help"
        if action.default is None and "default" in own:
            assert own in text  # it says its default in its own words
            continue
        shown = "none" if action.default is None else shown_default(action.default)
        assert f"(default: {shown})" in text, action.option_strings
        assert "default" not in own.lower(), f"{action.option_strings}: {own!r} repeats it"


@pytest.mark.parametrize("command", [*QUIET_COMMANDS, "reproduce", "router"])
def test_help_of_each_command_exits_0_with_the_defaults(command, capsys):
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: auv-excite {command}")
    if command != "router":  # its one argument is a positional
        assert "(default: " in out


# --- logging, completion ------------------------------------------------------------------


def test_logging_is_for_the_auv_excite_loggers_only(inputs, capsys):
    root = logging.getLogger()
    before = (list(root.handlers), root.level)
    assert main(["crlb", inputs.profile, "-q"]) == 0
    ours = logging.getLogger("auv_excite")
    assert sum(getattr(h, "_auv_excite", False) for h in ours.handlers) == 1
    assert not ours.propagate and ours.level == logging.WARNING
    assert (list(root.handlers), root.level) == before  # the root logger left alone
    capsys.readouterr()
    logging.getLogger("jax._src.xla_bridge").info("backend chatter")
    logging.getLogger("auv_excite.nodes").info("not shown without -v")
    logging.getLogger("auv_excite.nodes").warning("shown")
    err = capsys.readouterr().err
    assert "backend chatter" not in err and "not shown" not in err
    assert "auv_excite.nodes WARNING: shown" in err
    setup_logging(verbose=True)  # a second set-up: the same one handler, INFO
    assert sum(getattr(h, "_auv_excite", False) for h in ours.handlers) == 1
    assert ours.level == logging.INFO
    setup_logging()


@pytest.mark.parametrize("shell", ["bash", "zsh", "tcsh"])
def test_print_completion(shell, capsys):
    pytest.importorskip("shtab")
    with pytest.raises(SystemExit) as info:
        main(["--print-completion", shell])
    assert info.value.code == 0
    script = capsys.readouterr().out
    words = ("crlb", "design", "evaluate", "replay", "signal", "aprbs")
    words += () if shell == "tcsh" else ("--json", "--quiet", "--snr-unit")  # tcsh: commands
    for word in words:
        assert word in script
