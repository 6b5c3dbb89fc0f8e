"""The reproduction report: ``auv-excite reproduce --quick`` end to end, and its claims.

The slow test runs the quick reproduction once (same code as the full run, smaller budget)
and checks that the report holds every table and figure, that each verdict agrees with the
numbers it was computed from, and the claims that a quick budget must already reproduce.
The paper's numbers are Nouri & Valadi (2017), Tables 2, 3 and 5 (MODEL.md §9).
"""

from __future__ import annotations

import copy
import json
import math
import re
import shutil
import subprocess
import sys

import pytest

from auv_excite.reproduce.claims import compute_claims
from auv_excite.reproduce.paper import PAPER_TABLE5
from auv_excite.reproduce.render import coverage_sentence
from auv_excite.reproduce.report import (
    FULL,
    QUICK,
    Budget,
    ReproduceError,
    ReproduceOptions,
    rerender,
)
from auv_excite.reproduce.results import MonteCarloTable, PairedDifference, ReproductionResults
from auv_excite.signals.designs import shipped_design

FIGURES = (
    "fig4_sway_designs.png",
    "fig5_sway_responses.png",
    "fig6_sway_constraint.png",
    "fig7_sway_ru.png",
    "fig8_6dof_design.png",
    "fig9_zigzag.png",
    "fig9b_6dof_crlb_zigzag_vs_robust.png",
    "fig10_nonlinear_damping.png",
    "fig_sway_inputs_crlb.png",
    "fig_6dof_inputs_crlb.png",
    "fig_sway_normalised_errors.png",
    "fig_6dof_coverage.png",
)
CLAIMS = (
    "table2_optimal_better_at_nominal",
    "scatter_matches_crlb_sway",
    "scatter_matches_crlb_6dof",
    "table3_robust_lower_ru",
    "fig6_robust_keeps_constraint",
    "design_criteria_sway",
    "table5_robust_beats_zigzag",
)


# --- fast: the verdict logic on hand-made numbers -------------------------------------------


def _param(name, nominal, std, crlb, ru=1.0):
    return {"name": name, "nominal": nominal, "mean": nominal, "std": std, "error_mean": 0.0,
            "error_std": std, "crlb_std": crlb, "std_over_crlb": std / crlb, "ru_mean": ru,
            "ru_std": 0.1}  # fmt: skip


def _table(stds, ru=(1.0, 1.0, 1.0), n=1000, kept=1000):
    noms = {"Yvdot": -189.9, "Yv": -1936.0, "Yvv": -2067.0}
    return {
        "runs": n, "converged": n, "constraint_kept": kept, "constraint_checked": n,
        "parameters": {k: _param(k, v, s, s, r) for (k, v), s, r in zip(noms.items(), stds, ru)},
    }  # fmt: skip


def _inputs(rel):
    return {"relative_crlb_percent": rel, "trace_nominal": 1.0, "trace_expected": 1.0,
            "trace_worst": 1.0, "peak_phi_deg": 5.0, "peak_theta_deg": 5.0}  # fmt: skip


def _results():
    """A results.json by hand: the numbers the claims read, the rest filled in."""
    rel_r = {n: 1.0 for n in PAPER_TABLE5}
    rel_z = {n: 10.0 for n in PAPER_TABLE5}
    sway_input = {"relative_crlb_percent": {"Yvdot": 1.0, "Yv": 1.0, "Yvv": 1.0},
                  "trace_nominal": 1.0, "trace_expected": 1.0, "trace_worst": 1.0,
                  "peak_vdot_nominal": 0.04, "constraint_fraction_prior": 1.0}  # fmt: skip
    return {
        "command": "by hand", "quick": True, "seed": 0, "budget": dict(QUICK.__dict__), "cpus": 2,
        "designs": {
            "sway-optimal": {"key": "sway-optimal", "source": "by hand", "path": "-",
                             "criterion_nominal": 0.0110, "criterion_expected": 0.0160},
            "sway-robust": {"key": "sway-robust", "source": "by hand", "path": "-",
                            "criterion_nominal": 0.0112, "criterion_expected": 0.0150},
        },
        "sway": {
            "nominal_peak_vdot": {"optimal": 0.04, "robust": 0.04},
            "table2": {"optimal": _table((4.0, 3.0, 150.0)), "robust": _table((3.5, 3.2, 157))},
            "table3": {
                "optimal": _table((1, 1, 1), ru=(2.3, 0.32, 15.0), kept=667),
                "robust": _table((1, 1, 1), ru=(1.8, 0.29, 14.0), kept=1000),
            },
            "inputs": {"optimal": sway_input, "robust": sway_input},
            "prior_draws": 60,
        },
        "sixdof": {
            "inputs": {"zigzag": _inputs(rel_z), "robust": _inputs(rel_r)},
            "table4": {"robust": _table((1.0, 1.0, 1.0), n=60)},
        },
        "timings_s": {}, "sensitivities": {},
    }  # fmt: skip


