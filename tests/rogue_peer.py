"""A rogue Zenoh peer, run as its own process by tests/test_rogue_peer.py.

``python tests/rogue_peer.py SETTINGS.json`` joins the mesh described in the file (listen
and connect endpoints on loopback, scouting off), waits until measurements of the trial
``trial_id`` flow, then tries, in this order, everything a peer on an open bus can try:

1. a payload with a 400-digit integer in every field of every key;
2. a start for another trial, an ``end`` and commands for the running trial (hijack), and
   measurements of the running trial far outside its envelope;
3. a forged final estimate of the running trial;
4. a flood of invalid payloads on ``cmd``, ``trial`` and ``meas`` for ``flood_s`` seconds,
   as fast as one zenoh-python peer can publish.

It prints one JSON line with what it sent, and exits 0. Nothing in it is imported by the
package.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from auv_excite.middleware import contract as c
from auv_excite.middleware.zenoh_config import ZenohSettings, open_session

BIG = "9" * 400


def _big_everywhere(kind: str) -> list[bytes]:
    """One payload per top-level field of ``kind``'s schema with a 400-digit integer there."""
    fields = list(c.schema_of(kind)["properties"])
    base = {f: 0 for f in fields}
    out = []
    for f in fields:
        text = json.dumps(base).replace(f'"{f}": 0', f'"{f}": {BIG}')
        out.append(text.encode())
    out.append(b'{"seq": 0, "stamp_ns": 0, "trial_id": "x", "t": 0, "u": {"delta_r": ' +
               BIG.encode() + b"}}")  # fmt: skip
    return out


def main(path: str) -> int:
    cfg = json.load(open(path))
    keys = c.Keys(cfg["vehicle"])
    trial_id = cfg["trial_id"]
    session = open_session(ZenohSettings(listen=tuple(cfg["listen"]),
                                         connect=tuple(cfg["connect"])))  # fmt: skip
    seen: list[dict] = []

    def on_meas(sample):
        try:
            d = json.loads(sample.payload.to_bytes())
            if d.get("trial_id") == trial_id:
                seen.append(d)
        except ValueError:
            pass

    sub = session.declare_subscriber(keys.meas, on_meas)
    pubs = {k: session.declare_publisher(keys.key(k)) for k in c.KINDS}
    deadline = time.monotonic() + 60
    while len(seen) < 40 and time.monotonic() < deadline:  # two vehicle seconds in
        time.sleep(0.01)
    sent = {"big": 0, "hijack": 0, "forged_estimate": 0, "flood": 0}
    # 1. big integers everywhere
    for kind in c.KINDS:
        for payload in _big_everywhere(kind):
            pubs[kind].put(payload)
            sent["big"] += 1
    # 2. hijack: another trial's start, our trial's end and commands
    now = time.time_ns()
    other = c.Trial(0, now, "rogue-trial", "start", model="sway", vehicle="hydrolab300",
                    channels=["delta_r"], identified=["Yv"], sample_period=0.05,
                    duration=10.0)  # fmt: skip
    pubs["trial"].put(c.encode(other))
    for i in range(20):
        cmd = c.Command(i, time.time_ns(), trial_id, 1.0, {"delta_r": 0.3})
        pubs["cmd"].put(c.encode(cmd))
        time.sleep(0.005)
    pubs["trial"].put(c.encode(c.Trial(1, time.time_ns(), trial_id, "end", n_commands=5)))
    sent["hijack"] = 22
    # forged measurements of the running trial: if taken, they break the envelope and the fit
    for i in range(20):
        m = c.Measurement(i, time.time_ns(), trial_id, 1000 + i, 50.0 + 0.05 * i, 0.05,
                          {"v": 5.0, "vdot": 5.0}, {"delta_r": 0.3})  # fmt: skip
        pubs["meas"].put(c.encode(m))
        time.sleep(0.005)
    sent["forged_meas"] = 20
    # 3. a forged final estimate of the running trial
    forged = c.Estimate(0, time.time_ns(), trial_id, True, 0.0, 1.0, 10,
                        [c.ParameterEstimate("Yv", 1.0, 0.1)], True, "forged")  # fmt: skip
    pubs["estimate"].put(c.encode(forged))
    sent["forged_estimate"] = 1
    time.sleep(0.2)
    # 4. the flood: invalid payloads as fast as this peer publishes them
    flood = [pubs["cmd"], pubs["trial"], pubs["meas"]]
    junk = b'{"seq": 0, "stamp_ns": 0, "trial_id": "' + trial_id.encode() + b'", "t": "x"}'
    end = time.monotonic() + cfg["flood_s"]
    n = 0
    while time.monotonic() < end:
        for p in flood:
            p.put(junk)
        n += 3
    sent["flood"] = n
    sent["flood_s"] = cfg["flood_s"]
    sub.undeclare()
    session.close()
    print(json.dumps(sent), flush=True)
    return 0


if __name__ == "__main__":
    zenoh.init_log_from_env_or("error")
    sys.exit(main(sys.argv[1]))
