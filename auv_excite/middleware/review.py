"""Rerun review of a trial: inputs, measured vs true outputs, estimates with ±2σ CRLB
bands converging over time, and the vehicle's 3-D pose and path.

Entity paths (hierarchical, styled once as static):

    inputs/commanded/<channel>      inputs/applied/<channel>              [rad] or [N]
    outputs/<output>/measured       outputs/<output>/true                 [SI]
    estimates/<param>/{estimate,plus_2sigma,minus_2sigma,true}            [param unit]
    world/vehicle (Transform3D, NED: x north, y east, z down) and world/path
    events (TextLog: trial start, end and abort, estimates, refused payloads)

All series are indexed by the timeline ``t``: vehicle time since the trial start [s]
(estimates at the end of their data window; the start event at 0, an end, abort or
refusal at the last sample seen). Samples are buffered and sent with ``send_columns``
every ``flush_period`` seconds, not logged one by one; the path is sent as increments
(the points since the last flush), which the 3-D view accumulates over all earlier time.

Servers bind 127.0.0.1 unless told otherwise; with no sink rerun would keep data in
memory, so a :class:`ReviewLog` always has a file and/or a viewer to stream to.
"""

from __future__ import annotations

import math
import time
import uuid
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.middleware.contract import (
    Command,
    ErrorReport,
    Estimate,
    Measurement,
    Trial,
    Truth,
)
from auv_excite.models import MODEL_KINDS

__all__ = ["ReviewError", "ReviewLog", "build_blueprint", "euler_to_quaternion"]

_POSE_STATES = ("x", "y", "z", "phi", "theta", "psi")
_COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
]


class ReviewError(AuvExciteError):
    """A rerun sink could not be set up."""


