"""Command-line glue for other tools' logs: ``estimate --log LOG --map MAP.toml``,
``replay LOG --map MAP.toml`` and ``crlb PROFILE --map MAP.toml``.

Exit codes as everywhere in ``auv-excite``: 0 a converged fit, 1 a fit that did not
converge, 2 bad input (a map, log or option that cannot be used; the message names the
topic, field or key and what was found). The log is only ever read.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auv_excite.cli.estimate import run_estimate_cli
from auv_excite.cli.replay import run_replay
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import (
    check_json_destination,
    check_not_input,
    table_stream,
    write_json_result,
)
from auv_excite.identification.estimation import EstimationResult
from auv_excite.identification.multirate import (
    MultiRateData,
    estimate_multirate,
    multirate_information,
)
from auv_excite.ingest.mapping import LogMap, load_map
from auv_excite.ingest.series import LogSeries, read_series
from auv_excite.middleware.contract import Estimate
from auv_excite.middleware.nodes.estimating import estimate_entries
from auv_excite.middleware.nodes.identifier import format_table
from auv_excite.middleware.replay import replay_log
from auv_excite.signals.profiles import load_profile

__all__ = [
    "LogEstimate",
    "add_crlb_map_arguments",
    "add_log_arguments",
    "add_replay_map_arguments",
    "estimate_from_log",
    "run_crlb_with_map",
    "run_estimate",
    "run_estimate_from_log",
    "run_replay_dispatch",
    "run_replay_with_map",
]


@dataclass(frozen=True)
class LogEstimate:
    """A fit to a mapped log: the result, the series it used and the model."""

    result: EstimationResult
    series: LogSeries
    model: object

    def as_dict(self) -> dict:
        """The ``replay --json`` shape (``final``, ``parameters`` with ``name``, ``estimate``,
        ``crlb_std``, …) plus ``outputs`` (σ and residual RMS per channel) and ``log`` (the
        channels read: topic, field, samples, rate, stamp clock)."""
        r, s = self.result, self.series
        params, nuisances = estimate_entries(r)
        n = int(sum(x.stamps_ns.size for x in s.outputs))
        est = Estimate(
            0, time.time_ns(), "", True, 0.0, (s.t_end_ns - s.t0_ns) * 1e-9, n, params,
            bool(r.converged), str(r.message)[:4096], "replay", nuisances,
        )  # fmt: skip
        d = est.as_dict()
        d["outputs"] = r.to_dict()["outputs"]
        d["log"] = {
            "path": str(s.path),
            "map": None if s.log_map.path is None else str(s.log_map.path),
            "model": self.model.kind,
            "t0_ns": int(s.t0_ns),
            "t_end_ns": int(s.t_end_ns),
            "messages": s.messages,
            "channels": s.summary(),
        }
        return d


def initial_state(model, log_map: LogMap, data: MultiRateData):
    """The state at the simulation start: the map's ``[initial]`` values, ``"measured"``
    from the first sample of the output of that name, the model's rest or trim elsewhere
    (None when the map sets none); ``"estimate"`` states start there and are estimated."""
    if not log_map.initial:
        return None
    x0 = np.asarray(model.x0, dtype=float).copy()
    for state, value in log_map.initial.items():
        if value == "estimate":
            continue
        if value == "measured":
            values = data.output_values[data.output_names.index(state)]
            value = float(values[0])
        x0[list(model.state_names).index(state)] = value
    return x0


def estimate_from_log(
    log, log_map: LogMap, *, sigma=None, theta0=None, max_step: float | None = 0.05
) -> LogEstimate:
    """Read the mapped channels of ``log`` and fit the map's model to them (multi-rate)."""
    series = read_series(log, log_map)
    model = log_map.build_model()
    data = series.to_data()
    estimated = [s for s, v in log_map.initial.items() if v == "estimate"]
    result = estimate_multirate(
        model, data, theta0=theta0, sigma=sigma, max_step=max_step, offsets=log_map.offsets,
        x0=initial_state(model, log_map, data), initial=estimated, current=log_map.current,
    )  # fmt: skip
    return LogEstimate(result, series, model)


