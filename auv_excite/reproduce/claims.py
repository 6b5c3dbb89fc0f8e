"""The paper's claims and their verdicts, computed from the numbers of a reproduction.

One function per claim; :func:`compute_claims` gives them in the report's order. Every
verdict and its sentence come from :class:`~auv_excite.reproduce.results.ReproductionResults`
(never written by hand); the paper's numbers are Nouri & Valadi (2017), MODEL.md §9.
"""

from __future__ import annotations

import math

import numpy as np

from auv_excite.reproduce.paper import PAPER_TABLE2_STD, PAPER_TABLE5
from auv_excite.reproduce.results import (
    BackedOffOptimal,
    Claim,
    MonteCarloTable,
    ReproductionResults,
)

__all__ = ["compute_claims", "std_over_crlb_tolerance"]

_SWAY = tuple(PAPER_TABLE2_STD["optimal"])  # Yvdot, Yv, Yvv


def std_over_crlb_tolerance(n: int) -> float:
    """Band for std/CRLB [-]: 3 standard errors of a sample std, 1/sqrt(2(n−1)), or 0.2.

    Parameters
    ----------
    n : int
        Converged runs the std was computed from [-].
    """
    return max(0.2, 3.0 / math.sqrt(2.0 * max(n - 1, 1)))


def _verdict(ok: bool) -> str:
    return "Reproduced" if ok else "Not reproduced"


def compute_claims(res: ReproductionResults) -> tuple[Claim, ...]:
    """The paper's claims and their verdicts, computed from the numbers of a reproduction.

    Parameters
    ----------
    res : ReproductionResults
        The results of :func:`~auv_excite.reproduce.report.reproduce` (its ``claims`` are
        not read).

    Returns
    -------
    tuple of Claim
        One per claim, in the report's order (the design-criteria claim only where both
        sway designs' criteria are known).
    """
    claims = [_table2_optimal_better(res), *_scatter_matches_crlb(res), _table3_robust_lower(res),
              _fig6_robust_keeps_constraint(res), _design_criteria_sway(res),
              _table5_robust_beats_zigzag(res)]  # fmt: skip
    return tuple(c for c in claims if c is not None)


def _table2_optimal_better(res: ReproductionResults) -> Claim:
    """Table 2: the optimal design is (slightly) better at nominal."""
    t2 = res.sway.table2
    emp = {
        k: sum((t2[k].parameters[n].std / abs(t2[k].parameters[n].nominal)) ** 2 for n in _SWAY)
        for k in ("optimal", "robust")
    }
    better = [n for n in _SWAY
              if t2["optimal"].parameters[n].std < t2["robust"].parameters[n].std]  # fmt: skip
    ok = emp["optimal"] <= emp["robust"]
    return Claim(
        "table2_optimal_better_at_nominal",
        "At nominal the optimal design estimates slightly better than the robust one (Table 2).",
        "optimal std lower on 2 of 3 (Yv, Yvv)",
        bool(ok),
        f"{_verdict(ok)}: the sum of squared relative Monte Carlo "
        f"stds is {emp['optimal']:.3g} (optimal) vs {emp['robust']:.3g} (robust); the optimal "
        f"std is lower on {len(better)} of 3 ({', '.join(better) or 'none'}).",
    )


