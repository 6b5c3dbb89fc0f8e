"""The markdown of the reproduction report (``report.md``), one function per section.

Text only: nothing here loads matplotlib, so ``auv-excite reproduce --report-only``
re-renders a report from ``results.json`` without it. The figures the report links are
drawn by :mod:`auv_excite.reproduce.figures` during the run.
"""

from __future__ import annotations

import math

from auv_excite.reproduce.paper import (
    PAPER_TABLE2_STD,
    PAPER_TABLE3_RU,
    PAPER_TABLE4_STD,
    PAPER_TABLE5,
)
from auv_excite.reproduce.results import MonteCarloTable, ReproductionResults

__all__ = ["coverage_band", "coverage_sentence", "render_report"]

_SWAY = tuple(PAPER_TABLE2_STD["optimal"])  # the sway parameters in the paper's order
_CRITERIA = {"trace": "tr(M_rel⁻¹)", "det": "log det(M_rel⁻¹)", "maxeig": "λmax(M_rel⁻¹)"}
_NOISE_R = {"reference": "known R (reference input)", "own": "R from own RMS"}


def render_report(res: ReproductionResults) -> str:
    """report.md from the results of :func:`auv_excite.reproduce.report.reproduce`.

    Parameters
    ----------
    res : ReproductionResults
        The results, claims computed.

    Returns
    -------
    str
        The markdown, sections in this order: header, claims, designs, sway (Figs. 4–5),
        Tables 2 and 3, 6-DOF Table 4, Table 5, beyond the paper (standard inputs),
        sensitivities, timings.
    """
    sections = (_header, _claims, _designs, _sway_responses, _table2, _table3, _table4,
                _table5, _standard_inputs, _sensitivities, _timings)  # fmt: skip
    return "\n".join(line for section in sections for line in section(res)) + "\n"


