"""Exact-gradient refinement of an APRBS design's levels (the ``hybrid`` design method).

A short PSO fixes the discrete structure of the input (its switch times); this module then
moves the continuous levels down the exact gradient of a smooth version of the design
objective over the same prior samples:

    J(a) = mean_j F_norm(M_rel⁻¹(θ_j, u(a)))
           + μ · Σ_r Σ_c relu((softmax_i |y_ic − y0_c| − b_rc) / λ_c + ε)²

with b_rc = λ_c − margin_sigmas · σ_rc the tightened envelope of
:mod:`auv_excite.design.problem`, r over the criterion samples and the constraint-only
samples (corners, extra draws), and the soft maximum a log-sum-exp at temperature
τ = ``softness`` · λ_c, which is never below the true maximum, so a point that keeps the
smooth constraint keeps the exact one. F and the outputs come from the same RK4
discretisation as the designer's kernels
(:func:`auv_excite.models.sensitivity.gram_function`,
:func:`auv_excite.models.simulation.trajectory_function`); the gradient with respect to the
sampled input u [N, m] is reverse-mode automatic differentiation through the scans (for the
criterion: through the forward sensitivities), chained to the level coordinates of the
APRBS encoding in NumPy (the levels map is piecewise linear: ``u = u0 + A a``, the
increments' saturation cuts the chain where a level sits at ±κ).

The minimisation is ``scipy.optimize.minimize(method="L-BFGS-B")`` on the level
coordinates inside their box, in rounds of growing μ; after each round the caller scores
the point with the exact, non-smooth objective and keeps the best feasible one. Every
step is deterministic: rows are split over threads in fixed chunks and summed in a fixed
order, so a seed reproduces the refinement bit for bit.

``tests/test_refine.py`` checks the gradient against central finite differences.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.models.sensitivity import gram_function
from auv_excite.models.simulation import split_chunk, trajectory_function

__all__ = ["LevelMap", "RefineOptions", "SmoothObjective", "refine_levels"]


@dataclass(frozen=True)
class RefineOptions:
    """Settings of the gradient refinement. Every field has a default.

    Parameters
    ----------
    iterations : int
        L-BFGS-B iterations per round [-], >= 1.
    rounds : int
        Penalty rounds [-], >= 1; μ grows by ``growth`` from one to the next.
    penalty : float
        μ of the first round [cost units], > 0.
    growth : float
        Factor of μ between rounds [-], >= 1.
    softness : float
        Temperature τ of the soft maximum over time as a fraction of λ_c [-], > 0.
    slack : float
        ε: the smooth constraint is tightened by this fraction of λ_c [-], >= 0.
    switch_times : bool
        Move the switch times too (the duration weights, through the relaxed input of
        :class:`LevelMap`), not the levels alone.
    """

    iterations: int = 40
    rounds: int = 3
    penalty: float = 1.0e3
    growth: float = 10.0
    softness: float = 2.0e-3
    slack: float = 2.0e-3
    switch_times: bool = True

    def __post_init__(self) -> None:
        for name in ("iterations", "rounds"):
            v = getattr(self, name)
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise AuvExciteError(f"RefineOptions.{name} must be an int >= 1, got {v!r}")
        for name, lo in (("penalty", 0.0), ("softness", 0.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > lo):
                raise AuvExciteError(f"RefineOptions.{name} must be finite and > 0, got {v!r}")
        if not (np.isfinite(self.growth) and self.growth >= 1):
            raise AuvExciteError(f"RefineOptions.growth must be >= 1, got {self.growth!r}")
        if not (np.isfinite(self.slack) and self.slack >= 0):
            raise AuvExciteError(f"RefineOptions.slack must be >= 0, got {self.slack!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (JSON-serialisable), recorded in the design profile."""
        return {
            "iterations": int(self.iterations),
            "rounds": int(self.rounds),
            "penalty": float(self.penalty),
            "growth": float(self.growth),
            "softness": float(self.softness),
            "slack": float(self.slack),
            "switch_times": bool(self.switch_times),
        }