def euler_to_quaternion(phi, theta, psi) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of zyx Euler angles (Fossen 2011, Eq. 2.86 order).

    Parameters
    ----------
    phi, theta, psi : array_like
        Roll, pitch and yaw [rad], broadcast together.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    phi, theta, psi = (np.asarray(a, dtype=float) / 2 for a in (phi, theta, psi))
    cr, sr, cp, sp, cy, sy = (
        np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    )  # fmt: skip
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return np.stack([x, y, z, w], axis=-1)


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector ``v`` by unit quaternion ``q`` = (x, y, z, w)."""
    u, w = q[:3], q[3]
    return 2 * np.dot(u, v) * u + (w * w - np.dot(u, u)) * v + 2 * w * np.cross(u, v)


def build_blueprint(channels: Sequence[str], outputs: Sequence[str], parameters: Sequence[str]):
    """The layout a reviewer opens on: 3-D pose, inputs and the events on the left,
    outputs on the right, a tab of estimates with their bands.

    Parameters
    ----------
    channels, outputs, parameters : sequence of str
        Input channels, output names and identified parameter names.
    """
    import rerun.blueprint as rrb  # rerun-sdk takes ~1.3 s to import: only where a review is drawn

    outputs_views = [
        rrb.TimeSeriesView(origin=f"outputs/{o}", name=f"{o}: measured vs true") for o in outputs
    ]
    estimate_views = [
        rrb.TimeSeriesView(origin=f"estimates/{p}", name=f"{p} ±2σ") for p in parameters
    ]
    # the path arrives as increments: the 3-D view shows every one up to the time cursor
    whole_path = rrb.VisibleTimeRange(
        "t", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
    )
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="world", name="pose and path", time_ranges=[whole_path]),
        rrb.TimeSeriesView(origin="inputs", name="inputs (commanded, applied)"),
        rrb.TextLogView(origin="events", name="events"),
        row_shares=[3, 2, 1],
        name="trial",
    )
    trial = (
        rrb.Horizontal(
            left, rrb.Grid(*outputs_views, name="outputs"), column_shares=[2, 3], name="trial"
        )  # fmt: skip
        if outputs_views
        else left
    )
    estimates = rrb.Grid(*estimate_views, name="estimates") if estimate_views else None
    parts = [trial] if estimates is None else [trial, estimates]
    return rrb.Blueprint(rrb.Tabs(*parts, name="auv-excite"), collapse_panels=True)


class ReviewLog:
    """Streams a trial to a rerun ``.rrd`` file and/or a viewer.

    Parameters
    ----------
    rrd_path : str or Path or None
        File to write; None for no file.
    connect : str or None
        URL of a viewer to stream to as well, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
    application_id : str
        Rerun application id.
    recording_id : str or None
        Rerun recording id (a fresh UUID if None).
    flush_period : float
        How long samples are buffered before being sent [s].
    trial_id : str or None
        The trial to review; None: the first one started. Only that trial's messages go on
        the timeline (between trials the vehicle's samples run on its power-on clock, and
        another trial's on theirs).
    """

    def __init__(
        self,
        rrd_path: str | Path | None = None,
        *,
        connect: str | None = None,
        application_id: str = "auv_excite",
        recording_id: str | None = None,
        flush_period: float = 0.5,
        trial_id: str | None = None,
    ):
        import rerun as rr  # rerun-sdk takes ~1.3 s to import: only where a review is drawn

        if rrd_path is None and connect is None:
            raise ReviewError(
                "ReviewLog needs a sink: give rrd_path and/or connect (with no sink rerun "
                "keeps every sample in memory)"
            )
        self._rr = rr
        self.rrd_path = None if rrd_path is None else Path(rrd_path)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
        sinks = []
        if connect is not None:  # first: a bad URL is refused before any file is made
            try:
                sinks.append(rr.GrpcSink(connect))
            except RuntimeError as exc:  # what rerun raises for a URL it cannot parse
                raise ReviewError(
                    f"rerun viewer URL {connect!r} is not valid ({exc}); use e.g. "
                    "rerun+http://127.0.0.1:9876/proxy"
                ) from None
        if self.rrd_path is not None:
            self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
            try:
                sinks.insert(0, rr.FileSink(str(self.rrd_path)))
            except RuntimeError as exc:  # rerun cannot create the file
                raise ReviewError(f"review {str(self.rrd_path)!r}: {exc}") from None
        self.rec.set_sinks(*sinks)
        self._buf: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        self._pose: list[tuple[float, list[float], list[float]]] = []
        self._path_points: list[list[float]] = []  # every point, for the caller
        self._path_sent = 0  # how many of them went out
        self._t_seen = 0.0  # [s] latest sample time of the reviewed trial
        self._dr_pos = np.zeros(3)
        self._have_true_pose = False
        self._last_t: float | None = None
        self._styled: set[str] = set()
        self._period = flush_period
        self._last_flush = time.monotonic()
        self._truth_theta: dict[str, float] = {}
        self._trial_id = trial_id or ""
        self._lead = 0.0  # [s] the reviewed trial's command lead
        self._closed = False
        self.rec.log(
            "world", self._rr.ViewCoordinates.FRD, static=True
        )  # NED world: x north, y east, z down
        self.rec.log(
            "world/vehicle/body",
            self._rr.Boxes3D(half_sizes=[[1.2, 0.175, 0.175]], colors=[(250, 200, 40)]),
            static=True,
        )

    # -- styling

    def _style(self, path: str, name: str, color, width: float = 1.5) -> None:
        if path in self._styled:
            return
        self._styled.add(path)
        self.rec.log(
            path, self._rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True
        )

    def _add(self, path: str, t: float, value: float) -> None:
        ts, vs = self._buf[path]
        ts.append(t)
        vs.append(value)

    # -- inputs from the contract

    def message(self, kind: str, msg) -> None:
        """Review one message of the wire contract by its ``kind`` (commands at their
        vehicle time plus the trial's lead; refused payloads as events)."""
        if kind == "trial":
            self.trial(msg)
        elif kind == "meas":
            self.measurement(msg)
        elif kind == "truth":
            self.truth(msg)
        elif kind == "estimate":
            self.estimate(msg)
        elif kind == "cmd":
            self.command(msg, msg.t + self._lead)
        elif kind == "errors":
            self.refusal(msg)

    def trial(self, msg: Trial, outputs: Sequence[str] = ()) -> None:
        """Send the blueprint for the trial's channels, ``outputs`` (default: its model's)
        and parameters, and note the event; another trial's events are not reviewed."""
        if self._trial_id and msg.trial_id != self._trial_id:
            return
        if msg.event == "start":
            self._trial_id, self._lead = msg.trial_id, msg.lead
            model = MODEL_KINDS.get(msg.model)
            outs = list(outputs) or (list(model.output_names) if model else self._outputs())
            self.rec.send_blueprint(build_blueprint(msg.channels, outs, msg.identified))
            self._t_seen = 0.0
        self.rec.set_time("t", duration=self._t_seen)
        self.rec.log(
            "events",
            self._rr.TextLog(
                f"trial {msg.trial_id} {msg.event}" + (f": {msg.reason}" if msg.reason else ""),
                level="WARN" if msg.event == "aborted" else "INFO",
            ),
        )

    def refusal(self, msg: ErrorReport) -> None:
        """Note a payload a node refused, as a warning event at the latest sample time."""
        self.rec.set_time("t", duration=self._t_seen)
        self.rec.log(
            "events",
            self._rr.TextLog(
                f"{msg.node} refused a payload on {msg.key} ({msg.reason}, "
                f"{msg.payload_len} bytes): {msg.detail}",
                level="WARN",
            ),
        )

    def _in_trial(self, trial_id: str) -> bool:
        """Whether a message belongs on the reviewed trial's timeline (before its start is
        seen: any trial's, for a log whose recorder missed the start)."""
        return bool(trial_id) and (not self._trial_id or trial_id == self._trial_id)

    def _outputs(self) -> list[str]:
        return sorted({p.split("/")[1] for p in self._styled if p.startswith("outputs/")})

    def command(self, msg: Command, t: float) -> None:
        """Buffer a command at vehicle time ``t`` [s]."""
        if not self._in_trial(msg.trial_id):
            return
        for i, (name, value) in enumerate(sorted(msg.u.items())):
            path = f"inputs/commanded/{name}"
            self._style(path, f"{name} commanded", _COLORS[i % 6], 1.0)
            self._add(path, t, value)
        self.maybe_flush()

    def measurement(self, msg: Measurement) -> None:
        """Buffer a measurement (outputs and applied inputs)."""
        if not self._in_trial(msg.trial_id):
            return
        for i, (name, value) in enumerate(sorted(msg.u_applied.items())):
            path = f"inputs/applied/{name}"
            self._style(path, f"{name} applied", _COLORS[i % 6], 2.0)
            self._add(path, msg.t, value)
        for name, value in msg.y.items():
            path = f"outputs/{name}/measured"
            self._style(path, f"{name} measured", (31, 119, 180), 1.0)
            self._add(path, msg.t, value)
        self._t_seen = max(self._t_seen, msg.t)
        self._pose_from(msg.t, msg.y, msg.dt)
        self.maybe_flush()

    def truth(self, msg: Truth) -> None:
        """Buffer the true outputs and state (pose), and keep the true parameters."""
        if not self._in_trial(msg.trial_id):
            return
        for name, value in msg.y.items():
            path = f"outputs/{name}/true"
            self._style(path, f"{name} true", (214, 39, 40), 2.0)
            self._add(path, msg.t, value)
        if msg.theta:
            self._truth_theta = dict(msg.theta)
        if all(s in msg.x for s in _POSE_STATES):  # a 6-DOF truth with position
            self._pose_from(msg.t, msg.x, None, state=True)
        self.maybe_flush()

    def true_parameters(self, theta: dict) -> None:
        """Set the true parameter values [SI] the estimates' truth lines show."""
        self._truth_theta = dict(theta)

    def estimate(self, msg: Estimate) -> None:
        """Log an estimate with its ±2σ band (and the truth line once it is known)."""
        if not self._in_trial(msg.trial_id):
            return
        t = msg.t_end
        for p in msg.parameters:
            base = f"estimates/{p.name}"
            self._style(f"{base}/estimate", f"{p.name} estimate", (31, 119, 180), 2.0)
            self._style(f"{base}/plus_2sigma", "+2σ", (150, 150, 150), 1.0)
            self._style(f"{base}/minus_2sigma", "-2σ", (150, 150, 150), 1.0)
            self._add(f"{base}/estimate", t, p.estimate)
            if math.isfinite(p.crlb_std):
                self._add(f"{base}/plus_2sigma", t, p.estimate + 2 * p.crlb_std)
                self._add(f"{base}/minus_2sigma", t, p.estimate - 2 * p.crlb_std)
            if p.name in self._truth_theta:
                self._style(f"{base}/true", f"{p.name} true", (214, 39, 40), 1.0)
                self._add(f"{base}/true", t, self._truth_theta[p.name])
        kind = "final" if msg.final else "rolling"
        self.rec.set_time("t", duration=t)
        self.rec.log(
            "events",
            self._rr.TextLog(f"{kind} estimate on {msg.n_samples} samples: {msg.message}"),
        )
        self.flush()

    # -- pose

    def _pose_from(self, t: float, values: dict, dt: float | None, *, state: bool = False):
        """Pose at ``t``: exact from a truth state holding (x, y, z, phi, theta, psi);
        otherwise dead-reckoned from measured body velocities (u, else the assumed 1.5 m/s
        cruise; v; w) rotated by the measured Euler angles, once no truth pose is seen."""
        if state:
            if not self._have_true_pose:  # the true pose replaces what was dead-reckoned
                self._have_true_pose = True
                self._pose, self._path_points = [], []
                if self._path_sent:  # clear the dead-reckoned strip from here on
                    self.rec.log("world/path", self._rr.Clear(recursive=False))
                self._path_sent = 0
            pos = [values.get(n, 0.0) for n in ("x", "y", "z")]
            ang = [values.get(n, 0.0) for n in ("phi", "theta", "psi")]
            self._pose.append((t, pos, ang))
            return
        if self._have_true_pose or dt is None:
            return
        ang = [values.get(n, 0.0) for n in ("phi", "theta", "psi")]
        if self._last_t is not None and t > self._last_t:
            nu = np.array([values.get("u", 1.5), values.get("v", 0.0), values.get("w", 0.0)])
            q = euler_to_quaternion(*ang)
            self._dr_pos = self._dr_pos + _rotate(q, nu) * (t - self._last_t)
        self._last_t = t
        self._pose.append((t, self._dr_pos.tolist(), ang))

    # -- sending

    def maybe_flush(self) -> None:
        """Send buffered samples if they have waited ``flush_period``."""
        if time.monotonic() - self._last_flush >= self._period:
            self.flush()

    def flush(self) -> None:
        """Send every buffered sample now (``send_columns``, one call per entity)."""
        rr = self._rr
        for path, (ts, vs) in self._buf.items():
            if ts:
                self.rec.send_columns(
                    path,
                    indexes=[rr.TimeColumn("t", duration=np.asarray(ts, dtype=float))],
                    columns=rr.Scalars.columns(scalars=np.asarray(vs, dtype=float)),
                )
                ts.clear()
                vs.clear()
        if self._pose:
            t = np.array([p[0] for p in self._pose])
            pos = np.array([p[1] for p in self._pose], dtype=float)
            ang = np.array([p[2] for p in self._pose], dtype=float)
            quat = euler_to_quaternion(ang[:, 0], ang[:, 1], ang[:, 2])
            self.rec.send_columns(
                "world/vehicle",
                indexes=[rr.TimeColumn("t", duration=t)],
                columns=rr.Transform3D.columns(translation=pos, quaternion=quat),
            )
            # the increment since the last flush, joined to the point it continues from
            self._path_points.extend(pos.tolist())
            new = self._path_points[max(self._path_sent - 1, 0) :]
            self._path_sent = len(self._path_points)
            self.rec.set_time("t", duration=float(t[-1]))
            self.rec.log("world/path", rr.LineStrips3D([new], colors=[(40, 40, 200)]))
            self._pose = []
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Send what is buffered, flush the sinks and finish the file."""
        if self._closed:
            return
        self._closed = True
        self.flush()
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> ReviewLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
