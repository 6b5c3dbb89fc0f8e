"""Constraint-robust particle swarm optimisation (Nouri & Valadi 2017, Table 1, Eq. 14–19).

A generic, batched PSO for problems of the form

    minimise F(x)  subject to  V(x) = 0,   lb <= x <= ub,

where ``V >= 0`` is a (possibly expected, Eq. 19) constraint violation. The objective is
evaluated for the whole swarm at once: ``fun(X) -> (cost, violation)`` with ``X`` of shape
``[P, d]`` and both outputs of shape ``[P]``; an objective that returns only ``cost`` is
taken as unconstrained.

Velocity and position update (Eq. 14–15, with the erratum of MODEL.md §5: the second
random factor is U(0, φ2))::

    v_i <- χ (v_i + U(0, φ1) ⊗ (p_i − x_i) + U(0, φ2) ⊗ (g_i − x_i)),   x_i <- x_i + v_i

with Clerc's constriction coefficient χ = 2 / |2 − φ − sqrt(φ² − 4φ)|, φ = φ1 + φ2 > 4
(Clerc & Kennedy 2002; Poli, Kennedy & Blackwell 2007, the paper's ref. [46]); φ1 = φ2 =
2.05 gives χ ≈ 0.72984. The update is synchronous: every particle moves using the bests of
the previous iteration, then the whole swarm is evaluated in one call. The initial velocity
follows Table 1, line 2: v = χ U(0, φ2) ⊗ (g − x) (the personal term is zero at start).

Constraint handling (option ``constraint_handling``):

``"penalty"`` (the paper's, Eq. 16–17)
    P(x, t) = F(x) + h(t) V(x), with the non-stationary weight of Joines & Houck (1994),
    ``h(t) = scale · (c · (t + 1))**alpha`` (defaults c = 0.5, alpha = 2, scale = 1),
    t = 0 for the initial swarm. The paper names a non-stationary penalty without giving a
    schedule; this is the one chosen here. Personal and global bests are re-ranked every
    iteration with the *current* h(t) from their stored F and V (no re-evaluation), so an
    infeasible best found early loses its place as the weight grows.
``"feasibility"`` (Deb 2000, "An efficient constraint handling method for genetic
algorithms", the feasibility rules)
    a feasible point beats an infeasible one; of two feasible points the lower F wins; of
    two infeasible points the lower V wins. No weight to tune.

Lazy violations: an objective whose violation is expensive where it rarely matters (the
designer checks the envelope on many extra prior samples by simulation) may return
``(cost, LazyViolation(lower, complete))``: ``lower`` [P] bounds each particle's
violation from below, and ``complete(mask)`` returns the exact violation of the masked
particles. Both rules are monotone in V (a larger violation never makes a point better), so
a particle whose (cost, lower bound) already fails to beat its personal best cannot beat it
with the exact value: only the others are completed. An optional ``partial(mask)`` tightens
the bound of those others first from part of the work (the designer: a quarter of the extra
samples), and only the particles that still beat their best are completed. Bests, moves and
results are those of the eager evaluation, bit for bit; the swarm statistics of the history
(feasible fraction, mean violation) are then over the completed particles.

A point is feasible when ``V <= feasibility_tol``. A non-finite cost or violation (for
example a diverged simulation) is treated as +inf.

Positions are kept in [lb, ub] (option ``boundary``): ``"absorb"`` clips the position to
the bound and zeroes that velocity component; ``"reflect"`` mirrors the position back and
reverses the velocity component; ``"damping"`` reflects with a random factor U(0, 1) on the
reversed velocity (Huang & Mohan 2005, the hybrid boundary condition the paper cites).

Random numbers come from one ``numpy.random.Generator`` (``rng`` an int, a Generator or
None, normalised once) in a fixed order, so a seed reproduces a run bit for bit, and a run
resumed from a checkpoint continues exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from auv_excite.core.documents import excerpt, loads_json
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import write_atomic
from auv_excite.core.rng import as_generator

__all__ = [
    "CheckpointError",
    "LazyViolation",
    "PSOHistory",
    "PSOOptions",
    "PSOResult",
    "ParticleSwarm",
    "PenaltySchedule",
    "constriction_coefficient",
    "minimize_pso",
]

# /2: the random state's integers (128-bit in PCG64) are written as decimal strings, so
# that the metadata stays within the ±2^63 integers of every document (auv_excite.core.documents);
# /1 checkpoints, which hold them as JSON integers, are still read (their metadata with
# 129-bit integers allowed), so a design started before /2 can be resumed.
_CHECKPOINT_FORMAT = "auv-excite-pso-checkpoint/2"
_CHECKPOINT_FORMATS_READ = ("auv-excite-pso-checkpoint/1", _CHECKPOINT_FORMAT)
_HANDLING = ("penalty", "feasibility")
_BOUNDARY = ("absorb", "reflect", "damping")
_TOPOLOGY = ("global", "ring")


class CheckpointError(AuvExciteError):
    """A checkpoint file cannot be read or does not belong to the problem being resumed."""


@dataclass(frozen=True)
class LazyViolation:
    """A swarm's constraint violation known from below, completed on request.

    Attributes
    ----------
    lower : array_like [P]
        Lower bound of each particle's violation [violation units], ``>= 0``.
    complete : callable
        ``complete(mask [P] bool) -> violation [mask.sum()]``: the exact violation of the
        masked particles (each ``>= lower``).
    partial : callable, optional
        ``partial(mask [P] bool) -> bound [mask.sum()]``: a tighter lower bound of the
        masked particles' violation (each between ``lower`` and the exact value), from part
        of the work ``complete`` would do. Asked once per move, before ``complete``, for
        the particles whose ``lower`` still beats their best; only those that still beat it
        with the tighter bound are completed.
    """

    lower: Any
    complete: Callable[[np.ndarray], Any]
    partial: Callable[[np.ndarray], Any] | None = None


def constriction_coefficient(phi1: float = 2.05, phi2: float = 2.05) -> float:
    """Clerc's constriction coefficient χ (Clerc & Kennedy 2002, Eq. 4.15).

    Parameters
    ----------
    phi1 : float
        Cognitive acceleration bound φ1 [-], > 0.
    phi2 : float
        Social acceleration bound φ2 [-], > 0; φ1 + φ2 must exceed 4.

    Returns
    -------
    float
        χ = 2 / |2 − φ − sqrt(φ² − 4φ)| [-]; 0.7298437881 for φ1 = φ2 = 2.05.
    """
    if not (phi1 > 0 and phi2 > 0):
        raise ValueError(f"phi1 and phi2 must be > 0, got phi1={phi1!r}, phi2={phi2!r}")
    phi = phi1 + phi2
    if not phi > 4.0:
        raise ValueError(f"phi1 + phi2 must be > 4 for constriction, got {phi!r}")
    return 2.0 / abs(2.0 - phi - math.sqrt(phi * phi - 4.0 * phi))


@dataclass(frozen=True)
class PenaltySchedule:
    """Non-stationary penalty weight h(t) = scale · (c · (t + 1))**alpha (Joines & Houck 1994).

    Parameters
    ----------
    c : float
        Growth constant [1/iteration], > 0. Joines & Houck use 0.5.
    alpha : float
        Growth exponent [-], >= 0 (0 gives a static penalty ``scale · 1``). Default 2.
    scale : float
        Overall weight [cost units / violation units], > 0. Choose it so that one unit of
        violation is worth a meaningful change of cost at the first iterations.
    """

    c: float = 0.5
    alpha: float = 2.0
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.c) and self.c > 0):
            raise ValueError(f"PenaltySchedule.c must be finite and > 0, got {self.c!r}")
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"PenaltySchedule.alpha must be finite and >= 0, got {self.alpha!r}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"PenaltySchedule.scale must be finite and > 0, got {self.scale!r}")

    def weight(self, iteration: int) -> float:
        """Penalty weight h(t) [cost units / violation units] at iteration t (0 = initial swarm)."""
        if iteration < 0:
            raise ValueError(f"iteration must be >= 0, got {iteration!r}")
        return float(self.scale * (self.c * (iteration + 1)) ** self.alpha)


@dataclass(frozen=True)
class PSOOptions:
    """Settings of the constraint-robust PSO. Every field has a default.

    Parameters
    ----------
    particles : int
        Swarm size P [-], >= 2.
    iterations : int
        Number of swarm moves after the initial evaluation [-], >= 0. The objective is
        called ``iterations + 1`` times (nfev = P · (iterations + 1)) unless a stop rule ends
        the run earlier.
    phi1, phi2 : float
        Acceleration bounds φ1, φ2 [-] of Eq. 14; φ1 + φ2 > 4. Default 2.05 each.
    constraint_handling : {"penalty", "feasibility"}
        The paper's non-stationary penalty (Eq. 16–17) or Deb's feasibility rules.
    penalty : PenaltySchedule
        Weight schedule h(t) used when ``constraint_handling == "penalty"``.
    feasibility_tol : float
        A point is feasible when its violation is <= this [violation units], >= 0.
    boundary : {"absorb", "reflect", "damping"}
        How positions are kept in [lb, ub] (see the module docstring).
    velocity_clamp : float or None
        Maximum |v| per coordinate as a fraction of (ub − lb) [-], in (0, 1]; None for no
        clamp (constriction alone bounds the swarm; Eberhart & Shi 2000 recommend a clamp of
        the range).
    topology : {"global", "ring"}
        Social best g_i: the swarm's best ("global", the paper's), or the best of particle i
        and its two ring neighbours ("ring", lbest; slower, less prone to early convergence).
    target : float or None
        Stop as soon as the best point is feasible with cost F <= target [cost units].
    stall_iterations : int or None
        Stop after this many iterations [-] without a change of the best point (>= 1).
    """

    particles: int = 40
    iterations: int = 200
    phi1: float = 2.05
    phi2: float = 2.05
    constraint_handling: str = "penalty"
    penalty: PenaltySchedule = field(default_factory=PenaltySchedule)
    feasibility_tol: float = 0.0
    boundary: str = "absorb"
    velocity_clamp: float | None = 0.5
    topology: str = "global"
    target: float | None = None
    stall_iterations: int | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.particles, int | np.integer) and self.particles >= 2):
            raise ValueError(f"particles must be an int >= 2, got {self.particles!r}")
        if not (isinstance(self.iterations, int | np.integer) and self.iterations >= 0):
            raise ValueError(f"iterations must be an int >= 0, got {self.iterations!r}")
        constriction_coefficient(self.phi1, self.phi2)  # validates phi1, phi2
        if self.constraint_handling not in _HANDLING:
            raise ValueError(
                f"constraint_handling must be one of {_HANDLING}, got {self.constraint_handling!r}"
            )
        if not isinstance(self.penalty, PenaltySchedule):
            raise TypeError(f"penalty must be a PenaltySchedule, got {type(self.penalty).__name__}")
        if not (np.isfinite(self.feasibility_tol) and self.feasibility_tol >= 0):
            raise ValueError(
                f"feasibility_tol must be finite and >= 0, got {self.feasibility_tol!r}"
            )
        if self.boundary not in _BOUNDARY:
            raise ValueError(f"boundary must be one of {_BOUNDARY}, got {self.boundary!r}")
        if self.velocity_clamp is not None and not (0 < self.velocity_clamp <= 1):
            raise ValueError(
                f"velocity_clamp must be None or in (0, 1], got {self.velocity_clamp!r}"
            )
        if self.topology not in _TOPOLOGY:
            raise ValueError(f"topology must be one of {_TOPOLOGY}, got {self.topology!r}")
        if self.target is not None and not np.isfinite(self.target):
            raise ValueError(f"target must be None or finite, got {self.target!r}")
        if self.stall_iterations is not None and not (
            isinstance(self.stall_iterations, int | np.integer) and self.stall_iterations >= 1
        ):
            raise ValueError(
                f"stall_iterations must be None or an int >= 1, got {self.stall_iterations!r}"
            )

    @property
    def chi(self) -> float:
        """Constriction coefficient χ [-] for (phi1, phi2)."""
        return constriction_coefficient(self.phi1, self.phi2)

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-serialisable), used in checkpoints and design profiles."""
        d = dataclasses.asdict(self)
        d["particles"] = int(d["particles"])
        d["iterations"] = int(d["iterations"])
        return d


