"""What the sway studies share: ``--draws`` and ``--seed``, uniform draws from the sway
model's ±25 % prior box, and the shipped designs with the noise R they assume.

A sibling module of the studies, imported as ``from _sway_prior import ...``: Python puts
the folder of the script it runs (``.venv/bin/python studies/NAME.py``) first on its path.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from auv_excite.models import build_model
from auv_excite.signals.designs import shipped_design
from auv_excite.signals.profiles import load_profile


def sway_design(name: str):
    """The shipped design ``sway-<name>`` (``optimal``, ``robust``, ``minimax``).

    Returns
    -------
    tuple of (Profile, numpy.ndarray)
        The profile and the noise σ [ny] (v [m/s], v̇ [m/s²]) its design block assumed
        (R known).
    """
    path = shipped_design(f"sway-{name}")
    sigma = json.loads(path.read_text())["design"]["criterion"]["sigma"]
    return load_profile(path), np.array(sigma, dtype=float)


def sway_prior_draws(doc: str, more=None):
    """Parse ``--draws N --seed S`` and draw θ uniform in the sway prior box.

    Parameters
    ----------
    doc : str
        The script's docstring; its first line is the description of ``--help``.
    more : callable, optional
        ``more(parser)`` adds a script's own arguments and returns a check of the parsed
        ones (a message for what is wrong, or None), or None.

    Returns
    -------
    tuple
        ``(args, model, theta [N, p])``, θ in SI units.
    """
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
