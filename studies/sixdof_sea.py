"""The 6-DOF campaign at sea: sensor offsets, an unknown start and a 0.3 m/s current.

The truth: the shipped robust 6-DOF design at nominal, the vehicle starting with
v = 0.1 m/s and r = 0.02 rad/s, a DVL offset of 0.02 m/s on u and a gyro offset of
0.002 rad/s on r, in a 0.3 m/s current toward the north-east (``auv-excite evaluate …
--sensor-bias u=0.02,r=0.002 --initial-state v=0.1,r=0.02 --current 0.3@45deg``). Two fits
of the same kind of data side by side:

- **nuisances estimated**: both offsets, both initial states and the current's three
  components with the 30 derivatives (``--bias u,r --initial v,r --current-estimate``), or
  only its horizontal ones (``--current-estimated N,E``: the vertical current known as 0);
- **nuisances ignored**: the plain fit.

With ``--control``, the same seeds in a calm sea (the plain fit of plain data) separate
what the sea costs from what the design and the estimator do anyway.

Per derivative: mean error / CRLB, std / CRLB and the 95 %-interval coverage (each run's
own reported CRLB), and the share of derivatives whose std/CRLB is within ±15 % and whose
coverage is within 3 binomial standard errors of 95 %. Runs go in blocks of ``--block``
(block b has seed ``--seed`` + b), each block's records are kept in ``--out`` as it ends,
and a rerun continues from there, so a long campaign can be stopped and resumed.

    python studies/sixdof_sea.py --runs 300 --ignored-runs 20 --seed 11 --control
    python studies/sixdof_sea.py --runs 300 --ignored-runs 20 --seed 11 \
        --current-estimated N,E --figure docs/figures/fig_sixdof_sea_horizontal.png
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo  # noqa: E402
from auv_excite.models.nuisances import Nuisances  # noqa: E402
from auv_excite.reproduce.figures import save_figure  # noqa: E402
from auv_excite.signals.designs import robust_design  # noqa: E402

SEA = {
    "sensor_bias": {"u": 0.02, "r": 0.002},
    "initial_state": {"v": 0.1, "r": 0.02},
    "current": (0.3 / math.sqrt(2), 0.3 / math.sqrt(2), 0.0),  # 0.3 m/s toward 45°
}


def fits(components: str) -> dict:
    """label -> what the fit estimates besides θ; ``components`` of the current estimated
    (``N,E,D``, or ``N,E`` for a horizontal current whose vertical part is known as 0)."""
    current = {c.strip(): "estimate" for c in components.split(",") if c.strip()}
    return {
        "nuisances estimated": Nuisances(
            bias={"u": "estimate", "r": "estimate"},
            initial={"v": "estimate", "r": "estimate"},
            current=current,
        ),
        "nuisances ignored": None,
        "calm sea": None,
    }


Z95 = 1.959963984540054


def _records(label: str, runs: int, args) -> list[dict]:
    """The campaign's run records, from ``--out`` where blocks are done, else run now."""
    # every setting that changes the records is in the name: a rerun continues only the same
    tag = "-" + args.current_estimated.replace(",", "") if label == "nuisances estimated" else ""
    cap = f"-nfev{args.ignored_max_nfev}" if label == "nuisances ignored" else ""
    name = f"{label.replace(' ', '-')}{tag}-seed{args.seed}-block{args.block}{cap}.json"
    store = Path(args.out) / name
    done = json.loads(store.read_text()) if store.is_file() else {}
    blocks = math.ceil(runs / args.block)
    for b in range(blocks):
        if str(b) in done:
            continue
        n = min(args.block, runs - b * args.block)
        nuisances = fits(args.current_estimated)[label]
        cap = args.ignored_max_nfev if label == "nuisances ignored" else None
        sea = {} if label == "calm sea" else SEA  # the control: the same seeds, no sea
        config = MonteCarloConfig(runs=n, seed=args.seed + b, nuisances=nuisances,
                                  max_nfev=cap, **sea)  # fmt: skip
        t0 = time.monotonic()
        result = monte_carlo(str(robust_design("6dof")), config, workers=args.workers,
                             progress=True)  # fmt: skip
        done[str(b)] = result.to_dict(include_runs=True)["run_records"]
        store.parent.mkdir(parents=True, exist_ok=True)
        store.write_text(json.dumps(done))
        print(f"{label}: block {b + 1}/{blocks}, {result.converged}/{n} converged, "
              f"{time.monotonic() - t0:.0f} s", flush=True)  # fmt: skip
    return [r for b in range(blocks) for r in done[str(b)]][:runs]


