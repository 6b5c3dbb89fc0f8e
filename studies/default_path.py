"""The numbers of the default path (no current, no other sea effect unless named), written
to an ``.npz`` so that two checkouts can be compared number for number.

Simulation and sensitivities of both models, the plain and the nuisance fit of the sway
model, the marginal CRLB and a 6-run Monte Carlo with sensor offsets and a start:

    python studies/default_path.py /tmp/branch.npz
    git archive main | tar -x -C /tmp/main_src
    PYTHONPATH=/tmp/main_src python studies/default_path.py /tmp/main.npz
    python studies/default_path.py --compare /tmp/main.npz /tmp/branch.npz
"""

from __future__ import annotations

import argparse
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from auv_excite.design.information import analyse
from auv_excite.identification.estimation import estimate
from auv_excite.identification.evaluation import MonteCarloConfig, monte_carlo
from auv_excite.models import build_model
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.sensitivity import initial_state_sensitivities, output_sensitivities
from auv_excite.models.simulation import simulate
from auv_excite.signals.designs import robust_design
from auv_excite.signals.profiles import load_profile


def numbers() -> dict:
    out = {}
    p = load_profile(robust_design("sway"))
    m, u, dt = p.build_model(), np.asarray(p.u), p.sample_period
    out["sway_y"] = simulate(m, u, dt).y
    m6, t = build_model("6dof"), np.arange(300) * 0.05
    u6 = np.column_stack([0.1 * np.sin(0.7 * t + k) for k in range(4)])
    out["6dof_y"] = simulate(m6, u6, 0.05).y
    out["6dof_S"] = output_sensitivities(m6, u6, 0.05)[1]
    out["6dof_Sx"] = initial_state_sensitivities(m6, u6, 0.05, states=["q"])[1]
    sigma = [1e-3, 3e-3]
    z = out["sway_y"] + np.random.default_rng(0).normal(0, sigma, out["sway_y"].shape)
    r = estimate(m, u, z, dt, sigma=sigma)
    out["est"] = np.r_[r.theta, r.crlb_std]
    n = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})
    r = estimate(m, u, z + 0.001, dt, sigma=sigma, nuisances=n)
    out["estN"] = np.r_[r.theta, r.crlb_std, r.nuisances, r.nuisance_crlb_std]
    out["an"] = analyse(m, u, dt, nuisances=n).crlb_std
    config = MonteCarloConfig(runs=6, seed=2, nuisances=n, sensor_bias={"v": -0.002},
                              initial_state={"v": 0.1})  # fmt: skip
    with ThreadPoolExecutor(1) as ex:
        mc = monte_carlo(str(robust_design("sway")), config, executor=ex, progress=False)
    rows = [r.theta_hat + r.crlb_std_hat + r.crlb_std_true for r in mc.records]
    out["mc"] = np.array(rows, dtype=float).ravel()
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("paths", nargs="+", help="NPZ to write, or two to --compare")
    parser.add_argument("--compare", action="store_true", help="compare two NPZ files")
    args = parser.parse_args(argv)
    if args.compare:
        a, b = (np.load(p) for p in args.paths[:2])
        for key in a:
            print(f"{key:<8} max |difference| {float(np.max(np.abs(a[key] - b[key]))):.3g}")
        return 0
    np.savez(args.paths[0], **numbers())
    print(f"wrote {args.paths[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
