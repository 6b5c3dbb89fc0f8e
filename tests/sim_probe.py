"""A simulator node run idle in a thread of the test, its truth stream received by a plain
Zenoh session (loopback, scouting off): what the vehicle does with no commands."""

from __future__ import annotations

import threading
import time

from auv_excite.middleware.contract import Keys, decode
from auv_excite.middleware.nodes import run_sim
from auv_excite.middleware.zenoh_config import open_session


def idle_truth(config, probe_settings, n: int = 60, timeout: float = 60.0):
    """Run ``run_sim(config)`` until ``n`` truth messages came (or ``timeout`` [s]), then
    stop it. Returns the decoded truths and the node's summary (None if it did not end)."""
    stop, done, got = threading.Event(), [], []
    node = threading.Thread(target=lambda: done.append(run_sim(config, stop)), daemon=True)
    node.start()
    with open_session(probe_settings) as session:
        sub = session.declare_subscriber(Keys("hydrolab300").truth,
                                         lambda s: got.append(s.payload.to_bytes()))  # fmt: skip
        deadline = time.monotonic() + timeout
        while len(got) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    stop.set()
    node.join(30)
    return [decode("truth", p) for p in list(got)], (done[0] if done else None)
