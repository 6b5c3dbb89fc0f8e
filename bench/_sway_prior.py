"""What the sway analysis scripts share: ``--draws`` and ``--seed``, and uniform draws from
the sway model's ±25 % prior box."""

from __future__ import annotations

import argparse

import numpy as np

from auv_excite.models import build_model


def sway_prior_draws(doc: str):
    """Parse ``--draws N --seed S`` (the script's docstring's first line as description)
    and return ``(args, model, theta [N, p])`` with θ uniform in the prior box."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--draws", type=int, default=1000, help="prior draws [-]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draws and the noise")
    args = ap.parse_args()
    model = build_model("sway")
    lo, hi = model.prior_bounds()
    theta = lo + np.random.default_rng(args.seed).random((args.draws, model.n_parameters)) * (
        hi - lo
    )
    return args, model, theta
