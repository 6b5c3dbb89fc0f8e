"""What a flood costs a node: the rate the simulator's two inputs and the identifier absorb.

A publisher process floods ``--keys`` (default ``cmd,trial``) of a simulated AUV, running
as its own process at 20 Hz, with invalid payloads for ``--seconds`` while a trial (owned
by this process) runs, at each of ``--rates`` per key; the same is measured without a
flood in the same run (the baseline). Printed per rate: the flood's rate [payloads/s],
what the simulator refused and dropped, and the largest gap between its measurement
stamps [ms] with and without the flood, their ratio, and the target (no gap over 2
sample periods, 100 ms). Then every key of an identifier node (no trial running) is
flooded the same way: printed, how many payloads it kept raw as refusals in its log, at
what rate, and how many its rings dropped.

Run: ``python bench/bench_flood.py [--seconds 5] [--rates 36000,0]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import numpy as np

from auv_excite.middleware import contract as c
from auv_excite.middleware.nodes.common import SUMMARY_PREFIX, SeqPublisher
from auv_excite.middleware.trial import _zenoh_args, node_command
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh, open_session

FLOODER = r"""
import sys, time, zenoh
from auv_excite.middleware.zenoh_config import ZenohSettings, open_session
listen, connect, keys = sys.argv[1], sys.argv[2].split(","), sys.argv[3].split(",")
seconds, rate = float(sys.argv[4]), float(sys.argv[5])  # rate: per key [1/s], 0 = flat out
s = open_session(ZenohSettings(listen=(listen,), connect=tuple(connect)))
pubs = [s.declare_publisher(k) for k in keys]
time.sleep(1.0)
junk = b'{"seq": 0, "stamp_ns": 0, "trial_id": "x", "t": "x"}'
n, start = 0, time.monotonic()
end = start + seconds
while (now := time.monotonic()) < end:
    if rate and n >= rate * len(pubs) * (now - start):
        time.sleep(0.001)
        continue
    for p in pubs:
        p.put(junk)
    n += len(pubs)