def _scatter_matches_crlb(res: ReproductionResults) -> list[Claim]:
    """Monte Carlo scatter matches the CRLB (sway Table 2, 6-DOF Table 4)."""
    t2 = res.sway.table2
    cases: list[tuple[str, str, tuple[tuple[str, MonteCarloTable], ...]]] = [
        ("scatter_matches_crlb_sway", "sway (Table 2)",
         (("optimal", t2["optimal"]), ("robust", t2["robust"]))),
        ("scatter_matches_crlb_6dof", "6-DOF robust design (Table 4)",
         (("robust", res.sixdof.table4["robust"]),)),
    ]  # fmt: skip
    out = []
    for cid, what, tables in cases:
        ratios, bad = [], []
        for label, table in tables:
            tol = std_over_crlb_tolerance(table.converged)
            for n, p in table.parameters.items():
                r = p.std_over_crlb
                ratios.append(r)
                if r is None or abs(r - 1) > tol:
                    bad.append(f"{label} {n} ({'-' if r is None else f'{r:.2f}'}, ±{tol:.2f})")
        fin = [r for r in ratios if r is not None] or [math.nan]
        ok = not bad
        out.append(
            Claim(
                cid,
                f"Monte Carlo scatter at nominal matches the Cramér–Rao bound, {what}.",
                "implied (an efficient estimator; MODEL.md §8)",
                bool(ok),
                f"{_verdict(ok)}: std/CRLB ranges {min(fin):.2f}–"
                f"{max(fin):.2f} over {len(ratios)} parameters ({tables[0][1].converged} "
                "converged runs); "
                + (
                    "all within 3 standard errors of 1."
                    if ok
                    else f"outside: {'; '.join(bad[:6])}"
                    + (f" and {len(bad) - 6} more." if len(bad) > 6 else ".")
                ),
            )
        )
    return out


def _table3_robust_lower(res: ReproductionResults) -> Claim:
    """Table 3: the robust design has the lower mean RU under uncertainty."""
    t3 = res.sway.table3
    opt, rob = t3["optimal"].parameters, t3["robust"].parameters
    lower = [n for n in _SWAY if rob[n].ru_mean < opt[n].ru_mean]
    ok = len(lower) == len(_SWAY)
    vals = ", ".join(f"{n} {opt[n].ru_mean:.3g} vs {rob[n].ru_mean:.3g} %" for n in _SWAY)
    paired = res.sway.table3_paired_ru
    diffs = [
        (n, d)
        for n, d in (paired.parameters if paired is not None else {}).items()
        if d.diff is not None and d.diff_se is not None
    ]
    extra = ""
    if diffs:
        extra = (
            f" Run by run ({'same' if paired.paired else 'different'} θ and noise draws, "
            f"{diffs[0][1].n} runs), robust − optimal in % of the optimal's mean RU: "
            + ", ".join(
                f"{n} {100 * d.diff / d.a:+.2f} ± {200 * d.diff_se / d.a:.2f}"
                + (" (significant)" if abs(d.diff) > 2 * d.diff_se else "")
                for n, d in diffs
            )
            + " (± two standard errors)."
        )
    return Claim(
        "table3_robust_lower_ru",
        "Under ±25 % uncertainty the robust design's mean RU is lower (Table 3).",
        "lower on 3 of 3",
        bool(ok),
        f"{_verdict(ok)}: robust lower on {len(lower)} of 3 (optimal vs robust: {vals}).{extra}",
    )


def _fig6_robust_keeps_constraint(res: ReproductionResults) -> Claim:
    """Fig. 6: the robust design keeps the v̇ constraint under ±25 %, the optimal less often."""
    t3 = res.sway.table3
    kr, ko = t3["robust"].constraint_kept, t3["optimal"].constraint_kept
    nr, no = t3["robust"].constraint_checked, t3["optimal"].constraint_checked
    ok = nr > 0 and kr / nr >= 0.99 and ko / max(no, 1) < kr / nr
    return Claim(
        "fig6_robust_keeps_constraint",
        "The robust design keeps |v̇| ≤ 0.05 m/s² in ≥ 99 % of runs under ±25 %, the optimal "
        "in fewer (Fig. 6).",
        "robust 1000/1000, optimal 667/1000",
        bool(ok),
        f"{_verdict(ok)}: robust {kr}/{nr} "
        f"({100 * kr / max(nr, 1):.1f} %), optimal {ko}/{no} ({100 * ko / max(no, 1):.1f} %).",
    )


