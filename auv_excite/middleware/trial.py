"""The launcher: ``auv-excite trial`` starts the identifier, the simulated AUV and the
player as separate processes on one loopback Zenoh mesh, waits for the trial to end,
stops them with SIGTERM, and reports.

Processes are started with ``subprocess`` (never ``fork``: a forked Zenoh or rerun
process can hang). Each node listens on its own free port on 127.0.0.1 and connects to
the other two (peers do not relay, scouting is off). Order: identifier, simulator,
player; the player waits for the other two by liveliness. The launcher then waits for
the player to finish, for the identifier to record its final estimate, and sends
SIGTERM to the simulator (SIGKILL only after ``stop_timeout``).

Exit code: 0 when every node exited 0, the trial ended (not aborted) and a final estimate
was recorded; otherwise the first failing node's code (3 for an aborted trial), or 1.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from auv_excite.core.documents import DocumentError, loads_json
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import check_not_input
from auv_excite.identification.estimation import METHODS
from auv_excite.middleware.contract import check_trial_id, decode
from auv_excite.middleware.nodes.common import (
    SUMMARY_PREFIX,
    NodeExit,
    check_rate_factor,
    is_finite_number,
    parse_envelope,
)
from auv_excite.middleware.nodes.identifier import format_table
from auv_excite.middleware.nodes.player import PlayerConfig, plan_from_profile
from auv_excite.middleware.nodes.sim import noise_sigma_for_profile, true_parameters
from auv_excite.middleware.recording import free_log_stem
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh
from auv_excite.models import build_model
from auv_excite.models.current import CurrentDrift
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.process_noise import ProcessNoise
from auv_excite.signals.profiles import input_files

__all__ = [
    "TrialSpec",
    "TrialOutcome",
    "launch_trial",
    "node_command",
]


@dataclass(frozen=True)
class TrialSpec:
    """One trial to run.

    Parameters
    ----------
    profile : str or Path
        Profile JSON to play.
    out_dir : str or Path
        Folder of logs (MCAP, .rrd, node output).
    trial_id : str or None
        Trial name (default: ``trial-<UTC time>``).
    rate_factor : float
        Speed relative to real time [-].
    true_params : str
        ``"nominal"`` or ``"prior"``.
    seed : int
        Seed of the hidden parameters and of the noise.
    snr : float
        Measurement signal-to-noise ratio [-] (σ = RMS of the response / snr).
    rolling_period : float
        Vehicle time between rolling estimates [s].
    envelope : tuple of str
        ``OUT=LIMIT`` overrides for the player (``("none",)`` for none).
    silence_timeout : float
        Player's measurement timeout [s].
    rerun_connect : str or None
        Identifier streams to this viewer too.
    rrd : bool
        Write the .rrd.
    timeout : float
        Longest run of the whole trial beyond the profile's length [s].
    stop_timeout : float
        Wait after SIGTERM before SIGKILL [s]: longer than Zenoh's own bound on closing a
        session (:data:`~auv_excite.middleware.zenoh_config.ZENOH_CLOSE_TIMEOUT`), so that
        a node whose close runs into it still exits by itself and reports.
    sensor_bias, initial_state : mapping of str to float
        The simulated vehicle's sensor offsets per output [output units] and its start
        [SI] (sea effects; default none, rest).
    current : tuple of float or None
        The simulated vehicle's constant ocean current, NED [m/s] (or the model's
        components); None: still water.
    nuisances : Nuisances or None
        What the identifier estimates (or knows) besides the derivatives.
    process_noise : ProcessNoise or None
        Random forces on the simulated vehicle (:mod:`auv_excite.models.process_noise`);
        default none.
    foxglove : str or None
        ``[HOST:]PORT`` of the identifier's live Foxglove WebSocket server; None for none.
    method : {"output-error", "filter-error"}
        The identifier's estimator (filter error for a vehicle under process noise).
    method_cutoff : float or None
        Filter error: the forces' corner it assumes [rad/s]; default the process noise's
        cutoff when there is process noise, else 2.
    current_drift : CurrentDrift or None
        The simulated current wanders about ``current`` (:class:`~auv_excite.models.current.
        CurrentDrift`); None: a constant current.
    """

    profile: str | Path
    out_dir: str | Path = "logs"
    trial_id: str | None = None
    rate_factor: float = 1.0
    true_params: str = "nominal"
    seed: int = 0
    snr: float = 30.0
    rolling_period: float = 10.0
    envelope: tuple = ()
    silence_timeout: float = 1.0
    rerun_connect: str | None = None
    rrd: bool = True
    timeout: float = 600.0
    stop_timeout: float = 30.0
    process_noise: ProcessNoise | None = None
    sensor_bias: Mapping[str, float] = field(default_factory=dict)
    initial_state: Mapping[str, float] = field(default_factory=dict)
    nuisances: Nuisances | None = None
    foxglove: str | None = None
    current: tuple | None = None
    method: str = "output-error"
    method_cutoff: float | None = None
    current_drift: CurrentDrift | None = None

    def __post_init__(self) -> None:
        def positive(name, allow_zero=False):
            v = getattr(self, name)
            if not (is_finite_number(v) and (v >= 0 if allow_zero else v > 0)):
                want = ">= 0" if allow_zero else "> 0"
                raise AuvExciteError(f"trial {name}: expected a finite number {want}, got {v!r}")

        check_rate_factor(self.rate_factor, "trial rate_factor")
        for name in ("snr", "silence_timeout", "timeout", "stop_timeout"):
            positive(name)
        positive("rolling_period", allow_zero=True)
        if self.true_params not in ("nominal", "prior"):
            raise AuvExciteError(
                f"trial true_params: expected 'nominal' or 'prior', got {self.true_params!r}"
            )
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise AuvExciteError(f"trial seed: expected an integer >= 0, got {self.seed!r}")
        if self.trial_id is not None:
            check_trial_id(self.trial_id, "trial --trial-id")
        if self.current_drift is not None and not isinstance(self.current_drift, CurrentDrift):
            raise AuvExciteError(
                f"trial current_drift: expected a CurrentDrift or None, got {self.current_drift!r}"
            )
        if self.method not in METHODS:
            raise AuvExciteError(
                f"trial method: expected one of {list(METHODS)}, got {self.method!r}"
            )
        if self.method_cutoff is not None:
            positive("method_cutoff")
            if self.method != "filter-error":
                raise AuvExciteError(
                    "trial method_cutoff is the filter-error method's; give method "
                    "'filter-error' with it, or leave it out"
                )
        drifting = self.current_drift is not None and self.current_drift.active
        if self.method == "filter-error" and drifting:
            raise AuvExciteError(
                "trial method 'filter-error' models a constant current (--current-estimate), "
                "not a drifting one; leave out the drift or use method 'output-error'"
            )
        if self.current is not None:
            values = tuple(self.current) if isinstance(self.current, (tuple, list)) else ()
            if len(values) not in (1, 3) or not all(map(is_finite_number, values)):
                raise AuvExciteError(
                    f"trial current: expected NED (N, E, D) or one sway value, finite numbers "
                    f"[m/s], got {self.current!r}"
                )


@dataclass
class TrialOutcome:
    """What happened."""

    exit_code: int
    trial_id: str
    mcap: str = ""
    rrd: str = ""
    codes: dict = field(default_factory=dict)
    summaries: dict = field(default_factory=dict)
    table: str = ""
    message: str = ""


def _env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def node_command(name: str, *args: str) -> list[str]:
    """The command line that starts node ``name`` in a fresh interpreter."""
    return [sys.executable, "-m", "auv_excite.cli.middleware", "node", name, *args]


def _process_arguments(process_noise) -> list[str]:
    """The sim node's ``--process-noise`` and ``--process-cutoff`` (none when off)."""
    if process_noise is None or not process_noise.active:
        return []
    if process_noise.std is not None:
        raise AuvExciteError("trial process noise: give it as a ratio, not as a force std")
    return ["--process-noise", repr(float(process_noise.ratio)),
            "--process-cutoff", repr(float(process_noise.cutoff))]  # fmt: skip


