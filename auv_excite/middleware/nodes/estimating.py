"""From trial messages to estimator inputs and back: shared by the live identifier and
the replay, so that both give the same numbers on the same data.

The data window of a trial is the vehicle's samples ``k = 0, 1, …`` of that trial (the
simulator restarts ``k`` and the state at the trial start) with ``t < t_end``, where
``t_end`` is where the trial stopped playing (:func:`window_end`): the lead time plus the
commands sent, as the player's ``end`` or ``aborted`` message says (``duration``, the lead
plus the profile's length, for a trial played to its end), or the lead plus the last
command's time and one period when the player was lost without a word. The identifier
records the ``t_end`` it used in the log's ``trial_window`` metadata and the replay uses
that, so both cut the same window. Only the contiguous run from ``k = 0`` is used: after a
missing sample the simulated trajectory cannot be continued without its input, so the
rest is left out and the gap reported.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from auv_excite.core.documents import excerpt
from auv_excite.core.errors import AuvExciteError
from auv_excite.identification.estimation import METHODS, estimate
from auv_excite.middleware.contract import Estimate, Measurement, ParameterEstimate, Trial
from auv_excite.models import build_model
from auv_excite.models.nuisances import Nuisances

__all__ = [
    "TrialData",
    "assemble",
    "window_end",
    "model_for_trial",
    "identify",
    "estimate_entries",
    "estimate_message",
    "nuisances_metadata",
    "nuisances_from_metadata",
    "method_from_metadata",
]


@dataclass(frozen=True)
class TrialData:
    """Estimator inputs taken from a trial's measurements.

    Attributes
    ----------
    u : ndarray [N, m]
        Applied inputs (fin feedback) [rad], [N].
    z : ndarray [N, ny]
        Measured outputs [SI].
    dt : float
        Sample period [s].
    t_start, t_end : float
        Vehicle time of the first sample and the end of the last sample period [s].
    missing : int
        Samples of the window after its first gap (left out, received or not).
    planned : int
        Samples the whole trial would have had (its announced ``duration``) [-].
    cut : str
        Why the window ends before the planned end ('' when it does not).
    """

    u: np.ndarray
    z: np.ndarray
    dt: float
    t_start: float
    t_end: float
    missing: int
    planned: int = 0
    cut: str = ""

    @property
    def n_samples(self) -> int:
        return int(self.u.shape[0])


def model_for_trial(trial: Trial, vehicle=None):
    """The model a trial identifies, built from its start announcement.

    Parameters
    ----------
    trial : Trial
        The start message (model, vehicle, channels, identified parameters).
    vehicle : Vehicle, optional
        The vehicle to use instead of the one the start names (a log's attached
        ``vehicle.toml``, say).
    """

    if not trial.model or not trial.channels or not trial.identified:
        raise AuvExciteError(
            f"trial {trial.trial_id!r}: the start message lacks model, channels or identified "
            "parameters; cannot build the model"
        )
    return build_model(
        trial.model,
        trial.vehicle if vehicle is None else vehicle,
        channels=trial.channels,
        identified=trial.identified,
    )


def window_end(trial: Trial, end: Trial | None = None) -> float:
    """Vehicle time where a trial's final window ends [s]: ``lead + n_commands · T`` from
    the player's ``end`` or ``aborted`` message, never past the announced ``duration``;
    ``duration`` when there is no such message.

    Parameters
    ----------
    trial : Trial
        The start message.
    end : Trial, optional
        The player's ``end`` or ``aborted`` message of the same trial.
    """
    if end is None or end.event not in ("end", "aborted"):
        return float(trial.duration)
    return float(min(trial.duration, trial.lead + end.n_commands * trial.sample_period))


def assemble(
    trial: Trial,
    measurements: Iterable[Measurement],
    model,
    *,
    final: bool = True,
    block: int = 1,
    window_end: float | None = None,
    cut: str = "",
) -> TrialData:
    """Collect the trial's contiguous samples into arrays.

    Parameters
    ----------
    trial : Trial
        The start message (gives ``trial_id`` and ``duration`` [s]).
    measurements : iterable of Measurement
        Any messages; those of other trials are ignored, repeats of a ``k`` keep the first.
    model : Model
        Gives the channel and output order.
    final : bool
        True: cut at ``t < duration``; False (rolling): everything received so far.
    block : int
        Rolling windows are cut to a whole number of ``block`` samples, so that their
        lengths repeat from trial to trial and the compiled estimator (cached on disk by
        JAX) is reused instead of recompiled for every new length.
    window_end : float, optional
        End of the final window [s] (:func:`window_end`); default ``trial.duration``.
    cut : str
        Why the window ends early, for the estimate's message.
    """
    if block < 1:
        raise AuvExciteError(f"block must be a positive number of samples, got {block}")
    t_cut = float(trial.duration if window_end is None else window_end)
    by_k: dict[int, Measurement] = {}
    dt = None
    for m in measurements:
        if m.trial_id != trial.trial_id:
            continue
        if final and m.t >= t_cut - 1e-9:
            continue
        by_k.setdefault(m.k, m)
        dt = m.dt if dt is None else dt
    if not by_k:
        raise AuvExciteError(f"trial {trial.trial_id!r}: no measurements in the window")
    n_window = max(by_k) + 1
    n = 0
    while n in by_k:
        n += 1
    if n == 0:
        raise AuvExciteError(
            f"trial {trial.trial_id!r}: the first sample (k = 0) is missing; the initial "
            "state is unknown"
        )
    n_contiguous = n
    if not final and block > 1:
        if n < block:
            raise AuvExciteError(
                f"trial {trial.trial_id!r}: {n} contiguous samples, fewer than one rolling "
                f"block of {block}"
            )
        n -= n % block
    rows = [by_k[k] for k in range(n)]
    try:
        u = np.array([[r.u_applied[c] for c in model.input_names] for r in rows], dtype=float)
        z = np.array([[r.y[o] for o in model.output_names] for r in rows], dtype=float)
    except KeyError as exc:
        raise AuvExciteError(
            f"trial {trial.trial_id!r}: measurements lack channel or output {exc}; expected "
            f"inputs {list(model.input_names)} and outputs {list(model.output_names)}"
        ) from None
    # Samples after the first gap (received or not) are left out; the block cut of a
    # rolling window is no gap and is not counted.
    missing = n_window - n_contiguous
    planned = int(round(trial.duration / float(dt))) if dt else 0
    return TrialData(
        u, z, float(dt), rows[0].t, rows[-1].t + float(dt), missing, planned,
        cut if final and n < planned else "",
    )  # fmt: skip


def identify(model, data: TrialData, nuisances: Nuisances | None = None, *,
             method: str = "output-error", process_cutoff: float = 2.0):  # fmt: skip
    """The estimate on ``data`` (the offline estimator, noise estimated from the residuals,
    nominal start, the ``nuisances`` estimated with θ; ``method`` output error, or filter
    error for data with process noise, its forces' corner ``process_cutoff`` [rad/s]) —
    the one call live and replay share."""

    return estimate(model, data.u, data.z, data.dt, nuisances=nuisances, method=method,
                    process_cutoff=process_cutoff)  # fmt: skip


def nuisances_metadata(nuisances: Nuisances | None, method: str = "output-error",
                       process_cutoff: float = 2.0) -> dict:  # fmt: skip
    """The MCAP metadata record (``identification``) that says which nuisances a log's
    identifier estimated or knew, and by which method (recorded only for filter error),
    so that a replay fits the same model the same way."""
    n = nuisances or Nuisances()
    record = {
        "bias": json.dumps(n.bias, sort_keys=True),
        "initial": json.dumps(n.initial, sort_keys=True),
    }
    if n.current:  # an ocean current (a record without the key: still water)
        record["current"] = json.dumps(n.current, sort_keys=True)
    if method != "output-error":  # a record without the key: output error
        record["method"] = method
        record["process_cutoff"] = repr(float(process_cutoff))
    return record


def method_from_metadata(record: dict | None) -> dict:
    """``{"method", "process_cutoff"}`` of an ``identification`` metadata record, as
    :func:`identify` takes them (output error for a record without them)."""
    record = record or {}
    method = record.get("method", "output-error")
    if method not in METHODS:
        raise AuvExciteError(
            f"the log's identification metadata names method {excerpt(str(method))}; "
            f"allowed: {list(METHODS)}"
        )
    try:
        cutoff = float(record.get("process_cutoff", "2.0"))
    except ValueError:
        cutoff = math.nan
    if not (math.isfinite(cutoff) and cutoff > 0):
        raise AuvExciteError(
            f"the log's identification metadata has process_cutoff "
            f"{excerpt(str(record.get('process_cutoff')))}; expected a number > 0 [rad/s]"
        )
    return {"method": method, "process_cutoff": cutoff}


def nuisances_from_metadata(record: dict | None) -> Nuisances | None:
    """The :class:`Nuisances` of an ``identification`` metadata record (None: a log
    written before the record existed, fitted without nuisances)."""
    if not record:
        return None
    try:
        bias, initial, current = (
            json.loads(record.get("bias", "{}")),
            json.loads(record.get("initial", "{}")),
            json.loads(record.get("current", "{}")),
        )
    except ValueError as exc:
        raise AuvExciteError(f"the log's identification metadata is not JSON: {exc}") from None
    if not (bias or initial or current):
        return None
    return Nuisances(bias=bias, initial=initial, current=current)


def estimate_entries(result) -> tuple[list[ParameterEstimate], list[ParameterEstimate]]:
    """The parameters and the nuisances of an estimation result as message entries (a
    CRLB that is not finite and ≥ 0 sent as infinite: ``null`` on the wire)."""

    def entries(names, values, crlb):
        return [
            ParameterEstimate(
                str(n), float(th), float(c) if np.isfinite(c) and c >= 0 else float("inf")
            )
            for n, th, c in zip(names, values, crlb, strict=True)
        ]

    return (
        entries(result.parameter_names, result.theta, result.crlb_std),
        entries(result.nuisance_names, result.nuisances, result.nuisance_crlb_std),
    )


def estimate_message(
    result, data: TrialData, trial_id: str, *, final: bool, seq: int, source: str = "live"
) -> Estimate:
    """The :class:`Estimate` message of an estimation result (its nuisances included)."""
    params, nuisances = estimate_entries(result)
    msg = str(result.message)
    if data.missing:
        msg += f" [{data.missing} samples after a gap left out]"
    if final and data.planned and data.n_samples < data.planned:
        why = f": {data.cut}" if data.cut else ""
        msg += f" [window cut short: {data.n_samples} of {data.planned} planned samples{why}]"
    return Estimate(
        seq, time.time_ns(), trial_id, final, data.t_start, data.t_end, data.n_samples,
        params, bool(result.converged), msg[:4096], source, nuisances,
    )  # fmt: skip
