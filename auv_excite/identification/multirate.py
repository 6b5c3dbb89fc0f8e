"""Output error on irregular, multi-rate samples: each output compared at its own stamp.

Real sensors sample at their own rates (IMU 50–200 Hz, DVL 2–8 Hz, fin feedback 20 Hz),
with jitter and dropouts. Nothing here is resampled onto a grid that would invent data:

- the **events** are the window start, every input stamp and every output stamp (their
  union, sorted); the model is integrated from event to event with one RK4 step of the
  event spacing (MODEL.md §6's scheme with a variable step), an interval longer than
  ``max_step`` split into equal RK4 steps of at most that length (integration points, no
  data);
- the **inputs** are held from their stamps to the next (zero-order hold), each channel on
  its own stamps: the value at an event is the channel's last sample at or before it;
- each **output sample** is compared with the model's output at its own stamp, y(t_i) =
  g(x(t_i), u(t_i)); channels with different rates, dropouts and jitter are used as they are;
- σ of each channel is estimated from its own residuals (or given), and the Cramér–Rao
  bound is that of the samples actually used: M = Σ_i s_iᵀ s_i / σ_c(i)².

The fit itself (noise relaxation, Levenberg–Marquardt on scaled parameters, the CRLB) is
:func:`auv_excite.identification.estimation.fit_problem`, the one
:func:`auv_excite.identification.estimation.estimate` uses; on a uniform grid with every
channel at every sample this gives its numbers (to rounding,
``tests/test_ingest_multirate.py``). Sensitivities are exact: forward-mode autodiff
(``jax.jacfwd``) through the variable-step RK4 scan.

The simulation starts at the window start from ``x0`` (default the model's rest or trim
state): the window should begin where the vehicle is in that state, or ``x0`` be given.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.jaxtools import fenced, jax, jnp
from auv_excite.design.information import crlb_std
from auv_excite.identification.estimation import (  # the same LM residual conventions as estimate()
    _BLOWUP_RESIDUAL,
    _EAGER_JACOBIAN_MAX_P,
    EstimationError,
    EstimationResult,
    _not_identifiable,
    fit_problem,
)
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.sensitivity import with_jacobian
from auv_excite.models.simulation import _compiled, rk4_step

__all__ = [
    "EventGrid",
    "MultiRateData",
    "MultiRateError",
    "MultiRateInformation",
    "estimate_multirate",
    "event_grid",
    "multirate_information",
    "simulate_events",
]


#: Events and samples are padded to a multiple of this for the compiled functions.
_PAD = 256


class MultiRateError(EstimationError):
    """Multi-rate data that cannot be used: shapes, order, channels the model lacks."""


def _f64(a, what: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 1:
        raise MultiRateError(f"{what}: expected a 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MultiRateError(f"{what}: has non-finite values (NaN or inf)")
    return a


@dataclass(frozen=True)
class MultiRateData:
    """Sampled inputs and outputs, each channel on its own stamps.

    Attributes
    ----------
    input_names : tuple of str
        Model input channels.
    input_times : tuple of ndarray [k_j]
        Stamps of each input channel [s], non-decreasing; the value holds from its stamp.
    input_values : tuple of ndarray [k_j]
        Input values [SI: rad, N].
    output_names : tuple of str
        Model output channels.
    output_times : tuple of ndarray [n_c]
        Stamps of each output channel [s], non-decreasing.
    output_values : tuple of ndarray [n_c]
        Measured outputs [SI].
    t_start : float or None
        Where the simulation starts [s]; default the latest first stamp of the inputs.
    """

    input_names: tuple
    input_times: tuple
    input_values: tuple
    output_names: tuple
    output_times: tuple
    output_values: tuple
    t_start: float | None = None

    def __post_init__(self):
        for role in ("input", "output"):
            names = tuple(getattr(self, f"{role}_names"))
            times = tuple(getattr(self, f"{role}_times"))
            values = tuple(getattr(self, f"{role}_values"))
            if not names or len(set(names)) != len(names):
                raise MultiRateError(f"{role}_names: expected distinct names, got {list(names)}")
            if not (len(times) == len(values) == len(names)):
                raise MultiRateError(
                    f"{role}s: {len(names)} names, {len(times)} time arrays and "
                    f"{len(values)} value arrays"
                )
            ts, vs = [], []
            for n, t, v in zip(names, times, values):
                t, v = _f64(t, f"{role} {n!r} times"), _f64(v, f"{role} {n!r} values")
                if t.shape != v.shape or t.size == 0:
                    raise MultiRateError(
                        f"{role} {n!r}: {t.size} times and {v.size} values (need as many, ≥ 1)"
                    )
                if np.any(np.diff(t) < 0):
                    i = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1
                    raise MultiRateError(
                        f"{role} {n!r}: times go backwards at sample {i} ({t[i]} s after "
                        f"{t[i - 1]} s)"
                    )
                ts.append(t)
                vs.append(v)
            object.__setattr__(self, f"{role}_names", names)
            object.__setattr__(self, f"{role}_times", tuple(ts))
            object.__setattr__(self, f"{role}_values", tuple(vs))

    @classmethod
    def uniform(cls, model, u, z, dt: float, *, output_names=None) -> MultiRateData:
        """The data of :func:`auv_excite.identification.estimation.estimate` (every channel
        at t = k dt)."""
        u = np.asarray(u, dtype=float).reshape(len(u), -1)
        z = np.asarray(z, dtype=float).reshape(len(z), -1)
        names = tuple(output_names or model.output_names)
        t_u, t_z = dt * np.arange(u.shape[0]), dt * np.arange(z.shape[0])
        return cls(
            tuple(model.input_names), (t_u,) * u.shape[1], tuple(u.T),
            names, (t_z,) * len(names), tuple(z.T), 0.0,
        )  # fmt: skip


@dataclass(frozen=True)
class EventGrid:
    """The integration events of a multi-rate data set and where each sample sits.

    Attributes
    ----------
    t : ndarray [E]
        Event times [s], increasing.
    h : ndarray [E]
        Step from each event to the next [s] (0 after the last).
    u : ndarray [E, m]
        Input held from each event, model channel order [SI].
    output_names : tuple of str
        The outputs used, in the model's order.
    output_index : ndarray of int [ny_used]
        Their index among the model's outputs.
    obs_event, obs_channel : ndarray of int [n]
        Event and used-output index of each sample (sorted by event, then channel).
    z : ndarray [n]
        The measured value of each sample [SI].
    left_out : dict of str to int
        Output samples before the simulation start (or of no use), per channel.
    input_gaps : tuple of (str, float, float)
        Input channel, and the stamps [s] either side of a gap (spacing above 1.5 times the
        channel's median) across which its value changed: the change happened somewhere in
        between, and the held value is the old one until the later stamp.
    """

    t: np.ndarray
    h: np.ndarray
    u: np.ndarray
    output_names: tuple
    output_index: np.ndarray
    obs_event: np.ndarray
    obs_channel: np.ndarray
    z: np.ndarray
    left_out: dict
    input_gaps: tuple = ()

    @property
    def n_samples(self) -> np.ndarray:
        """Samples used per output channel."""
        return np.bincount(self.obs_channel, minlength=len(self.output_names))


def event_grid(model, data: MultiRateData, *, max_step: float | None = 0.05) -> EventGrid:
    """The events, held inputs and sample positions of ``data`` for ``model``.

    Parameters
    ----------
    model : Model
    data : MultiRateData
    max_step : float or None
        Longest RK4 step [s]; a longer interval between events is split into equal steps
        (None: never split). A 1e-9 relative margin keeps a grid of exactly ``max_step``
        unsplit.
    """
    if max_step is not None and not (np.isfinite(max_step) and max_step > 0):
        raise MultiRateError(f"max_step: expected a positive step [s] or None, got {max_step}")
    lacking = [n for n in model.input_names if n not in data.input_names]
    if lacking:
        raise MultiRateError(
            f"the data lack input channel(s) {lacking} of the model (inputs "
            f"{list(model.input_names)}); the data have {list(data.input_names)}"
        )
    extra = [n for n in data.output_names if n not in model.output_names]
    if extra:
        raise MultiRateError(
            f"the {model.kind} model has no output(s) {extra}; it has {list(model.output_names)}"
        )
    in_idx = [data.input_names.index(n) for n in model.input_names]
    t_in = [data.input_times[i] for i in in_idx]
    v_in = [data.input_values[i] for i in in_idx]
    t0 = max(float(t[0]) for t in t_in)
    if data.t_start is not None:
        t0 = max(t0, float(data.t_start))
    used = [n for n in model.output_names if n in data.output_names]
    left_out = {}
    kept_t, kept_z = [], []
    for n in used:
        j = data.output_names.index(n)
        t, z = data.output_times[j], data.output_values[j]
        keep = t >= t0
        left_out[n] = int(np.count_nonzero(~keep))
        kept_t.append(t[keep])
        kept_z.append(z[keep])
    if not any(t.size for t in kept_t):
        raise MultiRateError(
            f"no output sample at or after the simulation start {t0:.6g} s (the latest first "
            "input stamp); the inputs must be known from before the outputs"
        )
    t_end = max(float(t[-1]) for t in kept_t if t.size)
    nodes = [np.array([t0])] + [t[(t > t0) & (t <= t_end)] for t in t_in] + kept_t
    events = np.unique(np.concatenate(nodes))
    if max_step is not None and events.size > 1:
        gaps = np.diff(events)
        k = np.maximum(np.ceil(gaps / max_step * (1.0 - 1e-9)), 1).astype(int)
        if np.any(k > 1):
            i = np.repeat(np.arange(gaps.size), k)
            j = np.arange(i.size) - np.repeat(np.cumsum(k) - k, k)
            events = np.append(events[i] + gaps[i] * (j / k[i]), events[-1])
    u = np.column_stack(
        [v[np.searchsorted(t, events, side="right") - 1] for t, v in zip(t_in, v_in)]
    )
    h = np.append(np.diff(events), 0.0)
    ev = np.concatenate([np.searchsorted(events, t) for t in kept_t])
    ch = np.concatenate([np.full(t.size, c) for c, t in enumerate(kept_t)])
    z = np.concatenate(kept_z)
    order = np.lexsort((ch, ev))
    gaps = []
    for name, t, v in zip(model.input_names, t_in, v_in):
        sel = (t >= t0) & (t <= t_end)
        ts, vs = t[sel], v[sel]
        if ts.size > 2:
            dt = np.diff(ts)
            big = np.flatnonzero((dt > 1.5 * np.median(dt)) & (np.diff(vs) != 0))
            gaps.extend((name, float(ts[i]), float(ts[i + 1])) for i in big)
    return EventGrid(
        events, h, u, tuple(used), np.array([model.output_names.index(n) for n in used]),
        ev[order], ch[order], z[order], left_out, tuple(gaps),
    )  # fmt: skip


def _trajectory(model):
    """Traced (phi, t [E], u [E, m], x0, out_ev [n], out_ch [n], x0_idx [k0], sw_idx [K],
    sw_mid [K], sw_lo [K], sw_hi [K]) -> y at the samples [n].

    ``phi`` is θ [p], then the estimated initial states (at ``x0_idx``), then the offsets
    [s] of the K switch times from the middle of their gaps: each switch event's time is
    ``clip(sw_mid + offset, sw_lo, sw_hi)``, so the steps either side of it, and the state
    after it, depend on the offset (the sensitivity to a switch time). With ``current``
    [k] (m/s) and ``c_idx`` [kc] the run is in that ocean current, the components at
    ``c_idx`` estimated: they follow the initial states in ``phi``."""
    p = model.n_parameters

    def outputs(phi, t, u, x0, out_ev, out_ch, x0_idx, sw_idx, sw_mid, sw_lo, sw_hi,
                current=None, c_idx=None):  # fmt: skip
        k0 = x0_idx.shape[0]
        kc = 0 if c_idx is None else c_idx.shape[0]
        theta = phi[:p]
        water = None if current is None else current.at[c_idx].set(phi[p + k0 : p + k0 + kc])
        aux = model.prepare(theta, water)
        x0 = x0.at[x0_idx].set(phi[p : p + k0])
        tau = jnp.clip(sw_mid + phi[p + k0 + kc :], sw_lo, sw_hi)
        t = t.at[sw_idx].set(tau)
        h = jnp.append(jnp.diff(t), 0.0)

        def rhs(x, ui):
            return model.rhs(x, ui, aux)

        def step(carry, inp):
            x, i = carry
            ui, hi = inp
            with fenced(i >= 0):
                y = model.observe(x, ui, aux)
                xn = rk4_step(rhs, x, ui, hi)
            return (xn, i + 1), y

        _, ys = jax.lax.scan(step, (x0, jnp.int32(0)), (u, h))
        return ys[out_ev, out_ch]

    return outputs


def _functions(model):
    def build():
        traj = _trajectory(model)
        return jax.jit(traj), jax.jit(with_jacobian(traj))

    return _compiled(model, ("multirate", 2), build)


@dataclass(frozen=True)
class _Unknowns:
    """The unknowns beyond θ of a multi-rate fit, in the order of its vector.

    Attributes
    ----------
    x0 : ndarray [n]
        Initial state [SI]; the estimated components are replaced by the vector's values.
    x0_index : ndarray of int [k0]
        States estimated.
    switches : tuple of (int, float, float)
        Per estimated switch time: model input channel, and the bounds [s] it is kept in
        (a stretch between samples inside its gap).
    gaps : tuple of (int, float, float)
        Per estimated switch time: model input channel, and the stamps [s] either side of
        its gap (the old value held at the first, the new one seen at the second).
    pinned : tuple of (int, float, float)
        Switches not estimated: channel, switch time [s] (at the edge of the stretch the
        fit put it in, where the data leave no freedom), and the later stamp of its gap.
    held : tuple of (str, float, float)
        Input gaps beyond :data:`MAX_SWITCH_TIMES` (the smallest changes): the old value
        held to the later stamp, as :class:`EventGrid` names them.
    current : ndarray [k] or None
        A constant ocean current [m/s] (the model's components; None: still water); the
        components at ``current_index`` are estimated, after the initial states.
    current_index : ndarray of int [kc]
    """

    x0: np.ndarray
    x0_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    switches: tuple = ()
    gaps: tuple = ()
    pinned: tuple = ()
    current: np.ndarray | None = None
    current_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    held: tuple = ()

    @property
    def head(self) -> int:
        """Unknowns between θ and the switch times: initial states, current components."""
        return self.x0_index.size + self.current_index.size

    @property
    def count(self) -> int:
        return self.head + len(self.switches)

    def mid(self) -> np.ndarray:
        return np.array([0.5 * (a + b) for _, a, b in self.switches])

    def times(self, offsets) -> np.ndarray:
        """Switch times [s] of the offsets [s] (clipped into their gaps)."""
        lo = np.array([a for _, a, _ in self.switches])
        hi = np.array([b for _, _, b in self.switches])
        return np.clip(self.mid() + np.asarray(offsets, dtype=float), lo, hi)


def _switched(grid: EventGrid, unknowns: _Unknowns, tau):
    """Event times, held inputs and sample events with a switch event at each ``tau`` [s]
    (the estimated switches) and at each pinned switch time.

    Inputs follow the zero-order hold of the stamps, except that channel c of a switch
    takes its new value from the switch time on (not from the later stamp of its gap); a
    switch event at the time of an existing event sits right after it. Returns the
    indexes of the estimated switches' events too."""
    pins = np.array([t for _, t, _ in unknowns.pinned], dtype=float)
    every = np.concatenate([np.asarray(tau, dtype=float), pins])
    if not every.size:
        return grid.t, grid.u, grid.obs_event, np.zeros(0, dtype=int)
    order = np.argsort(every, kind="stable")
    pos = np.searchsorted(grid.t, every[order], side="right")
    t = np.insert(grid.t, pos, every[order])
    u = grid.u[np.insert(np.arange(grid.t.size), pos, pos - 1)]
    idx = np.empty(every.size, dtype=int)
    idx[order] = pos + np.arange(every.size)
    ends = [(c, b) for c, _, b in unknowns.gaps] + [(c, b) for c, _, b in unknowns.pinned]
    at = np.arange(t.size)
    for i_k, (c, b) in zip(idx, ends):  # from the switch event on (not an event before it
        u[(at >= i_k) & (t < b), c] = grid.u[np.searchsorted(grid.t, b), c]  # at its time)
    obs = np.searchsorted(t, grid.t[grid.obs_event], side="left")
    return t, u, obs, idx[: len(unknowns.switches)]


def _simulate(model, grid: EventGrid, phi, unknowns: _Unknowns, sensitivities: bool):
    """Outputs at the samples [n] (and their Jacobian [n, q]) of the vector ``phi`` [q]."""
    p, k0 = model.n_parameters, unknowns.head
    tau = unknowns.times(phi[p + k0 :]) if unknowns.switches else np.zeros(0)
    t, u, obs_event, sw_idx = _switched(grid, unknowns, tau)
    primal, sens = _functions(model)
    # Padded to whole blocks (zero-length steps hold the state; extra samples are dropped
    # below), so that data sets of nearly the same size share one compiled function.
    E, n = t.size, grid.z.size
    pe, pn = -E % _PAD, -n % _PAD
    t = np.concatenate([t, np.repeat(t[-1:], pe)])
    u = np.concatenate([u, np.repeat(u[-1:], pe, axis=0)])
    ev = np.concatenate([obs_event, np.zeros(pn, dtype=obs_event.dtype)])
    ch = grid.output_index[np.concatenate([grid.obs_channel, np.zeros(pn, dtype=int)])]
    lo = np.array([a for _, a, _ in unknowns.switches], dtype=float)
    hi = np.array([b for _, _, b in unknowns.switches], dtype=float)
    # numpy arrays straight to the jitted function: its C++ path converts them faster than
    # jnp.asarray would (a third of a switch search's time went there)
    f64, i32 = np.float64, np.int32
    args = (np.asarray(phi, f64), np.asarray(t, f64), np.asarray(u, f64),
            np.asarray(unknowns.x0, f64), np.asarray(ev, i32), np.asarray(ch, i32),
            np.asarray(unknowns.x0_index, i32), np.asarray(sw_idx, i32),
            np.asarray(unknowns.mid() if unknowns.switches else lo, f64), lo, hi)  # fmt: skip
    if unknowns.current is not None:
        args += (np.asarray(unknowns.current, f64), np.asarray(unknowns.current_index, i32))
    if sensitivities:
        y, S = sens(*args)
        return np.asarray(y)[:n], np.asarray(S)[:n]
    return np.asarray(primal(*args))[:n]


def simulate_events(model, grid: EventGrid, theta=None, *, x0=None, sensitivities=False):
    """Model outputs at the samples of ``grid`` [n] (and ∂y/∂θ [n, p])."""
    theta = model.theta_nominal if theta is None else np.asarray(theta, dtype=float)
    return _simulate(model, grid, theta, _Unknowns(_x0(model, x0)), sensitivities)


def _x0(model, x0) -> np.ndarray:
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    if x0.shape != (model.n_states,) or not np.all(np.isfinite(x0)):
        raise MultiRateError(
            f"x0: expected {model.n_states} finite values ({list(model.state_names)}), "
            f"got shape {x0.shape}"
        )
    return x0


class _MultiRateProblem:
    """Weighted residuals of the samples of an event grid and their exact Jacobian.

    The unknowns are θ and then those of ``unknowns`` (estimated initial states, switch
    times). Channels in ``offsets`` (indexes of used outputs) have an unknown constant
    offset b_c, profiled out: at every θ, b_c = mean(z − y) of the channel, so their
    residuals and Jacobian rows are taken about the channel mean (the Jacobian then spans
    θ and b, and the CRLB of θ is that with b unknown: the Schur complement of the
    augmented FIM).
    """

    def __init__(self, model, grid: EventGrid, unknowns: _Unknowns, scale, offsets=()):
        self.model, self.grid, self.unknowns, self.scale = model, grid, unknowns, scale
        self.offsets = [grid.obs_channel == c for c in offsets]
        self.inv_sigma = None
        self._key = self._ykey = None
        self._value = self._y = None

    def evaluate(self, theta):
        key = theta.tobytes()
        if key != self._key:
            self._key = key
            self._value = _simulate(self.model, self.grid, theta, self.unknowns, True)
        return self._value

    def outputs(self, theta):
        key = theta.tobytes()
        if key == self._key:
            return self._value[0]
        if self.scale.size <= _EAGER_JACOBIAN_MAX_P:
            return self.evaluate(theta)[0]
        if key != self._ykey:
            self._ykey, self._y = key, _simulate(self.model, self.grid, theta, self.unknowns,
                                                 False)  # fmt: skip
        return self._y

    def _centred(self, a):
        """``a`` [n] or [n, p] with the channel mean taken off each offset channel."""
        if not self.offsets:
            return a
        a = np.array(a, dtype=float)
        for sel in self.offsets:
            a[sel] -= a[sel].mean(axis=0)
        return a

    def offset_values(self, theta) -> np.ndarray:
        """b_c = mean(z − y(θ)) of each offset channel [output units]."""
        e = self.grid.z - self.outputs(theta)
        return np.array([e[sel].mean() for sel in self.offsets])

    def residual_rms(self, theta):
        e = self._centred(self.grid.z - self.outputs(theta))
        ch = self.grid.obs_channel
        k = len(self.grid.output_names)
        return np.sqrt(np.bincount(ch, e**2, k) / np.bincount(ch, minlength=k))

    def _weights(self):
        return self.inv_sigma[self.grid.obs_channel]

    def residuals(self, x):
        r = self._centred(self.outputs(x * self.scale) - self.grid.z) * self._weights()
        if not np.all(np.isfinite(r)):
            return np.full(r.size, _BLOWUP_RESIDUAL)
        return r

    def jacobian(self, x):
        _, S = self.evaluate(x * self.scale)
        J = self._centred(S) * self._weights()[:, None] * self.scale
        if not np.all(np.isfinite(J)):
            return np.zeros_like(J)
        return J


def _start(model, theta0):
    p = model.n_parameters
    theta0 = model.theta_nominal if theta0 is None else np.asarray(theta0, dtype=float)
    if theta0.shape != (p,) or not np.all(np.isfinite(theta0)):
        raise MultiRateError(
            f"theta0: expected {p} finite values ({list(model.parameter_names)}), got "
            f"{theta0.tolist() if theta0.size < 50 else theta0.shape}"
        )
    return theta0


def _sigma(sigma, names):
    if sigma is None:
        return None
    if isinstance(sigma, dict):
        missing = [n for n in names if n not in sigma]
        if missing:
            raise MultiRateError(f"sigma: no value for output(s) {missing}")
        sigma = [sigma[n] for n in names]
    s = np.broadcast_to(np.asarray(sigma, dtype=float), (len(names),)).copy()
    if not np.all(np.isfinite(s) & (s > 0)):
        raise MultiRateError(f"sigma: expected a positive noise std per output {list(names)}")
    return s


def estimate_multirate(
    model,
    data: MultiRateData,
    *,
    theta0=None,
    sigma=None,
    estimate_noise: bool = False,
    x0=None,
    offsets=(),
    initial=(),
    switch_times: str = "estimate",
    max_step: float | None = 0.05,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    max_nfev: int | None = None,
    noise_rtol: float = 1e-3,
    max_noise_iterations: int = 10,
    current=None,
) -> EstimationResult:
    """Output-error fit of ``model`` to multi-rate, irregular samples (module docstring).

    Parameters
    ----------
    model : Model
    data : MultiRateData
        Inputs and outputs on their own stamps [s], values [SI].
    theta0 : array [p], optional
        Start [SI]; default nominal.
    sigma : float, array [ny_used] or dict, optional
        Noise std per used output (model order) [output units]; default estimated from
        each channel's own residuals.
    estimate_noise : bool
        Estimate σ from the residuals even when ``sigma`` is given (as a start).
    x0 : array [n], optional
        State at the simulation start [SI]; default ``model.x0``.
    offsets : sequence of str
        Outputs with an unknown constant offset, estimated with θ (profiled out, see
        ``_MultiRateProblem``): a heading ψ whose start the model does not know (ψ feeds
        back into nothing), a sensor bias. They are reported as nuisances ``bias_<output>``
        (z − y) with their CRLB.
    initial : sequence of str
        States whose value at the simulation start is estimated with θ (nuisances
        ``x0_<state>``), starting from the first sample of the output of that name where
        there is one, else from ``x0``; the other states start from ``x0``.
    switch_times : {"estimate", "hold"}
        An input gap across a change (a lost fin-feedback message at a switch, see
        :class:`EventGrid`) leaves the switch time unknown somewhere in the gap.
        ``"estimate"``: each such switch time is a nuisance (``switch_<input>_<k>``, the
        k-th gap of that input, its value the time [s]; kept inside the gap), the input
        switching at it (one the data cannot identify is held where it is; beyond
        :data:`MAX_SWITCH_TIMES`, those of the smallest changes are held); ``"hold"``: the
        old value is held to the later stamp (the message names the gaps held).
    max_step : float or None
        Longest RK4 step [s] (see :func:`event_grid`).
    ftol, xtol, gtol, max_nfev, noise_rtol, max_noise_iterations
        As :func:`auv_excite.identification.estimation.estimate`.

    current : mapping of str to float or "estimate", optional
        A constant ocean current, component of ``model.current_components`` -> its value
        [m/s] or ``"estimate"`` (as :class:`~auv_excite.models.nuisances.Nuisances` takes it:
        estimated with θ, reported in ``nuisances`` with its CRLB); default still water. An
        estimated current needs a used output of velocity over ground (refused otherwise).

    Returns
    -------
    EstimationResult
        Over the outputs used (``output_names``), σ and residual RMS per channel; the
        nuisances (initial states, switch times, offsets) with their CRLB, the derivatives'
        CRLB that of the joint information (the nuisances estimated too).

    Examples
    --------
    DVL-like v at 5 Hz and IMU-like v̇ at 50 Hz, rudder held from 20 Hz stamps:

    >>> import numpy as np
    >>> from auv_excite.models import build_model
    >>> from auv_excite.signals import time_grid
    >>> from auv_excite.signals.aprbs import random_aprbs
    >>> from auv_excite.models.simulation import simulate
    >>> m = build_model("sway")
    >>> u = random_aprbs(time_grid(30.0, 0.05), -0.17, 0.17, 0.5, channels=1, rng=1)
    >>> y = simulate(m, u, 0.05, substeps=5).y
    >>> rng = np.random.default_rng(0)
    >>> t = 0.05 * np.arange(600)
    >>> v, a = t[::4], t[::1]   # 5 Hz and 20 Hz of the 20 Hz truth
    >>> zv = y[::4, 0] + rng.normal(0, 1e-3, v.size)
    >>> za = y[:, 1] + rng.normal(0, 3e-3, a.size)
    >>> d = MultiRateData(("delta_r",), (t,), (u[:, 0],), ("v", "vdot"), (v, a), (zv, za))
    >>> r = estimate_multirate(m, d)
    >>> r.converged, bool(np.all(np.abs(r.theta - m.theta_nominal) < 3 * r.crlb_std))
    (True, True)
    """
    theta0 = _start(model, theta0)
    grid = event_grid(model, data, max_step=max_step)
    p = model.n_parameters
    counts = grid.n_samples
    if grid.z.size < 2 * p or np.any(counts < 2):
        raise MultiRateError(
            f"too few samples: {dict(zip(grid.output_names, counts.tolist()))} in the window "
            f"give {grid.z.size} residuals; estimating {p} parameters needs at least {2 * p} "
            "(and 2 per channel)"
        )
    nominal = model.theta_nominal
    scale = np.where(np.abs(nominal) > 0, np.abs(nominal), 1.0)
    bad = [n for n in offsets if n not in grid.output_names]
    if bad:
        raise MultiRateError(
            f"offsets: {bad} are not among the outputs used {list(grid.output_names)}"
        )
    if switch_times not in ("estimate", "hold"):
        raise MultiRateError(f'switch_times: expected "estimate" or "hold", got {switch_times!r}')
    unknowns, start, x0_scale = _nuisances(model, data, grid, x0, initial, switch_times)
    if current is not None:  # an ocean current, its estimated components after the states
        chosen = Nuisances(current=current)
        chosen.check(model, outputs=grid.output_names)
        names = list(model.current_components)
        where = np.array([names.index(c) for c in chosen.estimated_current(model)], dtype=int)
        unknowns = replace(unknowns, current=chosen.known_current(model), current_index=where)
        k0 = unknowns.x0_index.size
        start = np.concatenate([start[:k0], np.zeros(where.size), start[k0:]])
        x0_scale = np.concatenate([x0_scale, np.ones(where.size)])  # [m/s]
    n_unknown = p + unknowns.count
    if grid.z.size < 2 * n_unknown:
        raise MultiRateError(
            f"too few samples: {grid.z.size} residuals for {p} parameters and "
            f"{unknowns.count} nuisances; at least {2 * n_unknown} are needed"
        )
    channels = [grid.output_names.index(n) for n in offsets]
    sigma = _sigma(sigma, grid.output_names)
    phi = np.concatenate([theta0, start])
    noise = estimate_noise or sigma is None
    if unknowns.switches:  # each switch time into the stretch between samples it fits best
        unknowns, phi = _place_switches(model, grid, unknowns, phi, channels, sigma)
    unknowns, phi = _pin_unseen(model, grid, unknowns, phi, channels, sigma)
    for _ in range(_SWITCH_ROUNDS):
        width = np.array([b - a for _, a, b in unknowns.switches], dtype=float)
        prob = _MultiRateProblem(model, grid, unknowns,
                                 np.concatenate([scale, x0_scale, np.maximum(width, 1e-9)]),
                                 channels)  # fmt: skip
        result = fit_problem(
            prob, model, phi, sigma, estimate_noise=noise, ftol=ftol, xtol=xtol, gtol=gtol,
            max_nfev=max_nfev, noise_rtol=noise_rtol,
            max_noise_iterations=max_noise_iterations, output_names=grid.output_names,
            nuisance_names=_names(model, grid, unknowns),
        )  # fmt: skip
        if not unknowns.switches:
            break
        placed, moved = _place_switches(model, grid, unknowns,
                                        np.concatenate([result.theta, result.nuisances]),
                                        channels, result.sigma)  # fmt: skip
        if placed.switches == unknowns.switches and placed.pinned == unknowns.pinned:
            break
        unknowns, phi = placed, moved
        if noise:
            sigma = result.sigma
    result = _reported_nuisances(result, prob, offsets)
    pins = prob.unknowns.pinned
    if pins:
        first = ", ".join(f"{model.input_names[c]} {t:.3f} s" for c, t, _ in pins[:5])
        note = (
            f" [{len(pins)} switch time(s) in a gap fixed at a sample by the data: "
            f"{first}{' …' if len(pins) > 5 else ''}]"
        )
        result = replace(result, message=result.message + note)
    held = list(grid.input_gaps) if switch_times == "hold" else list(prob.unknowns.held)
    if held:
        first = ", ".join(f"{n} {a:.3f}-{b:.3f} s" for n, a, b in held[:5])
        note = (
            f" [{len(held)} input gap(s) across a change, the switch time unknown "
            f"and the old value held: {first}{' …' if len(held) > 5 else ''}]"
        )
        result = replace(result, message=result.message + note)
    return result


#: Most switch times estimated in one fit (each is a column of the forward-mode Jacobian
#: over the whole scan); beyond, those of the largest input changes are, the rest held.
MAX_SWITCH_TIMES = 100


def _nuisances(model, data: MultiRateData, grid: EventGrid, x0, initial, switch_times):
    """The unknowns beyond θ: their layout, start, scale and names."""
    x0 = _x0(model, x0).copy()
    states = list(model.state_names)
    bad = [s for s in initial if s not in states]
    if bad:
        raise MultiRateError(
            f"initial: the {model.kind} model has no state(s) {bad}; its states are {states}"
        )
    initial = list(dict.fromkeys(initial))
    for s in initial:
        if s in data.output_names:  # start an estimated state from its first sample used
            j = data.output_names.index(s)
            used = data.output_times[j] >= grid.t[0]
            if np.any(used):
                x0[states.index(s)] = float(data.output_values[j][used][0])
    idx = np.array([states.index(s) for s in initial], dtype=int)
    switches, held = (), ()
    if switch_times == "estimate":
        inputs = list(model.input_names)
        gaps = grid.input_gaps
        if len(gaps) > MAX_SWITCH_TIMES:  # the largest changes estimated, the rest held
            u_at = {n: grid.u[:, inputs.index(n)] for n in inputs}
            size = [abs(u_at[n][np.searchsorted(grid.t, b)] - u_at[n][np.searchsorted(grid.t, a)])
                    for n, a, b in gaps]  # fmt: skip
            keep = set(np.argsort(size, kind="stable")[::-1][:MAX_SWITCH_TIMES].tolist())
            held = tuple(g for i, g in enumerate(gaps) if i not in keep)
            gaps = tuple(g for i, g in enumerate(gaps) if i in keep)
        switches = tuple((inputs.index(n), a, b) for n, a, b in gaps)
    unknowns = _Unknowns(x0, idx, switches, switches, held=held)
    start = np.concatenate([x0[idx], np.zeros(len(switches))])
    x0_scale = np.array([max(abs(v), 1.0) for v in x0[idx]], dtype=float)
    return unknowns, start, x0_scale


def _names(model, grid: EventGrid, unknowns: _Unknowns) -> tuple[str, ...]:
    """``x0_<state>`` of the estimated states, ``current_<component>`` of the estimated
    current, then ``switch_<input>_<k>``: the k-th gap (from 1, in time) of that input's
    :attr:`EventGrid.input_gaps`, its estimate the switch time [s]."""
    ordinal, count = {}, {}
    for name, a, _ in grid.input_gaps:  # in time order within each input (event_grid)
        count[name] = count.get(name, 0) + 1
        ordinal[(name, a)] = count[name]
    return (
        tuple(f"x0_{model.state_names[i]}" for i in unknowns.x0_index)
        + tuple(f"current_{model.current_components[i]}" for i in unknowns.current_index)
        + tuple(
            f"switch_{model.input_names[c]}_{ordinal[(model.input_names[c], a)]}"
            for c, a, _ in unknowns.gaps
        )
    )


#: Rounds of (place the switch times, fit) at most; a round ends the loop when no switch
#: time moves to another stretch between samples.
_SWITCH_ROUNDS = 4


def _weights(model, grid, unknowns: _Unknowns, phi, channels, sigma) -> np.ndarray:
    """1/σ of each sample [n]: ``sigma`` per channel, or the residual RMS at ``phi``."""
    if sigma is None:
        e = _MultiRateProblem(model, grid, unknowns, np.ones(phi.size), channels)._centred(
            grid.z - _simulate(model, grid, phi, unknowns, False)
        )
        ch = grid.obs_channel
        rms = np.sqrt(np.bincount(ch, e**2) / np.bincount(ch))
        sigma = np.where(np.isfinite(rms) & (rms > 0), rms, 1.0)
    return 1.0 / np.asarray(sigma, dtype=float)[grid.obs_channel]


def _pin_unseen(model, grid, unknowns: _Unknowns, phi, channels, sigma):
    """The switch times the data cannot identify at ``phi`` (their sensitivity zero, or that
    of the other unknowns: a fin switched while its force is nil) pinned where they are,
    instead of refusing the whole fit; the rest unchanged."""
    if not unknowns.switches:
        return unknowns, phi
    p = model.n_parameters
    head = p + unknowns.head
    prob = _MultiRateProblem(model, grid, unknowns, np.ones(phi.size), channels)
    _, S = prob.evaluate(phi)
    J = prob._centred(S) * _weights(model, grid, unknowns, phi, channels, sigma)[:, None]
    keys = list(range(len(unknowns.switches)))
    lost = set(_not_identifiable(J, keys, head))
    if not lost:
        return unknowns, phi
    tau = unknowns.times(phi[head:])
    kept = [k for k in keys if k not in lost]
    pinned = list(unknowns.pinned) + [
        (unknowns.gaps[k][0], float(tau[k]), unknowns.gaps[k][2]) for k in sorted(lost)
    ]
    placed = replace(unknowns, switches=tuple(unknowns.switches[k] for k in kept),
                     gaps=tuple(unknowns.gaps[k] for k in kept), pinned=tuple(pinned))  # fmt: skip
    return placed, np.concatenate([phi[:head], tau[kept] - placed.mid()])


def _place_switches(model, grid, unknowns: _Unknowns, phi, channels, sigma):
    """Each switch time moved, one gap after the other, to the stretch between the samples
    in its gap where the weighted cost at ``phi`` is least; returns the unknowns bounded to
    those stretches and ``phi`` with the switch offsets from their middles.

    Within a stretch the outputs are smooth in the switch time; across a sample they jump
    (that sample sees the other input value), so the choice of stretch is a search and
    only the position inside it is left to the gradient fit. A switch time the fit left
    at an edge of its stretch (the cost falls towards a sample, so the data fix it there
    and its sensitivity is zero) is pinned there: no longer estimated."""
    p, k0 = model.n_parameters, unknowns.head
    tau = unknowns.times(phi[p + k0 :])
    sample_t = np.unique(grid.t[grid.obs_event])
    pinned = list(unknowns.pinned)
    w = _weights(model, grid, unknowns, phi, channels, sigma)  # the same for every candidate
    head = phi[: p + k0]

    def cost(t_sw):
        # every switch pinned at t_sw: a primal simulation, no sensitivities
        trial = replace(unknowns, switches=(), gaps=(),
                        pinned=tuple(pinned) + tuple((c, t, b) for (c, _, b), t in
                                                     zip(unknowns.gaps, t_sw)))  # fmt: skip
        prob = _MultiRateProblem(model, grid, trial, np.ones(p + k0), channels)
        r = prob._centred(grid.z - _simulate(model, grid, head, trial, False)) * w
        return float(r @ r) if np.all(np.isfinite(r)) else np.inf

    kept, bounds = [], []
    for k, ((c, a, b), (_, lo0, hi0)) in enumerate(zip(unknowns.gaps, unknowns.switches)):
        if hi0 > lo0 and tau[k] in (lo0, hi0) and lo0 < hi0 - (b - a) * 1e-9:
            at_edge = True  # clipped by the fit: pinned below unless another stretch wins
        else:
            at_edge = False
        edges = np.concatenate([[a], sample_t[(sample_t > a) & (sample_t < b)], [b]])
        best, best_cost = (a, b, tau[k]), np.inf
        for lo, hi in zip(edges[:-1], edges[1:]):
            t_k = tau[k] if lo <= tau[k] <= hi else 0.5 * (lo + hi)
            trial_tau = tau.copy()
            trial_tau[k] = t_k
            c_k = cost(trial_tau)
            if c_k < best_cost:
                best, best_cost = (lo, hi, t_k), c_k
        tau[k] = best[2]
        if at_edge and best[2] in (best[0], best[1]):
            pinned.append((c, float(best[2]), b))
        else:
            kept.append(k)
            bounds.append((c, float(best[0]), float(best[1])))
    placed = replace(unknowns, switches=tuple(bounds),
                     gaps=tuple(unknowns.gaps[k] for k in kept), pinned=tuple(pinned))  # fmt: skip
    return placed, np.concatenate([head, tau[kept] - placed.mid()])


def _reported_nuisances(result: EstimationResult, prob: _MultiRateProblem, offsets):
    """Switch times as times [s], and the profiled offsets with their CRLB (from the
    information of θ, the other nuisances and the offsets together)."""
    u = prob.unknowns
    k0 = u.head
    values = np.array(result.nuisances, dtype=float)
    if u.switches:
        values[k0:] = u.times(values[k0:])
    names, crlb = list(result.nuisance_names), np.array(result.nuisance_crlb_std, dtype=float)
    fim = result.fim
    if offsets:
        phi = np.concatenate([result.theta, np.array(result.nuisances, dtype=float)])
        _, S = prob.evaluate(phi)
        w = 1.0 / result.sigma[prob.grid.obs_channel]
        ones = np.column_stack([sel.astype(float) for sel in prob.offsets])
        J = np.column_stack([S, ones]) * w[:, None]
        fim = J.T @ J  # θ, the nuisances and the offsets: in the order of the names
        try:
            var = np.diag(np.linalg.inv(J.T @ J))
            extra = np.sqrt(np.where(var >= 0, var, np.inf))[S.shape[1] :]
        except np.linalg.LinAlgError:
            extra = np.full(len(offsets), np.inf)
        names += [f"bias_{n}" for n in offsets]
        values = np.concatenate([values, prob.offset_values(phi)])
        crlb = np.concatenate([crlb, extra])
    if not names:
        return result
    return replace(result, nuisance_names=tuple(names), nuisances=values, nuisance_crlb_std=crlb,
                   fim=fim)  # fmt: skip


@dataclass(frozen=True)
class MultiRateInformation:
    """Fisher information of a sampling plan (see :func:`multirate_information`).

    Attributes
    ----------
    parameter_names : tuple of str
    theta : ndarray [p]
        Where the information is evaluated [SI].
    fim : ndarray [p, p]
        M = Σ_i s_iᵀ s_i / σ_c(i)² [1 / (parameter unit)²].
    crlb_std : ndarray [p]
        sqrt(diag M⁻¹) [parameter units].
    output_names : tuple of str
    sigma : ndarray [ny_used]
        σ per output used [output units].
    n_samples : ndarray of int [ny_used]
        Samples per output.
    """

    parameter_names: tuple
    theta: np.ndarray
    fim: np.ndarray
    crlb_std: np.ndarray
    output_names: tuple
    sigma: np.ndarray
    n_samples: np.ndarray

    @property
    def relative_crlb_percent(self) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return 100.0 * self.crlb_std / np.abs(self.theta)


def multirate_information(
    model, data: MultiRateData, sigma=None, theta=None, *, snr: float = 30.0, x0=None,
    max_step: float | None = 0.05,
) -> MultiRateInformation:  # fmt: skip
    """Fisher information and CRLB of the samples of ``data`` (their values are not used).

    σ per output from ``sigma``, else ``RMS(noise-free samples of the channel) / snr``
    (MODEL.md §8, per channel over its own samples). For scoring a planned sensor suite
    (rates per channel) before a trial.
    """
    theta = model.theta_nominal if theta is None else np.asarray(theta, dtype=float)
    grid = event_grid(model, data, max_step=max_step)
    y, S = simulate_events(model, grid, theta, x0=x0, sensitivities=True)
    k = len(grid.output_names)
    counts = grid.n_samples
    s = _sigma(sigma, grid.output_names)
    if s is None:
        if not (np.isfinite(snr) and snr > 0):
            raise AuvExciteError(f"snr must be a positive amplitude ratio, got {snr}")
        rms = np.sqrt(np.bincount(grid.obs_channel, y**2, k) / np.maximum(counts, 1))
        s = np.maximum(rms / snr, 1e-9)
    W = S / s[grid.obs_channel][:, None]
    fim = W.T @ W
    return MultiRateInformation(
        tuple(model.parameter_names), theta, fim, crlb_std(fim), grid.output_names, s, counts
    )