@dataclass(frozen=True)
class PSOHistory:
    """Per-iteration record; entry 0 is the initial swarm, entry t the swarm after move t.

    Attributes
    ----------
    best_fun : ndarray [nit + 1]
        Ranking value of the best point (penalised cost for "penalty", F for "feasibility").
    best_criterion : ndarray [nit + 1]
        Raw cost F of the best point [cost units].
    best_violation : ndarray [nit + 1]
        Violation V of the best point [violation units].
    feasible_fraction : ndarray [nit + 1]
        Fraction of the current swarm that is feasible [-] (of its completed particles
        when the objective returns a :class:`LazyViolation`; nan when none was).
    mean_violation : ndarray [nit + 1]
        Mean violation of the current swarm (non-finite values excluded; completed
        particles only under a :class:`LazyViolation`) [violation units].
    penalty_weight : ndarray [nit + 1]
        h(t) [cost units / violation units] (nan under "feasibility").
    nfev : ndarray [nit + 1]
        Cumulative number of point evaluations [-].
    """

    best_fun: np.ndarray
    best_criterion: np.ndarray
    best_violation: np.ndarray
    feasible_fraction: np.ndarray
    mean_violation: np.ndarray
    penalty_weight: np.ndarray
    nfev: np.ndarray

    def __len__(self) -> int:
        return int(self.best_fun.shape[0])


