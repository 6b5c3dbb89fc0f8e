"""The figures of the reproduction report (matplotlib, Agg backend, PNG).

Each function takes plain arrays (degrees only here, at the edge, for people) and a path,
writes one PNG and returns the path. Figure numbers follow Nouri & Valadi (2017). The
report's text is :mod:`auv_excite.reproduce.render`.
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
from auv_excite.reproduce.render import coverage_band  # noqa: E402

__all__ = [
    "plot_constraint",
    "plot_crlb_bars",
    "plot_estimate_distributions",
    "plot_coverage",
    "plot_inputs",
    "plot_normalised_errors",
    "plot_ru",
    "plot_sway_responses",
    "plot_zigzag",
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
    band = 100.0 * coverage_band(n)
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
