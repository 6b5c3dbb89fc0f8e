"""``auv-excite run``: the main job on embedded defaults (the quick start)."""

from __future__ import annotations

import sys
import threading

from auv_excite.cli.trial import report_outcome
from auv_excite.middleware.nodes.common import install_stop_handlers
from auv_excite.middleware.trial import TrialSpec, launch_trial
from auv_excite.reproduce.quickstart import compare_inputs, shipped_profile


def run_quickstart(args) -> int:

    spec = None
    if not args.no_trial:
        profile = shipped_profile("sway")
        if profile is None:
            print("no shipped sway profile; skipping the trial", file=sys.stderr)
            return 1
        spec = TrialSpec(  # the trial's options are checked before the comparison runs
            profile=profile,
            out_dir=args.out,
            rate_factor=args.rate_factor,
            true_params="prior",
            seed=args.seed,
        )
    for kind in ("sway", "6dof"):
        print(compare_inputs(kind, seed=args.seed))
        print()
    if spec is None:
        return 0
    if not getattr(args, "quiet", False):
        print(f"trial: {spec.profile.name} at {args.rate_factor}x real time, true parameters "
              f"drawn from the prior (seed {args.seed}) ...", file=sys.stderr)  # fmt: skip
    stop = threading.Event()  # SIGINT/SIGTERM stop the nodes cleanly, as `auv-excite trial`
    install_stop_handlers(stop)
    return report_outcome(launch_trial(spec, stop))