def _verdicts(res: dict) -> dict:
    """The claims of a results.json, by id."""
    return {c.id: c for c in compute_claims(ReproductionResults.from_dict(res))}


def test_claims_follow_the_numbers():
    res = _results()
    verdict = {k: c.reproduced for k, c in _verdicts(res).items()}
    assert verdict == dict.fromkeys(CLAIMS, True)

    worse = copy.deepcopy(res)  # the optimal design loses its constraint advantage
    worse["sway"]["table3"]["robust"]["constraint_kept"] = 980
    worse["sway"]["table3"]["robust"]["parameters"]["Yv"]["ru_mean"] = 0.5
    worse["sixdof"]["inputs"]["zigzag"]["relative_crlb_percent"]["Yrr"] = 0.5
    worse["sway"]["table2"]["optimal"]["parameters"]["Yvv"]["std_over_crlb"] = 1.6
    worse["sway"]["table2"]["optimal"]["parameters"]["Yvv"]["std"] = 400.0
    worse["sixdof"]["table4"]["robust"]["parameters"]["Yv"]["std_over_crlb"] = None
    worse["designs"]["sway-optimal"]["criterion_expected"] = 0.0140
    verdict = _verdicts(worse)
    assert not any(c.reproduced for c in verdict.values())
    assert "robust 980/1000 (98.0 %)" in verdict["fig6_robust_keeps_constraint"].sentence
    assert "not on Yrr" in verdict["table5_robust_beats_zigzag"].sentence
    assert verdict["design_criteria_sway"].sentence.startswith(
        "Not reproduced: at nominal yes (optimal 0.01100 vs robust 0.01120); under the prior no "
        "(robust 0.01500 vs optimal 0.01400);"
    )


def test_paired_comparisons_decide_and_are_reported():
    import numpy as np

    from auv_excite.reproduce.report import paired_difference

    rng = np.random.default_rng(0)
    a = rng.uniform(1.0, 2.0, 400)
    b = a + 0.01 + 1e-3 * rng.standard_normal(400)  # b is worse by 0.01 on every draw
    b[3] = np.nan  # a failed run is left out of both means
    d = paired_difference(a, b)
    assert isinstance(d, PairedDifference)
    assert d.n == 399 and abs(d.diff - 0.01) < 3e-4 and d.diff_se < 1e-4
    assert d.a == np.mean(np.delete(a, 3))

    res = _results()  # the design blocks say robust is lower under the prior ...
    res["sway"]["expected_criterion_common"] = {"a": 0.0146, "b": 0.0149, "diff": 0.0003,
                                                "diff_se": 0.00002, "n": 1000}  # fmt: skip
    res["sway"]["table3_paired_ru"] = {
        "paired": True,
        "parameters": {"Yvv": {"a": 8.0, "b": 8.1, "diff": 0.1, "diff_se": 0.01, "n": 1000}},
    }
    verdict = _verdicts(res)
    # ... but on common draws it is not: the common draws decide.
    assert not verdict["design_criteria_sway"].reproduced
    assert "on 1000 common draws" in verdict["design_criteria_sway"].sentence
    assert "robust − optimal +2.1 ± 0.3 %" in verdict["design_criteria_sway"].sentence
    line = verdict["table3_robust_lower_ru"].sentence
    assert "same θ and noise draws, 1000 runs" in line and "Yvv +1.25 ± 0.25 (significant)" in line
    assert "Flown safely" not in verdict["design_criteria_sway"].sentence
    res["sway"]["backed_off_optimal"] = {"kept_target": 0.99, "scale": 0.885, "kept": 0.994,
                                         "kept_unscaled": 0.552, "kept_robust": 1.0, "a": 0.024,
                                         "b": 0.0153, "diff": -0.00872, "diff_se": 0.00023,
                                         "n": 1000}  # fmt: skip
    line = _verdicts(res)["design_criteria_sway"].sentence
    assert "scaled by 0.885 so that the measured v̇ keeps the bound on 99.4 %" in line
    assert "(unscaled 55.2 %, robust 100.0 %)" in line
    assert line.endswith("robust − backed-off optimal -36.3 ± 1.9 %.")


