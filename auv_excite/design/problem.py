"""Robust input design: APRBS inputs by constraint-robust PSO (MODEL.md §3–5, Table 1).

The design variables Ξ are, per designed channel c with n_c APRBS segments, n_c level
coordinates and n_c duration weights w_i ∈ [0, 1]. The level coordinates are either the
level changes d_i of Eq. 13 (``encoding="increments"``, default: a_i = clip(a_{i−1} + d_i,
±κ_c), a_{−1} = 0) or the levels a_i themselves (``"levels"``), all relative to the
neutral input u0 and inside ±κ_c (Eq. 3). A position vector is mapped to the sampled
input (Eq. 13) so that every hold lasts at least the minimum hold *on the sample grid*:

    k_min = ceil(min_hold / dt),   free = N − n k_min,   W_i = (w_0 + … + w_i) / Σ w,
    k_0 = 0,   k_i = i k_min + floor(free · W_{i−1})   (i = 1 … n−1),

so the switch times t_i = k_i dt are snapped to the grid (floor of the cumulative free
samples), consecutive switches are ≥ k_min samples apart and the last segment ends at T.
The sampled input is built by :func:`auv_excite.signals.aprbs_from_levels` (switch times
already on the grid).

Cost of a candidate Ξ over parameter samples θ_1 … θ_k of the prior box:

- criterion (Eq. 8, 11–12): F(M⁻¹(θ_j, Ξ)) by :func:`auv_excite.design.information.criterion`,
  M the Fisher information of the discretised model for *relative* parameters,
  M_rel = D M D, D = diag(|θ_j|) (each sample's own θ_j, as RU of Eq. 25), so that
  tr(M_rel⁻¹) = Σ_l CRLB_l² / θ_l² (the squared relative CRLBs) and no parameter's unit
  dominates. The noise R of Eq. 5 is *known* (the paper: "assumed to be known"): by
  default (``noise="reference"``) σ_c = RMS_c / snr of the noise-free outputs of a fixed
  reference input (levels ±κ/2 alternating, equal holds) at θN, the same σ for every
  candidate and sample, so that exciting the vehicle harder is worth something and the
  output constraints bind. ``noise="own"`` instead sets σ_c = RMS(y_c(θ_j, Ξ)) / snr
  from each candidate's own outputs (SNR held at ``snr`` for every input, as the Monte
  Carlo protocol of MODEL.md §8 adds noise): the information is then nearly invariant to
  the input's amplitude, and the nominal optimum of the sway case sits well inside
  |v̇| ≤ 0.05, so the "optimal" design keeps the constraint under the prior too.
  Aggregated by the mean over samples (``bayesian``), the maximum (``minimax``) or taken
  at θN alone (``none``, the paper's "optimal" design). "trace" and "maxeig" are divided
  by the value of a reference input (so the cost is ~1), "det" is used as
  (log det M_rel⁻¹ − reference) / p.
- violation (Eq. 17, 19): per sample, max over constrained outputs and samples of
  max(0, |y_c − y0_c| − (λ_c − margin_sigmas · σ_c)) / λ_c — the output constraint
  tightened by a multiple of the noise σ so that it holds on *measured* outputs (σ_c
  here is the candidate's own RMS / snr, the noise the evaluation adds) —
  averaged over samples (``bayesian``), maximised (``minimax``) or at θN (``none``).
  The constraint is checked on the criterion samples *and* on ``constraint_samples``
  further samples (plus the box's corners when p ≤ 10), which need simulation only.
  Criterion and violation use one sample set for the whole run (common random numbers)
  unless ``resample``; the final design is re-scored on an independent sample.

Population evaluation is batched: every iteration evaluates P × k sensitivity
trajectories in one jitted, vmapped forward-mode pass through
:func:`auv_excite.models.sensitivity.gram_function` (exact sensitivities, the same RK4
discretisation as :func:`auv_excite.models.sensitivity.output_sensitivities`, the Gram matrices
accumulated inside the scan and the output statistics folded into it, so neither S
[B, N, ny, p] nor y is stored), split across CPU threads. ``tests/test_design.py`` checks
the fused FIM against ``output_sensitivities`` → ``fisher_information`` to 1e-10.

``design(method="pso-native")`` runs the same swarm with the population evaluated by the
compiled kernel of :mod:`auv_excite.models.native` (the sway model's hand-derived tangent
equations; its numbers equal the JAX kernel's to 1e-12 relative, ``tests/test_native.py``),
the default where that kernel serves the problem (:func:`default_method`).

``design(method="hybrid")`` follows a short swarm with exact-gradient refinement of the
levels and switch times (:mod:`auv_excite.design.refine`) on the same samples, the result
scored by the same objective and feasibility rule (``tests/test_refine.py``). With an
``executor`` (a Dask client's) the populations are evaluated on its workers, the same
numbers for a seed (docs/DASK.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import qmc

from auv_excite import __version__
from auv_excite.core.documents import excerpt, is_number, lookup
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.core.progress import ProgressBar, progress_bar
from auv_excite.design.information import criterion
from auv_excite.design.pso import (
    LazyViolation,
    PenaltySchedule,
    PSOOptions,
    PSOResult,
    minimize_pso,
)
from auv_excite.design.refine import LevelMap, RefineOptions, SmoothObjective, refine_levels
from auv_excite.models import build_model, native
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.models.nuisances import marginal_information
from auv_excite.models.sensitivity import gram_function
from auv_excite.models.simulation import (
    call_split,
    simulate,
    split_chunk,
    thread_pool,
    trajectory_function,
)
from auv_excite.signals import AprbsSchedule
from auv_excite.signals.profiles import Profile, load_profile, profile_from_input, save_profile

__all__ = [
    "ChannelSpec",
    "DesignError",
    "DesignProblem",
    "DesignResult",
    "OutputConstraint",
    "aprbs_input",
    "default_method",
    "native_kernel_refusal",
    "design",
    "score_input",
    "warm_start_positions",
]

_CRITERIA = ("trace", "maxeig", "det")
_ROBUST = ("none", "bayesian", "minimax")
_SAMPLING = ("random", "lhs", "sobol")
_NOISE = ("reference", "own")
METHODS = ("hybrid", "pso", "pso-native")


class DesignError(AuvExciteError):
    """A design problem or option is malformed."""


@dataclass(frozen=True)
class ChannelSpec:
    """One designed input channel (Eq. 3 and 13).

    Parameters
    ----------
    name : str
        Model input channel, e.g. ``"delta_r"``.
    bound : float
        κ: the input stays in u0 ± bound [SI: rad for fins, N for thrust], > 0.
    segments : int
        Number of APRBS levels n (>= 1).
    min_hold : float
        Minimum hold time between switches [s], > 0.
    encoding : {"increments", "levels"}
        What the PSO coordinates of the levels are: the level changes a_i − a_{i−1} of
        Eq. 13 within ±bound, accumulated with saturation at ±bound (a_i = clip(a_{i−1} +
        d_i), a_{−1} = 0; default), or the levels a_i themselves within ±bound. Increments
        make a step-size-limited output constraint (sway v̇) a box in the search space,
        which the swarm explores far better than the diagonal band it is in level space.
    """

    name: str
    bound: float
    segments: int = 20
    min_hold: float = 1.0
    encoding: str = "increments"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.bound) and self.bound > 0):
            raise DesignError(f"channel {self.name!r}: bound must be > 0 [SI], got {self.bound!r}")
        if not (isinstance(self.segments, int) and self.segments >= 1):
            raise DesignError(f"channel {self.name!r}: segments must be an int >= 1")
        if not (np.isfinite(self.min_hold) and self.min_hold > 0):
            raise DesignError(f"channel {self.name!r}: min_hold must be > 0 [s]")
        if self.encoding not in ("increments", "levels"):
            raise DesignError(
                f"channel {self.name!r}: encoding must be 'increments' or 'levels', "
                f"got {self.encoding!r}"
            )


@dataclass(frozen=True)
class OutputConstraint:
    """|y − y0| <= bound on a model output at every sample (Eq. 3, λ).

    Parameters
    ----------
    output : str
        Model output name, e.g. ``"vdot"`` or ``"theta"``.
    bound : float
        λ [output unit, SI], > 0; y0 is the output at the initial (trim) state.
    """

    output: str
    bound: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.bound) and self.bound > 0):
            raise DesignError(f"constraint on {self.output!r}: bound must be > 0 [SI]")


def _default_channels(model: str) -> tuple[ChannelSpec, ...]:
    d10 = math.radians(10.0)
    if model == "sway":
        # 15 levels held >= 1 s: with 30 levels held >= 0.5 s the 40 x 200 swarm ends far
        # from the optimum (mean tr over the prior 0.0063 against 0.0045, seed 1).
        return (ChannelSpec("delta_r", d10, segments=15, min_hold=1.0),)
    return tuple(
        ChannelSpec(c, d10, segments=12, min_hold=2.0)
        for c in ("delta_rT", "delta_rB", "delta_sR", "delta_sL")
    )


def _default_constraints(model: str) -> tuple[OutputConstraint, ...]:
    if model == "sway":
        return (OutputConstraint("vdot", 0.05),)
    d25 = math.radians(25.0)
    return (OutputConstraint("phi", d25), OutputConstraint("theta", d25))


@dataclass(frozen=True)
class DesignProblem:
    """A robust APRBS input-design problem. Every field has the paper's default.

    Parameters
    ----------
    model : {"sway", "6dof"}
    vehicle : str
        Shipped vehicle name or vehicle TOML path.
    channels : tuple of ChannelSpec, optional
        Designed channels; default sway: δr ±10°, 15 segments, 1 s hold; 6-DOF: four fins
        ±10°, 12 segments, 2 s hold.
    constraints : tuple of OutputConstraint, optional
        Default sway: |v̇| ≤ 0.05 m/s²; 6-DOF: |φ|, |θ| ≤ 25°.
    horizon : float
        Experiment length T [s], default 60.
    sample_period : float
        dt [s], default 0.05.
    criterion : {"trace", "maxeig", "det"}
        F of M_rel⁻¹ (A-, E-, D-optimal); default "trace" (the paper's).
    robustness : {"none", "bayesian", "minimax"}
    samples : int
        k, criterion samples of the prior (ignored for "none").
    sampling : {"random", "lhs", "sobol"}
        How the k samples are drawn in the box (scipy.stats.qmc for lhs/sobol; a Sobol set
        takes the first k points of 2^ceil(log2 k)).
    resample : bool
        Redraw the samples every iteration (the paper's Table 1) instead of one fixed set
        (common random numbers, default: a deterministic objective).
    prior_fraction : float, optional
        Half-width of the uniform box as a fraction of |θN|; default the vehicle's (0.25).
    prior_overrides : mapping name -> fraction, optional
        Per-parameter half-widths on top of the vehicle's own overrides.
    constraint_samples : int, optional
        Extra prior samples on which only the constraint is checked (>= 0); default 0 when
        the box's corners are checked (p <= 10: the sway case, whose worst case sits at a
        corner), else 64.
    corners : bool
        Also check the 2^p corners of the box when p <= 10.
    snr : float
        Noise σ_c = RMS(y_c) / snr [-] (amplitude ratio), default 30.
    noise : {"reference", "own"}
        Whose RMS sets σ_c in the Fisher information: the reference input's at θN (a
        known, fixed R; default) or each candidate's own (see the module docstring).
    margin_sigmas : float
        Tighten λ by this many σ_c so the constraint holds on measured outputs (>= 0).
    rescore_samples : int, optional
        Independent prior draws to re-score the final design's expected criterion; default
        1000 (sway) or 200 (6-DOF).
    check_samples : int
        Fresh prior draws (with noise draws) for the reported constraint-satisfaction rate.
    nuisance_biases : tuple of str
        Outputs whose constant sensor offsets the trial's fit will estimate too [output
        names]; default none.
    nuisance_states : tuple of str
        States whose initial values the fit will estimate too [state names]; default none.
        With either, the criterion is that of the derivatives' information with these
        nuisances marginalised (the Schur complement, as
        :func:`~auv_excite.design.information.analyse` with ``nuisances``), so the design
        is the best one for a fit that does not know the vehicle's start or its sensors'
        offsets. ``method="hybrid"`` does not take them.
    """

    model: str = "sway"
    vehicle: str = "hydrolab300"
    channels: tuple[ChannelSpec, ...] | None = None
    constraints: tuple[OutputConstraint, ...] | None = None
    horizon: float = 60.0
    sample_period: float = 0.05
    criterion: str = "trace"
    robustness: str = "bayesian"
    samples: int = 20
    sampling: str = "lhs"
    resample: bool = False
    prior_fraction: float | None = None
    prior_overrides: Mapping[str, float] = field(default_factory=dict)
    constraint_samples: int | None = None
    corners: bool = True
    snr: float = 30.0
    noise: str = "reference"
    margin_sigmas: float = 4.0
    rescore_samples: int | None = None
    check_samples: int = 1000
    nuisance_biases: tuple[str, ...] = ()
    nuisance_states: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.model not in ("sway", "6dof"):
            raise DesignError(f"model must be 'sway' or '6dof', got {self.model!r}")
        chans = _default_channels(self.model) if self.channels is None else tuple(self.channels)
        cons = (
            _default_constraints(self.model)
            if self.constraints is None
            else tuple(self.constraints)
        )
        if not chans or not all(isinstance(c, ChannelSpec) for c in chans):
            raise DesignError("channels must be a non-empty sequence of ChannelSpec")
        if len({c.name for c in chans}) != len(chans):
            raise DesignError("channels must have distinct names")
        if not all(isinstance(c, OutputConstraint) for c in cons):
            raise DesignError("constraints must be a sequence of OutputConstraint")
        object.__setattr__(self, "channels", chans)
        object.__setattr__(self, "constraints", cons)
        object.__setattr__(self, "prior_overrides", dict(self.prior_overrides))
        for name in ("nuisance_biases", "nuisance_states"):
            names = () if getattr(self, name) is None else getattr(self, name)
            if (
                not isinstance(names, (tuple, list))
                or isinstance(names, str)
                or not all(isinstance(n, str) for n in names)
            ):
                raise DesignError(f"{name} must be a sequence of names, got {names!r}")
            if len(set(names)) != len(names):
                raise DesignError(f"{name} names one more than once: {list(names)}")
            object.__setattr__(self, name, tuple(names))
        for name, lo, hi in (
            ("horizon", 0.0, math.inf),
            ("sample_period", 0.0, math.inf),
            ("snr", 0.0, math.inf),
        ):
            v = getattr(self, name)
            if not (np.isfinite(v) and lo < v < hi):
                raise DesignError(f"{name} must be finite and > 0, got {v!r}")
        if self.criterion not in _CRITERIA:
            raise DesignError(f"criterion must be one of {_CRITERIA}, got {self.criterion!r}")
        if self.robustness not in _ROBUST:
            raise DesignError(f"robustness must be one of {_ROBUST}, got {self.robustness!r}")
        if self.noise not in _NOISE:
            raise DesignError(f"noise must be one of {_NOISE}, got {self.noise!r}")
        if self.sampling not in _SAMPLING:
            raise DesignError(f"sampling must be one of {_SAMPLING}, got {self.sampling!r}")
        if not (isinstance(self.samples, int) and self.samples >= 1):
            raise DesignError(f"samples must be an int >= 1, got {self.samples!r}")
        if self.constraint_samples is None:
            object.__setattr__(self, "constraint_samples", 0 if self.model == "sway" else 64)
        if not (isinstance(self.constraint_samples, int) and self.constraint_samples >= 0):
            raise DesignError(
                f"constraint_samples must be an int >= 0, got {self.constraint_samples!r}"
            )
        if not (isinstance(self.check_samples, int) and self.check_samples >= 1):
            raise DesignError(f"check_samples must be an int >= 1, got {self.check_samples!r}")
        if self.rescore_samples is None:
            object.__setattr__(self, "rescore_samples", 1000 if self.model == "sway" else 200)
        if not (isinstance(self.rescore_samples, int) and self.rescore_samples >= 1):
            raise DesignError(f"rescore_samples must be an int >= 1, got {self.rescore_samples!r}")
        if not (np.isfinite(self.margin_sigmas) and self.margin_sigmas >= 0):
            raise DesignError(f"margin_sigmas must be >= 0, got {self.margin_sigmas!r}")
        if self.prior_fraction is not None and not (0 < self.prior_fraction < 1):
            raise DesignError(f"prior_fraction must be in (0, 1), got {self.prior_fraction!r}")
        for n, f in self.prior_overrides.items():
            if not (np.isfinite(f) and 0 <= f < 1):
                raise DesignError(f"prior_overrides[{n!r}] must be in [0, 1), got {f!r}")
        n = self.n_samples
        for c in chans:
            if c.segments * max(1, math.ceil(c.min_hold / self.sample_period - 1e-9)) > n:
                raise DesignError(
                    f"channel {c.name!r}: {c.segments} segments of >= {c.min_hold} s do not fit "
                    f"in T = {self.horizon} s"
                )

    @property
    def n_samples(self) -> int:
        """N = round(T / dt) samples on the grid t = dt · arange(N)."""
        return int(round(self.horizon / self.sample_period))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["channels"] = [dataclasses.asdict(c) for c in self.channels]
        d["constraints"] = [dataclasses.asdict(c) for c in self.constraints]
        for name in ("nuisance_biases", "nuisance_states"):  # left out when none: the
            if d[name]:  # fingerprint of a design without them is unchanged
                d[name] = list(d[name])
            else:
                del d[name]
        return d


# ----------------------------------------------------------------------------- APRBS


def _hold_samples(spec: ChannelSpec, dt: float) -> int:
    return max(1, math.ceil(spec.min_hold / dt - 1e-9))


def _switch_samples(w: np.ndarray, n_total: int, kmin: int) -> np.ndarray:
    """Switch sample indices [P, n] from duration weights w [P, n] (see the module doc)."""
    p, n = w.shape
    free = n_total - n * kmin
    tot = w.sum(axis=1, keepdims=True)
    frac = np.where(tot > 0, np.cumsum(w, axis=1) / np.where(tot > 0, tot, 1.0), 0.0)
    frac = np.where(tot > 0, frac, np.arange(1, n + 1) / n)  # all-zero weights: equal holds
    k = np.zeros((p, n), dtype=np.int64)
    k[:, 1:] = np.arange(1, n) * kmin + np.floor(free * frac[:, :-1] + 1e-9).astype(np.int64)
    return k


def _levels(spec: ChannelSpec, a: np.ndarray) -> np.ndarray:
    """Levels [P, n] [SI, relative to u0] from the PSO coordinates a [P, n]."""
    if spec.encoding == "levels":
        return a
    out = np.empty_like(a)
    level = np.zeros(a.shape[0])
    for i in range(a.shape[1]):
        level = np.clip(level + a[:, i], -spec.bound, spec.bound)
        out[:, i] = level
    return out


def aprbs_input(problem: DesignProblem, x: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """Sampled inputs [P, N, m] [SI] for positions x [P, d] (or [d] -> [N, m]).

    Row by row: a row's input does not depend on the other rows (a cluster's worker builds
    a particle's input from its position alone); x is made C-contiguous first, so that the
    sums over a row run in one order whatever the caller's layout.
    """
    x = np.ascontiguousarray(x, dtype=float)
    single = x.ndim == 1
    x = np.atleast_2d(x)
    n_total, dt = problem.n_samples, problem.sample_period
    u = np.empty((x.shape[0], n_total, len(problem.channels)))
    off = 0
    for c, spec in enumerate(problem.channels):
        n = spec.segments
        a, w = _levels(spec, x[:, off : off + n]), x[:, off + n : off + 2 * n]
        off += 2 * n
        k = _switch_samples(w, n_total, _hold_samples(spec, dt))
        # segment index of every sample: the number of switches k_1 … k_{n-1} at or
        # before it (k_0 = 0 < k_1 < … < N), by a running count of the switch marks
        marks = np.zeros((x.shape[0], n_total + 1), dtype=np.int64)
        np.add.at(marks, (np.arange(x.shape[0])[:, None], k[:, 1:]), 1)
        idx = np.cumsum(marks[:, :n_total], axis=1)
        u[:, :, c] = u0[c] + np.take_along_axis(a, idx, axis=1)
    return u[0] if single else u


def _schedule(problem: DesignProblem, x: np.ndarray, u0: np.ndarray):
    """The AprbsSchedule (levels, grid switch times) of one position vector."""

    levels, times, off = [], [], 0
    for spec in problem.channels:
        n = spec.segments
        a, w = _levels(spec, x[None, off : off + n])[0], x[off + n : off + 2 * n]
        off += 2 * n
        k = _switch_samples(w[None], problem.n_samples, _hold_samples(spec, problem.sample_period))
        levels.append(a.copy())
        times.append(k[0] * problem.sample_period)
    return AprbsSchedule(levels, times, u0)


def _bounds(problem: DesignProblem) -> tuple[np.ndarray, np.ndarray]:
    lb, ub = [], []
    for spec in problem.channels:
        lb += [-spec.bound] * spec.segments + [0.0] * spec.segments
        ub += [spec.bound] * spec.segments + [1.0] * spec.segments
    return np.array(lb), np.array(ub)


# ----------------------------------------------------------------------------- kernels


class _Evaluator:
    """Jitted, vmapped trajectory statistics, split over worker threads.

    ``sens(theta [B, p], u [B, N, m]) -> (G [B, ny, p, p], ss [B, ny], dev [B, nc])`` with
    G_c = Σ_i (∂y_ic/∂θ)(∂y_ic/∂θ)ᵀ, ss_c = Σ_i y_ic², dev = max_i |y_i − y0| on the
    constrained outputs; ``sim`` returns (ss, dev) without sensitivities.
    """

    def __init__(self, model, dt: float, cidx: np.ndarray, y0: np.ndarray, workers: int,
                 states=(), biases=()):  # fmt: skip

        self.workers = max(1, int(workers))
        cidx = np.asarray(cidx, dtype=int)
        y0c = jnp.asarray(np.asarray(y0, dtype=float)[cidx])
        ny = model.n_outputs

        def statistics(acc, y):
            ss, dev = acc
            return ss + y * y, jnp.maximum(dev, jnp.abs(y[cidx] - y0c))

        init = (jnp.zeros(ny), jnp.zeros(cidx.size))
        gram = gram_function(model, dt, reduce=(init, statistics), states=states, biases=biases)

        def sens_one(theta, u):
            (ss, dev), G = gram(theta, u)
            return G, ss, dev

        self._sens = jax.jit(jax.vmap(sens_one))
        self._sim = jax.jit(jax.vmap(trajectory_function(model, dt, reduce=(init, statistics))))

    def sens(self, theta, u, chunk: int | None = None):

        return call_split(self._sens, theta, u, workers=self.workers, chunk=chunk, pad=True)

    def sim(self, theta, u, chunk: int | None = None):

        return call_split(self._sim, theta, u, workers=self.workers, chunk=chunk, pad=True)


class _NativeEvaluator:
    """:class:`_Evaluator`'s ``sens`` and ``sim`` from the compiled sway kernels of
    :mod:`auv_excite.models.native`, the batch split over worker threads (numba releases
    the GIL; a row's numbers do not depend on the split)."""

    def __init__(self, model, dt: float, cidx: np.ndarray, y0: np.ndarray, workers: int):
        self.workers = max(1, int(workers))
        self.m_rigid, self.gain = native.sway_constants(model)
        self.dt = float(dt)
        self.cidx = np.asarray(cidx, dtype=int)
        self.y0 = np.asarray(y0, dtype=float)

    def _split(self, fn, theta, u):
        theta = np.asarray(theta, dtype=float)
        u = np.asarray(u, dtype=float)
        b = theta.shape[0]
        kw = {"m_rigid": self.m_rigid, "gain": self.gain, "dt": self.dt, "y0": self.y0}
        n = min(self.workers, max(1, b // 64))  # at least 64 rows (one block) a thread
        if n == 1:
            return fn(theta, u, **kw)
        cuts = np.linspace(0, b, n + 1).astype(int)

        def part(i):
            return fn(theta[cuts[i] : cuts[i + 1]], u[cuts[i] : cuts[i + 1]], **kw)

        parts = list(thread_pool(n).map(part, range(n)))
        return tuple(np.concatenate(z, axis=0) for z in zip(*parts, strict=True))

    def sens(self, theta, u, chunk: int | None = None):
        G, ss, dev = self._split(native.sway_statistics, theta, u)
        return G, ss, dev[:, self.cidx]

    def sim(self, theta, u, chunk: int | None = None):
        ss, dev = self._split(native.sway_outputs, theta, u)
        return ss, dev[:, self.cidx]


def native_kernel_refusal(problem: DesignProblem) -> str | None:
    """Why the compiled kernel cannot evaluate ``problem`` (None: it can)."""
    if not native.available():
        return "numba does not import here (not installed, or built for another numpy)"
    if problem.model != "sway":
        return f"native kernels exist for the sway model only, not {problem.model!r}"
    if problem.nuisance_biases or problem.nuisance_states:
        return "the native kernel has no nuisance directions (nuisance_biases, nuisance_states)"
    try:
        native.sway_constants(build_model(problem.model, problem.vehicle,
                                          channels=[c.name for c in problem.channels]))  # fmt: skip
    except (ValueError, AuvExciteError) as e:
        return str(e)
    return None


def default_method(problem: DesignProblem) -> str:
    """The method :func:`design` runs without one: "pso-native" where the compiled kernel
    serves the problem (the sway model without nuisances), else "pso".

    >>> default_method(DesignProblem()), default_method(DesignProblem(model="6dof"))
    ('pso-native', 'pso')
    """
    return "pso-native" if native_kernel_refusal(problem) is None else "pso"


class _ClusterEvaluator:
    """The population's rows spread over an executor's workers.

    The batch is cut into ``tasks`` contiguous pieces; each task carries the problem (its
    settings, a few hundred bytes), the distinct prior samples its rows use with each row's
    index into them (θ [c, p] is a few samples tiled), and the swarm positions x [n, d] of
    the particles its rows belong to (a particle's k rows share one input) with each row's
    index into them; the worker builds the inputs from them by :func:`aprbs_input`. It returns
    the rows' statistics, computed on the worker by the same code from one calling thread
    (no :func:`~auv_excite.models.simulation.call_split` threads; kernels built once per
    worker process, :func:`_worker_rows`): for the criterion rows the criterion F of each
    row (:meth:`_Setup.criteria_of` of the information weighted by the client's σ, the
    nuisances marginalised there), Σ y² and the envelope deviation. A row's numbers do not
    depend on the batch it is in, so the result is the single-machine one bit for bit.
    """

    def __init__(self, executor: Executor, problem: DesignProblem, tasks: int, sigma_known=None,
                 kernel: str = "jax"):  # fmt: skip
        self.executor, self.problem, self.kernel = executor, problem, kernel
        self.tasks = max(1, int(tasks))
        self.workers = 1
        self.sigma_known = sigma_known  # the client's, so that workers weight G by it

    def _spread(self, kind: str, theta, positions, rows):
        theta, positions, rows = np.asarray(theta), np.asarray(positions), np.asarray(rows)
        b = theta.shape[0]
        size = -(-b // self.tasks)
        futures = []
        for i in range(0, b, size):
            used, index = np.unique(rows[i : i + size], return_inverse=True)
            # the rows' θ are a few prior samples tiled: each sent once, with an index
            samples, which = np.unique(theta[i : i + size], axis=0, return_inverse=True)
            futures.append(self.executor.submit(
                _worker_rows, self.problem, kind, (samples, which.reshape(-1)),
                positions[used], index, self.sigma_known, self.kernel,
            ))  # fmt: skip
        parts = [f.result() for f in futures]
        return tuple(np.concatenate(z, axis=0) for z in zip(*parts, strict=True))

    def criteria_rows(self, theta, positions, rows):
        return self._spread("criteria", theta, positions, rows)

    def sim_rows(self, theta, positions, rows):
        return self._spread("sim", theta, positions, rows)


_WORKER_SETUPS: dict[str, _Setup] = {}


def _worker_rows(problem: DesignProblem, kind: str, thetas: tuple, positions: np.ndarray,
                 rows: np.ndarray, sigma_known=None, kernel: str = "jax"):  # fmt: skip
    """On a worker: the statistics of rows θ = ``samples[index]`` (``thetas`` = (samples
    [s, p], index [c])) with the inputs of ``positions[rows]`` (made here by
    :func:`aprbs_input`; ``kind`` "criteria" or "sim"), from one calling thread (the
    cluster's parallelism is one task per worker thread), with the kernels built on the
    first task of a problem and reused by the next ones. The information is weighted by
    the client's known σ (``sigma_known``; None when the problem's noise is each row's own
    RMS), not by one the worker computes. ``kernel`` is the client's ("jax" or "native")."""
    key = json.dumps(problem.to_dict(), sort_keys=True) + kernel
    if key not in _WORKER_SETUPS:
        _WORKER_SETUPS[key] = _Setup(problem, 1, kernel=kernel)
    setup = _WORKER_SETUPS[key]
    if (sigma_known is None) != (setup.sigma_known is None):
        raise DesignError("a design task's known sigma does not match its problem's noise "
                          f"{problem.noise!r}: the client and the worker disagree")  # fmt: skip
    samples, index = thetas
    theta = samples[index]
    u = aprbs_input(problem, positions, setup.u0)[rows]
    if kind == "criteria":
        G, ss, dev = setup.ev.sens(theta, u)
        return setup.criteria_of(setup.information(G, ss, sigma_known), theta), ss, dev
    return setup.ev.sim(theta, u)


# ----------------------------------------------------------------------------- problem setup


_EVALUATORS: dict[tuple, _Evaluator | _NativeEvaluator] = {}


class _Setup:
    """Everything derived from a DesignProblem once: model, bounds, prior, kernels."""

    def __init__(
        self,
        problem: DesignProblem,
        workers: int,
        executor: Executor | None = None,
        tasks: int = 1,
        kernel: str = "jax",
    ):

        self.problem = problem
        self.kernel = kernel
        if kernel == "native" and (why := native_kernel_refusal(problem)) is not None:
            raise DesignError(f"method 'pso-native' cannot evaluate this problem: {why}; use "
                              "method 'pso'")  # fmt: skip
        names = [c.name for c in problem.channels]
        self.model = m = build_model(problem.model, problem.vehicle, channels=names)
        self.u0 = m.u0
        for j, spec in enumerate(problem.channels):
            room = min(m.input_upper[j] - m.u0[j], m.u0[j] - m.input_lower[j])
            if spec.bound > room * (1 + 1e-12):
                unit = m.channel_units[spec.name]

                def say(v, unit=unit):
                    return f"{v:.6g} {unit}" + (
                        f" ({math.degrees(v):.4g}°)" if unit == "rad" else ""
                    )

                raise DesignError(
                    f"channel {spec.name!r}: bound {say(spec.bound)} around the neutral "
                    f"{m.u0[j]:.6g} {unit} exceeds the actuator limits [{m.input_lower[j]:.6g}, "
                    f"{m.input_upper[j]:.6g}] {unit} of vehicle {m.vehicle.name!r}; allowed up "
                    f"to {say(room)}"
                )
        self.theta_nominal = m.theta_nominal
        v = m.vehicle
        frac = v.prior_fraction if problem.prior_fraction is None else problem.prior_fraction
        fr = np.array(
            [
                problem.prior_overrides.get(n, v.prior_overrides.get(n, frac))
                for n in m.parameter_names
            ]
        )
        unknown = sorted(set(problem.prior_overrides) - set(m.parameter_names))
        if unknown:
            raise DesignError(f"prior_overrides names unknown parameters {unknown}")
        half = fr * np.abs(self.theta_nominal)
        self.prior_lo, self.prior_hi = self.theta_nominal - half, self.theta_nominal + half
        outs = list(m.output_names)
        bad = [c.output for c in problem.constraints if c.output not in outs]
        if bad:
            raise DesignError(f"constraints on unknown outputs {bad}; model outputs are {outs}")
        self.cidx = np.array([outs.index(c.output) for c in problem.constraints], dtype=int)
        states = list(m.state_names)
        checks = (("nuisance_biases", problem.nuisance_biases, outs),
                  ("nuisance_states", problem.nuisance_states, states))  # fmt: skip
        for what, names, known in checks:
            bad = [n for n in names if n not in known]
            if bad:
                kind = "outputs" if known is outs else "states"
                raise DesignError(f"{what} names unknown {kind} {bad}; the {problem.model} "
                                  f"model's {kind} are {known}")  # fmt: skip
        # nuisance directions in the Gram matrices, in the fit's order: states, then offsets
        self.states = tuple(states.index(n) for n in problem.nuisance_states)
        self.biases = tuple(outs.index(n) for n in problem.nuisance_biases)
        self.lam = np.array([c.bound for c in problem.constraints])
        y0 = np.asarray(m.outputs(m.x0, m.u0, self.theta_nominal))
        self.y0 = y0
        self.noise = NoiseModel(snr=problem.snr)
        key = (
            problem.model,
            str(problem.vehicle),
            tuple(names),
            problem.sample_period,
            tuple(self.cidx),
            int(workers),
            self.states,
            self.biases,
            kernel,
        )
        # Compiled kernels are reused by every problem with the same model, channels, grid
        # and constrained outputs (a cache of compiled code, not of results).
        if key not in _EVALUATORS:
            if kernel == "native":
                _EVALUATORS[key] = _NativeEvaluator(m, problem.sample_period, self.cidx, y0,
                                                    workers)  # fmt: skip
            else:
                _EVALUATORS[key] = _Evaluator(m, problem.sample_period, self.cidx, y0, workers,
                                              self.states, self.biases)  # fmt: skip
        self.ev = _EVALUATORS[key]
        self.lb, self.ub = _bounds(problem)
        self.sigma_known = None  # [ny] σ of the information when noise="reference"
        if problem.noise == "reference":
            ss, _ = self.ev.sim(self.theta_nominal[None], reference_input(self)[None])
            self.sigma_known = self.sigma(ss)[0]
        self.cluster = None  # the population's evaluations: here, or on a cluster's workers
        if executor is not None:
            self.cluster = _ClusterEvaluator(executor, problem, tasks, self.sigma_known, kernel)

    def check_nuisances(self, candidates: int = 3) -> None:
        """Refuse nuisances that no input of this problem can separate.

        The joint information at θN of the reference input and of ``candidates`` inputs
        drawn uniformly in the problem's bounds (a fixed seed: the design's own stream is
        untouched) is scaled to unit diagonal; a nuisance that moves along a direction of
        eigenvalue ≤ 1e-12 × the matrix's dimension (a share of the eigenvector's square
        over 1e-3) on every one of them is refused. That net is wider than the estimator's
        refusal of one trial's data (a column within 1e-8, relative, of the others' span):
        it also catches a nuisance whose variance with the other unknowns estimated would
        be at least 10⁹ / (the dimension) times its variance with them known. The initial
        ψ with an offset on ψ, and no current, is an exact case: both only add a constant
        to ψ.
        """
        p = self.theta_nominal.size
        if not (self.states or self.biases):
            return
        names = [f"x0_{n}" for n in self.problem.nuisance_states]
        names += [f"bias_{n}" for n in self.problem.nuisance_biases]
        pick = np.random.default_rng(0)
        x = pick.uniform(self.lb, self.ub, size=(candidates, self.lb.size))
        u = np.concatenate([reference_input(self)[None], aprbs_input(self.problem, x, self.u0)])
        G, ss, _ = self.ev.sens(np.broadcast_to(self.theta_nominal, (u.shape[0], p)), u)
        M = self.information(G, ss)
        lost = np.ones(len(names), dtype=bool)
        for Mb in M:
            if not np.all(np.isfinite(Mb)):  # a diverging candidate tells nothing
                continue
            d = np.sqrt(np.diag(Mb))
            d = np.where(d > 0, d, 1.0)
            w, V = np.linalg.eigh(Mb / np.outer(d, d))  # unit diagonal: scale-free
            null = V[:, w <= 1e-12 * w.size]  # directions the data cannot see
            lost &= np.sum(null[p:] ** 2, axis=1) > 1e-3  # ... that move this nuisance
        if np.any(lost):
            bad = [n for n, gone in zip(names, lost) if gone]
            raise DesignError(
                f"nuisance(s) {bad} cannot be identified from outputs "
                f"{list(self.model.output_names)} with any input tried (the reference input "
                f"and {candidates} random ones): their sensitivity is zero or that of the "
                "other unknowns; leave them out of nuisance_states / nuisance_biases "
                "(--initial / --bias)"
            )

    def draw(self, k: int, method: str, rng: np.random.Generator) -> np.ndarray:
        p = self.theta_nominal.size
        if method == "random":
            unit = rng.random((k, p))
            return self.prior_lo + unit * (self.prior_hi - self.prior_lo)

        if method == "lhs":
            unit = qmc.LatinHypercube(d=p, rng=rng).random(k)
        else:
            m = max(0, math.ceil(math.log2(k)))
            unit = qmc.Sobol(d=p, scramble=True, rng=rng).random_base2(m)[:k]
        return self.prior_lo + unit * (self.prior_hi - self.prior_lo)

    def corners(self) -> np.ndarray:
        p = self.theta_nominal.size
        if not self.problem.corners or p > 10:
            return np.empty((0, p))
        c = np.array(list(itertools.product((0.0, 1.0), repeat=p)))
        return self.prior_lo + c * (self.prior_hi - self.prior_lo)

    def sigma(self, ss: np.ndarray) -> np.ndarray:
        """σ_c [output unit] as NoiseModel.sigma gives it, from Σ_i y_ic² instead of y."""
        nm = self.noise
        rms = np.sqrt(ss / self.problem.n_samples)
        return np.maximum(rms / nm.amplitude_ratio, nm.sigma_floor)

    def information(self, G, ss, sigma_known=None) -> np.ndarray:
        """Fisher information M = Σ_c G_c / σ_c² [B, r, r] of the rows' Gram matrices, σ
        the known one (``sigma_known``, default this problem's) or each row's own RMS."""
        known = self.sigma_known if sigma_known is None else sigma_known
        sig = self.sigma(ss) if known is None else known[None]
        return np.einsum("bc,bcpq->bpq", 1.0 / np.broadcast_to(sig, ss.shape) ** 2, G)

    def _on_cluster(self, positions) -> bool:
        if self.cluster is not None and positions is None:
            raise DesignError("a design on a cluster sends the swarm's positions, not "
                              "inputs: give the positions the inputs were made from")  # fmt: skip
        return self.cluster is not None

    def criteria_rows(self, theta, inputs, rows, positions=None):
        """(F, Σ y², envelope deviation) of rows θ [B, p], ``inputs[rows]``: here, or on
        the cluster's workers (bit for bit the same), which get the ``positions`` the
        inputs were made from instead of the inputs."""
        if self._on_cluster(positions):
            return self.cluster.criteria_rows(theta, positions, rows)
        G, ss, dev = self.ev.sens(theta, inputs[rows])
        return self.criteria_of(self.information(G, ss), theta), ss, dev

    def sim_rows(self, theta, inputs, rows, chunk: int | None = None, positions=None):
        """(Σ y², envelope deviation) of rows θ, ``inputs[rows]``: here, or on the cluster
        (see :meth:`criteria_rows`)."""
        if self._on_cluster(positions):
            return self.cluster.sim_rows(theta, positions, rows)
        return self.ev.sim(theta, inputs[rows], chunk=chunk)

    def criteria(self, G, ss, theta) -> np.ndarray:
        """F(M_rel⁻¹) per batch entry, M = Σ_c G_c / σ_c², relative to each θ_j."""
        return self.criteria_of(self.information(G, ss), theta)

    def criteria_of(self, M, theta) -> np.ndarray:
        """F(M_rel⁻¹) per batch entry of the information M, relative to each θ_j."""
        p = self.theta_nominal.size
        if M.shape[-1] == p:
            return np.asarray(criterion(M, theta, kind=self.problem.criterion), dtype=float)
        # nuisances marginalised; a trajectory that cannot separate them scores inf
        out = np.full(M.shape[0], np.inf)
        Mn = np.full(M.shape[:1] + (p, p), np.nan)
        with np.errstate(all="ignore"):
            try:
                Mn = marginal_information(M, p)
            except np.linalg.LinAlgError:
                for b in range(M.shape[0]):
                    try:
                        Mn[b] = marginal_information(M[b], p)
                    except np.linalg.LinAlgError:
                        pass
        ok = np.all(np.isfinite(Mn), axis=(-1, -2))
        if np.any(ok):
            out[ok] = criterion(Mn[ok], theta[ok], kind=self.problem.criterion)
        return out

    def violation(self, ss, dev) -> np.ndarray:
        """max_c max(dev_c − bound_c, 0) / λ_c: the relative exceedance of the bound
        tightened by ``margin_sigmas`` σ_c, 0 inside it."""
        return np.maximum(self.exceedance(ss, dev), 0.0)

    def exceedance(self, ss, dev) -> np.ndarray:
        """max_c (dev_c − bound_c) / λ_c: the violation before it is clipped at 0
        (negative: the margin left to the tightened bound)."""
        s = self.sigma(ss)[:, self.cidx]
        return np.max((dev - (self.lam - self.problem.margin_sigmas * s)) / self.lam, axis=1)


# Constraint samples from which the lazy envelope check simulates a quarter of them first
# (the 6-DOF design's 64 extra draws; the sway design's 8 corners are checked in one pass).
_PARTIAL_MIN_SAMPLES = 32


class _Objective:
    """fun(X [P, d], iteration) -> (cost [P], violation [P]) for the PSO."""

    def __init__(self, setup: _Setup, seed: int, ref: float):
        self.s = setup
        self.seed = seed
        self.ref = ref
        pr = setup.problem
        first = self._samples(0)
        self.fixed = None if pr.resample else first
        # Trajectories per call of the constraint simulations: a particle's worth (kc
        # samples), at least 64 rows, padded up to a multiple of 8. Every call gets that
        # many rows (one compiled shape), so a small chunk wastes little on the partial
        # check's calls and splits a few particles' rows over both threads.
        kc = first[1].shape[0]
        self.sim_chunk = 8 * -(-max(64, kc) // 8) if kc else None
        self._first: tuple[bytes, np.ndarray] | None = None  # (samples, partial's subset)

    def _samples(self, iteration: int) -> tuple[np.ndarray, np.ndarray]:
        pr, s = self.s.problem, self.s
        if pr.robustness == "none":
            return s.theta_nominal[None], s.theta_nominal[None]
        rng = np.random.default_rng([self.seed, 1, iteration])
        crit = s.draw(pr.samples, pr.sampling, rng)
        extra = s.draw(pr.constraint_samples, "random", rng) if pr.constraint_samples else crit[:0]
        return crit, np.concatenate([s.corners(), extra])

    def raw(self, U: np.ndarray, crit_th: np.ndarray, con_th: np.ndarray, lazy: bool = False,
            X: np.ndarray | None = None):  # fmt: skip
        """Per-particle aggregated criterion and violation (raw, unnormalised) of the inputs
        U [P, N, m] made from the positions ``X`` [P, d] (a cluster's workers get X instead
        of U: needed there).

        With ``lazy`` the violation is a :class:`~auv_excite.design.pso.LazyViolation`: bounded
        from below by the criterion samples (whose trajectories the sensitivity pass has
        already run), the extra constraint samples simulated only for the particles the
        swarm asks about. With 32 constraint samples or more (the 6-DOF design's 64 extra
        draws) its ``partial`` check simulates the quarter of them on which the reference
        input comes closest to the envelope first, and the rest only for the particles
        that still beat their best. Completed, it is the eager value bit for bit.
        """

        s, pr = self.s, self.s.problem
        P, k = U.shape[0], crit_th.shape[0]
        th = np.tile(crit_th, (P, 1))
        F, ss, dev = s.criteria_rows(th, U, np.repeat(np.arange(P), k), positions=X)
        F = F.reshape(P, k)
        V = s.violation(ss, dev).reshape(P, k)
        minimax = pr.robustness == "minimax"
        agg = np.max if minimax else np.mean
        kc = con_th.shape[0]
        if not kc:
            return agg(F, axis=1), agg(V, axis=1)

        Vx = np.zeros((P, kc))  # the extra samples' violations, where ``done``
        done = np.zeros((P, kc), dtype=bool)

        def run_pairs(todo: np.ndarray) -> None:
            """Simulate the (particle, extra sample) pairs set in ``todo`` [P, kc] and not
            done yet. A row's numbers do not depend on the rows beside it (the evaluator
            pads every call), so a pair gives the same violation whichever call runs it."""
            pi, di = np.nonzero(todo & ~done)
            if not pi.size:
                return
            sel, rows = np.unique(pi, return_inverse=True)
            # fixed-size calls (one compiled shape whatever the number of particles asked)
            ss2, dev2 = s.sim_rows(con_th[di], U[sel], rows, chunk=self.sim_chunk,
                                   positions=None if X is None else X[sel])  # fmt: skip
            Vx[pi, di] = s.violation(ss2, dev2)
            done[pi, di] = True

        def bound(part: np.ndarray) -> np.ndarray:
            # max over more samples >= max over these; mean >= their sum / all (1e-12
            # below, so that round-off in the mean cannot put the exact value under it)
            return part.max(axis=1) if minimax else part.sum(axis=1) / (k + kc) * (1 - 1e-12)

        def complete(mask: np.ndarray) -> np.ndarray:
            if not mask.any():
                return np.empty(0)
            run_pairs(np.broadcast_to(mask[:, None], done.shape))
            return agg(np.concatenate([V[mask], Vx[mask]], axis=1), axis=1)

        staged = lazy and kc >= _PARTIAL_MIN_SAMPLES
        first = self._closest_to_the_envelope(con_th) if staged else None

        def partial(mask: np.ndarray) -> np.ndarray:
            todo = np.zeros_like(done)
            todo[np.ix_(mask, first)] = True
            run_pairs(todo)
            return bound(np.concatenate([V[mask], Vx[mask][:, first]], axis=1))

        if not lazy:
            return agg(F, axis=1), complete(np.ones(P, dtype=bool))
        return agg(F, axis=1), LazyViolation(bound(V), complete, partial if staged else None)

    def _closest_to_the_envelope(self, con_th: np.ndarray) -> np.ndarray:
        """The quarter of the constraint samples on which the reference input comes
        closest to the envelope (the violation's exceedance before it is clipped at 0;
        a diverged simulation counts as closest): the samples the partial check simulates,
        where a moved particle's violation shows first. Simulated here, also when the
        population is evaluated on a cluster."""
        key = con_th.tobytes()
        if self._first is None or self._first[0] != key:
            s = self.s
            u = np.repeat(reference_input(s)[None], con_th.shape[0], axis=0)
            ss, dev = s.ev.sim(con_th, u, chunk=self.sim_chunk)
            closeness = np.nan_to_num(s.exceedance(ss, dev), nan=np.inf)
            order = np.argsort(-closeness, kind="stable")
            self._first = (key, np.sort(order[: con_th.shape[0] // 4]))
        return self._first[1]

    def normalise(self, F: np.ndarray) -> np.ndarray:
        if self.s.problem.criterion == "det":
            return (F - self.ref) / self.s.theta_nominal.size
        return F / self.ref

    def __call__(self, X: np.ndarray, iteration: int):
        crit_th, con_th = self.fixed if self.fixed is not None else self._samples(iteration)
        U = aprbs_input(self.s.problem, X, self.s.u0)
        F, V = self.raw(U, crit_th, con_th, lazy=True, X=X)
        return self.normalise(F), V


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class DesignResult:
    """A designed input and how good it is.

    Attributes
    ----------
    problem : DesignProblem
    x : ndarray [d]
        Best position (levels [SI] and duration weights [-], channel by channel).
    t : ndarray [N]
        Sample times [s].
    u : ndarray [N, m]
        The designed input [SI], held over each sample period.
    schedule : AprbsSchedule
        Levels and switch times (on the grid) of ``u``.
    pso : PSOResult
        The optimiser's result (normalised cost; see the module docstring); under
        ``method="hybrid"`` the refined point with its exact criterion and violation on
        the run's samples, and the swarm's history.
    criterion_expected : float
        Mean F(M_rel⁻¹) over ``rescore_samples`` independent prior draws [-].
    criterion_nominal : float
        F(M_rel⁻¹) at θN [-].
    constraint_satisfaction : float
        Fraction of ``check_samples`` fresh prior draws whose *measured* outputs (noise at
        ``snr``) keep every output constraint at every sample [-].
    seed : int
        Entropy every random number of the run was derived from.
    wall_time : float
        Wall time of the optimisation [s].
    design_block : dict
        What the profile's ``design`` entry records.
    """

    problem: DesignProblem
    x: np.ndarray
    t: np.ndarray
    u: np.ndarray
    schedule: Any
    pso: PSOResult
    criterion_expected: float
    criterion_nominal: float
    constraint_satisfaction: float
    seed: int
    wall_time: float
    design_block: dict


def rescore(setup: _Setup, u: np.ndarray, k: int, rng: np.random.Generator, chunk: int = 240):
    """Criterion of input ``u`` [N, m] on k fresh prior draws and at θN -> (mean, nominal).

    ``chunk`` trajectories per compiled call (``design`` passes the population's, so that
    re-scoring compiles nothing new).
    """
    th = setup.draw(k, "random", rng)
    vals = []
    step = max(chunk, 1) * setup.ev.workers
    for i in range(0, k, step):
        part = th[i : i + step]
        u_b = np.broadcast_to(u, (part.shape[0], *u.shape))
        G, ss, _ = setup.ev.sens(part, u_b, chunk=chunk)
        vals.append(setup.criteria(G, ss, part))
    G, ss, _ = setup.ev.sens(setup.theta_nominal[None], u[None])
    return float(np.mean(np.concatenate(vals))), float(
        setup.criteria(G, ss, setup.theta_nominal[None])[0]
    )


def score_input(problem: DesignProblem, u, draws: int = 1000, rng=0, workers: int = 1):
    """The design criterion of input ``u`` [N, m] under ``problem``: its mean over ``draws``
    fresh prior draws and its value at θN -> (expected, nominal), as ``design`` scores its
    result (the problem's noise R, criterion and nuisances).

    Examples
    --------
    The shipped sway design for a fit that estimates the offsets of both outputs:

    >>> from auv_excite.signals.designs import robust_design
    >>> from auv_excite.signals.profiles import load_profile
    >>> u = load_profile(robust_design("sway")).u
    >>> known = score_input(DesignProblem(), u, draws=8)[1]
    >>> offsets = score_input(DesignProblem(nuisance_biases=("v", "vdot")), u, draws=8)[1]
    >>> bool(offsets > known)
    True
    """
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or draws < 1:
        raise DesignError(f"draws must be an integer >= 1, got {draws!r}")
    setup = _Setup(problem, workers)
    setup.check_nuisances()
    u = np.asarray(u, dtype=float)
    if u.shape != (problem.n_samples, len(problem.channels)):
        raise DesignError(f"u must be [{problem.n_samples}, {len(problem.channels)}] (the "
                          f"problem's grid and channels), got {list(u.shape)}")  # fmt: skip
    return rescore(setup, u, draws, np.random.default_rng(rng))


def constraint_satisfaction(
    setup: _Setup, u: np.ndarray, k: int, rng: np.random.Generator, chunk: int = 250
) -> float:
    """Fraction of k prior draws whose measured outputs keep every constraint [-].

    Simulates with :func:`auv_excite.models.simulation.simulate` (independent of the design's
    kernels), adds noise with σ from :class:`auv_excite.models.noise.NoiseModel` and checks
    |z_c − y0_c| <= λ_c at every sample.
    """

    th = setup.draw(k, "random", rng)
    ok = []
    for i in range(0, k, chunk):
        part = th[i : i + chunk]
        y = simulate(setup.model, u, setup.problem.sample_period, part).y
        z = add_noise(y, setup.noise.sigma(y), rng)
        dev = np.abs(z[..., setup.cidx] - setup.y0[setup.cidx])
        ok.append(np.all(dev <= setup.lam, axis=(1, 2)))
    return float(np.mean(np.concatenate(ok)))


def reference_input(setup: _Setup) -> np.ndarray:
    """The fixed reference input [N, m]: levels ±κ/2 alternating, equal holds."""
    x = []
    for spec in setup.problem.channels:
        lv = 0.5 * spec.bound * (-1.0) ** np.arange(spec.segments)
        coords = lv if spec.encoding == "levels" else np.diff(lv, prepend=0.0)
        x += list(coords) + [1.0] * spec.segments
    return aprbs_input(setup.problem, np.array(x), setup.u0)


def _reference_cost(setup: _Setup) -> float:
    """Raw criterion at θN of the reference input (the cost's normalisation)."""
    u = reference_input(setup)
    G, ss, _ = setup.ev.sens(setup.theta_nominal[None], u[None])
    ref = float(setup.criteria(G, ss, setup.theta_nominal[None])[0])
    if not np.isfinite(ref):
        return 0.0 if setup.problem.criterion == "det" else 1.0
    return ref


def _progress_printer(bar: ProgressBar) -> Callable[[PSOResult], None]:
    """A PSO callback that moves ``bar`` to the iteration and shows the best cost, its
    criterion, the violation and the feasible share of the particles checked."""

    def show(r: PSOResult) -> None:
        # feasible share of the particles whose envelope was checked this move (all of
        # them at start; later only those that could still beat their best)
        ff = r.history.feasible_fraction[-1]
        feas = "–" if np.isnan(ff) else f"{100 * ff:.1f}%"
        bar.set_postfix(
            f"best cost {r.fun:.5g}, criterion {r.criterion:.5g}, violation {r.maxcv:.3g}, "
            f"feasible (checked) {feas}"
        )
        bar.update_to(r.nit)

    return show


def design(
    problem: DesignProblem | None = None,
    *,
    pso: PSOOptions | None = None,
    rng: int | np.random.Generator | None = 0,
    progress: bool | Callable[[PSOResult], Any] = False,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    workers: int | None = None,
    x_init: Any = None,
    method: str | None = None,
    refine: RefineOptions | None = None,
    executor: Executor | None = None,
    tasks: int | None = None,
) -> DesignResult:
    """Design a (robust) APRBS input by constraint-robust PSO (Table 1), optionally
    refined by exact gradients (``method="hybrid"``).

    Parameters
    ----------
    problem : DesignProblem, optional
        Default: the paper's sway case, Bayesian over ±25 %, trace.
    pso : PSOOptions, optional
        Default 40 particles, 200 iterations, penalty h(t) = 10 (0.5 (t + 1))² on the
        relative violation (cost normalised to ~1 by a reference input).
    rng : int, numpy.random.Generator or None
        Seed; a seed reproduces the run bit for bit (all draws derive from one entropy).
    progress : bool or callable
        True prints a progress bar (iteration, best cost, violation) to stderr; a callable
        receives the intermediate PSOResult every iteration.
    checkpoint, resume
        PSO checkpoint file and whether to continue from it (see :func:`minimize_pso`).
    workers : int, optional
        CPU threads for the batched evaluation; default min(4, os.cpu_count()).
    x_init : array_like [n0, d], optional
        Positions to seed the swarm with.
    method : {"pso-native", "pso", "hybrid"}, optional
        "pso": the swarm alone, its population evaluated by the JAX kernels (any model).
        "pso-native": the same swarm (same options, samples, feasibility rule, progress
        and checkpoints), its population evaluated by the compiled sway kernel of
        :mod:`auv_excite.models.native` (sway model, no nuisances; the same numbers to
        1e-12 relative, several times faster). Default :func:`default_method`:
        "pso-native" where that kernel serves the problem, else "pso". "hybrid": the swarm
        (give it a short budget) fixes the switch times, then L-BFGS-B moves the levels
        down the exact gradient of the smooth objective of :mod:`auv_excite.design.refine`
        over the same prior samples, and the result is the best point by the exact
        feasibility rule among the swarm's best and the end of every refinement round
        (robustness "bayesian" or "none", fixed samples).
    refine : RefineOptions, optional
        Settings of the refinement (``method="hybrid"``).
    executor : concurrent.futures.Executor, optional
        Spread the population's evaluations over its workers (a Dask client's
        ``get_executor()``); the result is the same for a seed.
    tasks : int, optional
        Pieces each population is cut into on the executor (default: 1 per worker of
        ``os.cpu_count()``; give the cluster's worker threads).

    Examples
    --------
    A tiny run (the paper's is 40 particles × 200 iterations):

    >>> from auv_excite.design.pso import PSOOptions
    >>> res = design(DesignProblem(model="sway", robustness="none", horizon=20.0),
    ...              pso=PSOOptions(particles=6, iterations=3), rng=0)
    >>> res.u.shape  # 20 s at 0.05 s, one rudder channel [rad]
    (400, 1)
    >>> res.criterion_nominal > 0
    True
    """
    problem = DesignProblem() if problem is None else problem
    if not isinstance(problem, DesignProblem):
        raise DesignError(f"problem must be a DesignProblem, got {type(problem).__name__}")
    pso = PSOOptions(penalty=PenaltySchedule(scale=10.0)) if pso is None else pso
    if isinstance(rng, np.random.Generator):
        seed = int(rng.integers(0, 2**63 - 1))
    elif rng is None:
        seed = int(np.random.SeedSequence().entropy % (2**63 - 1))
    elif isinstance(rng, int | np.integer) and rng >= 0:
        seed = int(rng)
    else:
        raise DesignError(f"rng must be a non-negative int, a numpy Generator or None, got {rng!r}")
    if method is None:
        method = default_method(problem)
    elif method not in METHODS:
        raise DesignError(f"method must be one of {METHODS}, got {method!r}")
    if method == "hybrid" and (problem.robustness == "minimax" or problem.resample):
        raise DesignError(
            "method 'hybrid' refines the mean criterion over one fixed sample set: use "
            "robustness 'bayesian' or 'none' without resample, or method 'pso'"
        )
    if method == "hybrid" and (problem.nuisance_biases or problem.nuisance_states):
        raise DesignError(
            "method 'hybrid' has no nuisances in its smooth criterion: design with "
            "nuisance_biases or nuisance_states by method 'pso'"
        )
    refine = RefineOptions() if refine is None else refine
    workers = min(4, os.cpu_count() or 1) if workers is None else workers
    tasks = (os.cpu_count() or 1) if tasks is None else tasks
    kernel = "native" if method == "pso-native" else "jax"
    setup = _Setup(problem, workers, executor=executor, tasks=tasks, kernel=kernel)
    setup.check_nuisances()
    ref = _reference_cost(setup)
    objective = _Objective(setup, seed, ref)
    bar = progress_bar(pso.iterations, desc="design", unit="it", enabled=progress is True)
    callback = (
        _progress_printer(bar) if progress is True else progress if callable(progress) else None
    )
    t0 = time.perf_counter()
    with bar:
        res = minimize_pso(
            objective,
            (setup.lb, setup.ub),
            options=pso,
            rng=np.random.default_rng([seed, 0]),
            x_init=x_init,
            pass_iteration=True,
            callback=callback,
            checkpoint=checkpoint,
            resume=resume,
            checkpoint_tag=_fingerprint(problem, seed, method),
        )
    refined = None
    if method == "hybrid":
        res, refined = _refine(setup, objective, res, refine, pso, workers, progress is True)
    wall = time.perf_counter() - t0
    u = aprbs_input(problem, res.x, setup.u0)
    schedule = _schedule(problem, res.x, setup.u0)

    rows = pso.particles * (1 if problem.robustness == "none" else problem.samples)
    expected, nominal = rescore(
        setup,
        u,
        problem.rescore_samples,
        np.random.default_rng([seed, 2]),
        chunk=split_chunk(rows, setup.ev.workers),
    )
    sat = constraint_satisfaction(setup, u, problem.check_samples, np.random.default_rng([seed, 3]))
    block = {
        "method": _METHOD_TEXT[method],
        "design_method": method,
        "problem": problem.to_dict(),
        "pso": pso.to_dict(),
        "seed": seed,
        "prior": {
            "kind": "uniform box",
            "parameters": list(setup.model.parameter_names),
            "lower": setup.prior_lo.tolist(),
            "upper": setup.prior_hi.tolist(),
            "nominal": setup.theta_nominal.tolist(),
        },
        "criterion": {
            "kind": problem.criterion,
            "scaling": "relative to each sample's theta (M_rel = D M D)",
            "noise": (
                "known R: sigma = RMS of the reference input's outputs at nominal / snr"
                if problem.noise == "reference"
                else "sigma = RMS of each candidate's own outputs / snr"
            ),
            "sigma": None if setup.sigma_known is None else setup.sigma_known.tolist(),
            "marginalised": [f"x0_{n}" for n in problem.nuisance_states]
            + [f"bias_{n}" for n in problem.nuisance_biases],
            "expected": expected,
            "expected_samples": problem.rescore_samples,
            "nominal": nominal,
            "reference_input_value": ref,
        },
        "constraint_satisfaction": {
            "fraction": sat,
            "samples": problem.check_samples,
            "measured": f"noise at snr {problem.snr} (amplitude ratio)",
        },
        "pso_result": {
            "x": [float(v) for v in res.x],
            "fun": res.fun,
            "criterion_normalised": res.criterion,
            "maxcv": res.maxcv,
            "nit": res.nit,
            "nfev": res.nfev,
            "success": res.success,
            "message": res.message,
        },
        "aprbs": schedule.to_dict(),
        **({} if refined is None else {"refinement": refined}),
        "wall_time_s": wall,
        "software": {"name": "auv-excite", "version": __version__},
    }
    return DesignResult(
        problem=problem,
        x=res.x,
        t=problem.sample_period * np.arange(problem.n_samples),
        u=u,
        schedule=schedule,
        pso=res,
        criterion_expected=expected,
        criterion_nominal=nominal,
        constraint_satisfaction=sat,
        seed=seed,
        wall_time=wall,
        design_block=block,
    )


_METHOD_TEXT = {
    "pso": "constraint-robust PSO (Nouri & Valadi 2017, Table 1)",
    "pso-native": "constraint-robust PSO (Nouri & Valadi 2017, Table 1), the population "
    "evaluated by the compiled sway kernel (auv_excite.models.native)",
    "hybrid": "hybrid: constraint-robust PSO for the switch times, then exact-gradient "
    "L-BFGS-B on the levels (auv_excite.design.refine)",
}


def _refine(setup, objective, res: PSOResult, options: RefineOptions, pso: PSOOptions,
            workers: int, show: bool) -> tuple[PSOResult, dict]:  # fmt: skip
    """The gradient stage of ``method="hybrid"``: the PSO result with its levels refined,
    scored by the exact objective (the same samples, the same feasibility rule)."""
    pr, x = setup.problem, np.asarray(res.x, dtype=float)
    crit_th, con_th = objective.fixed
    coords, off = [], 0
    for spec in pr.channels:
        coords.append(x[off : off + 2 * spec.segments].copy())
        off += 2 * spec.segments
    level_map = LevelMap(
        pr.n_samples,
        [_hold_samples(c, pr.sample_period) for c in pr.channels],
        [c.bound for c in pr.channels],
        [c.encoding == "increments" for c in pr.channels],
        setup.u0,
    )

    def position(cs):
        return np.concatenate(cs)

    def score(cs):
        x = position(cs)[None]
        F, V = objective.raw(aprbs_input(pr, x, setup.u0), crit_th, con_th, X=x)
        return float(objective.normalise(F)[0]), float(V[0])

    smooth = _smooth_objective(setup, objective.ref, options)
    bar = progress_bar(options.rounds * options.iterations, desc="refine", unit="it",
                       enabled=show)  # fmt: skip
    with bar, ThreadPoolExecutor(max(1, workers)) as pool:
        best, f, v, rounds = refine_levels(
            smooth, level_map, coords, crit_th, con_th, options, score,
            workers=workers, pool=pool, on_iteration=lambda i, _v: bar.update_to(i),
            feasibility_tol=pso.feasibility_tol,
        )  # fmt: skip
        bar.set_postfix(f"criterion {f:.5g}, violation {v:.3g}")
    z = position(best)
    feasible = v <= pso.feasibility_tol
    start = score(coords)
    moved = not np.array_equal(z, x)
    message = (
        f"{res.message}; levels refined by L-BFGS-B ({len(rounds)} rounds)"
        if moved
        else f"{res.message}; no refined point beat the swarm's best by the feasibility rule"
    )
    if not feasible:
        message += f"; best point violates the constraints (maxcv={v:.6g})"
    out = dataclasses.replace(res, x=z, fun=f, criterion=f, maxcv=v,
                              success=bool(feasible), message=message)  # fmt: skip
    record = {
        "options": options.to_dict(),
        "start": {"criterion_normalised": start[0], "maxcv": start[1]},
        "rounds": rounds,
        "refined": bool(moved),
    }
    return out, record


_SMOOTH: dict[tuple, SmoothObjective] = {}


def _smooth_objective(setup, ref: float, options: RefineOptions) -> SmoothObjective:
    """The refinement's smooth objective, compiled once per model, grid and settings."""
    pr = setup.problem
    sig = None if setup.sigma_known is None else tuple(setup.sigma_known.tolist())
    key = (pr.model, str(pr.vehicle), tuple(c.name for c in pr.channels), pr.sample_period,
           pr.n_samples, tuple(setup.cidx), tuple(setup.lam), pr.margin_sigmas, pr.snr, sig,
           pr.criterion, ref, options.softness, options.slack)  # fmt: skip
    if key not in _SMOOTH:
        _SMOOTH[key] = SmoothObjective(
            setup.model, pr.sample_period, setup.cidx, setup.y0, setup.lam, pr.margin_sigmas,
            pr.n_samples, setup.noise.amplitude_ratio, setup.noise.sigma_floor,
            setup.sigma_known, pr.criterion, ref, options.softness, options.slack,
        )  # fmt: skip
    return _SMOOTH[key]


def _fingerprint(problem: DesignProblem, seed: int, method: str = "pso") -> str:
    """The objective a checkpoint belongs to: the problem's settings, the seed its prior
    samples derive from and the kernel that evaluates it ("pso-native"'s differs from the
    others' in the last digits; a resume under any other is refused)."""

    what = {"problem": problem.to_dict(), "seed": int(seed)}
    if method == "pso-native":
        what["kernel"] = "native"
    text = json.dumps(what, sort_keys=True)
    prefix = "design[pso-native]:" if method == "pso-native" else "design:"
    return prefix + hashlib.sha256(text.encode()).hexdigest()[:16]


def save_design_profile(result: DesignResult, path: str | os.PathLike[str]) -> Path:
    """Write the designed input as a profile (format /1) with its ``aprbs`` and ``design``."""

    pr = result.problem
    model = build_model(pr.model, pr.vehicle, channels=[c.name for c in pr.channels])
    prof = profile_from_input(
        model,
        result.u,
        pr.sample_period,
        name=f"{pr.model}-{pr.robustness}-design",
        aprbs=result.schedule.to_dict(),
        design=result.design_block,
    )
    return save_profile(prof, path)


# ----------------------------------------------------------------------------- warm starts


def warm_start_positions(profiles, problem: DesignProblem) -> np.ndarray:
    """PSO positions [n, d] at which earlier designs ended, to seed a new swarm with.

    Parameters
    ----------
    profiles : sequence of Profile or path
        Designed profiles; each must record ``design.pso_result.x`` (profiles designed by
        this version do) and have been designed with the same channels (names, bounds,
        segments, holds, encoding) as ``problem``. The robustness, criterion and sample
        counts may differ: seeding the nominal ("optimal") problem with the robust design
        makes the optimal design at least as good at nominal, as it is by definition.
    """

    want = [dataclasses.asdict(c) for c in problem.channels]
    d = _bounds(problem)[0].size
    rows = []
    for item in profiles:
        prof = item if isinstance(item, Profile) else load_profile(item)
        where = excerpt(getattr(prof, "name", None) or str(item))
        x = lookup(prof.design, "pso_result", "x")
        if not (isinstance(x, list) and all(is_number(v) and math.isfinite(v) for v in x)):
            raise DesignError(
                f"warm start {where}: the profile records no design.pso_result.x, a list of "
                f"numbers (only profiles designed by auv-excite >= this version do), got "
                f"{excerpt(x)}"
            )
        got = lookup(prof.design, "problem", "channels")
        if prof.model != problem.model or got != want or len(x) != d:
            raise DesignError(
                f"warm start {where}: designed for model {prof.model!r} with channels "
                f"{excerpt(got, 200)}, not for this problem ({problem.model!r}, channels {want})"
            )
        rows.append(np.asarray(x, dtype=float))
    return np.stack(rows) if rows else np.empty((0, d))