@dataclass(frozen=True)
class PSOResult:
    """Outcome of a PSO run, shaped like ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    x : ndarray [d]
        Best position found.
    fun : float
        Its ranking value: penalised cost F + h(nit)·V under "penalty", F under
        "feasibility" [cost units].
    criterion : float
        Its raw cost F [cost units].
    maxcv : float
        Its (expected) constraint violation V [violation units]; <= feasibility_tol means
        feasible.
    nit : int
        Swarm moves performed [-].
    nfev : int
        Point evaluations (rows of X passed to the objective) [-].
    success : bool
        True when the run ended normally and the best point is feasible.
    message : str
        Why the run ended.
    history : PSOHistory
        Per-iteration record.
    population : ndarray [P, d]
        Personal-best positions at the end (useful to seed a follow-up run).
    """

    x: np.ndarray
    fun: float
    criterion: float
    maxcv: float
    nit: int
    nfev: int
    success: bool
    message: str
    history: PSOHistory
    population: np.ndarray


def _normalise_bounds(bounds: Any) -> tuple[np.ndarray, np.ndarray]:
    """Accept ``[(lo, hi), ...]`` (scipy style) or ``(lb_array, ub_array)`` with len(lb) != 2."""
    if isinstance(bounds, tuple) and len(bounds) == 2 and np.ndim(bounds[0]) == 1:
        lb = np.asarray(bounds[0], dtype=float)
        ub = np.asarray(bounds[1], dtype=float)
    else:
        b = np.asarray(bounds, dtype=float)
        if b.ndim != 2 or b.shape[1] != 2:
            raise ValueError(
                "bounds must be a sequence of (lower, upper) pairs or a (lb, ub) pair of "
                f"1-D arrays, got shape {b.shape}"
            )
        lb, ub = b[:, 0].copy(), b[:, 1].copy()
    if lb.shape != ub.shape or lb.ndim != 1 or lb.size == 0:
        raise ValueError(
            f"bounds: lb and ub must be 1-D of equal length >= 1, got {lb.shape}, {ub.shape}"
        )
    if not (np.all(np.isfinite(lb)) and np.all(np.isfinite(ub))):
        raise ValueError("bounds must be finite")
    if np.any(ub <= lb):
        i = int(np.flatnonzero(ub <= lb)[0])
        raise ValueError(f"bounds: upper must exceed lower, coordinate {i} has [{lb[i]}, {ub[i]}]")
    return lb, ub