@dataclass(frozen=True)
class LevelMap:
    """The APRBS input as a smooth function of its coordinates (levels and duration
    weights of every channel), for the gradient; the exact input snaps the switches.

    Switch k̃_i = i k_min + free · W_{i−1}(w) (i >= 1, W the normalised cumulative weights,
    the encoding of :mod:`auv_excite.design.problem` before its floor): the relaxed input
    at sample j blends the two levels around a switch, σ_i(j) = clip(j + 1 − k̃_i, 0, 1),
    u_j = u0 + a_0 + Σ_i (a_i − a_{i−1}) σ_i(j), which is the exact input wherever every
    k̃_i is on the grid. dJ/dk̃_i is taken one-sided (the sample floor(k̃_i)).

    Parameters
    ----------
    n_samples : int
        N [-].
    holds : sequence of int
        k_min per channel [samples].
    bounds : sequence of float
        κ_c per channel [SI].
    increments : sequence of bool
        Per channel: the level coordinates are increments (saturating cumulative sum)
        rather than the levels themselves.
    u0 : ndarray [m]
        Neutral input [SI].
    """

    n_samples: int
    holds: Sequence[int]
    bounds: Sequence[float]
    increments: Sequence[bool]
    u0: np.ndarray

    def _levels(self, c: int, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Levels of channel c and the mask of coordinates that pass through (not clipped)."""
        if not self.increments[c]:
            return a, np.ones(a.size, dtype=bool)
        kappa = self.bounds[c]
        out, through, level = np.empty_like(a), np.empty(a.size, dtype=bool), 0.0
        for i, d in enumerate(a):
            raw = level + d
            through[i] = -kappa < raw < kappa
            level = min(max(raw, -kappa), kappa)
            out[i] = level
        return out, through

    def _switches(self, c: int, w: np.ndarray, exact: bool) -> tuple[np.ndarray, float, float]:
        """Switch samples k̃_1 … k̃_{n−1} (relaxed, or on the grid), free samples, Σ w."""
        n = w.size
        free = self.n_samples - n * self.holds[c]
        tot = float(w.sum())
        frac = np.cumsum(w)[:-1] / tot if tot > 0 else np.arange(1, n) / n
        shift = np.floor(free * frac + 1e-9) if exact else free * frac
        return np.arange(1, n) * self.holds[c] + shift, free, tot

    def _blend(self, k: np.ndarray) -> np.ndarray:
        """σ_i(j) [n−1, N]."""
        return np.clip(np.arange(self.n_samples)[None, :] + 1.0 - k[:, None], 0.0, 1.0)

    def input(self, coords: Sequence[np.ndarray], exact: bool = False) -> np.ndarray:
        """u [N, m] [SI] from every channel's coordinates (levels, then weights): relaxed,
        or ``exact`` (the switches on the grid: the designer's ``aprbs_input``)."""
        cols = []
        for c, z in enumerate(coords):
            n = z.size // 2
            lv = self._levels(c, z[:n])[0]
            k, _, _ = self._switches(c, z[n:], exact)
            if exact:  # the level of each sample's segment: the switches at or before it
                seg = np.searchsorted(k, np.arange(self.n_samples), side="right")
                cols.append(self.u0[c] + lv[seg])
            else:
                cols.append(self.u0[c] + lv[0] + np.diff(lv) @ self._blend(k))
        return np.stack(cols, axis=1)

    def pullback(
        self, coords: Sequence[np.ndarray], grad_u: np.ndarray, exact: bool = False
    ) -> list[np.ndarray]:
        """dJ/d(coordinates) per channel from dJ/du [N, m] of the relaxed input, or of the
        ``exact`` one (piecewise constant in the weights: their gradient is zero)."""
        out = []
        for c, z in enumerate(coords):
            n = z.size // 2
            a, w = z[:n], z[n:]
            lv, through = self._levels(c, a)
            k, free, tot = self._switches(c, w, exact)
            g = grad_u[:, c]
            sig = self._blend(k)  # dJ/da_i = Σ_j g_j (σ_i − σ_{i+1}), σ_0 = 1, σ_n = 0
            s = np.concatenate([[g.sum()], sig @ g, [0.0]])
            g_lv = s[:-1] - s[1:]
            if self.increments[c]:
                b = np.empty_like(g_lv)  # adjoint of each level through the later ones
                nxt = 0.0
                for i in range(n - 1, -1, -1):
                    b[i] = g_lv[i] + nxt
                    nxt = b[i] if through[i] else 0.0
                g_a = np.where(through, b, 0.0)
            else:
                g_a = g_lv
            j = np.clip(np.floor(k).astype(int), 0, self.n_samples - 1)
            g_k = -np.diff(lv) * g[j]  # dJ/dk̃_i
            g_w = np.zeros(n)
            if tot > 0 and n > 1 and not exact:
                W = np.cumsum(w)[:-1] / tot  # dk̃_i/dw_l = free ([l <= i−1] − W_{i−1}) / tot
                le = (np.arange(n)[None, :] <= np.arange(n - 1)[:, None]).astype(float)
                g_w = free / tot * (g_k @ (le - W[:, None]))
            out.append(np.concatenate([g_a, g_w]))
        return out


class SmoothObjective:
    """Value and exact gradient dJ/du of the smooth design objective (module docstring).

    Parameters
    ----------
    model : Model
    dt : float
        Sample period [s].
    cidx : ndarray [nc] int
        Constrained outputs.
    y0 : ndarray [ny]
        Outputs at trim [SI].
    lam : ndarray [nc]
        Envelope bounds λ_c [SI].
    margin_sigmas : float
        Tightening of λ_c in σ_c [-].
    n_samples : int
        N [-] (σ from Σ y² as RMS / amplitude ratio).
    amplitude_ratio, sigma_floor : float
        Of the :class:`~auv_excite.models.noise.NoiseModel` [-], [SI].
    sigma_known : ndarray [ny] or None
        σ of the information (noise "reference"), None for each row's own.
    kind : {"trace", "maxeig", "det"}
    reference : float
        The criterion's normalisation (the reference input's value).
    softness, slack : float
        τ and ε as fractions of λ_c [-].
    """

    def __init__(self, model, dt, cidx, y0, lam, margin_sigmas, n_samples, amplitude_ratio,
                 sigma_floor, sigma_known, kind, reference, softness, slack):  # fmt: skip
        cidx = np.asarray(cidx, dtype=int)
        y0c = jnp.asarray(np.asarray(y0, dtype=float)[cidx])
        lam = jnp.asarray(np.asarray(lam, dtype=float))
        tau = softness * lam
        ny, p = model.n_outputs, model.n_parameters
        known = None if sigma_known is None else jnp.asarray(sigma_known)

        def update(acc, y):  # Σ y², and a running log-sum-exp of |y_c − y0_c| / τ_c
            ss, top, tot = acc
            z = jnp.abs(y[cidx] - y0c) / tau
            new = jnp.maximum(top, z)
            return ss + y * y, new, tot * jnp.exp(top - new) + jnp.exp(z - new)

        nc = cidx.size
        init = (jnp.zeros(ny), jnp.full(nc, -jnp.inf), jnp.zeros(nc))

        def sigma(ss):
            rms = jnp.sqrt(ss / n_samples)
            return jnp.maximum(rms / amplitude_ratio, sigma_floor)

        def penalty(acc):
            ss, top, tot = acc
            soft = tau * (top + jnp.log(tot))  # >= max_i |y_ic − y0_c|
            bound = lam - margin_sigmas * sigma(ss)[cidx]
            h = (soft - bound) / lam + slack
            return jnp.sum(jnp.maximum(h, 0.0) ** 2)

        def crit(G, ss, theta):
            sig = sigma(ss) if known is None else known
            M = jnp.einsum("c,cpq->pq", 1.0 / sig**2, G)
            r = jnp.abs(theta)
            M = M * r[:, None] * r[None, :]
            if kind == "maxeig":
                return 1.0 / jnp.linalg.eigvalsh(M)[0] / reference
            d = jnp.sqrt(jnp.diagonal(M))
            L = jnp.linalg.cholesky(M / (d[:, None] * d[None, :]))
            if kind == "trace":
                Li = jax.scipy.linalg.solve_triangular(L, jnp.eye(p), lower=True)
                return jnp.sum(jnp.sum(Li**2, axis=0) / d**2) / reference
            logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(L))) + 2.0 * jnp.sum(jnp.log(d))
            return (-logdet - reference) / p

        gram = gram_function(model, dt, reduce=(init, update))
        sim = trajectory_function(model, dt, reduce=(init, update))

        def crit_row(theta, u, wf, wp, mu):
            acc, G = gram(theta, u)
            return wf * crit(G, acc[0], theta) + mu * wp * penalty(acc)

        def con_row(theta, u, wp, mu):
            return mu * wp * penalty(sim(theta, u))

        def crit_total(u, theta, wf, wp, mu):
            rows = jax.vmap(crit_row, in_axes=(0, None, 0, 0, None))(theta, u, wf, wp, mu)
            return jnp.sum(rows)

        def con_total(u, theta, wp, mu):
            return jnp.sum(jax.vmap(con_row, in_axes=(0, None, 0, None))(theta, u, wp, mu))

        self._crit = jax.jit(jax.value_and_grad(crit_total))
        self._con = jax.jit(jax.value_and_grad(con_total))
        self._crit_value = jax.jit(
            lambda th, u: jax.vmap(lambda t: crit(*_gram_parts(gram(t, u)), t))(th)
        )

    def value_and_grad(self, u, u_exact, crit_theta, con_theta, mu, *, workers=1, pool=None):
        """(J, dJ/du [N, m], dJ/du_exact [N, m]): the mean criterion over the rows θ [k, p]
        at u (the relaxed input) and μ times the envelope penalty summed over all
        k + kc rows at ``u_exact`` (the envelope of the grid's input, which a relaxed
        input, blending the levels about a switch, would understate). A sum, not a mean:
        the penalty's pull on one violating row does not fade with the number of rows."""
        k = crit_theta.shape[0]
        every = np.concatenate([crit_theta, con_theta])
        wp = 1.0
        tasks = [(self._crit, 0, th, (wf, wf * 0.0)) for th, (wf,) in
                 _chunks(crit_theta, workers, [1.0 / k])]  # fmt: skip
        tasks += [(self._con, 1, th, ws) for th, ws in _chunks(every, workers, [wp])]
        inputs = (jnp.asarray(u), jnp.asarray(u_exact))

        def one(task):
            fn, which, th, ws = task
            v, g = fn(inputs[which], th, *ws, mu)
            return which, float(v), np.asarray(g)

        parts = list(pool.map(one, tasks)) if pool is not None and len(tasks) > 1 else [
            one(t) for t in tasks]  # fmt: skip
        value = 0.0
        grads = [np.zeros(np.shape(u)), np.zeros(np.shape(u))]
        for which, v, g in parts:  # a fixed order: the same sum however the threads ran
            value += v
            grads[which] += g
        return value, grads[0], grads[1]

    def criterion_values(self, u, theta) -> np.ndarray:
        """Normalised criterion per row θ [k, p] at u [N, m] (the smooth objective's F)."""
        return np.asarray(self._crit_value(jnp.asarray(theta), jnp.asarray(u)))


