"""Sensor offsets and an unknown start on the shipped sway design: the plain fit against
the fit that estimates them (Jategaonkar 2015, §4.13–4.14).

The truth starts at v = 0.15 m/s with a DVL offset of −2 mm/s on v and an IMU offset of
4 mm/s² on v̇ (``--sensor-bias``, ``--initial-state`` of ``auv-excite evaluate``); the
nuisance fit estimates both offsets and v(0) (``--bias v,vdot --initial v``). Prints a
table of the mean error / CRLB, std / CRLB and 95 %-interval coverage per derivative for
both fits, and the derivatives' CRLB of the design with and without the nuisances
(``auv-excite crlb``), and draws ``--figure`` (default docs/figures/fig_sway_nuisances.png).

With ``--current SPEED`` the vehicle moves in a constant current of SPEED [m/s] across its
heading too (``--current`` of ``auv-excite evaluate``), and four fits are set side by side:
the plain one, one that estimates the start and the IMU offset but ignores the current, the
offsets-and-start fit above (in the sway model the DVL offset absorbs the current exactly:
both are a constant added to the v over ground), and one that estimates the current, the
start and the IMU offset (``--current-estimate --initial v --bias vdot``; a DVL offset is
then part of the estimated current, and estimating both is refused).

    python studies/sway_nuisances.py --runs 500 --seed 3
    python studies/sway_nuisances.py --runs 500 --seed 3 --current 0.3 \
        --figure docs/figures/fig_sway_current.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auv_excite.design.information import analyse  # noqa: E402
from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo  # noqa: E402
from auv_excite.models.nuisances import Nuisances  # noqa: E402
from auv_excite.reproduce.figures import save_figure  # noqa: E402
from auv_excite.signals.designs import robust_design  # noqa: E402
from auv_excite.signals.profiles import load_profile  # noqa: E402

SEA = {"sensor_bias": {"v": -0.002, "vdot": 0.004}, "initial_state": {"v": 0.15}}
NUISANCES = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})
CURRENT_IGNORED = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"})
WITH_CURRENT = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"}, current="estimate")


def campaign(runs: int, seed: int, nuisances, workers: int, current: float = 0.0):
    sea = {**SEA, "current": (current,)} if current else SEA
    config = MonteCarloConfig(runs=runs, seed=seed, nuisances=nuisances, **sea)
    return monte_carlo(str(robust_design("sway")), config, workers=workers, progress=True)


def fits(current: float) -> dict:
    """The fits set side by side: label -> what each estimates besides θ."""
    if not current:
        return {"plain fit": None, "offsets and start estimated": NUISANCES}
    return {
        "plain fit": None,
        "start and IMU offset estimated, current ignored": CURRENT_IGNORED,
        "offsets and start estimated": NUISANCES,
        "current, start and IMU offset estimated": WITH_CURRENT,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=500, help="Monte Carlo runs per fit")
    parser.add_argument("--seed", type=int, default=3, help="base seed")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--figure", default="docs/figures/fig_sway_nuisances.png")
    parser.add_argument(
        "--current", type=float, default=0.0, help="current across the heading [m/s]"
    )
    args = parser.parse_args(argv)

    profile = load_profile(robust_design("sway"))
    model = profile.build_model()
    known = analyse(model, profile.u, profile.sample_period)
    joint = analyse(model, profile.u, profile.sample_period, nuisances=NUISANCES)
    print("relative CRLB [%] of the shipped sway design, SNR 30:")
    for name, a, b in zip(model.parameter_names, known.relative_crlb_percent,
                          joint.relative_crlb_percent, strict=True):  # fmt: skip
        print(f"  {name:<6} start and offsets known {a:6.2f}   estimated too {b:6.2f}")

    rows = {}
    band = 3 * np.sqrt(0.95 * 0.05 / args.runs) * 100
    for label, nuisances in fits(args.current).items():
        result = campaign(args.runs, args.seed, nuisances, args.workers, args.current)
        rows[label] = result
        print(f"\n{label}: {result.converged} of {result.runs} converged")
        print(f"  {'param':<6} {'mean err/CRLB':>14} {'std/CRLB':>9} {'cover95 %':>10}  honest")
        for p in result.parameters:
            bias = np.nan if p.error_mean is None else p.error_mean / p.crlb_std
            ratio = np.nan if p.std_over_crlb is None else p.std_over_crlb
            cover = np.nan if p.coverage_95 is None else 100 * p.coverage_95
            honest = abs(ratio - 1) <= 0.15 and abs(cover - 95) <= band
            print(f"  {p.name:<6} {bias:14.3g} {ratio:9.3g} {cover:10.1f}  {honest}")

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8) if args.current else (9, 3.4))
    names = list(model.parameter_names)
    x = np.arange(len(names))
    width = 0.76 / len(rows)
    for k, (label, result) in enumerate(rows.items()):
        cover = [100 * (p.coverage_95 or 0.0) for p in result.parameters]
        err = [abs(p.error_mean or 0.0) / p.crlb_std for p in result.parameters]
        offset = width * (k - (len(rows) - 1) / 2)
        axes[0].bar(x + offset, cover, width, label=label)
        axes[1].bar(x + offset, err, width, label=label)
    axes[0].axhspan(95 - band, 95 + band, color="0.85", zorder=0)
    axes[0].set(xticks=x, xticklabels=names, ylabel="95 % interval coverage [%]", ylim=(0, 100))
    axes[1].set(xticks=x, xticklabels=names, ylabel="|mean error| / CRLB [-]", yscale="log")
    axes[0].legend(fontsize=7, loc="lower left")
    sea = f", current {args.current:g} m/s" if args.current else ""
    fig.suptitle(f"sway design, v(0) = 0.15 m/s, DVL −2 mm/s, IMU 4 mm/s²{sea}, {args.runs} runs")
    save_figure(fig, Path(args.figure))  # whole or not at all, 110 dpi
    print(f"\nwrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
