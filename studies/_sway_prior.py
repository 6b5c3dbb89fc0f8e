"""What the sway analysis scripts share: ``--draws`` and ``--seed``, uniform draws from
the sway model's ±25 % prior box, and the shipped designs with the noise R they assume."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from auv_excite.models import build_model
from auv_excite.profiles import load_profile

DATA = Path(__file__).resolve().parents[1] / "auv_excite" / "profiles_data"


def shipped_design(name: str):
    """The shipped design ``sway-<name>.json``: (profile, the noise σ [ny] its design block
    assumed, R known)."""
    path = DATA / f"sway-{name}.json"
    sigma = json.loads(path.read_text())["design"]["criterion"]["sigma"]
    return load_profile(path), np.array(sigma, dtype=float)


def sway_prior_draws(doc: str, more=None):
    """Parse ``--draws N --seed S`` (the script's docstring's first line as description;
    ``more(parser)`` adds a script's own arguments and returns a check of the parsed ones,
    or None) and return ``(args, model, theta [N, p])`` with θ uniform in the prior box."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--draws", type=int, default=1000, help="prior draws [-]")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draws and the noise")
    check = more(ap) if more else None
    args = ap.parse_args()
    if check is not None and (problem := check(args)):
        ap.error(problem)
    model = build_model("sway")
    lo, hi = model.prior_bounds()
    theta = lo + np.random.default_rng(args.seed).random((args.draws, model.n_parameters)) * (
        hi - lo
    )
    return args, model, theta
