"""The shipped 6-DOF robust design: four fins plus X_prop as a fifth designed channel.

    .venv/bin/python bench/design_6dof_xprop.py [ITERATIONS] [OUT]

Bayesian over k = 8 prior samples, 16 particles, seed 1; 60 iterations gave the shipped
``auv_excite/profiles_data/6dof-robust.json`` (292 s on the shared 2-core machine). Fins alone
barely excite surge (MODEL.md §7), so the thrust is designed too, within ±50 N of trim.
"""

import math
import sys
import time

from auv_excite.design import ChannelSpec, DesignProblem, design, save_design_profile
from auv_excite.pso import PSOOptions


def main(iterations: int = 60, out: str = "6dof-robust.json") -> None:
    d10 = math.radians(10)
    fins = ("delta_rT", "delta_rB", "delta_sR", "delta_sL")
    channels = tuple(ChannelSpec(c, d10, segments=12, min_hold=2.0) for c in fins)
    channels += (ChannelSpec("X_prop", 50.0, segments=12, min_hold=2.0),)
    problem = DesignProblem(model="6dof", channels=channels, robustness="bayesian", samples=8)
    t0 = time.time()
    result = design(problem, pso=PSOOptions(particles=16, iterations=iterations), rng=1,
                    progress=True)  # fmt: skip
    save_design_profile(result, out)
    print(f"wrote {out} in {time.time() - t0:.1f} s")


if __name__ == "__main__":
    main(
        int(sys.argv[1]) if len(sys.argv) > 1 else 60,
        sys.argv[2] if len(sys.argv) > 2 else "6dof-robust.json",
    )
