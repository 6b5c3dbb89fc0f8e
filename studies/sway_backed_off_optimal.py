"""The robust sway design against the optimal one backed off until it keeps the envelope.

    .venv/bin/python studies/sway_backed_off_optimal.py [--draws 1000] [--seed 0]
                                                        [--kept 0.99]

Under the ±25 % prior the robust design's expected tr(M_rel⁻¹) is 2 % higher than the
optimal (nominal) design's, because the optimal design gets its information by breaking
|v̇| ≤ 0.05 m/s² on ~45 % of the box (`sway_envelope_breaches.py`).
A test engineer who must keep the envelope without a robust design would do the obvious
thing: scale the optimal design's rudder deflections (about the neutral input) by s < 1
until the trial keeps the envelope. This finds, by bisection to 0.001, the largest s whose
*measured* v̇ (SNR 30 on each run's own RMS, one noise draw per prior draw, as the Monte
Carlo checks it) keeps the bound on at least ``--kept`` of the draws, and compares that
backed-off design with the robust one on the same draws: constraint rate, expected
tr(M_rel⁻¹) with the designs' known R, and the paired difference with two standard errors.
The search and the constraint check are the reproduction's
(`auv_excite.reproduce.report.backed_off_input`), which reports the same comparison on its own
draws. Not a timing.
"""

from __future__ import annotations

import numpy as np
from _sway_prior import sway_design, sway_prior_draws  # a sibling module (see its docstring)

from auv_excite.reproduce.report import (
    ReproduceError,
    backed_off_input,
    measured_vdot_kept,
    paired_difference,
    trace_per_draw,
)


def _kept_argument(ap):
    ap.add_argument("--kept", type=float, default=0.99, help="share of draws to keep [-]")
    return lambda a: (
        None if 0.0 < a.kept <= 1.0 else f"--kept must be a share in (0, 1], got {a.kept}"
    )


def main() -> None:
    a, model, theta = sway_prior_draws(__doc__, _kept_argument)
    (p_opt, sigma), (p_rob, sigma_rob) = sway_design("optimal"), sway_design("robust")
    if not np.array_equal(sigma, sigma_rob):
        raise SystemExit("the shipped designs assume different noise R")
    u_opt, u_rob = np.asarray(p_opt.u, dtype=float), np.asarray(p_rob.u, dtype=float)
    # one noise draw per run, common to all designs (as sway_envelope_breaches.py draws it)
    noise = np.random.default_rng([a.seed, 1]).standard_normal((a.draws, u_opt.shape[0]))
    try:
        s, _, u_back = backed_off_input(model, u_opt, theta, noise, a.kept)
    except ReproduceError as exc:
        raise SystemExit(f"sway_backed_off_optimal: {exc}") from None

    print(f"{a.draws} prior draws (±25 %, seed {a.seed}), measured v̇ at SNR 30 (own RMS), "
          f"bound 0.05 m/s², R known (the designs' σ {sigma.tolist()})")  # fmt: skip
    tr = {}
    for label, u in (("optimal", u_opt), (f"optimal×{s:.3f}", u_back), ("robust", u_rob)):
        kept = measured_vdot_kept(model, u, theta, noise)
        tr[label] = trace_per_draw(model, u, theta, sigma)
        nominal = float(trace_per_draw(model, u, model.theta_nominal[None, :], sigma)[0])
        print(f"  {label:14s} keeps |v̇| <= 0.05 on {100 * kept.mean():5.1f} %  "
              f"E[tr(M_rel⁻¹)] {tr[label].mean():.5f}  at nominal {nominal:.5f}  "
              f"peak |δr| {np.degrees(np.abs(u).max()):.2f}°")  # fmt: skip
    for ref in ("optimal", f"optimal×{s:.3f}"):
        d = paired_difference(tr[ref], tr["robust"])
        print(f"  robust − {ref}: {100 * d.diff / d.a:+.2f} ± "
              f"{200 * d.diff_se / d.a:.2f} % of the latter's E[tr] (± 2 s.e.)")  # fmt: skip


if __name__ == "__main__":
    main()