def _method_arguments(spec: TrialSpec) -> list[str]:
    """The identifier's ``--method`` and ``--method-cutoff`` (none for output error): the
    cutoff the trial gives, else that of its process noise."""
    if spec.method == "output-error":
        return []
    cutoff = spec.method_cutoff
    if cutoff is None:
        cutoff = (spec.process_noise or ProcessNoise()).cutoff
    return ["--method", spec.method, "--method-cutoff", repr(float(cutoff))]


def _assignments(flag: str, table) -> list[str]:
    return [flag, ",".join(f"{k}={float(v)!r}" for k, v in table.items())] if table else []


def _zenoh_args(settings) -> list[str]:
    out = []
    for ep in settings.listen:
        out += ["--listen", ep]
    for ep in settings.connect:
        out += ["--connect", ep]
    return out


def _summary(path: Path) -> dict | None:
    if not path.is_file():
        return None

    found = None
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith(SUMMARY_PREFIX):
            try:
                found = loads_json(line[len(SUMMARY_PREFIX) :], what=f"summary in {path}")
            except DocumentError:
                found = None
    return found if isinstance(found, dict) else None


def _check_envelope(items, plan) -> None:
    """Refuse an ``OUT=LIMIT`` override the player would refuse, before the nodes start."""

    envelope = parse_envelope(items)
    if envelope:  # None: the player's default; {}: none
        PlayerConfig(plan=plan, trial_id="check", envelope=envelope)