def _gram_parts(out):
    acc, G = out
    return G, acc[0]


def _chunks(theta: np.ndarray, workers: int, weights: list[float]):
    """θ rows in fixed-size chunks (the last padded with zero-weight copies): one compiled
    shape per row count, each chunk with its per-row weights."""
    b = theta.shape[0]
    if not b:
        return []
    size = split_chunk(b, max(1, workers))
    out = []
    for i in range(0, b, size):
        th = theta[i : i + size]
        n = th.shape[0]
        pad = size - n
        if pad:
            th = np.concatenate([th, np.repeat(th[-1:], pad, 0)])
        mask = np.concatenate([np.ones(n), np.zeros(pad)])
        out.append((jnp.asarray(th), tuple(jnp.asarray(w * mask) for w in weights)))
    return out


def refine_levels(
    objective: SmoothObjective,
    level_map: LevelMap,
    coords: Sequence[np.ndarray],
    crit_theta: np.ndarray,
    con_theta: np.ndarray,
    options: RefineOptions,
    score: Callable[[list[np.ndarray]], tuple[float, float]],
    *,
    workers: int = 1,
    pool=None,
    on_iteration: Callable[[int, float], None] | None = None,
    feasibility_tol: float = 0.0,
) -> tuple[list[np.ndarray], float, float, list[dict]]:
    """Rounds of L-BFGS-B on the levels and switch times; the best point by the exact rule.

    Parameters
    ----------
    coords : sequence of ndarray
        Starting coordinates per channel (the PSO's best): levels [SI], then duration
        weights [-].
    score : callable
        ``score(coords) -> (criterion, violation)``: the exact objective (normalised
        cost, violation) of :mod:`auv_excite.design.problem`; feasible when violation <=
        ``feasibility_tol``.
    on_iteration : callable, optional
        ``on_iteration(count, value)`` after every L-BFGS-B iteration.
    feasibility_tol : float
        Largest violation counted as feasible [-], the PSO's ``feasibility_tol``.

    Returns
    -------
    (coords, criterion, violation, rounds)
        The best point by the feasibility rule (feasible beats infeasible, then the
        lower criterion; ties keep the earlier point, so the start wins unless beaten),
        its exact scores and a record of every round.
    """
    sizes = [np.asarray(a).size for a in coords]
    cuts = np.cumsum(sizes)[:-1]
    lo = np.concatenate([np.r_[np.full(n // 2, -b), np.zeros(n // 2)]
                         for n, b in zip(sizes, level_map.bounds)])  # fmt: skip
    hi = np.concatenate([np.r_[np.full(n // 2, b), np.ones(n // 2)]
                         for n, b in zip(sizes, level_map.bounds)])  # fmt: skip

    def split(z):
        return np.split(z, cuts)

    def fun(z, mu):
        cs = split(z)
        v, g, g_exact = objective.value_and_grad(
            level_map.input(cs), level_map.input(cs, exact=True), crit_theta, con_theta, mu,
            workers=workers, pool=pool,
        )  # fmt: skip
        g = [a + b for a, b in zip(level_map.pullback(cs, g),
                                   level_map.pullback(cs, g_exact, exact=True))]  # fmt: skip
        return v, np.concatenate(g)

    z = np.concatenate([np.asarray(a, dtype=float) for a in coords])
    best = (z.copy(), *score(split(z)))
    count, mu, record = 0, options.penalty, []

    def better(f, v, bf, bv):  # the PSO's rule: feasible (within the tolerance) first
        ok, best_ok = v <= feasibility_tol, bv <= feasibility_tol
        if ok != best_ok:
            return ok
        return f < bf if ok else v < bv

    levels = np.concatenate([np.r_[np.ones(n // 2, bool), np.zeros(n // 2, bool)]
                             for n in sizes])  # fmt: skip

    def tick(_zk):
        nonlocal count
        count += 1
        if on_iteration is not None:
            on_iteration(count, float("nan"))

    def run(z, mu, free):
        # free: levels and switch times (relaxed input); else levels only, weights held
        b_lo, b_hi = np.where(free | levels, lo, z), np.where(free | levels, hi, z)
        res = minimize(fun, z, args=(mu,), jac=True, method="L-BFGS-B",
                       bounds=list(zip(b_lo, b_hi)), callback=tick,
                       options={"maxiter": int(options.iterations)})  # fmt: skip
        return np.clip(res.x, b_lo, b_hi), res

    for _ in range(options.rounds):
        z, res = run(z, mu, bool(options.switch_times))
        f, v = score(split(z))
        record.append({"penalty": mu, "smooth_value": float(res.fun), "criterion": f,
                       "violation": v, "iterations": int(res.nit)})  # fmt: skip
        if better(f, v, best[1], best[2]):
            best = (z.copy(), f, v)
        mu *= options.growth
    return split(best[0]), best[1], best[2], record
