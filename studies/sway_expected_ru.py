"""Expected relative CRLB of the shipped sway designs under the ±25 % prior, both noise conventions.

    .venv/bin/python studies/sway_expected_ru.py [--draws 1000] [--seed 0]

Whether, under the prior, the robust design's expected uncertainty is lower than the
optimal's (the paper's Table 3, mean RU): for prior draws θ, the mean over draws
of the relative CRLB 100·sqrt(diag M⁻¹)/|θ| [%] of (Yv̇, Yv, Yv|v|) for the shipped optimal,
robust (Bayesian) and minimax designs, with

- R known: σ fixed per channel (the design block's σ, from the reference input at nominal);
- own RMS: σ = RMS of each run's own noise-free outputs / 30 (the Monte Carlo's noise);

and the fraction of draws whose noise-free |v̇| stays within 0.05 m/s². Not a timing.
"""

from __future__ import annotations

import numpy as np
from _sway_prior import sway_design, sway_prior_draws  # a sibling module (see its docstring)

from auv_excite.design.information import crlb_std
from auv_excite.models.sensitivity import output_gram


def main() -> None:
    a, m, th = sway_prior_draws(__doc__)
    names = ", ".join(m.parameter_names)
    print(f"mean relative CRLB [%] of ({names}) over {a.draws} prior draws (seed {a.seed})")
    for name in ("optimal", "robust", "minimax"):
        p, sigma_known = sway_design(name)
        u = np.asarray(p.u)
        y, G = output_gram(m, np.broadcast_to(u, (a.draws, *u.shape)), p.sample_period, th)
        own = np.sqrt(np.mean(y**2, axis=1)) / 30.0
        kept = np.mean(np.abs(y[:, :, m.output_names.index("vdot")]).max(axis=1) <= 0.05)
        for label, sig in (("R known", np.broadcast_to(sigma_known, own.shape)), ("own RMS", own)):
            M = np.einsum("bc,bcpq->bpq", 1.0 / sig**2, G)
            ru = (100.0 * crlb_std(M) / np.abs(th)).mean(axis=0)
            print(f"  {name:8s} {label}: " + "  ".join(f"{v:7.3f}" for v in ru))
        print(f"  {name:8s} |vdot| <= 0.05 (noise-free) on {100 * kept:.1f} % of the draws")


if __name__ == "__main__":
    main()
