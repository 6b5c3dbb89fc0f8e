"""Figures and the markdown of the reproduction report (matplotlib, Agg backend, PNG).

Each function takes plain arrays (degrees only here, at the edge, for people) and a path,
writes one PNG and returns the path. Figure numbers follow Nouri & Valadi (2017).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from auv_excite.core.files import write_atomic  # noqa: E402
from auv_excite.identification.evaluation import Z_95
from auv_excite.reproduce.paper import (  # noqa: E402
    PAPER_TABLE2_STD,
    PAPER_TABLE3_RU,
    PAPER_TABLE4_STD,
    PAPER_TABLE5,
)

__all__ = [
    "coverage_sentence",
    "plot_constraint",
    "plot_crlb_bars",
    "plot_estimate_distributions",
    "plot_coverage",
    "plot_inputs",
    "plot_normalised_errors",
    "plot_ru",
    "plot_sway_responses",
    "plot_zigzag",
    "render_report",
    "save_figure",
]

_DEG = 180.0 / math.pi
_COLOURS = {"optimal": "tab:blue", "robust": "tab:orange", "zigzag": "tab:green"}


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as a PNG (110 dpi), whole or not at all, and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure; closed afterwards, also when rendering fails.
    path : Path
        The PNG to write (through :func:`~auv_excite.core.files.write_atomic`: a temporary file
        beside it, then a rename; a file already there stays as it was on failure).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputPathError
        If ``path`` cannot be written as a file (a directory, for one).
    """
    fig.tight_layout()
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return write_atomic(path, buf.getvalue(), "figure")