def _design_criteria_sway(res: ReproductionResults) -> Claim | None:
    """The designs' own criteria (design blocks, re-scored on fresh prior draws); None
    where either sway design's criteria are unknown."""
    opt_d, rob_d = res.designs.get("sway-optimal"), res.designs.get("sway-robust")
    vals = [None if opt_d is None else getattr(opt_d, k)
            for k in ("criterion_nominal", "criterion_expected")]  # fmt: skip
    vals += [None if rob_d is None else getattr(rob_d, k)
             for k in ("criterion_nominal", "criterion_expected")]  # fmt: skip
    common = res.sway.expected_criterion_common
    if common is not None and common.n:
        vals[1], vals[3] = common.a, common.b  # the same draws for both designs
    if not all(v is not None for v in vals):
        return None
    on, oe, rn, re_ = vals
    nominal_ok, prior_ok = on <= rn, re_ < oe
    ok = nominal_ok and prior_ok
    return Claim(
        "design_criteria_sway",
        "The optimal design has the lower tr(M_rel⁻¹) at nominal, the robust design "
        "the lower expected tr(M_rel⁻¹) under ±25 % (the two designs' objectives).",
        "implied by the two problems (Eq. 8 vs Eq. 12)",
        bool(ok),
        f"{_verdict(ok)}: at nominal "
        f"{'yes' if nominal_ok else 'no'} (optimal {on:.5f} vs robust {rn:.5f}); under "
        f"the prior {'yes' if prior_ok else 'no'} (robust {re_:.5f} vs optimal {oe:.5f}"
        + (
            f" on {common.n} common draws with the designs' known R; robust − optimal "
            f"{100 * common.diff / common.a:+.1f} ± "
            f"{200 * common.diff_se / common.a:.1f} %"
            if common is not None and common.diff_se is not None
            else ""
        )
        + ")"
        + (
            "; the optimal design buys its lower expected criterion by exciting beyond "
            "what the envelope allows on part of the box (see Fig. 6)"
            if not prior_ok
            else ""
        )
        + _backed_off_sentence(res.sway.backed_off_optimal)
        + ".",
    )


def _backed_off_sentence(b: BackedOffOptimal | None) -> str:
    """The design-criteria claim's clause on the backed-off optimal design ('' without one)."""
    if b is None or b.paired.diff_se is None:
        return ""
    p = b.paired
    return (
        f". Flown safely, with its deflections scaled by {b.scale:.3f} so that the measured "
        f"v̇ keeps the bound on {100 * b.kept:.1f} % of the same draws (unscaled "
        f"{100 * b.kept_unscaled:.1f} %, robust {100 * b.kept_robust:.1f} %), the optimal "
        f"design's expected criterion is {p.a:.5f}: robust − backed-off optimal "
        f"{100 * p.diff / p.a:+.1f} ± {200 * p.diff_se / p.a:.1f} %"
    )


def _table5_robust_beats_zigzag(res: ReproductionResults) -> Claim:
    """Table 5: the robust 6-DOF design beats the zigzag on every derivative."""
    inp = res.sixdof.inputs
    rz, rr = inp["zigzag"].relative_crlb_percent, inp["robust"].relative_crlb_percent
    f = {n: (rz[n] / rr[n]) if (rz[n] and rr[n]) else None for n in rr}
    worse = [n for n, v in f.items() if v is None or v <= 1]
    fp = [f[n] for n in PAPER_TABLE5 if f[n] is not None]
    ok = not worse
    return Claim(
        "table5_robust_beats_zigzag",
        "The robust 6-DOF design has a lower relative CRLB than the zigzag for every "
        "derivative (Table 5).",
        "all 15 listed; factors ≈ 1.3 (Yvv) to ≈ 240 (Nvdot)",
        bool(ok),
        f"{_verdict(ok)}: lower on {len(f) - len(worse)} of "
        f"{len(f)} derivatives"
        + (f" (not on {', '.join(worse)})" if worse else "")
        + (
            f", median factor {np.median(fa):.3g} over all {len(fa)}"
            if (fa := [v for v in f.values() if v is not None])
            else ""
        )
        + (
            f"; on the paper's 15 the factor ranges {min(fp):.3g}–{max(fp):.3g} "
            f"(median {np.median(fp):.3g})."
            if fp
            else "."
        ),
    )