class ParticleSwarm:
    """The solver behind :func:`minimize_pso`; exposes ``step()`` and checkpointing.

    Parameters
    ----------
    fun : callable
        ``fun(X) -> cost`` or ``fun(X) -> (cost, violation)``; with ``pass_iteration``,
        ``fun(X, iteration)``. ``X`` [P, d] in the problem's units; ``cost`` [P] [cost
        units]; ``violation`` [P] [violation units], >= 0 (negative values are clipped to 0,
        Eq. 17: Φ = max(0, C)).
    bounds : sequence of (lower, upper) or (lb, ub)
        Box of the search space, d coordinates [problem units].
    options : PSOOptions, optional
    rng : int, numpy.random.Generator or None
        Source of all random numbers (normalised once).
    x_init : array_like [n0, d], optional
        Positions to place in the initial swarm (n0 <= P; clipped to bounds); the rest are
        drawn uniformly in the box.
    pass_iteration : bool
        Call ``fun(X, iteration)`` with the 0-based iteration index (0 = initial swarm), so a
        stochastic objective can derive its random numbers from (seed, iteration) and stay
        reproducible across a checkpoint resume.
    """

    def __init__(
        self,
        fun: Callable[..., Any],
        bounds: Any,
        *,
        options: PSOOptions | None = None,
        rng: int | np.random.Generator | None = None,
        x_init: Any = None,
        pass_iteration: bool = False,
    ) -> None:
        if not callable(fun):
            raise TypeError("fun must be callable")
        self.fun = fun
        self.lb, self.ub = _normalise_bounds(bounds)
        self.options = PSOOptions() if options is None else options
        if not isinstance(self.options, PSOOptions):
            raise TypeError(f"options must be a PSOOptions, got {type(self.options).__name__}")
        self.rng = as_generator(rng)
        self.pass_iteration = bool(pass_iteration)
        self.tag: str | None = None  # what the objective is; checked on resume
        self.chi = self.options.chi
        self.dim = self.lb.size
        span = self.ub - self.lb
        self._vmax = (
            None if self.options.velocity_clamp is None else self.options.velocity_clamp * span
        )
        self.iteration = 0
        self.nfev = 0
        self._stall = 0
        self._stop_message: str | None = None
        self._hist: dict[str, list[float]] = {k: [] for k in _HIST_KEYS}
        # where the last evaluation completed the violation (see _evaluate)
        self.checked = np.ones(self.options.particles, dtype=bool)
        self._initialise(x_init)

    # ---------------------------------------------------------------- evaluation

    def _evaluate(self, x: np.ndarray, rival=None) -> tuple[np.ndarray, np.ndarray]:
        """(cost [P], violation [P]) of the positions ``x``.

        ``rival = (f0, v0)``: the points to beat (personal bests). A :class:`LazyViolation`
        is completed only where its lower bound still beats them (everywhere without a
        rival); ``self.checked`` records where.
        """
        out = self.fun(x, self.iteration) if self.pass_iteration else self.fun(x)
        if isinstance(out, tuple):
            if len(out) != 2:
                raise ValueError(f"fun must return cost or (cost, violation), got {len(out)} items")
            cost, viol = out
        else:
            cost, viol = out, None
        p = x.shape[0]
        cost = np.asarray(cost, dtype=float).reshape(-1)
        if cost.shape != (p,):
            raise ValueError(f"fun returned cost of shape {cost.shape}, expected ({p},)")
        cost = np.where(np.isfinite(cost), cost, np.inf)
        lazy = viol if isinstance(viol, LazyViolation) else None
        if viol is None:
            viol = np.zeros(p)
        else:
            viol = self._violation(viol if lazy is None else lazy.lower, (p,), "violation")
        self.checked = np.ones(p, dtype=bool)
        if lazy is not None:
            mask = np.ones(p, dtype=bool) if rival is None else self._better(cost, viol, *rival)
            if rival is not None and lazy.partial is not None and mask.any():
                viol[mask] = self._tighter(lazy.partial, mask, viol[mask], "partial")
                mask &= self._better(cost, viol, *rival)
            viol[mask] = self._tighter(lazy.complete, mask, viol[mask], "complete")
            self.checked = mask
        self.nfev += p
        return cost, viol

    def _tighter(self, fn, mask: np.ndarray, floor: np.ndarray, what: str) -> np.ndarray:
        """``fn(mask)`` of a :class:`LazyViolation` (``what`` names it), checked to be no
        less than the bound ``floor`` it tightens."""
        v = self._violation(fn(mask.copy()), (int(mask.sum()),), what)
        if np.any(v < floor * (1.0 - 1e-9)):
            raise ValueError(f"LazyViolation.{what} returned less than its lower bound")
        return v

    @staticmethod
    def _violation(v, shape, what) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(-1)
        if v.shape != shape:
            raise ValueError(f"fun returned {what} of shape {v.shape}, expected {shape}")
        return np.where(np.isnan(v), np.inf, np.maximum(v, 0.0))

    # ---------------------------------------------------------------- ranking

    def _weight(self) -> float:
        if self.options.constraint_handling == "penalty":
            return self.options.penalty.weight(self.iteration)
        return float("nan")

    def _penalised(self, f: np.ndarray, v: np.ndarray) -> np.ndarray:
        h = self._weight()
        with np.errstate(invalid="ignore"):
            p = f + h * v
        # inf * 0 cannot occur (h > 0); inf - inf cannot occur (f, v >= -inf, v >= 0).
        return np.where(np.isnan(p), np.inf, p)

    def _better(self, f1: np.ndarray, v1: np.ndarray, f0: np.ndarray, v0: np.ndarray) -> np.ndarray:
        """Mask where (f1, v1) strictly beats (f0, v0) under the chosen rule."""
        if self.options.constraint_handling == "penalty":
            return self._penalised(f1, v1) < self._penalised(f0, v0)
        tol = self.options.feasibility_tol
        feas1, feas0 = v1 <= tol, v0 <= tol
        return (feas1 & ~feas0) | (feas1 & feas0 & (f1 < f0)) | (~feas1 & ~feas0 & (v1 < v0))

    def _order_key(self, f: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Indices sorting points best first (stable: ties keep the lower index)."""
        if self.options.constraint_handling == "penalty":
            return np.argsort(self._penalised(f, v), kind="stable")
        infeas = v > self.options.feasibility_tol
        secondary = np.where(infeas, v, f)
        return np.lexsort((secondary, infeas))

    def _social_best(self) -> np.ndarray:
        """g_i for every particle [P, d]."""
        order = self._order_key(self.pbest_f, self.pbest_v)
        if self.options.topology == "global":
            return np.broadcast_to(self.pbest_x[order[0]], self.pbest_x.shape)
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        p = order.size
        idx = np.arange(p)
        cand = np.stack([(idx - 1) % p, idx, (idx + 1) % p], axis=1)
        best = cand[idx, np.argmin(rank[cand], axis=1)]
        return self.pbest_x[best]

    def best_index(self) -> int:
        """Index of the best personal-best point under the current ranking."""
        return int(self._order_key(self.pbest_f, self.pbest_v)[0])

    # ---------------------------------------------------------------- moves

    def _initialise(self, x_init: Any) -> None:
        p, d = self.options.particles, self.dim
        x = self.lb + self.rng.random((p, d)) * (self.ub - self.lb)
        if x_init is not None:
            xi = np.atleast_2d(np.asarray(x_init, dtype=float))
            if xi.ndim != 2 or xi.shape[1] != d or xi.shape[0] > p:
                raise ValueError(
                    f"x_init must have shape (n0, {d}) with n0 <= particles={p}, got {xi.shape}"
                )
            if not np.all(np.isfinite(xi)):
                raise ValueError("x_init must be finite")
            x[: xi.shape[0]] = np.clip(xi, self.lb, self.ub)
        self.x = x
        f, v = self._evaluate(x)
        self.f, self.cv = f, v
        self.pbest_x, self.pbest_f, self.pbest_v = x.copy(), f.copy(), v.copy()
        g = self._social_best()
        # Table 1, line 2: the personal term is zero at start (p = x).
        self.v = self.chi * self.rng.uniform(0.0, self.options.phi2, (p, d)) * (g - x)
        self._clamp_velocity()
        self._best_prev = self.best_index()
        self._record()

    def _clamp_velocity(self) -> None:
        if self._vmax is not None:
            np.clip(self.v, -self._vmax, self._vmax, out=self.v)

    def _keep_in_bounds(self) -> None:
        x, v, lb, ub = self.x, self.v, self.lb, self.ub
        mode = self.options.boundary
        if mode == "absorb":
            out = (x < lb) | (x > ub)
            np.clip(x, lb, ub, out=x)
            v[out] = 0.0
            return
        # Reflect (possibly repeatedly for very large steps) and reverse velocity.
        low, high = x < lb, x > ub
        out = low | high
        x[:] = np.where(low, 2 * lb - x, x)
        x[:] = np.where(high, 2 * ub - x, x)
        np.clip(x, lb, ub, out=x)
        if mode == "reflect":
            v[out] = -v[out]
        else:  # damping, Huang & Mohan 2005
            factor = self.rng.random(v.shape)
            v[:] = np.where(out, -factor * v, v)

    def step(self) -> None:
        """One synchronous swarm move (Table 1, lines 4–7), evaluation and best update."""
        p, d = self.x.shape
        g = self._social_best()
        r1 = self.rng.uniform(0.0, self.options.phi1, (p, d))
        r2 = self.rng.uniform(0.0, self.options.phi2, (p, d))
        self.v = self.chi * (self.v + r1 * (self.pbest_x - self.x) + r2 * (g - self.x))
        self._clamp_velocity()
        self.x = self.x + self.v
        self._keep_in_bounds()
        self.iteration += 1
        f, v = self._evaluate(self.x, (self.pbest_f, self.pbest_v))
        self.f, self.cv = f, v
        better = self._better(f, v, self.pbest_f, self.pbest_v)
        self.pbest_x[better] = self.x[better]
        self.pbest_f[better] = f[better]
        self.pbest_v[better] = v[better]
        b = self.best_index()
        prev = self._best_prev
        changed = b != prev or bool(better[b])
        self._stall = 0 if changed else self._stall + 1
        self._best_prev = b
        self._record()

    def _record(self) -> None:
        b = self.best_index()
        h = self._hist
        fb, vb = self.pbest_f[b : b + 1], self.pbest_v[b : b + 1]
        rank = fb if self.options.constraint_handling == "feasibility" else self._penalised(fb, vb)
        h["best_fun"].append(float(rank[0]))
        h["best_criterion"].append(float(fb[0]))
        h["best_violation"].append(float(vb[0]))
        cv = self.cv[self.checked]
        feasible = cv <= self.options.feasibility_tol
        h["feasible_fraction"].append(float(feasible.mean()) if cv.size else float("nan"))
        finite = cv[np.isfinite(cv)]
        h["mean_violation"].append(float(finite.mean()) if finite.size else float("inf"))
        h["penalty_weight"].append(self._weight())
        h["nfev"].append(float(self.nfev))

    # ---------------------------------------------------------------- control

    def done(self) -> bool:
        """True when the iteration budget or a stop rule ends the run."""
        opt = self.options
        if self.iteration >= opt.iterations:
            self._stop_message = self._stop_message or "maximum number of iterations reached"
            return True
        b = self.best_index()
        if (
            opt.target is not None
            and self.pbest_v[b] <= opt.feasibility_tol
            and self.pbest_f[b] <= opt.target
        ):
            self._stop_message = f"target {opt.target!r} reached"
            return True
        if opt.stall_iterations is not None and self._stall >= opt.stall_iterations:
            self._stop_message = f"best point unchanged for {opt.stall_iterations} iterations"
            return True
        return False

    def history(self) -> PSOHistory:
        h = self._hist
        arrays = {k: np.asarray(h[k], dtype=float) for k in _HIST_KEYS}
        arrays["nfev"] = arrays["nfev"].astype(np.int64)
        return PSOHistory(**arrays)

    def result(self, message: str | None = None) -> PSOResult:
        """The current best as a :class:`PSOResult`."""
        b = self.best_index()
        f, v = float(self.pbest_f[b]), float(self.pbest_v[b])
        fun = (
            f
            if self.options.constraint_handling == "feasibility"
            else float(self._penalised(self.pbest_f[b : b + 1], self.pbest_v[b : b + 1])[0])
        )
        feasible = v <= self.options.feasibility_tol
        msg = message or self._stop_message or "stopped"
        if not feasible:
            msg = f"{msg}; best point violates the constraints (maxcv={v:.6g})"
        return PSOResult(
            x=self.pbest_x[b].copy(),
            fun=fun,
            criterion=f,
            maxcv=v,
            nit=int(self.iteration),
            nfev=int(self.nfev),
            success=bool(feasible and message is None),
            message=msg,
            history=self.history(),
            population=self.pbest_x.copy(),
        )

    # ---------------------------------------------------------------- checkpoints

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the full solver state (positions, velocities, bests, rng, history) to ``path``.

        The file is a NumPy ``.npz`` written atomically (temporary file, then rename), so an
        interrupted write never destroys the previous checkpoint.
        """

        meta = {
            "format": _CHECKPOINT_FORMAT,
            "options": self.options.to_dict(),
            "rng": _state_to_json(self.rng.bit_generator.state),
            "iteration": int(self.iteration),
            "nfev": int(self.nfev),
            "stall": int(self._stall),
            "best_prev": int(self._best_prev),
            "pass_iteration": self.pass_iteration,
            "tag": self.tag,
        }
        buf = io.BytesIO()
        np.savez(
            buf,
            meta=np.array(json.dumps(meta)),
            lb=self.lb,
            ub=self.ub,
            x=self.x,
            v=self.v,
            f=self.f,
            cv=self.cv,
            pbest_x=self.pbest_x,
            pbest_f=self.pbest_f,
            pbest_v=self.pbest_v,
            checked=self.checked,
            **{f"hist_{k}": np.asarray(self._hist[k], dtype=float) for k in _HIST_KEYS},
        )
        write_atomic(path, buf.getvalue(), "PSO checkpoint")

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        fun: Callable[..., Any],
        bounds: Any,
        *,
        options: PSOOptions | None = None,
        pass_iteration: bool = False,
        tag: str | None = None,
    ) -> ParticleSwarm:
        """Rebuild a solver from a checkpoint written by :meth:`save`.

        ``bounds`` and ``options`` must equal those of the saved run, except ``iterations``,
        which may be raised to extend the run, and ``tag`` (what the objective is, as the
        caller names it) must equal the saved one. Raises :class:`CheckpointError` otherwise.
        """

        try:
            with np.load(Path(path), allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            meta = loads_json(str(data["meta"]), what="metadata", int_bits=129)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
            # A truncated or garbage file: BadZipFile / EOFError from the .npz reader.
            raise CheckpointError(
                f"cannot read PSO checkpoint {str(path)!r} (truncated, or not a checkpoint "
                f"written by `auv-excite design --checkpoint`): {exc}"
            ) from exc
        fmt = meta.get("format") if isinstance(meta, dict) else None
        if fmt not in _CHECKPOINT_FORMATS_READ:
            raise CheckpointError(
                f"{str(path)!r} is not a PSO checkpoint (format {excerpt(fmt)}, "
                f"expected {_CHECKPOINT_FORMAT!r})"
            )
        lb, ub = _normalise_bounds(bounds)  # the caller's, checked outside the file's errors
        options = PSOOptions() if options is None else options
        try:
            return cls._from_state(path, data, meta, fun, (lb, ub), options, pass_iteration, tag)
        except CheckpointError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as exc:
            # a value of the wrong type, size or shape (a damaged or hand-edited file)
            raise CheckpointError(
                f"PSO checkpoint {str(path)!r} is damaged ({type(exc).__name__}: "
                f"{str(exc)[:200]}); start a new checkpoint (another file, or remove this one)"
            ) from None

    @classmethod
    def _from_state(cls, path, data, meta, fun, bounds, options, pass_iteration, tag):
        """The solver of :meth:`load` from the arrays and metadata of a checkpoint."""
        lb, ub = bounds
        if lb.shape != data["lb"].shape or not (
            np.array_equal(lb, data["lb"]) and np.array_equal(ub, data["ub"])
        ):
            raise CheckpointError(f"checkpoint {str(path)!r} was written for different bounds")
        saved = dict(meta["options"])
        now = options.to_dict()
        for d in (saved, now):
            d.pop("iterations")
        if saved != now:
            diff = sorted(k for k in now if now[k] != saved.get(k))
            raise CheckpointError(
                f"checkpoint {str(path)!r} was written with different options: {diff}"
            )
        if bool(meta["pass_iteration"]) != bool(pass_iteration):
            raise CheckpointError("checkpoint was written with a different pass_iteration")
        if meta.get("tag") != tag:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was written for a different objective (tag "
                f"{meta.get('tag')!r}, resuming {tag!r}): its personal bests were scored by "
                "another problem; resume with the same problem, seed and design method (a "
                "tag design[METHOD]: names a method other than pso; a design run without a "
                "seed cannot be resumed), or start a new checkpoint"
                + (
                    " (this one is from a version that did not tag its checkpoints)"
                    if meta.get("tag") is None
                    else ""
                )
            )
        self = cls.__new__(cls)
        self.fun = fun
        self.lb, self.ub = lb, ub
        self.options = options
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = _state_from_json(meta["rng"])
        self.pass_iteration = bool(pass_iteration)
        self.tag = tag
        self.chi = options.chi
        self.dim = lb.size
        span = ub - lb
        self._vmax = None if options.velocity_clamp is None else options.velocity_clamp * span
        self.iteration = int(meta["iteration"])
        self.nfev = int(meta["nfev"])
        self._stall = int(meta["stall"])
        self._best_prev = int(meta["best_prev"])
        self._stop_message = None
        for k in ("x", "v", "f", "cv", "pbest_x", "pbest_f", "pbest_v"):
            setattr(self, k, np.array(data[k], dtype=float))
        n = options.particles
        for k in ("x", "v", "f", "cv", "pbest_x", "pbest_f", "pbest_v"):
            want = (n, self.dim) if k in ("x", "v", "pbest_x") else (n,)
            if getattr(self, k).shape != want:
                raise CheckpointError(
                    f"checkpoint {str(path)!r}: {k} has shape {getattr(self, k).shape}, the "
                    f"options and bounds need {want}; the swarm shape does not match the options"
                )
        # checkpoints written before the mask was saved had every violation completed
        self.checked = (
            np.array(data["checked"], dtype=bool)
            if "checked" in data
            else np.ones(options.particles, dtype=bool)
        )
        if self.checked.shape != (n,):
            raise CheckpointError(
                f"checkpoint {str(path)!r}: checked has shape {self.checked.shape}, expected "
                f"({n},); the swarm shape does not match the options"
            )
        self._hist = {k: [float(a) for a in np.ravel(data[f"hist_{k}"])] for k in _HIST_KEYS}
        return self


_HIST_KEYS = (
    "best_fun",
    "best_criterion",
    "best_violation",
    "feasible_fraction",
    "mean_violation",
    "penalty_weight",
    "nfev",
)


def _state_to_json(obj: Any) -> Any:
    """A bit generator's state for JSON: every integer (also in arrays) as a decimal string."""
    if isinstance(obj, dict):
        return {k: _state_to_json(v) for k, v in obj.items()}
    if isinstance(obj, np.ndarray):
        return [_state_to_json(v) for v in obj.tolist()]
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, bool):
        return str(int(obj))
    return obj