def _format(est: LogEstimate) -> str:
    r = est.result
    lines = [f"{'parameter':<10} {'estimate':>14} {'crlb_std':>12} {'RU %':>8}"]
    for n, th, c, ru in zip(r.parameter_names, r.theta, r.crlb_std, r.relative_crlb_percent):
        lines.append(f"{n:<10} {th:>14.6g} {c:>12.4g} {ru:>8.3f}")
    for n, v, c in zip(r.nuisance_names, r.nuisances, r.nuisance_crlb_std):
        lines.append(f"{n:<10} {v:>14.6g} {c:>12.4g} {'(nuisance)':>8}")
    lines.append("")
    lines.append(f"{'output':<8} {'topic':<24} {'samples':>8} {'rate Hz':>8} {'sigma':>11}")
    rows = {row["channel"]: row for row in est.series.summary()}
    for n, sg in zip(r.output_names, r.sigma):
        row = rows[n]
        rate = f"{row['rate_hz']:.3g}" if row["rate_hz"] else "-"
        lines.append(f"{n:<8} {row['topic']:<24} {row['samples']:>8} {rate:>8} {sg:>11.4g}")
    state = "converged" if r.converged else "NOT converged"
    lines.append(f"{state}: {r.message} (cost {r.cost:.6g}, {r.nfev} evaluations)")
    return "\n".join(lines)


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``--log``, ``--map``, ``--model`` and ``--max-step`` of ``auv-excite estimate``."""
    parser.add_argument(
        "--log",
        metavar="LOG",
        help="a rosbag2 folder, or a .mcap or .db3 file; with --map, the channels it names "
        "(without, this project's own trial log)",
    )
    parser.add_argument(
        "--map", metavar="MAP.toml", help="where each model input and output lives in --log"
    )
    _add_model(parser)
    parser.add_argument(
        "--max-step",
        type=float,
        default=0.05,
        help="longest RK4 step between samples [s]",
    )


def _add_model(parser) -> None:
    parser.add_argument(
        "--model", choices=("sway", "6dof"), default=None, help="model kind if the map has none"
    )


def add_replay_map_arguments(parser: argparse.ArgumentParser) -> None:
    """``--map`` and ``--model`` of ``auv-excite replay``."""
    parser.add_argument(
        "--map",
        metavar="MAP.toml",
        help="read LOG (a rosbag2 folder or any MCAP file) through this map and estimate",
    )
    _add_model(parser)


def add_crlb_map_arguments(parser: argparse.ArgumentParser) -> None:
    """``--map`` of ``auv-excite crlb``: score a planned sensor suite (``rate`` per output)."""
    parser.add_argument(
        "--map",
        metavar="MAP.toml",
        help="outputs and their sample rates (rate = Hz per output) for the CRLB",
    )


def _fail(command: str, exc) -> int:
    print(f"auv-excite {command}: {exc}", file=sys.stderr)
    return 2


def _check_destination(json_dest, args) -> None:
    """Refuse a ``--json`` file that is the map or the log, or lies inside a bag folder."""
    check_json_destination(json_dest)
    if json_dest in (None, "-"):
        return
    check_not_input(json_dest, {"map": args.map, "log": args.log}, "--json")
    log = Path(args.log).resolve()
    if log.is_dir() and log in Path(json_dest).resolve().parents:
        raise AuvExciteError(f"--json {json_dest}: inside the bag folder {args.log}; the log "
                             "is never written to")  # fmt: skip


def _fit_and_print(command: str, args, json_dest) -> int:
    try:
        _check_destination(json_dest, args)
        log_map = load_map(args.map, model=getattr(args, "model", None))
        est = estimate_from_log(
            args.log,
            log_map,
            sigma=getattr(args, "sigma", None),
            theta0=getattr(args, "start", None),
            max_step=getattr(args, "max_step", 0.05),
        )
    except (AuvExciteError, OSError) as exc:
        return _fail(command, exc)
    print(_format(est), file=table_stream(json_dest))
    if json_dest:
        write_json_result(json_dest, est.as_dict(), "--json")
    return 0 if est.result.converged else 1


def run_estimate_from_log(args) -> int:
    """``auv-excite estimate --log LOG [--map MAP.toml] [--json OUT|-]``."""
    if args.profile is not None or args.measurement is not None or args.synthetic is not None:
        return _fail("estimate", "--log takes no PROFILE, MEASUREMENT or --synthetic")
    if args.map is None:  # this project's own trial log
        try:
            _check_destination(args.json, args)
            result = replay_log(args.log)
        except (AuvExciteError, OSError) as exc:
            return _fail("estimate", exc)
        print(format_table(result.estimate, result.truth), file=table_stream(args.json))
        if args.json:
            write_json_result(args.json, result.as_dict(), "--json")
        return 0 if result.estimate.converged else 1
    return _fit_and_print("estimate", args, args.json)


def run_estimate(args) -> int:
    """``auv-excite estimate``: from a log (``--log``/``--map``) or a profile and data."""
    if args.log is not None or args.map is not None:
        if args.log is None:
            return _fail("estimate", "--map needs --log LOG")
        return run_estimate_from_log(args)
    if args.profile is None:
        return _fail("estimate", "give PROFILE [MEASUREMENT | --synthetic SEED], or --log LOG")
    return run_estimate_cli(args)


def run_replay_with_map(args) -> int:
    """``auv-excite replay LOG --map MAP.toml [--json]``: estimate from the mapped channels."""
    if args.rrd or args.publish or args.no_estimate:
        return _fail("replay", "--map estimates only: --rrd, --publish and --no-estimate need "
                     "this project's own trial log (no --map)")  # fmt: skip
    return _fit_and_print("replay", args, "-" if args.json else None)


def run_replay_dispatch(args) -> int:
    """``auv-excite replay``: with ``--map`` through the map, else this project's own log."""
    if args.map is not None:
        return run_replay_with_map(args)
    if Path(args.log).is_dir():
        return _fail(
            "replay",
            f"{args.log} is a folder (a rosbag2 bag?); give --map MAP.toml to say where the "
            "model's inputs and outputs are in it",
        )
    return run_replay(args)