def plot_inputs(t, inputs: dict, channels, path: Path, title: str) -> Path:
    """Fin commands [deg] (and thrust [N]) against time [s]: one panel per channel.

    ``inputs`` maps a label to u [N, m] [rad, N].
    """
    m = len(channels)
    fig, axes = plt.subplots(m, 1, figsize=(9, 1.9 * m + 1.0), sharex=True, squeeze=False)
    for j, (ax, ch) in enumerate(zip(axes[:, 0], channels)):
        thrust = ch == "X_prop"  # a force [N], plotted as it is; fins in degrees
        scale = 1.0 if thrust else _DEG
        for label, u in inputs.items():
            ax.step(
                t, scale * u[:, j], where="post", label=label, lw=1.2, color=_COLOURS.get(label)
            )
        ax.set_ylabel(f"{ch} [N]" if thrust else f"{ch} [deg]")
        if not thrust:
            ax.axhline(10.0, color="grey", ls=":", lw=0.8)
            ax.axhline(-10.0, color="grey", ls=":", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_sway_responses(t, responses: dict, vdot_bound: float, path: Path) -> Path:
    """Fig. 5: sway velocity v [m/s] and acceleration v̇ [m/s²] at nominal, per design.

    ``responses`` maps a design label to y [N, 2] (v, v̇).
    """
    fig, axes = plt.subplots(2, len(responses), figsize=(11, 5.5), sharex=True, squeeze=False)
    for k, (label, y) in enumerate(responses.items()):
        c = _COLOURS.get(label)
        axes[0, k].plot(t, y[:, 0], color=c, lw=1.1)
        axes[0, k].set_ylabel("v [m/s]")
        axes[0, k].set_title(f"{label} design, nominal parameters")
        axes[1, k].plot(t, y[:, 1], color=c, lw=1.1, label="v̇")
        for s in (-1, 1):
            axes[1, k].axhline(
                s * vdot_bound,
                color="red",
                ls="--",
                lw=0.9,
                label="constraint ±0.05 m/s²" if s > 0 else None,
            )
        axes[1, k].set_ylabel("v̇ [m/s²]")
        axes[1, k].set_xlabel("time [s]")
        axes[1, k].legend(loc="lower right", fontsize=8)
        for ax in axes[:, k]:
            ax.grid(alpha=0.3)
    fig.suptitle("Fig. 5 — sway response to the designed inputs (nominal derivatives)")
    return save_figure(fig, path)


def plot_constraint(kept: dict, total: dict, peaks: dict, bound: float, path: Path) -> Path:
    """Fig. 6: runs keeping |v̇| <= bound under ±25 % and the distribution of peak |v̇|.

    ``kept``/``total`` map a design label to counts; ``peaks`` to the noise-free peak
    |v̇| [m/s²] of each run.
    """
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    labels = list(kept)
    bars = a.bar(labels, [kept[k] for k in labels], color=[_COLOURS.get(k) for k in labels])
    for rect, k in zip(bars, labels):
        a.text(
            rect.get_x() + rect.get_width() / 2,
            rect.get_height(),
            f"{kept[k]}/{total[k]}",
            ha="center",
            va="bottom",
        )
    a.set_ylabel("runs keeping the constraint [-]")
    a.set_ylim(0, 1.12 * max(total.values()))
    a.set_title("measured |v̇| ≤ 0.05 m/s² at every sample")
    edges = np.linspace(
        min(np.min(v) for v in peaks.values()), max(np.max(v) for v in peaks.values()), 40
    )
    for k, v in peaks.items():
        b.hist(v, bins=edges, alpha=0.55, label=k, color=_COLOURS.get(k))
    b.axvline(bound, color="red", ls="--", label="bound 0.05 m/s²")
    b.set_xlabel("peak noise-free |v̇| in the run [m/s²]")
    b.set_ylabel("runs [-]")
    b.set_title("peak sway acceleration, θ drawn from ±25 %")
    b.legend(fontsize=8)
    fig.suptitle("Fig. 6 — output constraint under parameter uncertainty")
    return save_figure(fig, path)


def plot_ru(ru: dict, names, path: Path) -> Path:
    """Fig. 7: distributions of RU [%] (Eq. 25) per parameter, per design.

    ``ru`` maps a design label to RU [runs, p] [%].
    """
    p = len(names)
    fig, axes = plt.subplots(1, p, figsize=(4.0 * p, 3.8), squeeze=False)
    for j, ax in enumerate(axes[0]):
        vals = [v[:, j][np.isfinite(v[:, j])] for v in ru.values()]
        lo = min(np.percentile(v, 0.5) for v in vals if v.size)
        hi = max(np.percentile(v, 99.5) for v in vals if v.size)
        edges = np.linspace(lo, hi, 35)
        for (label, _), v in zip(ru.items(), vals):
            ax.hist(v, bins=edges, density=True, alpha=0.55, label=label, color=_COLOURS.get(label))
        ax.set_xlabel(f"RU of {names[j]} [%]")
        ax.set_ylabel("probability density [1/%]")
        ax.set_title(names[j])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Fig. 7 — relative uncertainty RU = 100·CRLB(θ̂)/|θ̂|, θ drawn from ±25 %")
    return save_figure(fig, path)


def plot_normalised_errors(z: dict, names, path: Path, title: str) -> Path:
    """Histograms of the normalised errors (θ̂ − θ) / CRLB(θ̂) [-] per parameter, per design,
    over the standard normal density they follow when the reported uncertainties are honest.

    ``z`` maps a design label to z [runs, p] (NaN for a run without an estimate or a bound:
    counted as outside ±1.96 in the legend's coverage, as in ``coverage_95``).
    """

    p = len(names)
    fig, axes = plt.subplots(1, p, figsize=(4.2 * p, 3.9), squeeze=False)
    edges = np.linspace(-4.5, 4.5, 37)
    xs = np.linspace(-4.5, 4.5, 301)
    for j, ax in enumerate(axes[0]):
        for label, v in z.items():
            col = v[:, j]
            cov = 100.0 * np.mean(np.abs(col) <= Z_95)
            ax.hist(np.clip(col[np.isfinite(col)], edges[0], edges[-1]), bins=edges,
                    density=True, alpha=0.5, color=_COLOURS.get(label),
                    label=f"{label}: {cov:.1f} % within ±1.96")  # fmt: skip
        ax.plot(xs, np.exp(-0.5 * xs**2) / math.sqrt(2.0 * math.pi), "k-", lw=1.2, label="N(0, 1)")
        for s in (-1.96, 1.96):  # the legend's ±1.96
            ax.axvline(s, color="grey", ls=":", lw=0.9)
        ax.set_xlabel("(θ̂ − θ) / CRLB(θ̂) [-]")
        ax.set_ylabel("probability density [-]")
        ax.set_title(names[j])
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_coverage(coverage: dict, runs: dict, names, path: Path, title: str) -> Path:
    """Per parameter, the share of runs whose reported interval θ̂ ± 1.96·CRLB(θ̂) holds the
    true θ [%], per input, with 95 % and its 3-binomial-standard-error band.

    ``coverage`` maps an input label to coverage [p] (fractions, None where unknown) and
    ``runs`` to the converged runs it was computed from.
    """
    fig, ax = plt.subplots(figsize=(max(8.0, 0.42 * len(names) + 2.0), 4.4))
    x = np.arange(len(names))
    n = min(runs.values())
    band = 100.0 * _coverage_band(n)
    ax.axhspan(95.0 - band, min(100.0, 95.0 + band), color="grey", alpha=0.15,
               label=f"95 % ± 3 binomial s.e. ({n} runs)")  # fmt: skip
    ax.axhline(95.0, color="grey", lw=0.9)
    width = 0.3
    for i, (label, cov) in enumerate(coverage.items()):
        vals = np.array([np.nan if c is None else 100.0 * c for c in cov], dtype=float)
        ax.plot(x + (i - (len(coverage) - 1) / 2) * width, vals, "o", ms=5,
                color=_COLOURS.get(label), label=f"{label} ({runs[label]} runs)")  # fmt: skip
    ax.set_xticks(x, names, rotation=90, fontsize=8)
    ax.set_ylabel("runs whose θ̂ ± 1.96·CRLB(θ̂) holds θ [%]")
    ax.set_xlabel("parameter")
    known = [100.0 * c for v in coverage.values() for c in v if c is not None]
    ax.set_ylim(min([70.0, *known]) - 2.0, 100.5)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(title)
    return save_figure(fig, path)


def plot_zigzag(t, u, y, input_names, output_names, path: Path) -> Path:
    """Fig. 9: zigzag commands [deg] and the heading / pitch they produce [deg]."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for j, ch in enumerate(input_names):
        if ch in ("delta_rT", "delta_sR", "delta_r"):
            a.step(t, _DEG * u[:, j], where="post", label=ch)
    a.set_ylabel("fin angle [deg]")
    a.set_title("commands (δrT = δrB, δsR = δsL)")
    a.legend(fontsize=8)
    for name in ("psi", "theta"):
        if name in output_names:
            b.plot(t, _DEG * y[:, output_names.index(name)], label=name)
    for s in (-1, 1):
        b.axhline(10.0 * s, color="grey", ls=":", lw=0.8)
    b.set_ylabel("angle [deg]")
    b.set_xlabel("time [s]")
    b.set_title("heading ψ and pitch θ (switch at ±10°)")
    b.legend(fontsize=8)
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 9 — 10°/10° zigzag manoeuvre, closed loop on the nominal vehicle")
    return save_figure(fig, path)


def plot_crlb_bars(names, values: dict, path: Path, title: str) -> Path:
    """Relative CRLB [%] per parameter on a log axis, one bar group per input."""
    p, k = len(names), len(values)
    width = 0.8 / k
    fig, ax = plt.subplots(figsize=(min(15.0, max(8.0, 0.25 * p * k)), 4.8))
    x = np.arange(p)
    for i, (label, v) in enumerate(values.items()):
        ax.bar(x + (i - (k - 1) / 2) * width, v, width, label=label, color=_COLOURS.get(label))
    ax.set_yscale("log")
    ax.set_xticks(x, names, rotation=60, fontsize=8)
    ax.set_ylabel("relative CRLB 100·σ/|θ| [%]")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, ncol=min(k, 4))
    return save_figure(fig, path)


def plot_estimate_distributions(names, nominal, estimates: dict, path: Path) -> Path:
    """Fig. 10: histograms of the estimation error 100·(θ̂ − θN)/|θN| [%] per input.

    ``estimates`` maps an input label to θ̂ [runs, p]; the axis spans the 1–99 %
    quantiles of the robust design's errors times 4 (counts outside are noted).
    """
    p = len(names)
    cols = min(5, p)
    rows = math.ceil(p / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.0 * rows + 0.6), squeeze=False)
    for j in range(rows * cols):
        ax = axes[j // cols, j % cols]
        if j >= p:
            ax.axis("off")
            continue
        errs = {
            k: 100.0 * (v[:, j][np.isfinite(v[:, j])] - nominal[j]) / abs(nominal[j])
            for k, v in estimates.items()
        }
        ref = errs.get("robust", next(iter(errs.values())))
        half = 4.0 * max(np.max(np.abs(np.percentile(ref, [1, 99]))), 1e-6) if ref.size else 1.0
        edges = np.linspace(-half, half, 31)
        notes = []
        for k, e in errs.items():
            inside = e[np.abs(e) <= half]
            ax.hist(inside, bins=edges, alpha=0.55, label=k, color=_COLOURS.get(k))
            if inside.size < e.size:
                notes.append(f"{k}: {e.size - inside.size} outside")
        ax.set_title(names[j], fontsize=10)
        ax.set_xlabel("error of θ̂ [% of |θN|]", fontsize=8)
        ax.set_ylabel("runs [-]", fontsize=8)
        if notes:
            ax.text(0.02, 0.97, "\n".join(notes), transform=ax.transAxes, va="top", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Fig. 10 — Monte Carlo estimates of the nonlinear damping derivatives (nominal)")
    return save_figure(fig, path)


def _fmt(x, spec=".4g") -> str:
    return "–" if x is None else format(x, spec)


def _coverage_band(n: int) -> float:
    """3 binomial standard errors of a 95 % coverage over n runs [-]."""
    return 3.0 * math.sqrt(0.95 * 0.05 / max(n, 1))


def coverage_sentence(tables) -> str:
    """The report's sentence on how honest the uncertainties each Monte Carlo run reports are.

    The share of runs whose reported 95 % interval θ̂ ± 1.96 · CRLB(θ̂) holds the truth
    (``coverage_95`` of
    :class:`~auv_excite.identification.evaluation.ParameterSummary`), per table, and
    which parameters lie outside 3 binomial standard errors of 95 %.

    Parameters
    ----------
    tables : sequence of (str, dict)
        (label, Monte Carlo table as in results.json: ``converged`` [-] and ``parameters``
        mapping each name to its summary with ``coverage_95`` [-] and ``z_std`` [-]).

    Returns
    -------
    str
        The sentence (coverages in [%], band widths in [percentage points]); empty for
        results written before the coverage was recorded.
    """
    parts, outside, widths = [], [], []
    estimated = any(table.get("estimate_noise") for _, table in tables)
    for label, table in tables:
        cov = {n: p.get("coverage_95") for n, p in table["parameters"].items()}
        zs = {n: p.get("z_std") for n, p in table["parameters"].items()}
        if not cov or any(c is None for c in cov.values()):
            return ""
        band = _coverage_band(table["converged"])
        widths.append(f"±{100 * band:.1f} points for {table['converged']} runs")
        parts.append(f"{label} {100 * min(cov.values()):.1f}–{100 * max(cov.values()):.1f} %")
        outside += [
            f"{label} {k} {100 * c:.1f} %" + (f" (z std {zs[k]:.2f})" if zs[k] is not None else "")
            for k, c in cov.items()
            if abs(c - 0.95) > band
        ]
    within = f"3 binomial standard errors ({', '.join(dict.fromkeys(widths))})"
    verdict = (
        f"every parameter within {within} of 95 %"
        if not outside
        else f"outside {within}: " + ", ".join(outside)
    )
    return (
        "Reported uncertainties: the 95 % interval each run reports (θ̂ ± 1.96·CRLB(θ̂), the "
        "bound at its own estimate, not at the unknown truth; "
        + ("σ estimated from its residuals" if estimated else "noise σ known")
        + ") holds "
        f"the true value in {'; '.join(parts)} of the runs — {verdict}."
    )


def _paragraph(text: str) -> list[str]:
    """A report paragraph and its blank line, or nothing for an empty text."""
    return [text, ""] if text else []


def _paper(x) -> str:
    """A number of the paper, as the paper prints it."""
    return "–" if x is None else str(x)


def _cell(text: str) -> str:
    """Markdown table cell: pipes escaped."""
    return str(text).replace("|", "\\|")


def render_report(res: dict) -> str:
    """report.md from the results of :func:`auv_excite.reproduce.report.reproduce`."""
    sw, sx = res["sway"], res["sixdof"]
    L = [
        f"# Reproduction of Nouri & Valadi (2017), {'quick' if res['quick'] else 'full'} run",
        "",
        f"Command: `{res['command']}`  ",
        f"Seed {res['seed']}; wall time {res['wall_time_s']:.0f} s on {res['cpus']} CPU(s).",
        "",
        "**Our vehicle constants are assumed** (mass, inertia, centre of gravity, fin "
        "effectiveness: the paper gives none; `auv_excite/models/vehicles/hydrolab300.toml` names "
        "the source of each). Only the hydrodynamic derivatives are the paper's. The "
        "comparison below is therefore of the paper's *claims* and of orders of magnitude, "
        "not of digits. Every verdict is computed from the numbers in `results.json`.",
        "",
        "## Claims",
        "",
        "| claim | paper | verdict |",
        "|---|---|---|",
    ]
    for c in res["claims"]:
        L.append(f"| {_cell(c['claim'])} | {_cell(c['paper'])} | {_cell(c['sentence'])} |")
    L += [
        "",
        "## Designs used",
        "",
        "| design | source | PSO | seed | criterion, noise R | expected criterion "
        "| constraint kept (design check) |",
        "|---|---|---|---|---|---|---|",
    ]
    crit_names = {"trace": "tr(M_rel⁻¹)", "det": "log det(M_rel⁻¹)", "maxeig": "λmax(M_rel⁻¹)"}
    r_names = {"reference": "known R (reference input)", "own": "R from own RMS"}
    for key, d in res["designs"].items():
        pso = d.get("pso") or {}
        crit = crit_names.get(d.get("criterion", "trace"), d.get("criterion"))
        L.append(
            f"| {key} | {d['source']} (`{d['path']}`) | "
            f"{pso.get('particles', '?')} × {pso.get('iterations', '?')} | {d.get('seed')} | "
            f"{crit}, {r_names.get(d.get('noise', 'own'), d.get('noise'))} | "
            f"{_fmt(d.get('criterion_expected'))} | "
            f"{_fmt(d.get('constraint_satisfaction'), '.3f')} |"
        )
    L += [
        "",
        "## Sway (Eq. 21 of §3.2): Figs. 4–5",
        "",
        "![Fig. 4](fig4_sway_designs.png)",
        "",
        "![Fig. 5](fig5_sway_responses.png)",
        "",
        "Peak |v̇| at nominal: "
        + ", ".join(f"{k} {v:.4f} m/s²" for k, v in sw["nominal_peak_vdot"].items())
        + ".",
        "",
    ]
    t2 = sw["table2"]
    L += [
        f"## Table 2 — Monte Carlo at nominal ({t2['robust']['runs']} runs; paper 1000)",
        "",
        "| parameter | nominal | optimal mean | optimal std | paper | CRLB | robust mean | "
        "robust std | paper | CRLB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n in PAPER_TABLE2_STD["optimal"]:
        o, r = t2["optimal"]["parameters"][n], t2["robust"]["parameters"][n]
        L.append(
            f"| {n} | {o['nominal']:.5g} | {_fmt(o['mean'], '.5g')} | {_fmt(o['std'])} | "
            f"{PAPER_TABLE2_STD['optimal'][n]} | {_fmt(o['crlb_std'])} | "
            f"{_fmt(r['mean'], '.5g')} | {_fmt(r['std'])} | {PAPER_TABLE2_STD['robust'][n]}"
            f" | {_fmt(r['crlb_std'])} |"
        )
    L += [
        "",
        f"Converged: optimal {t2['optimal']['converged']}, robust {t2['robust']['converged']}.",
        "",
        *_paragraph(coverage_sentence((("optimal", t2["optimal"]), ("robust", t2["robust"])))),
    ]
    t3 = sw["table3"]
    L += [
        f"## Table 3 — RU under ±25 % ({t3['robust']['runs']} runs; paper 1000)",
        "",
        "| RU [%] | optimal mean | std | paper | robust mean | std | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in PAPER_TABLE3_RU["optimal"]:
        o, r = t3["optimal"]["parameters"][n], t3["robust"]["parameters"][n]
        po, pr = PAPER_TABLE3_RU["optimal"][n], PAPER_TABLE3_RU["robust"][n]
        L.append(
            f"| {n} | {_fmt(o['ru_mean'])} | {_fmt(o['ru_std'])} | {po[0]} ± {po[1]} | "
            f"{_fmt(r['ru_mean'])} | {_fmt(r['ru_std'])} | {pr[0]} ± {pr[1]} |"
        )
    L += [
        "",
        f"Constraint kept on measured v̇: optimal {t3['optimal']['constraint_kept']}/"
        f"{t3['optimal']['constraint_checked']}, robust {t3['robust']['constraint_kept']}/"
        f"{t3['robust']['constraint_checked']} (paper 667/1000 and 1000/1000).",
        "",
        # the figures of the coverage come with it (not in results from before it)
        *_paragraph(
            cov3 := coverage_sentence((("optimal", t3["optimal"]), ("robust", t3["robust"])))
        ),
        *_paragraph(
            "![Reported uncertainty, sway](fig_sway_normalised_errors.png)" if cov3 else ""
        ),
        "![Fig. 6](fig6_sway_constraint.png)",
        "",
        "![Fig. 7](fig7_sway_ru.png)",
        "",
    ]
    L += [
        "## 6-DOF (Eq. 20–21, Eq. 25): Fig. 8 and Table 4",
        "",
        "![Fig. 8](fig8_6dof_design.png)",
        "",
        f"Table 4 — Monte Carlo at nominal ({sx['table4']['robust']['runs']} runs; the "
        "paper's std beside, as extracted from its garbled text layout):",
        "",
        "| parameter | nominal | robust mean | robust std | CRLB | std/CRLB | paper std | "
        "zigzag std |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n, p in sx["table4"]["robust"]["parameters"].items():
        z = sx["table4"]["zigzag"]["parameters"][n]
        L.append(
            f"| {n} | {p['nominal']:.5g} | {_fmt(p['mean'], '.5g')} | {_fmt(p['std'])} | "
            f"{_fmt(p['crlb_std'])} | {_fmt(p['std_over_crlb'], '.2f')} | "
            f"{PAPER_TABLE4_STD[n]} | {_fmt(z['std'])} |"
        )
    L += [
        "",
        f"Converged: robust {sx['table4']['robust']['converged']}, zigzag "
        f"{sx['table4']['zigzag']['converged']} of {sx['table4']['zigzag']['runs']}.",
        "",
        *_paragraph(
            cov4 := coverage_sentence(
                (("robust", sx["table4"]["robust"]), ("zigzag", sx["table4"]["zigzag"]))
            )
        ),
        *_paragraph("![Reported uncertainty, 6-DOF](fig_6dof_coverage.png)" if cov4 else ""),
    ]
    inp = sx["inputs"]
    L += [
        "## Table 5 — relative CRLB [%], zigzag vs robust (Fig. 9)",
        "",
        "| parameter | zigzag | robust | factor | paper zigzag | paper robust | paper factor |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in inp["robust"]["relative_crlb_percent"]:
        z, r = inp["zigzag"]["relative_crlb_percent"][n], inp["robust"]["relative_crlb_percent"][n]
        pz, pr = PAPER_TABLE5.get(n, (None, None))
        L.append(
            f"| {n} | {_fmt(z)} | {_fmt(r)} | {_fmt(z / r if z and r else None, '.3g')} | "
            f"{_paper(pz)} | {_paper(pr)} | {_fmt(pz / pr if pz else None, '.3g')} |"
        )
    L += [
        "",
        "![Fig. 9](fig9_zigzag.png)",
        "",
        "![Table 5](fig9b_6dof_crlb_zigzag_vs_robust.png)",
        "",
        "![Fig. 10](fig10_nonlinear_damping.png)",
        "",
    ]
    L += [
        "## Beyond the paper",
        "",
        "### Standard inputs of the same length (60 s) and bounds (±10°)",
        "",
        f"Sway: expected and worst tr(M_rel⁻¹) over {sw['prior_draws']} prior "
        "draws; the constraint column is the fraction of those draws whose noise-free "
        "|v̇| stays ≤ 0.05 m/s² (PRBS, multisine and 3-2-1-1 are not designed for it).",
        "",
        "| input | "
        + " | ".join(f"rel. CRLB {n} [%]" for n in PAPER_TABLE2_STD["optimal"])
        + " | tr nominal | tr expected | tr worst | constraint kept |",
        "|---" * 8 + "|",
    ]
    for k, v in sw["inputs"].items():
        rc = v["relative_crlb_percent"]
        L.append(
            f"| {k} | "
            + " | ".join(_fmt(rc[n]) for n in PAPER_TABLE2_STD["optimal"])
            + f" | {_fmt(v['trace_nominal'])} | {_fmt(v['trace_expected'])} | "
            f"{_fmt(v['trace_worst'])} | {v['constraint_fraction_prior']:.2f} |"
        )
    best = min(sw["inputs"], key=lambda k: sw["inputs"][k]["trace_worst"])
    L += [
        "",
        f"The minimax design (Eq. 9 with Ψ = max, named but not used by the paper) is "
        f"scored beside the Bayesian one; the input with the lowest worst case over the draws "
        f"is **{best}**.",
        "",
        "![sway inputs](fig_sway_inputs_crlb.png)",
        "",
        f"6-DOF: relative CRLB at nominal [%] (expected tr over {res['budget']['prior_draws']}"
        " prior draws; peak |φ|, |θ| at nominal against the 25° envelope):",
        "",
        "| parameter | " + " | ".join(inp) + " |",
        "|---" * (len(inp) + 1) + "|",
    ]
    for n in inp["robust"]["relative_crlb_percent"]:
        L.append(
            f"| {n} | " + " | ".join(_fmt(inp[k]["relative_crlb_percent"][n]) for k in inp) + " |"
        )
    for row, key, spec in (
        ("tr nominal", "trace_nominal", ".4g"),
        ("tr expected", "trace_expected", ".4g"),
        ("peak φ [deg]", "peak_phi_deg", ".1f"),
        ("peak θ [deg]", "peak_theta_deg", ".1f"),
    ):
        L.append(f"| **{row}** | " + " | ".join(_fmt(inp[k][key], spec) for k in inp) + " |")
    L += [
        "",
        "![6-DOF inputs](fig_6dof_inputs_crlb.png)",
        "",
        "### Exact vs finite-difference sensitivities (robust designs, nominal)",
        "",
        "| model | exact [s] | FD integrator | FD [s] | FD/exact cost | max rel. difference of S "
        "| max CRLB difference [%] |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind, row in res["sensitivities"].items():
        for m, f in row["fd"].items():
            L.append(
                f"| {kind} | {row['exact_s']:.3f} | {m} | {f['seconds']:.3f} | "
                f"{f['cost_ratio']:.3g} | {f['max_relative_difference']:.2e} | "
                f"{f['max_crlb_difference_percent']:.2e} |"
            )
    L += [
        "",
        "Exact: forward-mode autodiff through the RK4 scan (compiled, warm). FD: the "
        "paper's Eq. 7, central differences (δθ = 1e-4 |θ|) of 2p + 1 trajectories; "
        "`solve_ivp` is the paper's way (RK45, one trajectory at a time; sway only, the 6-DOF "
        "one takes minutes).",
        "",
        "## Timings",
        "",
        "| part | seconds |",
        "|---|---|",
    ]
    for k, v in res["timings_s"].items():
        L.append(f"| {k} | {v:.1f} |")
    return "\n".join(L) + "\n"
