"""Time per Fisher information matrix: exact (jacfwd through the RK4 scan) vs the paper's way.

    .venv/bin/python bench/bench_fim.py [--batch 64] [--repeats 3] [--ivp-trajectories 3]

For each model (sway: 3 parameters; 6-DOF: 30 parameters, four fins), 60 s at 20 Hz
(N = 1200 samples), inputs random piecewise-constant ±10° (holds 0.5–2 s), parameters
drawn from the ±25 % prior box:

- exact: ``output_gram`` on a batch (one compiled call: forward-mode tangents carried
  step by step through the RK4 scan, the per-channel Gram matrices accumulated inside it
  in 30-step blocks), then M = Σ_c G_c / σ_c² with σ = RMS(y)/30; also, for comparison,
  ``output_sensitivities`` (jacfwd through the whole scan) then
  ``information.fisher_information`` (S handed to numpy), the path before the Gram kernel;
- paper's way (Eq. 7): ``output_sensitivities_fd(..., integrator="solve_ivp")`` — scipy
  RK45 (rtol 1e-8) per trajectory, 2p + 1 trajectories, one parameter set at a time.
  For 6-DOF (61 trajectories of ~seconds each) only ``--ivp-trajectories`` are run and
  the time is extrapolated to 61; the output says so.
- for reference, the same central differences through the batched RK4 of this package.

CPU time (``time.process_time``, all threads of this process) is printed beside wall
time because the machine is shared: wall time moves with other people's jobs, CPU time
much less. Ratios are against the baseline measured in this same run. The JAX backend is
whatever ``jax.devices()`` gives (CPU here; a GPU where one is available).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from auv_excite.core.jaxtools import jax
from auv_excite.design.information import fisher_information
from auv_excite.models import build_model
from auv_excite.models.sensitivity import (
    _solve_ivp_outputs,
    output_gram,
    output_sensitivities,
    output_sensitivities_fd,
)

DT = 0.05  # [s]
N = 1200  # 60 s at 20 Hz
SNR = 30.0


def _inputs(model, B, rng):
    """Random piecewise-constant inputs [B, N, m] within the fin limits [rad]."""
    u = np.empty((B, N, model.n_inputs))
    for b in range(B):
        for c in range(model.n_inputs):
            k = 0
            while k < N:
                hold = int(rng.integers(10, 41))
                u[b, k : k + hold, c] = rng.uniform(model.input_lower[c], model.input_upper[c])
                k += hold
    return u


def _thetas(model, B, rng):
    lo, hi = model.prior_bounds()
    return rng.uniform(lo, hi, (B, model.n_parameters))


def _sigma(y):
    return np.maximum(np.sqrt(np.mean(y**2, axis=-2)) / SNR, 1e-9)


def _timed(fn, repeats):
    """Best (wall, cpu) over ``repeats`` calls [s], and the last result."""
    best_w = best_c = np.inf
    out = None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_w = min(best_w, time.perf_counter() - w0)
        best_c = min(best_c, time.process_time() - c0)
    return best_w, best_c, out


def _ms(s):
    return f"{1e3 * s:9.2f} ms"


def bench_model(kind, args, rng):
    model = build_model(kind)
    p = model.n_parameters
    B = args.batch
    u, th = _inputs(model, B, rng), _thetas(model, B, rng)

    def exact():
        # Gram matrices contracted in the compiled call; M = Σ_c G_c / σ_c² (Eq. 5).
        y, G = output_gram(model, u, DT, th)
        return np.einsum("bipq,bi->bpq", G, 1.0 / _sigma(y) ** 2)

    def via_s():
        y, S = output_sensitivities(model, u, DT, th)
        return fisher_information(S, _sigma(y))

    w0, c0 = time.perf_counter(), time.process_time()
    exact()  # compiles
    compile_w, compile_c = time.perf_counter() - w0, time.process_time() - c0
    ew, ec, M = _timed(exact, args.repeats)
    via_s()
    vw, vc, M_s = _timed(via_s, args.repeats)
    assert np.all(np.isfinite(M))
    assert np.allclose(M, M_s, rtol=1e-8, atol=0)

    # Paper's way: solve_ivp, 2p + 1 trajectories for one parameter set.
    u1, th1 = u[0], th[0]
    n_traj = 2 * p + 1
    if kind == "sway" or args.ivp_trajectories >= n_traj:
        pw, pc, _ = _timed(
            lambda: output_sensitivities_fd(model, u1, DT, th1, integrator="solve_ivp"), 1
        )
        how = f"{n_traj} trajectories run"
    else:
        k = max(1, args.ivp_trajectories)
        _solve_ivp_outputs(model, u1[:20], DT, th1)  # compile the jitted rhs first
        w0, c0 = time.perf_counter(), time.process_time()
        for j in range(k):
            _solve_ivp_outputs(model, u1, DT, th1 * (1 + 1e-4 * (j % 2)))
        pw = (time.perf_counter() - w0) * n_traj / k
        pc = (time.process_time() - c0) * n_traj / k
        how = f"{k} of {n_traj} trajectories run, time extrapolated x{n_traj / k:.1f}"

    # Central differences through the batched RK4 of this package, for reference.
    output_sensitivities_fd(model, u1, DT, th1, rel_step=1e-4)
    fw, fc, _ = _timed(lambda: output_sensitivities_fd(model, u1, DT, th1, rel_step=1e-4), 2)

    print(f"\n{kind}: p = {p} parameters, N = {N} samples (60 s at 20 Hz), batch {B}")
    print(f"  compile (first call)              wall {_ms(compile_w)}  cpu {_ms(compile_c)}")
    print(f"  exact FIM per parameter set       wall {_ms(ew / B)}  cpu {_ms(ec / B)}")
    print(f"    (via S and numpy fisher_information: wall {_ms(vw / B)}  cpu {_ms(vc / B)})")
    print(f"  paper's way per FIM ({how})")
    print(f"                                    wall {_ms(pw)}  cpu {_ms(pc)}")
    print(f"  FD through batched RK4 per FIM    wall {_ms(fw)}  cpu {_ms(fc)}")
    rw, rc = pw / (ew / B), pc / (ec / B)
    print(f"  ratio paper's way / exact         wall {rw:9.0f} x   cpu {rc:9.0f} x")
    return {"kind": kind, "exact_wall": ew / B, "exact_cpu": ec / B, "paper_wall": pw}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64, help="parameter sets per call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ivp-trajectories", type=int, default=3, help="6-DOF solve_ivp runs")
    ap.add_argument("--models", default="sway,6dof")
    args = ap.parse_args(argv)
    print(
        f"backend {jax.default_backend()} ({jax.devices()[0].device_kind}), "
        f"{os.cpu_count()} cpus, {platform.processor() or platform.machine()}, "
        f"jax {jax.__version__}, float64; paper's way: solve_ivp calls the jitted rhs "
        "from Python per evaluation and restarts at each input switch"
    )
    rng = np.random.default_rng(20170)
    res = [bench_model(k, args, rng) for k in args.models.split(",")]
    six = [r for r in res if r["kind"] == "6dof"]
    if six:
        r = six[0]
        print(
            "\ntargets: 6-DOF FIM <= 10 ms batched: "
            f"wall {1e3 * r['exact_wall']:.1f} ms, "
            f"cpu {1e3 * r['exact_cpu']:.1f} ms; >= 200x the paper's way: "
            f"{r['paper_wall'] / r['exact_wall']:.0f}x (wall)"
        )


if __name__ == "__main__":
    main()