print(n / seconds, flush=True)
s.close()
"""


def _run(seconds: float, keys: list[str], flood: bool, rate: float = 0.0) -> dict:
    z_sim, z_me, z_flood = mesh(free_tcp_ports(3))
    cmd = node_command("sim", "--rate-factor", "1", *_zenoh_args(z_sim))
    sim = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    k = c.Keys()
    session = open_session(z_me)
    stamps = []
    sub = session.declare_subscriber(
        k.meas, lambda s: stamps.append(json.loads(s.payload.to_bytes())["stamp_ns"])
    )
    trial_pub, cmd_pub = SeqPublisher(session, k.trial), SeqPublisher(session, k.cmd)
    while not stamps:
        time.sleep(0.05)
    seq, stamp = trial_pub.stamp()
    trial_pub.put(c.Trial(seq, stamp, "bench", "start", model="sway", channels=["delta_r"],
                          identified=["Yv"], sample_period=0.05, duration=1e6))  # fmt: skip
    stop = threading.Event()

    def play():  # the owner's commands keep the trial alive
        while not stop.is_set():
            seq, stamp = cmd_pub.stamp()
            cmd_pub.put(c.Command(seq, stamp, "bench", 0.0, {"delta_r": 0.01}))
            time.sleep(0.05)

    player = threading.Thread(target=play, daemon=True)
    player.start()
    time.sleep(1.0)
    n0 = len(stamps)
    achieved = 0.0
    if flood:
        keys_ = ",".join(k.key(x) for x in keys)
        out = subprocess.run(
            [sys.executable, "-c", FLOODER, z_flood.listen[0], ",".join(z_flood.connect), keys_,
             str(seconds), str(rate)], capture_output=True, text=True, check=True,
        )  # fmt: skip
        achieved = float(out.stdout.strip())
    else:
        time.sleep(seconds + 1.0)
    window = np.array(stamps[n0:]) / 1e6
    stop.set()
    sub.undeclare()
    session.close()
    sim.terminate()
    text, _ = sim.communicate(timeout=30)
    summary = next(json.loads(line[len(SUMMARY_PREFIX):]) for line in text.splitlines()
                   if line.startswith(SUMMARY_PREFIX))  # fmt: skip
    refused = sum(sum(r.values()) for r in summary["refused"].values())
    return {"rate": achieved, "max_gap_ms": float(np.max(np.diff(window))), "refused": refused,
            "full_pulls": summary["dropped"], "late_ticks": summary["late_ticks"]}  # fmt: skip


def _run_identifier(seconds: float, rate: float) -> dict:
    """Flood every key of an identifier node (no trial) and read what it recorded."""
    import signal
    import tempfile

    z_id, z_flood = mesh(free_tcp_ports(2))
    with tempfile.TemporaryDirectory() as out:
        cmd = node_command("identify", "--out", out, "--no-rrd", "--keep-running",
                           "--rolling-period", "0", *_zenoh_args(z_id))  # fmt: skip
        ident = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 text=True)  # fmt: skip
        time.sleep(3.0)  # the node is up (it compiles nothing until a trial)
        keys_ = ",".join(c.Keys().key(x) for x in c.KINDS)
        t0 = time.monotonic()
        flooded = subprocess.run(
            [sys.executable, "-c", FLOODER, z_flood.listen[0], ",".join(z_flood.connect), keys_,
             str(seconds), str(rate)], capture_output=True, text=True, check=True,
        )  # fmt: skip
        ident.send_signal(signal.SIGINT)
        text, _ = ident.communicate(timeout=60)
        wall = time.monotonic() - t0
    summary = next(json.loads(line[len(SUMMARY_PREFIX):]) for line in text.splitlines()
                   if line.startswith(SUMMARY_PREFIX))  # fmt: skip
    refused = sum(sum(r.values()) for r in summary["refused"].values())
    return {"rate": float(flooded.stdout.strip()), "refused": refused,
            "dropped": summary["dropped"], "wall": wall}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="flood length [s] (default 5)")
    ap.add_argument("--keys", default="cmd,trial", help="keys flooded (default cmd,trial)")
    ap.add_argument(
        "--rates", default="36000,0",
        help="flood rates per key to run [1/s], 0 = as fast as the flooder goes (default "
        "36000,0: the rate of one zenoh-python peer in the hardening issue, then flat out)",
    )  # fmt: skip
    args = ap.parse_args()
    keys = args.keys.split(",")
    base = _run(args.seconds, keys, flood=False)
    for rate in (float(r) for r in args.rates.split(",")):
        fl = _run(args.seconds, keys, flood=True, rate=rate)
        ratio = fl["max_gap_ms"] / base["max_gap_ms"]
        how = "flat out" if not rate else f"{rate:.0f}/s per key"
        print(f"flood on {keys}, {how}: {fl['rate']:.0f} payloads/s in all for "
              f"{args.seconds:g} s; the simulator refused {fl['refused']} (the rest dropped in "
              f"Zenoh's rings; {fl['full_pulls']} pulls found a ring full), "
              f"{fl['late_ticks']} late ticks; largest meas gap {fl['max_gap_ms']:.1f} ms, "
              f"{base['max_gap_ms']:.1f} ms without (ratio {ratio:.2f}); target <= 100 ms "
              "(2 sample periods)")  # fmt: skip
    for rate in (float(r) for r in args.rates.split(",")):
        r = _run_identifier(args.seconds, rate)
        how = "flat out" if not rate else f"{rate:.0f}/s per key"
        print(f"identifier, every key flooded, {how}: {r['rate']:.0f} payloads/s in all for "
              f"{args.seconds:g} s; it recorded {r['refused']} refusals raw in its log "
              f"({r['refused'] / r['wall']:.0f}/s over the {r['wall']:.1f} s to the end of its "
              f"drain) and dropped {r['dropped']} (rings full)")  # fmt: skip


if __name__ == "__main__":
    main()
