"""The command line: signal writes a valid profile, crlb prints the documented JSON."""

import json

import numpy as np
import pytest

from auv_excite.cli.main import main
from auv_excite.signals.profiles import load_profile


@pytest.mark.parametrize("kind", ["aprbs", "prbs", "multisine", "3211", "zigzag"])
def test_signal_then_crlb_json(tmp_path, capsys, kind):
    out = tmp_path / f"{kind}.json"
    assert main(["signal", kind, "--model", "sway", "--out", str(out), "--seed", "3"]) == 0
    prof = load_profile(out)
    assert prof.u.shape == (1200, 1)
    assert np.max(np.abs(prof.u)) <= np.radians(10) + 1e-12
    capsys.readouterr()
    assert main(["crlb", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = [p["name"] for p in doc["parameters"]]
    assert names == ["Yvdot", "Yv", "Yvv"]
    for p in doc["parameters"]:
        assert set(p) == {"name", "nominal", "crlb_std", "relative_crlb_percent"}
        assert p["crlb_std"] > 0
        assert p["relative_crlb_percent"] == pytest.approx(100 * p["crlb_std"] / abs(p["nominal"]))
    assert set(doc["criteria"]) == {"trace", "maxeig", "det"}


def test_crlb_table_and_bad_profile(tmp_path, capsys):
    out = tmp_path / "z.json"
    main(["signal", "aprbs", "--model", "sway", "--out", str(out), "--seed", "1"])
    capsys.readouterr()
    assert main(["crlb", str(out), "--snr", "10"]) == 0
    text = capsys.readouterr().out
    assert "Yvv" in text and "rel. CRLB %" in text
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "nope"}')
    assert main(["crlb", str(bad)]) == 2
    assert "format tag" in capsys.readouterr().err


def test_main_job_comparison_uses_the_shipped_design():
    from auv_excite.reproduce.quickstart import compare_inputs, shipped_profile

    assert shipped_profile("sway") is not None and shipped_profile("6dof") is not None
    table = compare_inputs("sway", seed=1)
    lines = table.splitlines()
    assert lines[1].split() == ["parameter", "zigzag", "APRBS", "robust"]
    rows = {ln.split()[0]: [float(x) for x in ln.split()[1:]] for ln in lines[2:5]}
    assert set(rows) == {"Yvdot", "Yv", "Yvv"}
    assert all(v > 0 for r in rows.values() for v in r)
    assert "robust vs zigzag: better on" in table


@pytest.mark.parametrize(
    "args, message",
    [
        (["--duration", "-1"], "duration: expected a positive finite duration"),
        (["--dt", "0"], "sample_period: expected a positive finite time"),
        (["--amplitude-deg", "20"], "10.0 deg"),
        (["--seed", "-3"], "non-negative integer"),
    ],
)
def test_signal_with_bad_arguments_is_exit_2_with_what_is_allowed(tmp_path, capsys, args, message):
    out = tmp_path / "p.json"
    assert main(["signal", "aprbs", "--model", "sway", *args, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_crlb_json_writes_non_finite_numbers_as_null(tmp_path, capsys):
    # At U = 0 the fins produce no force: no information, no bound, NaN in the result.
    from auv_excite.models.vehicles import shipped_path

    text = shipped_path("hydrolab300").read_text(encoding="utf-8")
    vehicle = tmp_path / "u0.toml"
    vehicle.write_text(text.replace("U = { value = 1.5,", "U = { value = 0.0,"), encoding="utf-8")
    out = tmp_path / "p.json"
    argv = ["signal", "aprbs", "--model", "sway", "--vehicle", str(vehicle), "--duration", "5"]
    assert main([*argv, "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["crlb", str(out), "--json"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON token {c}"))
    assert [p["crlb_std"] for p in doc["parameters"]] == [None, None, None]
    assert doc["parameters"][0]["nominal"] == -189.9


@pytest.mark.parametrize(
    "args, message",
    [
        (["--out", ""], "--out profile: empty path"),
        (["--duration", "1e12", "--out", "x.json"], "at most 1e+07 samples"),
    ],
)
def test_signal_empty_out_or_huge_duration_is_exit_2(tmp_path, capsys, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(["signal", "aprbs", "--model", "sway", *args]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_crlb_in_a_current_is_the_bound_of_the_fit_in_that_current(capsys):
    """``crlb --current`` evaluates the bound in the sea's current (an estimated current's
    sensitivities included), as ``analyse`` does with ``current``; without it, still water."""
    from auv_excite.design.information import analyse
    from auv_excite.models.nuisances import Nuisances
    from auv_excite.signals.designs import robust_design

    path = str(robust_design("sway"))
    fit = ["--current-estimate", "--initial", "v", "--bias", "vdot"]
    got = {}
    for sea in ((), ("--current", "0.3")):
        assert main(["crlb", path, "--json", *fit, *sea]) == 0
        got[sea] = [p["crlb_std"] for p in json.loads(capsys.readouterr().out)["parameters"]]
    prof = load_profile(path)
    n = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"}, current="estimate")
    for sea, current in (((), None), (("--current", "0.3"), (0.0, 0.3, 0.0))):
        ref = analyse(prof.build_model(), prof.u, prof.sample_period, nuisances=n,
                      current=current)  # fmt: skip
        np.testing.assert_allclose(got[sea], ref.crlb_std, rtol=1e-12)
    assert not np.allclose(got[()], got[("--current", "0.3")], rtol=0.05)