def _new_trial_id(out: Path) -> str:
    """``trial-<UTC time>``, with a suffix if a log of that second is already in ``out``."""

    return free_log_stem(out, time.strftime("trial-%Y%m%dT%H%M%SZ", time.gmtime()))


def launch_trial(spec: TrialSpec, stop: threading.Event | None = None) -> TrialOutcome:
    """Run one trial as three processes; see the module docstring.

    Parameters
    ----------
    spec : TrialSpec
    stop : threading.Event, optional
        Set (e.g. by a signal handler) to stop the nodes early.

    Examples
    --------
    >>> from auv_excite.signals.designs import robust_design
    >>> spec = TrialSpec(profile=robust_design("sway"), rate_factor=4.0, out_dir="logs")
    >>> spec.rate_factor, spec.true_params
    (4.0, 'nominal')

    ``launch_trial(spec)`` then runs the three nodes (about 16 s at 4x real time) and returns
    a :class:`TrialOutcome` with the exit code, the logs' paths and the estimate table.
    """

    stop = stop or threading.Event()
    plan = plan_from_profile(spec.profile)
    _check_envelope(spec.envelope, plan)  # before any node starts
    out = Path(spec.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    trial_id = spec.trial_id or _new_trial_id(out)
    inputs = input_files(spec.profile, plan.vehicle)
    for name in (
        "mcap",
        "rrd",
        *(f"{n}.{s}" for n in ("identify", "sim", "player") for s in ("out", "err")),
    ):
        check_not_input(out / f"{trial_id}.{name}", inputs, "trial file")
    if (out / f"{trial_id}.mcap").exists():  # the recorder would refuse it, nodes up
        raise AuvExciteError(
            f"trial id {trial_id!r}: {out / f'{trial_id}.mcap'} exists and a trial never "
            "overwrites a log; give another --trial-id (or --out folder), or move the old log"
        )
    model = build_model(plan.model, plan.vehicle, channels=plan.channels)
    theta = true_parameters(model, spec.true_params, spec.seed)
    sigma = noise_sigma_for_profile(model, plan.u, plan.sample_period, theta, spec.snr)
    z_id, z_sim, z_play = mesh(free_tcp_ports(3))
    key_vehicle = model.vehicle.name
    commands = {
        "identify": node_command(
            "identify", "--key-vehicle", key_vehicle, "--trial-id", trial_id, "--out", str(out),
            "--rolling-period", str(spec.rolling_period), "-v",
            *(["--no-rrd"] if not spec.rrd else []),
            *(["--rerun-connect", spec.rerun_connect] if spec.rerun_connect else []),
            *(["--foxglove", spec.foxglove] if spec.foxglove else []),
            *(spec.nuisances.arguments() if spec.nuisances else []),
            *_method_arguments(spec),
            *_zenoh_args(z_id),
        ),
        "sim": node_command(
            "sim", "--model", plan.model, "--vehicle", plan.vehicle,
            "--channels", ",".join(plan.channels), "--dt", repr(plan.sample_period),
            "--rate-factor", repr(spec.rate_factor), "--true-params", spec.true_params,
            "--seed", str(spec.seed), "--key-vehicle", key_vehicle,
            "--sigma", ",".join(f"{k}={v!r}" for k, v in sigma.items()), "-v",
            *_process_arguments(spec.process_noise),
            *_assignments("--sensor-bias", spec.sensor_bias),
            *_assignments("--initial-state", spec.initial_state),
            *(["--current", ",".join(repr(float(c)) for c in spec.current)]
              if spec.current is not None else []),
            *(["--current-drift", f"{spec.current_drift.std!r}@"
               f"{spec.current_drift.time_constant!r}"] if spec.current_drift else []),
            *_zenoh_args(z_sim),
        ),
        "player": node_command(
            "player", "--profile", str(spec.profile), "--trial-id", trial_id,
            "--rate-factor", repr(spec.rate_factor), "--require", "sim,identifier",
            "--silence-timeout", repr(spec.silence_timeout), "--key-vehicle", key_vehicle,
            "--envelope-snr", repr(spec.snr), "-v",
            *sum((["--envelope", e] for e in spec.envelope), []),
            *_zenoh_args(z_play),
        ),
    }  # fmt: skip
    procs: dict[str, subprocess.Popen] = {}
    files = {}
    outcome = TrialOutcome(exit_code=NodeExit.FAILED, trial_id=trial_id)
    env = _env()
    try:
        for name in ("identify", "sim", "player"):
            fo = open(out / f"{trial_id}.{name}.out", "w")  # noqa: SIM115 - closed below
            fe = open(out / f"{trial_id}.{name}.err", "w")  # noqa: SIM115
            files[name] = (fo, fe)
            procs[name] = subprocess.Popen(commands[name], stdout=fo, stderr=fe, env=env)
        deadline = time.monotonic() + plan.duration / spec.rate_factor + spec.timeout
        # 1. the player finishes (end, abort, or not ready)
        _wait(procs["player"], deadline, stop, watch=procs)
        # 2. the identifier records its final estimate and exits
        # (only if a trial was played: after NOT_READY the identifier has nothing to finish)
        played = procs["player"].poll() in (NodeExit.OK, NodeExit.ABORTED)
        if played and not stop.is_set():
            _wait(procs["identify"], deadline, stop, watch={"identify": procs["identify"]})
    finally:
        for name in ("player", "identify", "sim"):
            _terminate(procs.get(name), spec.stop_timeout)
        for fo, fe in files.values():
            fo.close()
            fe.close()
    for name, p in procs.items():
        outcome.codes[name] = p.returncode
        outcome.summaries[name] = _summary(out / f"{trial_id}.{name}.out")
    ident = outcome.summaries.get("identify") or {}
    outcome.mcap = ident.get("mcap", str(out / f"{trial_id}.mcap"))
    outcome.rrd = ident.get("rrd", "")
    play = outcome.summaries.get("player") or {}
    failed = [n for n in ("player", "identify", "sim") if outcome.codes.get(n) != 0]
    if ident.get("final"):
        est = decode("estimate", json.dumps(ident["final"]).encode())
        outcome.table = format_table(est, ident.get("theta_true") or {})
    if stop.is_set():
        outcome.exit_code, outcome.message = NodeExit.FAILED, "stopped by signal"
    elif failed:
        first = failed[0]
        code = outcome.codes[first]
        outcome.exit_code = code if isinstance(code, int) and code > 0 else NodeExit.FAILED
        outcome.message = f"node {first} exited with {code}" + (
            f" ({play.get('reason')})" if first == "player" and play.get("reason") else ""
        )
    elif play.get("event") != "end":
        outcome.exit_code, outcome.message = NodeExit.ABORTED, play.get("reason", "not ended")
    elif not ident.get("final"):
        outcome.exit_code, outcome.message = NodeExit.FAILED, "no final estimate recorded"
    else:
        outcome.exit_code, outcome.message = NodeExit.OK, "trial completed"
    return outcome


#: How long the player is given to notice that another node died (it aborts by liveliness
#: during a trial) before the launcher stops waiting for it [s].
_DIED_GRACE = 5.0


def _wait(proc, deadline: float, stop: threading.Event, watch: dict) -> None:
    """Wait for ``proc`` to exit, the deadline, ``stop``, or another watched node to fail
    (then at most :data:`_DIED_GRACE` more: a node that died before the trial, say with bad
    settings, would otherwise keep the player waiting its whole ``wait_timeout``)."""
    died_at = None
    while proc.poll() is None and time.monotonic() < deadline and not stop.is_set():
        if died_at is None and any(
            p is not proc and p.poll() not in (None, 0) for p in watch.values()
        ):
            died_at = time.monotonic()
        if died_at is not None and time.monotonic() - died_at > _DIED_GRACE:
            return
        stop.wait(0.05)


def _terminate(proc, timeout: float) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout)