def test_backed_off_design_is_the_largest_scaling_that_keeps_the_envelope():
    import numpy as np

    from auv_excite.models import build_model
    from auv_excite.reproduce.report import backed_off_input, measured_vdot_kept, prior_draws
    from auv_excite.signals.profiles import load_profile

    model = build_model("sway")
    u = np.asarray(load_profile(shipped_design("sway-optimal")).u)
    rng = np.random.default_rng(5)
    theta = prior_draws(model, 200, rng)
    noise = rng.standard_normal((200, u.shape[0]))
    s, share, u_back = backed_off_input(model, u, theta, noise, 0.99)
    assert 0.5 < s < 1.0 and np.allclose(u_back, model.u0 + s * (u - model.u0))
    assert share >= 0.99 and share == np.mean(measured_vdot_kept(model, u_back, theta, noise))
    # 0.001 more deflection no longer keeps it (the bisection's resolution)
    assert (
        np.mean(measured_vdot_kept(model, model.u0 + (s + 1e-3) * (u - model.u0), theta, noise))
        < 0.99
    )
    # The noise is the Monte Carlo's: SNR 30 on each run's own RMS (NoiseModel), added to v̇.
    from auv_excite.models.noise import NoiseModel
    from auv_excite.models.simulation import simulate

    y = simulate(model, np.broadcast_to(u, (200, *u.shape)), 0.05, theta).y
    z = y[..., 1] + noise * NoiseModel(snr=30.0).sigma(y)[:, 1, None]
    assert model.output_names[1] == "vdot"
    kept = measured_vdot_kept(model, u, theta, noise)
    assert np.array_equal(kept, np.all(np.abs(z) <= 0.05, axis=1))
    assert not np.array_equal(kept, measured_vdot_kept(model, u, theta, 0 * noise))
    # an unscaled design that keeps it already is flown as it is
    rob = np.asarray(load_profile(shipped_design("sway-robust")).u)
    s, share, same = backed_off_input(model, rob, theta, noise, 0.99)
    assert s == 1.0 and share == 1.0 and np.array_equal(same, rob)
    # one that cannot be flown safely even at half its deflections says so
    with pytest.raises(ReproduceError, match=r"scaled by 0.5, .* on only 0.0 % of the draws"):
        backed_off_input(model, u, theta, 1000 * noise, 0.99)


def test_options_and_budgets_are_validated():
    assert QUICK.sway_runs < FULL.sway_runs and QUICK.sway_iterations < FULL.sway_iterations
    assert FULL.sway_runs == 1000  # the paper's Monte Carlo size (Tables 2-3)
    with pytest.raises(ReproduceError, match="sway_runs"):
        Budget(**{**QUICK.__dict__, "sway_runs": 0})
    with pytest.raises(ReproduceError, match="seed"):
        ReproduceOptions(out="x", seed=-1)
    assert ReproduceOptions(out="x", quick=True).budget is QUICK


def test_typed_results_round_trip_through_their_dicts():
    res = _results()
    res["sway"]["expected_criterion_common"] = {"a": 0.0146, "b": 0.0149, "diff": 0.0003,
                                                "diff_se": 0.00002, "n": 1000}  # fmt: skip
    res["sway"]["backed_off_optimal"] = {"kept_target": 0.99, "scale": 0.885, "kept": 0.994,
                                         "kept_unscaled": 0.552, "kept_robust": 1.0, "a": 0.024,
                                         "b": 0.0153, "diff": -0.00872, "diff_se": 0.00023,
                                         "n": 1000}  # fmt: skip
    typed = ReproductionResults.from_dict(res)
    typed = ReproductionResults.from_dict({**res, "claims": [c.to_dict() for c in
                                                             compute_claims(typed)]})  # fmt: skip
    assert len(typed.claims) == len(CLAIMS)
    again = ReproductionResults.from_dict(typed.to_dict())
    assert again == typed and again.to_dict() == typed.to_dict()
    d = typed.to_dict()  # results.json's keys, in its order
    assert list(d) == ["command", "quick", "seed", "budget", "cpus", "designs", "sway", "sixdof",
                       "timings_s", "sensitivities", "claims", "wall_time_s"]  # fmt: skip
    assert list(d["sway"]) == ["nominal_peak_vdot", "table2", "table3",
                               "expected_criterion_common", "backed_off_optimal", "inputs",
                               "prior_draws"]  # fmt: skip
    assert list(d["sway"]["backed_off_optimal"]) == list(res["sway"]["backed_off_optimal"])
    assert list(d["sway"]["table2"]["optimal"])[-1] == "parameters"
    assert d["sway"]["table2"]["optimal"]["parameters"]["Yv"]["coverage_95"] is None
    assert "maxcv" not in d["designs"]["sway-optimal"]  # only for a design made in the run
    assert d["designs"]["sway-optimal"]["method"] == "pso"  # a record that names none


