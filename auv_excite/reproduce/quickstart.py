"""The main job on embedded defaults (``auv-excite run``, the README's first command).

1. What an input is worth: the relative Cramér–Rao bounds of the zigzag manoeuvre, a
   random APRBS and the shipped robust design, on the sway and the 6-DOF models.
2. A trial: the shipped robust sway profile is played by the player node to the simulated
   AUV (hidden "true" derivatives drawn from the ±25 % prior), the identification node
   records MCAP and rerun logs and estimates; the estimate table is printed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from auv_excite.design.information import analyse
from auv_excite.models import build_model
from auv_excite.signals import time_grid
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile
from auv_excite.signals.standard import standard_input

__all__ = ["shipped_profile", "compare_inputs"]


def shipped_profile(model: str) -> Path | None:
    """The shipped robust design for ``model`` ("sway" or "6dof"), if there is one."""
    return robust_design(model)


def compare_inputs(kind: str, *, seed: int = 1) -> str:
    """Table of relative CRLB [%] per parameter for the standard inputs of ``kind``."""
    shipped = shipped_profile(kind)
    prof = load_profile(shipped) if shipped is not None else None
    # All inputs drive the same channels: the shipped design's (the 6-DOF one designs the
    # thrust too; the zigzag holds it at trim).
    model = prof.build_model() if prof is not None else build_model(kind)
    t = prof.t if prof is not None else time_grid(60.0, 0.05)
    dt = prof.sample_period if prof is not None else 0.05
    inputs = {
        "zigzag": standard_input("zigzag", model, t),
        "APRBS": standard_input("aprbs", model, t, rng=seed),
    }
    if prof is not None:
        inputs["robust"] = prof.u
    results = {}
    for name, u in inputs.items():
        print(f"  {kind}: Fisher information of the {name} input ...", file=sys.stderr)
        results[name] = analyse(model, u, dt)
    names = list(results)
    lines = [
        f"relative CRLB [%] on the {kind} model, inputs {', '.join(model.input_names)} "
        f"({t.size * dt:g} s at {1 / dt:g} Hz, SNR 30)",
        f"{'parameter':<10}" + "".join(f"{n:>12}" for n in names),
    ]
    for j, p in enumerate(model.parameter_names):
        row = "".join(f"{results[n].relative_crlb_percent[j]:>12.4g}" for n in names)
        lines.append(f"{p:<10}{row}")
    crit = "".join(f"{results[n].criteria['trace']:>12.4g}" for n in names)
    lines.append(f"{'tr(M_rel^-1)':<10}{crit}")
    if "robust" in results:
        ratio = results["zigzag"].relative_crlb_percent / results["robust"].relative_crlb_percent
        lines.append(
            f"robust vs zigzag: better on {int(np.sum(ratio > 1))}/{ratio.size} parameters, "
            f"median factor {np.median(ratio):.3g}"
        )
    return "\n".join(lines)