def coverage_band(n: int) -> float:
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
    tables : sequence of (str, MonteCarloTable)
        (label, Monte Carlo table: ``converged`` [-] and ``parameters`` by name with
        ``coverage_95`` [-] and ``z_std`` [-]).

    Returns
    -------
    str
        The sentence (coverages in [%], band widths in [percentage points]); empty for
        results written before the coverage was recorded.
    """
    parts, outside, widths = [], [], []
    estimated = any(table.estimate_noise for _, table in tables)
    for label, table in tables:
        cov = {n: p.coverage_95 for n, p in table.parameters.items()}
        zs = {n: p.z_std for n, p in table.parameters.items()}
        if not cov or any(c is None for c in cov.values()):
            return ""
        band = coverage_band(table.converged)
        widths.append(f"±{100 * band:.1f} points for {table.converged} runs")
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


# --- formatting ----------------------------------------------------------------------------


def _fmt(x, spec=".4g") -> str:
    return "–" if x is None else format(x, spec)


def _paragraph(text: str) -> list[str]:
    """A report paragraph and its blank line, or nothing for an empty text."""
    return [text, ""] if text else []


def _paper(x) -> str:
    """A number of the paper, as the paper prints it."""
    return "–" if x is None else str(x)


def _cell(text: str) -> str:
    """Markdown table cell: pipes escaped."""
    return str(text).replace("|", "\\|")


def _pair(tables: dict[str, MonteCarloTable], a: str, b: str):
    return ((a, tables[a]), (b, tables[b]))


# --- sections ------------------------------------------------------------------------------


def _header(res: ReproductionResults) -> list[str]:
    return [
        f"# Reproduction of Nouri & Valadi (2017), {'quick' if res.quick else 'full'} run",
        "",
        f"Command: `{res.command}`  ",
        f"Seed {res.seed}; wall time {res.wall_time_s:.0f} s on {res.cpus} CPU(s).",
        "",
        "**Our vehicle constants are assumed** (mass, inertia, centre of gravity, fin "
        "effectiveness: the paper gives none; `auv_excite/models/vehicles/hydrolab300.toml` names "
        "the source of each). Only the hydrodynamic derivatives are the paper's. The "
        "comparison below is therefore of the paper's *claims* and of orders of magnitude, "
        "not of digits. Every verdict is computed from the numbers in `results.json`.",
        "",
    ]


def _claims(res: ReproductionResults) -> list[str]:
    L = ["## Claims", "", "| claim | paper | verdict |", "|---|---|---|"]
    for c in res.claims:
        L.append(f"| {_cell(c.claim)} | {_cell(c.paper)} | {_cell(c.sentence)} |")
    return [*L, ""]


_METHODS = {
    "pso": "PSO",
    "pso-native": "PSO (compiled sway kernel)",
    "hybrid": "hybrid (PSO, then L-BFGS-B)",
}


def _designs(res: ReproductionResults) -> list[str]:
    L = [
        "## Designs used",
        "",
        "| design | source | method, swarm | seed | criterion, noise R | expected criterion "
        "| constraint kept (design check) |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, d in res.designs.items():
        pso = d.pso or {}
        crit = _CRITERIA.get(d.criterion, d.criterion)
        L.append(
            f"| {key} | {d.source} (`{d.path}`) | "
            f"{_METHODS.get(d.method, d.method)}, {pso.get('particles', '?')} × "
            f"{pso.get('iterations', '?')} | {d.seed} | "
            f"{crit}, {_NOISE_R.get(d.noise, d.noise)} | "
            f"{_fmt(d.criterion_expected)} | "
            f"{_fmt(d.constraint_satisfaction, '.3f')} |"
        )
    return [*L, ""]


def _sway_responses(res: ReproductionResults) -> list[str]:
    return [
        "## Sway (Eq. 21 of §3.2): Figs. 4–5",
        "",
        "![Fig. 4](fig4_sway_designs.png)",
        "",
        "![Fig. 5](fig5_sway_responses.png)",
        "",
        "Peak |v̇| at nominal: "
        + ", ".join(f"{k} {v:.4f} m/s²" for k, v in res.sway.nominal_peak_vdot.items())
        + ".",
        "",
    ]


def _table2(res: ReproductionResults) -> list[str]:
    t2 = res.sway.table2
    L = [
        f"## Table 2 — Monte Carlo at nominal ({t2['robust'].runs} runs; paper 1000)",
        "",
        "| parameter | nominal | optimal mean | optimal std | paper | CRLB | robust mean | "
        "robust std | paper | CRLB |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n in _SWAY:
        o, r = t2["optimal"].parameters[n], t2["robust"].parameters[n]
        L.append(
            f"| {n} | {o.nominal:.5g} | {_fmt(o.mean, '.5g')} | {_fmt(o.std)} | "
            f"{PAPER_TABLE2_STD['optimal'][n]} | {_fmt(o.crlb_std)} | "
            f"{_fmt(r.mean, '.5g')} | {_fmt(r.std)} | {PAPER_TABLE2_STD['robust'][n]}"
            f" | {_fmt(r.crlb_std)} |"
        )
    return [
        *L,
        "",
        f"Converged: optimal {t2['optimal'].converged}, robust {t2['robust'].converged}.",
        "",
        *_paragraph(coverage_sentence(_pair(t2, "optimal", "robust"))),
    ]


def _table3(res: ReproductionResults) -> list[str]:
    t3 = res.sway.table3
    L = [
        f"## Table 3 — RU under ±25 % ({t3['robust'].runs} runs; paper 1000)",
        "",
        "| RU [%] | optimal mean | std | paper | robust mean | std | paper |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in PAPER_TABLE3_RU["optimal"]:
        o, r = t3["optimal"].parameters[n], t3["robust"].parameters[n]
        po, pr = PAPER_TABLE3_RU["optimal"][n], PAPER_TABLE3_RU["robust"][n]
        L.append(
            f"| {n} | {_fmt(o.ru_mean)} | {_fmt(o.ru_std)} | {po[0]} ± {po[1]} | "
            f"{_fmt(r.ru_mean)} | {_fmt(r.ru_std)} | {pr[0]} ± {pr[1]} |"
        )
    cov3 = coverage_sentence(_pair(t3, "optimal", "robust"))
    errors_figure = "![Reported uncertainty, sway](fig_sway_normalised_errors.png)"
    return [
        *L,
        "",
        f"Constraint kept on measured v̇: optimal {t3['optimal'].constraint_kept}/"
        f"{t3['optimal'].constraint_checked}, robust {t3['robust'].constraint_kept}/"
        f"{t3['robust'].constraint_checked} (paper 667/1000 and 1000/1000).",
        "",
        # the figures of the coverage come with it (not in results from before it)
        *_paragraph(cov3),
        *_paragraph(errors_figure if cov3 else ""),
        "![Fig. 6](fig6_sway_constraint.png)",
        "",
        "![Fig. 7](fig7_sway_ru.png)",
        "",
    ]


def _table4(res: ReproductionResults) -> list[str]:
    t4 = res.sixdof.table4
    L = [
        "## 6-DOF (Eq. 20–21, Eq. 25): Fig. 8 and Table 4",
        "",
        "![Fig. 8](fig8_6dof_design.png)",
        "",
        f"Table 4 — Monte Carlo at nominal ({t4['robust'].runs} runs; the "
        "paper's std beside, as extracted from its garbled text layout):",
        "",
        "| parameter | nominal | robust mean | robust std | CRLB | std/CRLB | paper std | "
        "zigzag std |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n, p in t4["robust"].parameters.items():
        z = t4["zigzag"].parameters[n]
        L.append(
            f"| {n} | {p.nominal:.5g} | {_fmt(p.mean, '.5g')} | {_fmt(p.std)} | "
            f"{_fmt(p.crlb_std)} | {_fmt(p.std_over_crlb, '.2f')} | "
            f"{PAPER_TABLE4_STD[n]} | {_fmt(z.std)} |"
        )
    cov4 = coverage_sentence(_pair(t4, "robust", "zigzag"))
    return [
        *L,
        "",
        f"Converged: robust {t4['robust'].converged}, zigzag "
        f"{t4['zigzag'].converged} of {t4['zigzag'].runs}.",
        "",
        *_paragraph(cov4),
        *_paragraph("![Reported uncertainty, 6-DOF](fig_6dof_coverage.png)" if cov4 else ""),
    ]


def _table5(res: ReproductionResults) -> list[str]:
    inp = res.sixdof.inputs
    L = [
        "## Table 5 — relative CRLB [%], zigzag vs robust (Fig. 9)",
        "",
        "| parameter | zigzag | robust | factor | paper zigzag | paper robust | paper factor |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in inp["robust"].relative_crlb_percent:
        z, r = inp["zigzag"].relative_crlb_percent[n], inp["robust"].relative_crlb_percent[n]
        pz, pr = PAPER_TABLE5.get(n, (None, None))
        L.append(
            f"| {n} | {_fmt(z)} | {_fmt(r)} | {_fmt(z / r if z and r else None, '.3g')} | "
            f"{_paper(pz)} | {_paper(pr)} | {_fmt(pz / pr if pz else None, '.3g')} |"
        )
    return [
        *L,
        "",
        "![Fig. 9](fig9_zigzag.png)",
        "",
        "![Table 5](fig9b_6dof_crlb_zigzag_vs_robust.png)",
        "",
        "![Fig. 10](fig10_nonlinear_damping.png)",
        "",
    ]


def _standard_inputs(res: ReproductionResults) -> list[str]:
    sw, inp = res.sway, res.sixdof.inputs
    L = [
        "## Beyond the paper",
        "",
        "### Standard inputs of the same length (60 s) and bounds (±10°)",
        "",
        f"Sway: expected and worst tr(M_rel⁻¹) over {sw.prior_draws} prior "
        "draws; the constraint column is the fraction of those draws whose noise-free "
        "|v̇| stays ≤ 0.05 m/s² (PRBS, multisine and 3-2-1-1 are not designed for it).",
        "",
        "| input | "
        + " | ".join(f"rel. CRLB {n} [%]" for n in _SWAY)
        + " | tr nominal | tr expected | tr worst | constraint kept |",
        "|---" * 8 + "|",
    ]
    for k, v in sw.inputs.items():
        rc = v.relative_crlb_percent
        L.append(
            f"| {k} | "
            + " | ".join(_fmt(rc[n]) for n in _SWAY)
            + f" | {_fmt(v.trace_nominal)} | {_fmt(v.trace_expected)} | "
            f"{_fmt(v.trace_worst)} | {v.constraint_fraction_prior:.2f} |"
        )
    best = min(sw.inputs, key=lambda k: sw.inputs[k].trace_worst)
    L += [
        "",
        f"The minimax design (Eq. 9 with Ψ = max, named but not used by the paper) is "
        f"scored beside the Bayesian one; the input with the lowest worst case over the draws "
        f"is **{best}**.",
        "",
        "![sway inputs](fig_sway_inputs_crlb.png)",
        "",
        f"6-DOF: relative CRLB at nominal [%] (expected tr over {res.budget.prior_draws}"
        " prior draws; peak |φ|, |θ| at nominal against the 25° envelope):",
        "",
        "| parameter | " + " | ".join(inp) + " |",
        "|---" * (len(inp) + 1) + "|",
    ]
    for n in inp["robust"].relative_crlb_percent:
        L.append(
            f"| {n} | " + " | ".join(_fmt(inp[k].relative_crlb_percent[n]) for k in inp) + " |"
        )
    for row, key, spec in (
        ("tr nominal", "trace_nominal", ".4g"),
        ("tr expected", "trace_expected", ".4g"),
        ("peak φ [deg]", "peak_phi_deg", ".1f"),
        ("peak θ [deg]", "peak_theta_deg", ".1f"),
    ):
        L.append(
            f"| **{row}** | " + " | ".join(_fmt(getattr(inp[k], key), spec) for k in inp) + " |"
        )
    return [*L, "", "![6-DOF inputs](fig_6dof_inputs_crlb.png)", ""]


def _sensitivities(res: ReproductionResults) -> list[str]:
    L = [
        "### Exact vs finite-difference sensitivities (robust designs, nominal)",
        "",
        "| model | exact [s] | FD integrator | FD [s] | FD/exact cost | max rel. difference of S "
        "| max CRLB difference [%] |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind, row in res.sensitivities.items():
        for m, f in row.fd.items():
            L.append(
                f"| {kind} | {row.exact_s:.3f} | {m} | {f.seconds:.3f} | "
                f"{f.cost_ratio:.3g} | {f.max_relative_difference:.2e} | "
                f"{f.max_crlb_difference_percent:.2e} |"
            )
    return [
        *L,
        "",
        "Exact: forward-mode autodiff through the RK4 scan (compiled, warm). FD: the "
        "paper's Eq. 7, central differences (δθ = 1e-4 |θ|) of 2p + 1 trajectories; "
        "`solve_ivp` is the paper's way (RK45, one trajectory at a time; sway only, the 6-DOF "
        "one takes minutes).",
        "",
    ]


def _timings(res: ReproductionResults) -> list[str]:
    L = ["## Timings", "", "| part | seconds |", "|---|---|"]
    return L + [f"| {k} | {v:.1f} |" for k, v in res.timings_s.items()]