# --- slow: the quick reproduction end to end -----------------------------------------------


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    from auv_excite.cli.main import main

    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--quick", "--out", str(out), "--seed", "0"]) == 0
    return out, json.loads((out / "results.json").read_text()), (out / "report.md").read_text()


@pytest.mark.slow
def test_quick_report_has_every_table_and_figure(quick_report):
    out, res, report = quick_report
    for f in FIGURES:
        data = (out / f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, f
        assert f in report
    for heading in ("Table 2", "Table 3", "Table 4", "Table 5", "Standard inputs",
                    "finite-difference", "Designs used"):  # fmt: skip
        assert heading in report
    assert "constants are assumed" in report
    # Tables 2-4 say how often the intervals each run reports hold the truth.
    assert report.count("Reported uncertainties: the 95 % interval each run reports") == 3
    # The paper's numbers stand beside ours (MODEL.md §9).
    for paper_number in ("4.31", "157.06", "14.942", "1.845", "131.6082", "667/1000"):
        assert paper_number in report
    for key in ("sway-optimal", "sway-robust", "sway-minimax", "6dof-robust"):
        assert res["designs"][key]["source"]
        assert (out / "designs" / f"{key}.json").is_file()
        # which method made it: the shipped profiles and the quick run's are the PSO's
        assert res["designs"][key]["method"] == "pso"
        assert f"| {key} | {res['designs'][key]['source']} " in report
    assert "| design | source | method, swarm |" in report and "| PSO, " in report
    assert res["budget"] == QUICK.__dict__


def test_coverage_sentence_names_the_parameters_outside_the_binomial_band():
    def table(n, **cov):
        params = {k: {**_param(k, 1.0, 1.0, 1.0), "coverage_95": c} for k, c in cov.items()}
        return MonteCarloTable.from_dict({**_table((1, 1, 1), n=n), "parameters": params})

    ok = coverage_sentence((("optimal", table(1000, Yv=0.944, Yvv=0.957)),))
    assert "optimal 94.4–95.7 %" in ok
    assert "every parameter within 3 binomial standard errors (±2.1 points for 1000 runs)" in ok
    bad = coverage_sentence(
        (("robust", table(1000, Yv=0.95, Kpp=0.90)), ("zigzag", table(100, Yv=0.9)))
    )
    assert (
        "outside 3 binomial standard errors (±2.1 points for 1000 runs, ±6.5 points for 100" in bad
    )
    assert "robust Kpp 90.0 %" in bad and "robust Yv" not in bad and "zigzag Yv" not in bad
    # results written before the coverage was recorded: no sentence rather than a wrong one
    assert coverage_sentence((("robust", table(5, Yv=None)),)) == ""


@pytest.mark.slow
def test_quick_report_verdicts_agree_with_its_numbers(quick_report):
    _, res, report = quick_report
    assert [c["id"] for c in res["claims"]] == list(CLAIMS)
    typed = ReproductionResults.from_dict(res)
    assert [c.to_dict() for c in compute_claims(typed)] == res["claims"]  # from the numbers
    for c in res["claims"]:
        assert c["sentence"] in report
        assert c["sentence"].startswith("Reproduced" if c["reproduced"] else "Not reproduced")
    # Independent re-check of two verdicts from the raw numbers.
    t3 = res["sway"]["table3"]
    kept = t3["robust"]["constraint_kept"] / t3["robust"]["constraint_checked"]
    verdict = {c["id"]: c["reproduced"] for c in res["claims"]}
    assert verdict["fig6_robust_keeps_constraint"] == (
        kept >= 0.99
        and t3["optimal"]["constraint_kept"] / t3["optimal"]["constraint_checked"] < kept
    )
    inp = res["sixdof"]["inputs"]
    beats = all(
        (inp["zigzag"]["relative_crlb_percent"][n] or math.inf) > r
        for n, r in inp["robust"]["relative_crlb_percent"].items()
    )
    assert verdict["table5_robust_beats_zigzag"] == beats


@pytest.mark.slow
def test_quick_report_reproduces_what_a_small_budget_must(quick_report):
    _, res, _ = quick_report
    # The robust sway design keeps its constraint under ±25 % (Fig. 6, robust side). Whether
    # the optimal one breaks it depends on whether the v̇ bound is active at the nominal
    # optimum; with σ = RMS/30 a converged optimal design stays inside it (max |v̇| ≈ 0.04
    # at nominal), so that half of the paper's claim is reported, not asserted here
    # (test_quick_report_verdicts_agree_with_its_numbers checks the verdict).
    t3 = res["sway"]["table3"]["robust"]
    assert t3["constraint_kept"] >= 0.99 * t3["constraint_checked"]
    # The sway estimator is efficient at nominal: scatter within 3 standard errors of the
    # CRLB (40 runs: ±0.34).
    for design in ("optimal", "robust"):
        t2 = res["sway"]["table2"][design]
        assert t2["converged"] == t2["runs"]
        for p in t2["parameters"].values():
            assert abs(p["std_over_crlb"] - 1.0) < 3.0 / math.sqrt(2 * (t2["converged"] - 1))
    # Exact and finite-difference sensitivities agree (paper Eq. 6 vs Eq. 7).
    for kind, row in res["sensitivities"].items():
        for method, f in row["fd"].items():
            assert f["max_relative_difference"] < 1e-3, (kind, method)
            assert f["max_crlb_difference_percent"] < 0.1, (kind, method)


@pytest.mark.parametrize(
    "text, message",
    [
        ("{not json", "its text: not valid JSON"),
        ("[" * 100_000, "its text: nested deeper than 64 levels"),
        ('{"seed": ' + "9" * 400 + "}", "its text: integer of 400 digits"),
        ("{}", r"missing key\(s\) \['command'"),
        ("[1, 2]", "a JSON list"),
        (
            json.dumps(
                {
                    "command": "x",
                    "quick": True,
                    "seed": 0,
                    **dict.fromkeys(("budget", "designs", "sway", "sixdof", "timings_s"), {}),
                }
            ),
            "not a complete results.json",
        ),
    ],
)
def test_report_only_refuses_a_results_json_it_did_not_write(tmp_path, capsys, text, message):
    from auv_excite.cli.main import main

    (tmp_path / "results.json").write_text(text, encoding="utf-8")
    assert main(["reproduce", "--quick", "--report-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "results.json' is not a" in err and "written by `auv-excite reproduce`" in err
    assert re.search(message, err) and "without --report-only" in err
    assert (tmp_path / "results.json").read_text(encoding="utf-8") == text
    assert not (tmp_path / "report.md").exists()


def test_a_designs_folder_that_is_not_there_is_refused_before_any_work(tmp_path, capsys):
    from auv_excite.cli.main import main

    out = tmp_path / "rep"
    for designs, what in ((tmp_path / "none", "does not exist"), (__file__, "is not a directory")):
        assert main(["reproduce", "--quick", "--designs", str(designs), "--out", str(out)]) == 2
        assert f"--designs {str(designs)!r} {what}" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(ReproduceError, match="does not exist"):
        ReproduceOptions(out=out, designs_dir=tmp_path / "none")


def test_a_figure_is_written_whole_or_not_at_all(tmp_path):
    import matplotlib.pyplot as plt

    from auv_excite.reproduce.figures import save_figure

    target = tmp_path / "fig.png"
    target.write_bytes(b"the figure of an earlier run")

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])

    def broken(*args, **kwargs):
        raise RuntimeError("renderer failed half way")

    fig.savefig = broken
    with pytest.raises(RuntimeError, match="half way"):
        save_figure(fig, target)
    assert target.read_bytes() == b"the figure of an earlier run"  # left as it was
    assert not plt.fignum_exists(fig.number)  # and the figure closed
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]  # no temporary file left

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    assert save_figure(fig, target) == target
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="directory"):
        save_figure(plt.figure(), tmp_path)


@pytest.mark.slow
def test_results_json_is_the_typed_results_dict(quick_report):
    out, res, _ = quick_report
    typed = ReproductionResults.from_dict(res)
    assert typed.to_dict() == res
    assert ReproductionResults.from_dict(typed.to_dict()) == typed
    text = (out / "results.json").read_text(encoding="utf-8")
    assert json.dumps(typed.to_dict(), indent=1) + "\n" == text  # the file, byte for byte


@pytest.mark.slow
def test_report_only_rewrites_the_same_report_without_matplotlib(quick_report, tmp_path):
    out, res, report = quick_report
    shutil.copy(out / "results.json", tmp_path / "results.json")
    # matplotlib made unimportable: re-rendering needs none of it
    code = (
        "import sys; sys.modules['matplotlib'] = None; "
        "from auv_excite.cli.main import main; "
        f"sys.exit(main(['reproduce', '--report-only', '--out', {str(tmp_path)!r}]))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "report.md").read_text(encoding="utf-8") == report
    assert (tmp_path / "results.json").read_bytes() == (out / "results.json").read_bytes()
    again = rerender(tmp_path)  # in process: the same typed results as the run's
    assert again == ReproductionResults.from_dict(res)