def _table(records: list[dict], every: bool = False) -> dict:
    """Statistics of the converged runs (``every``: of every run with an estimate)."""
    ok = [r for r in records if r["converged"] or (every and r["theta_hat"] is not None)]
    hat = np.array([r["theta_hat"] for r in ok])
    true = np.array([r["theta_true"] for r in ok])
    reported = np.array([r["crlb_std_hat"] for r in ok])
    bound = np.sqrt(np.mean(np.square([r["crlb_std_true"] for r in ok]), axis=0))
    err = hat - true
    with np.errstate(divide="ignore", invalid="ignore"):
        cover = np.mean(np.abs(err / reported) <= Z95, axis=0)
    return {"n": len(ok), "runs": len(records), "bias": err.mean(axis=0) / bound,
            "ratio": err.std(axis=0, ddof=1) / bound, "cover": cover}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=300, help="runs with nuisances estimated")
    parser.add_argument("--ignored-runs", type=int, default=20, help="runs of the plain fit")
    parser.add_argument("--ignored-max-nfev", type=int, default=60,
                        help="evaluation limit of the plain fit, whose model is wrong "
                        "(its table has every run's estimate, converged or not)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=11, help="base seed")
    parser.add_argument("--block", type=int, default=10, help="runs per kept block")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--out", default="logs/sixdof-sea", help="folder of the kept blocks")
    parser.add_argument("--figure", default="docs/figures/fig_sixdof_sea.png")
    parser.add_argument("--control", action="store_true",
                        help="also run the same seeds in a calm sea (no offsets, start at "
                        "trim, no current, nothing but θ estimated)")  # fmt: skip
    parser.add_argument("--current-estimated", default="N,E,D", metavar="N,E[,D]",
                        help="components of the current the nuisance fit estimates (the "
                        "others known as 0)")  # fmt: skip
    args = parser.parse_args(argv)
    from auv_excite.models import build_model

    names = list(build_model("6dof").parameter_names)
    tables = {}
    campaigns = [("nuisances estimated", args.runs), ("nuisances ignored", args.ignored_runs)]
    if args.control:
        campaigns.append(("calm sea", args.runs))
    for label, runs in campaigns:
        records = _records(label, runs, args)
        tab = tables[label] = _table(records, every=label == "nuisances ignored")
        converged = sum(r["converged"] for r in records)
        band = 3 * math.sqrt(0.95 * 0.05 / max(tab["n"], 1))
        honest = (np.abs(tab["ratio"] - 1) <= 0.15) & (np.abs(tab["cover"] - 0.95) <= band)
        print(f"\n{label}: {converged} of {tab['runs']} converged, {tab['n']} in the "
              f"table; {honest.sum()} of "
              f"{len(names)} derivatives honest (std/CRLB within ±15 %, coverage within "
              f"95 ± {100 * band:.1f} %)")  # fmt: skip
        print(f"  {'param':<8} {'mean err/CRLB':>13} {'std/CRLB':>9} {'cover95 %':>10}")
        for j, n in enumerate(names):
            print(f"  {n:<8} {tab['bias'][j]:13.3g} {tab['ratio'][j]:9.3f} "
                  f"{100 * tab['cover'][j]:10.1f}{'' if honest[j] else '  *'}")  # fmt: skip

    fig, axes = plt.subplots(3, 1, figsize=(11, 7.6), sharex=True)
    x = np.arange(len(names))
    width = 0.8 / len(tables)
    for k, (label, tab) in enumerate(tables.items()):
        off = width * (k - (len(tables) - 1) / 2)
        axes[0].bar(x + off, 100 * tab["cover"], width, label=f"{label} ({tab['n']} runs)")
        axes[1].bar(x + off, tab["ratio"], width, label=label)
        axes[2].bar(x + off, np.abs(tab["bias"]), width, label=label)
    n_est = tables["nuisances estimated"]["n"]
    band = 300 * math.sqrt(0.95 * 0.05 / max(n_est, 1))
    axes[0].axhspan(95 - band, 95 + band, color="0.85", zorder=0)
    axes[0].set(ylabel="95 % coverage [%]", ylim=(0, 100))
    axes[1].axhspan(0.85, 1.15, color="0.85", zorder=0)
    axes[1].set(ylabel="std / CRLB at the truth", yscale="log", ylim=(0.1, 20))
    axes[2].set(ylabel="|mean error| / CRLB", yscale="log", xticks=x)
    axes[2].set_xticklabels(names, rotation=90, fontsize=7)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle("6-DOF: DVL and gyro offsets, v(0) = 0.1 m/s, r(0) = 0.02 rad/s, "
                 "0.3 m/s current")  # fmt: skip
    save_figure(fig, Path(args.figure))  # whole or not at all, 110 dpi
    print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
