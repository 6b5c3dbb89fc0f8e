"""Fixed-step simulation: RK4, zero-order-hold inputs, batched.

The reference discretisation of MODEL.md §6: one classical Runge–Kutta step per sample
period with the input held over [t_i, t_{i+1}),

    x_0 = model.x0,   x_{i+1} = RK4(x_i, u_i, dt),   y_i = g(x_i, u_i),   i = 0 … N−1,

so ``N`` input rows give ``N`` output samples (the last input row acts only on outputs
that depend on the input, such as v̇). ``substeps`` > 1 divides each sample period into
that many RK4 steps (the input still held); the FIM is then that of the finer model.

Shapes: inputs ``u`` are [N, m] or [B, N, m]; parameters ``theta`` are [p] or [B, p];
either may carry the batch axis, the other is broadcast. Results are [B, N, ·] when
anything was batched, else [N, ·].
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from auv_excite.core.errors import ModelError
from auv_excite.core.jaxtools import fenced, jax, jnp
from auv_excite.models import Model
from auv_excite.models.current import current_components

__all__ = ["Trajectory", "simulate", "make_stepper", "rk4_step", "broadcast_batch"]


def rk4_step(rhs, x, u, dt, substeps: int = 1):
    """``substeps`` classical RK4 steps of total length ``dt`` [s] with ``u`` held (traced)."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = rhs(x, u)
        k2 = rhs(x + 0.5 * h * k1, u)
        k3 = rhs(x + 0.5 * h * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def trajectory_function(model: Model, dt: float, substeps: int = 1, *, reduce=None):
    """The traced map (theta [p], u [N, m]) -> (x [N, n], y [N, ny]) of one trajectory.

    The trajectory starts from ``model.x0``; an optional third argument ``x0`` [n]
    starts it elsewhere, and an optional fourth, ``current`` [k], runs it in that constant
    ocean current (:mod:`auv_excite.models.current`). The step is traced with
    :func:`auv_excite.core.jaxtools.fenced` (the
    models' fusion boundaries on: 20 % faster for the 6-DOF primal, 2× for its
    forward-mode sensitivities; the same numbers).

    ``reduce=(init, update)`` folds the outputs into an accumulator inside the scan,
    ``acc ← update(acc, y_i)`` from ``init``, and the map returns ``acc`` instead of
    (x, y): statistics of long batches of trajectories without storing them (the
    designer's constraint checks), as :func:`auv_excite.models.sensitivity.gram_function`'s
    ``reduce`` does for its sensitivity pass.
    """
    default_x0 = jnp.asarray(model.x0, dtype=float)

    def trajectory(theta, u, x0=None, current=None):
        x0 = default_x0 if x0 is None else x0
        aux = model.prepare(theta, current)

        def rhs(x, ui):
            return model.rhs(x, ui, aux)

        def advance(x, ui, i):
            with fenced(i >= 0):
                y = model.observe(x, ui, aux)
                xn = rk4_step(rhs, x, ui, dt, substeps)
            return y, xn

        if reduce is not None:
            init, update = reduce

            def fold(carry, ui):
                x, acc, i = carry
                y, xn = advance(x, ui, i)
                return (xn, update(acc, y), i + 1), None

            (_, acc, _), _ = jax.lax.scan(fold, (x0, init, jnp.int32(0)), u)
            return acc

        def step(carry, ui):
            x, i = carry
            y, xn = advance(x, ui, i)
            return (xn, i + 1), (x, y)

        _, (xs, ys) = jax.lax.scan(step, (x0, jnp.int32(0)), u)
        return xs, ys

    return trajectory


@dataclass(frozen=True)
class Trajectory:
    """A simulated run.

    Attributes
    ----------
    t : ndarray [N]
        Sample times from 0 [s].
    x : ndarray [..., N, n]
        States at the samples (SI).
    y : ndarray [..., N, ny]
        Noise-free outputs at the samples (SI).
    u : ndarray [..., N, m]
        The inputs that were held from each sample (SI).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray


def _check_dt(dt) -> float:
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise ModelError(f"sample period dt must be a positive finite number [s], got {dt}")
    return dt


def broadcast_batch(model: Model, u, theta):
    """Validate and broadcast ``u`` and ``theta`` to a common batch.

    Returns ``(u [B, N, m], theta [B, p], batched)``.
    """
    u = np.asarray(u, dtype=float)
    if theta is None:
        theta = model.theta_nominal
    theta = np.asarray(theta, dtype=float)
    if u.ndim == 1 and model.n_inputs == 1:
        u = u[:, None]
    if u.ndim not in (2, 3) or u.shape[-1] != model.n_inputs:
        raise ModelError(
            f"input u must have shape [N, {model.n_inputs}] or [B, N, {model.n_inputs}] "
            f"(channels {list(model.input_names)}), got {u.shape}"
        )
    if theta.ndim not in (1, 2) or theta.shape[-1] != model.n_parameters:
        raise ModelError(
            f"theta must have shape [{model.n_parameters}] or [B, {model.n_parameters}] "
            f"(parameters {list(model.parameter_names)}), got {theta.shape}"
        )
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(theta))):
        raise ModelError("input u and theta must be finite (no NaN or inf)")
    batched = u.ndim == 3 or theta.ndim == 2
    B = max(u.shape[0] if u.ndim == 3 else 1, theta.shape[0] if theta.ndim == 2 else 1)
    if u.ndim == 3 and u.shape[0] not in (1, B) or theta.ndim == 2 and theta.shape[0] not in (1, B):
        raise ModelError(f"batch sizes of u {u.shape} and theta {theta.shape} do not broadcast")
    u = np.broadcast_to(u if u.ndim == 3 else u[None], (B, *u.shape[-2:]))
    theta = np.broadcast_to(theta if theta.ndim == 2 else theta[None], (B, theta.shape[-1]))
    return u, theta, batched


_POOL: dict[int, ThreadPoolExecutor] = {}
_POOL_LOCK = threading.Lock()


def split_chunk(b: int, workers: int) -> int:
    """Rows per call that :func:`call_split` gives a batch of ``b`` over ``workers`` threads."""
    chunk = -(-b // workers)
    return 8 * -(-chunk // 8) if chunk > 8 else chunk


def call_split(fn, *arrays, workers: int | None = None, chunk: int | None = None,
               pad: bool = False):  # fmt: skip
    """``fn(*arrays)`` for a jitted, vmapped ``fn``, the batch split over CPU threads.

    One call of the RK4 scan keeps about one core busy (XLA's CPU backend parallelises
    little inside it); calls on ``workers`` chunks in threads (JAX releases the GIL) use
    them all. Chunks are padded to a multiple of 8 rows so that few shapes are compiled;
    with ``chunk`` every call gets exactly that many rows (the last one padded), for
    callers whose batch size changes from call to call and should not compile each one.
    On an accelerator, or for a small batch, ``fn`` is called once. Returns numpy arrays.

    With ``pad`` every call gets a multiple of 8 rows (the single call and ``chunk``
    included), for callers whose rows must have the same bits in any batch (the designer's
    population, cut differently on one machine and on a cluster's tasks). XLA's CPU code
    can compute the rows of a batch that is no multiple of the vector width in a remainder
    loop that rounds differently in the last digit: on the AMD EPYC 2-core machine a row of
    a 5-row batch differs from the same row in a batch of 96, and ``python -m pytest
    tests/test_simulation.py -k padded`` fails there without the padding.
    """
    b = arrays[0].shape[0]
    if workers is None:
        workers = min(4, os.cpu_count() or 1)
    if chunk is None:
        if jax.default_backend() != "cpu" or b < 2 * workers or workers < 2:
            if not (pad and b % 8):
                return tuple(np.asarray(o) for o in jax.block_until_ready(fn(*arrays)))
            chunk = b  # one call, padded below
        else:
            chunk = split_chunk(b, workers)
    if pad:
        chunk = 8 * -(-int(chunk) // 8)
    n = -(-b // chunk)
    extra = chunk * n - b
    if extra:
        arrays = tuple(np.concatenate([a, np.repeat(a[-1:], extra, 0)]) for a in arrays)

    def part(i):
        out = fn(*(a[i * chunk : (i + 1) * chunk] for a in arrays))
        return [np.asarray(o) for o in jax.block_until_ready(out)]

    parts = list(thread_pool(workers).map(part, range(n))) if n > 1 else [part(0)]
    return tuple(np.concatenate(z, axis=0)[:b] for z in zip(*parts, strict=True))


def thread_pool(workers: int) -> ThreadPoolExecutor:
    """The process's pool of ``workers`` threads (made on first use, then shared by every
    caller that splits a batch over threads)."""
    with _POOL_LOCK:
        if workers not in _POOL:
            _POOL[workers] = ThreadPoolExecutor(workers)
        return _POOL[workers]


def _compiled(model: Model, key, build):
    cache = model._cache
    if key not in cache:
        cache[key] = build()
    return cache[key]


def simulate(
    model: Model, u, dt: float, theta=None, *, substeps: int = 1, x0=None, current=None
) -> Trajectory:
    """Simulate ``model`` from its initial state under the sampled input ``u``.

    Parameters
    ----------
    model : Model
        The vehicle model.
    u : array_like [N, m] or [B, N, m]
        Inputs of ``model.input_names`` held over each sample period [SI: rad, N].
    dt : float
        Sample period [s].
    theta : array_like [p] or [B, p], optional
        Identified parameters [SI]; default nominal.
    substeps : int
        RK4 steps per sample period (default 1, the reference discretisation).
    x0 : array_like [n], optional
        Initial state [SI] (order ``model.state_names``); default ``model.x0`` (rest
        or trim). The same for every member of a batch.
    current : array_like [k] or [3], optional
        A constant ocean current [m/s], in the model's ``current_components`` or NED
        (:func:`~auv_excite.models.current.current_components`); default none (still water).
        The same for every member of a batch.

    Examples
    --------
    Ten seconds of 5° rudder on the sway model:

    >>> import numpy as np
    >>> from auv_excite.models import build_model
    >>> m = build_model("sway")
    >>> tr = simulate(m, np.full((200, 1), np.deg2rad(5.0)), 0.05)
    >>> tr.y.shape
    (200, 2)
    >>> round(float(tr.y[-1, 0]), 4)  # sway speed v [m/s]
    0.0125
    """
    dt = _check_dt(dt)
    ub, thb, batched = broadcast_batch(model, u, theta)
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    if x0.shape != (model.n_states,) or not np.all(np.isfinite(x0)):
        raise ModelError(
            f"x0 must be a finite array of shape [{model.n_states}] "
            f"(states {list(model.state_names)}), got shape {x0.shape}"
        )
    if current is None:
        fn = _compiled(
            model,
            ("simulate", dt, substeps),
            lambda: jax.jit(jax.vmap(trajectory_function(model, dt, substeps), (0, 0, None))),
        )
        xs, ys = fn(jnp.asarray(thb), jnp.asarray(ub), jnp.asarray(x0))
    else:
        fn = _compiled(
            model,
            ("simulate-current", dt, substeps),
            lambda: jax.jit(jax.vmap(trajectory_function(model, dt, substeps), (0, 0, None, None))),
        )
        c = jnp.asarray(current_components(model, current))
        xs, ys = fn(jnp.asarray(thb), jnp.asarray(ub), jnp.asarray(x0), c)
    xs, ys = np.asarray(xs), np.asarray(ys)
    t = dt * np.arange(ub.shape[1])
    if not batched:
        return Trajectory(t, xs[0], ys[0], np.array(ub[0]))
    return Trajectory(t, xs, ys, np.array(ub))


def make_stepper(model: Model, dt: float, *, substeps: int = 1, current=None):
    """A jitted single step ``step(x [n], u [m], theta [p]) -> (x_next [n], y [ny])``.

    For programs that advance the vehicle sample by sample (the simulator node, the
    zigzag controller); numpy arrays in and out. With ``current`` [k] or [3] (m/s, as
    :func:`simulate` takes it) every step is in that ocean current, and
    ``step(x, u, theta, current=c)`` takes one step in the current ``c`` instead (the same
    forms; a slowly varying current, :class:`~auv_excite.models.current.CurrentDrift`).
    """
    dt = _check_dt(dt)
    if current is not None:
        return _current_stepper(model, dt, substeps, current_components(model, current))

    def build():
        def step(x, u, theta):
            aux = model.prepare(theta)
            y = model.observe(x, u, aux)
            return rk4_step(lambda s, v: model.rhs(s, v, aux), x, u, dt, substeps), y

        jitted = jax.jit(step)

        def run(x, u, theta=None):
            th = model.theta_nominal if theta is None else theta
            xn, y = jitted(jnp.asarray(x, float), jnp.asarray(u, float), jnp.asarray(th, float))
            return np.asarray(xn), np.asarray(y)

        return run

    return _compiled(model, ("stepper", dt, substeps), build)


def _current_stepper(model: Model, dt: float, substeps: int, current: np.ndarray):
    """:func:`make_stepper` in a constant current [k] (the current a traced argument)."""

    def build():
        def step(x, u, theta, c):
            aux = model.prepare(theta, c)
            y = model.observe(x, u, aux)
            return rk4_step(lambda s, v: model.rhs(s, v, aux), x, u, dt, substeps), y

        return jax.jit(step)

    jitted = _compiled(model, ("stepper-current", dt, substeps), build)
    c = jnp.asarray(current, float)

    def run(x, u, theta=None, current=None):
        th = model.theta_nominal if theta is None else theta
        cc = c if current is None else jnp.asarray(current_components(model, current), float)
        xn, y = jitted(jnp.asarray(x, float), jnp.asarray(u, float), jnp.asarray(th, float), cc)
        return np.asarray(xn), np.asarray(y)

    return run
