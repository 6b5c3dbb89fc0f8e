"""Player timing and command-to-measurement latency over Zenoh on loopback.

For each rate (20 Hz and 100 Hz by default) the simulated AUV runs as its own process at
that rate and the player plays a random APRBS for ``--duration`` seconds of real time.
Printed, in milliseconds:

- period jitter ``|t_k - t_{k-1} - T|`` of the player's publications (p50, p99, max), and
  the lateness ``t_k - deadline_k``, against a naive ``time.sleep(T)`` loop measured in
  the same run (the baseline; ratio = naive / player);
- latency: command transit (player -> sim), measurement transit (sim -> player), their
  sum (the middleware round trip), and command publication -> first measurement that
  applies it, which adds the simulator's sample-and-hold wait (up to one period);
- lost messages: commands sent minus received by the simulator, and measurement
  sequence gaps seen by the player.

Run: ``python bench/bench_middleware.py [--duration 60] [--rates 20,100]``. Targets on the
project's 2-core machine: jitter p99 < 1 ms, latency p99 < 5 ms, zero lost messages.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from auv_excite.middleware.nodes.common import SUMMARY_PREFIX
from auv_excite.middleware.nodes.player import PlayerConfig, PlayPlan, run_player
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh
from auv_excite.models import build_model
from auv_excite.signals.aprbs import random_aprbs


def naive_loop(period: float, n: int) -> dict:
    """Baseline: ``time.sleep(period)`` between publications, no deadlines [ms]."""
    t = [time.perf_counter()]
    for _ in range(n):
        time.sleep(period)
        t.append(time.perf_counter())
    d = np.diff(t)
    late = (np.asarray(t) - t[0] - period * np.arange(len(t))) * 1e3
    return {
        "period_error_ms": _pct(np.abs(d - period) * 1e3),
        "lateness_ms": _pct(late),  # drifts: each sleep's overshoot accumulates
    }


def _pct(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def run_rate(rate: float, duration: float, seed: int) -> dict:
    dt = 1.0 / rate
    m = build_model("sway")
    t = np.arange(0.0, duration, dt)
    u = random_aprbs(t, -np.deg2rad(10), np.deg2rad(10), 0.5, channels=1, rng=seed)
    plan = PlayPlan(
        f"bench-{rate:g}Hz", "0" * 64, "sway", "hydrolab300", m.input_names,
        m.parameter_names, dt, u, m.input_lower, m.input_upper,
    )  # fmt: skip
    z_sim, z_play = mesh(free_tcp_ports(2))
    cmd = [sys.executable, "-m", "auv_excite.cli.middleware", "node", "sim", "--dt", repr(dt),
           "--sigma", "v=1e-4,vdot=1e-4", "--listen", z_sim.listen[0],
           "--connect", z_sim.connect[0]]  # fmt: skip
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        cfg = PlayerConfig(plan, f"bench-{rate:g}", envelope={}, silence_timeout=5.0,
                           wait_timeout=120.0, zenoh=z_play)  # fmt: skip
        player = run_player(cfg, threading.Event())
    finally:
        time.sleep(0.5)  # let the neutral end command arrive before counting
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=30)
    sim_summary = {}
    for line in out.splitlines():
        if line.startswith(SUMMARY_PREFIX):
            sim_summary = json.loads(line[len(SUMMARY_PREFIX) :])
    naive = naive_loop(dt, min(len(u), int(10 * rate)))
    return {
        "rate_hz": rate,
        "commands_sent": player.commands_sent + 1,  # + the neutral end command
        "commands_received_by_sim": sim_summary.get("commands"),
        "player": {"period_error_ms": player.period_error_ms, "lateness_ms": player.lateness_ms},
        "naive_sleep": naive,
        "latency_ms": player.latency_ms,
        "measurements_received": player.measurements,
        "measurement_gaps": player.measurement_gaps,
        "sim_late_ticks": sim_summary.get("late_ticks"),
        "event": player.event,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per rate")
    ap.add_argument("--rates", default="20,100", help="player rates [Hz], comma separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    results = []
    for rate in [float(r) for r in args.rates.split(",")]:
        r = run_rate(rate, args.duration, args.seed)
        results.append(r)
        pj, nj = r["player"]["period_error_ms"], r["naive_sleep"]["period_error_ms"]
        lat = r["latency_ms"]
        lost_cmd = r["commands_sent"] - (r["commands_received_by_sim"] or 0)
        print(f"== {rate:g} Hz, {args.duration:g} s ({r['event']}) ==")
        print(
            f"period jitter [ms]  player p50 {pj['p50']:.3f} p99 {pj['p99']:.3f} max "
            f"{pj['max']:.3f} | naive sleep p50 {nj['p50']:.3f} p99 {nj['p99']:.3f} max "
            f"{nj['max']:.3f} | ratio p99 naive/player {nj['p99'] / max(pj['p99'], 1e-9):.1f}"
        )
        lt = r["player"]["lateness_ms"]
        drift = r["naive_sleep"]["lateness_ms"]["max"]
        print(
            f"lateness vs deadline [ms] p50 {lt['p50']:.3f} p99 {lt['p99']:.3f} max "
            f"{lt['max']:.3f} (naive sleep drifts to {drift:.1f})"
        )
        for name in ("cmd_transit", "meas_transit", "round_trip_middleware", "cmd_to_meas"):
            x = lat[name]
            if x.get("n"):
                print(f"latency {name:<22} [ms] p50 {x['p50']:.3f} p99 {x['p99']:.3f} max "
                      f"{x['max']:.3f} (n={x['n']})")  # fmt: skip
        print(f"lost: commands {lost_cmd}, measurement sequence gaps {r['measurement_gaps']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