def run_crlb_with_map(args) -> int:
    """``auv-excite crlb PROFILE --map MAP.toml``: CRLB of the profile's input with each
    mapped output sampled at its ``rate`` [Hz] (σ = RMS / SNR per channel)."""
    try:
        log_map = load_map(args.map)
        profile = load_profile(args.profile)
        if profile.model != log_map.model_kind:
            raise AuvExciteError(
                f"the profile is for the {profile.model!r} model, the map for "
                f"{log_map.model_kind!r}"
            )
        norates = [s.table for s in log_map.outputs if s.rate is None]
        if norates:
            raise AuvExciteError(f"{args.map}: give rate = <Hz> in {norates} to plan the CRLB")
        model = log_map.build_model()
        t = np.asarray(profile.t, dtype=float)
        u = np.asarray(profile.u, dtype=float)
        if tuple(profile.channels) != tuple(model.input_names):
            idx = [list(profile.channels).index(c) for c in model.input_names]
            u = u[:, idx]
        T = float(t[-1] + profile.sample_period)
        data = MultiRateData(
            tuple(model.input_names), (t,) * u.shape[1], tuple(u.T),
            tuple(s.channel for s in log_map.outputs),
            tuple(np.arange(0.0, T, 1.0 / s.rate) for s in log_map.outputs),
            tuple(np.zeros(np.arange(0.0, T, 1.0 / s.rate).size) for s in log_map.outputs),
            0.0,
        )  # fmt: skip
        info = multirate_information(model, data, snr=args.snr)
    except (AuvExciteError, OSError, ValueError) as exc:
        return _fail("crlb", exc)
    if args.json:
        doc = {
            "parameters": [
                {"name": n, "nominal": float(th), "crlb_std": float(c),
                 "relative_crlb_percent": float(r)}
                for n, th, c, r in zip(info.parameter_names, info.theta, info.crlb_std,
                                       info.relative_crlb_percent)
            ],
            "outputs": [
                {"name": n, "samples": int(k), "sigma": float(s)}
                for n, k, s in zip(info.output_names, info.n_samples, info.sigma)
            ],
        }  # fmt: skip
        print(json.dumps(doc, indent=1, allow_nan=False))
        return 0
    lines = [f"{'parameter':<10} {'nominal':>12} {'CRLB std':>12} {'rel. CRLB %':>12}"]
    for n, th, c, r in zip(info.parameter_names, info.theta, info.crlb_std,
                           info.relative_crlb_percent):  # fmt: skip
        lines.append(f"{n:<10} {th:>12.5g} {c:>12.4g} {r:>12.4g}")
    for n, k, s in zip(info.output_names, info.n_samples, info.sigma):
        lines.append(f"output {n}: {k} samples, sigma {s:.4g}")
    print("\n".join(lines))
    return 0