def _state_from_json(obj: Any, key: str = "") -> Any:
    """The inverse of :func:`_state_to_json` (the generator's name, ``bit_generator``, is the
    one string that is not a number)."""
    if isinstance(obj, dict):
        return {k: _state_from_json(v, k) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_state_from_json(v) for v in obj]
    if isinstance(obj, str) and key != "bit_generator":
        if not (len(obj) <= 40 and obj.lstrip("-").isdigit()):
            raise ValueError(f"random state value {obj[:40]!r} is not an integer of ≤ 40 digits")
        return int(obj)
    return obj


def minimize_pso(
    fun: Callable[..., Any],
    bounds: Any,
    *,
    options: PSOOptions | None = None,
    rng: int | np.random.Generator | None = None,
    x_init: Any = None,
    pass_iteration: bool = False,
    callback: Callable[[PSOResult], bool | None] | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    checkpoint_every: int = 1,
    resume: bool = False,
    checkpoint_tag: str | None = None,
) -> PSOResult:
    """Minimise a batched, constrained objective by constriction PSO (Table 1).

    Parameters
    ----------
    fun : callable
        ``fun(X) -> cost`` or ``fun(X) -> (cost, violation)`` for the whole swarm ``X``
        [P, d]; see :class:`ParticleSwarm`.
    bounds : sequence of (lower, upper) or (lb, ub)
        Search box [problem units].
    options : PSOOptions, optional
        Swarm size, iterations, constraint handling, … (defaults: 40 particles, 200 moves,
        φ1 = φ2 = 2.05, non-stationary penalty).
    rng : int, numpy.random.Generator or None
        Seed or generator; the same seed gives the same run bit for bit.
    x_init : array_like [n0, d], optional
        Known positions to include in the initial swarm.
    pass_iteration : bool
        Call ``fun(X, iteration)`` (see :class:`ParticleSwarm`).
    callback : callable, optional
        ``callback(intermediate: PSOResult)`` after the initial evaluation and after every
        move; returning True stops the run (``success`` is then False).
    checkpoint : path, optional
        File to save the solver state to every ``checkpoint_every`` moves and at the end.
    checkpoint_every : int
        Moves between checkpoint writes [-], >= 1.
    resume : bool
        If True and ``checkpoint`` exists, continue that run (``rng`` and ``x_init`` are then
        ignored; the saved generator state is used) up to ``options.iterations`` moves.
    checkpoint_tag : str, optional
        What the objective is (a fingerprint of the problem, say): stored in the checkpoint,
        and a resume whose tag differs is refused, so that personal bests scored by one
        objective are never continued under another.

    Returns
    -------
    PSOResult
    """
    if not (isinstance(checkpoint_every, int) and checkpoint_every >= 1):
        raise ValueError(f"checkpoint_every must be an int >= 1, got {checkpoint_every!r}")
    if resume and checkpoint is None:
        raise ValueError("resume=True needs a checkpoint path")
    if resume and Path(checkpoint).exists():  # type: ignore[arg-type]
        swarm = ParticleSwarm.load(
            checkpoint,
            fun,
            bounds,
            options=options,
            pass_iteration=pass_iteration,
            tag=checkpoint_tag,
        )
    else:
        swarm = ParticleSwarm(
            fun, bounds, options=options, rng=rng, x_init=x_init, pass_iteration=pass_iteration
        )
        swarm.tag = checkpoint_tag
        if checkpoint is not None:
            swarm.save(checkpoint)
    stopped = None
    if callback is not None and callback(swarm.result()):
        stopped = "stopped by callback"
    while stopped is None and not swarm.done():
        swarm.step()
        if checkpoint is not None and swarm.iteration % checkpoint_every == 0:
            swarm.save(checkpoint)
        if callback is not None and callback(swarm.result()):
            stopped = "stopped by callback"
    if checkpoint is not None:
        swarm.save(checkpoint)
    return swarm.result(stopped)
