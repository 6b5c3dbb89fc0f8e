"""Output sensitivities ∂y_i/∂θ of whole trajectories.

Two methods, with a test that they agree (``tests/test_sensitivity.py``):

- :func:`output_sensitivities` — exact, the default: forward-mode automatic
  differentiation (``jax.jacfwd``) through the RK4 ``lax.scan`` of
  :mod:`auv_excite.models.simulation`, ``vmap``-ed over the batch. This is the derivative of
  the discretised model, i.e. the forward sensitivity equations (paper Eq. 6) integrated
  with the same RK4 scheme, with no Jacobian derived by hand.
- :func:`output_gram` / :func:`gram_function` — the same exact sensitivities carried
  step by step through the scan (``jax.jvp`` of each RK4 step) with the per-channel Gram
  matrices of the Fisher information accumulated inside it: the fast path for the FIM
  and the designer, which never need S itself.
- :func:`output_sensitivities_fd` — the paper's reference (Eq. 7): central differences
  of whole trajectories, ``(y(θ+δθ_j) − y(θ−δθ_j)) / (2 δθ_j)``, with δθ_j relative to
  |θ_j|; either through the same RK4 (``integrator="rk4"``, batched) or through
  ``scipy.integrate.solve_ivp`` one trajectory at a time (``integrator="solve_ivp"``,
  the paper's way, used as the benchmark baseline).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from auv_excite.core.jaxtools import fenced, jax, jnp
from auv_excite.models import Model
from auv_excite.models.simulation import (
    _check_dt,
    _compiled,
    broadcast_batch,
    call_split,
    rk4_step,
    simulate,
    trajectory_function,
)

__all__ = [
    "with_jacobian",
    "gram_function",
    "initial_state_sensitivities",
    "output_gram",
    "output_sensitivities",
    "output_sensitivities_fd",
    "theta_dependent_leaves",
]


def output_sensitivities(
    model: Model, u, dt: float, theta=None, *, substeps: int = 1, workers: int | None = None
):
    """Exact output sensitivities by forward-mode autodiff.

    Parameters
    ----------
    model : Model
    u : array_like [N, m] or [B, N, m]
        Inputs [SI].
    dt : float
        Sample period [s].
    theta : array_like [p] or [B, p], optional
        Where to differentiate [SI]; default nominal.
    substeps : int
        RK4 steps per sample period.
    workers : int, optional
        CPU threads the batch is split over (default min(4, CPU count); see
        :func:`auv_excite.models.simulation.call_split`).

    Returns
    -------
    y : ndarray [..., N, ny]
        Noise-free outputs [SI].
    S : ndarray [..., N, ny, p]
        ∂y/∂θ [output unit / parameter unit].
    """
    dt = _check_dt(dt)
    ub, thb, batched = broadcast_batch(model, u, theta)

    def build():
        traj = trajectory_function(model, dt, substeps)

        def one(theta, u):
            def f(th):
                y = traj(th, u)[1]
                return y, y

            S, y = jax.jacfwd(f, has_aux=True)(theta)
            return y, S

        return jax.jit(jax.vmap(one))

    fn = _compiled(model, ("sens", dt, substeps), build)
    y, out = call_split(
        fn, np.asarray(thb, dtype=float), np.asarray(ub, dtype=float), workers=workers
    )
    return (y, out) if batched else (y[0], out[0])


def initial_state_sensitivities(
    model: Model, u, dt: float, theta=None, x0=None, *, states=(), substeps: int = 1,
    current=None, current_estimated=(),
):  # fmt: skip
    """Exact output sensitivities to the identified parameters and to chosen initial states.

    The sensitivities of the output-error method with initial conditions among the unknowns
    (Jategaonkar 2015, §4.13): ``∂y_i/∂θ`` and ``∂y_i/∂x_0,s`` for each state ``s`` of
    ``states``, by forward-mode autodiff through the RK4 scan from ``x0``.

    Parameters
    ----------
    model : Model
    u : array_like [N, m]
        Inputs [SI].
    dt : float
        Sample period [s].
    theta : array_like [p], optional
        Where to differentiate [SI]; default nominal.
    x0 : array_like [n], optional
        Initial state [SI] (order ``model.state_names``); default ``model.x0``.
    states : sequence of str
        The initial states differentiated (names of ``model.state_names``).
    substeps : int
        RK4 steps per sample period.
    current : array_like [k], optional
        A constant ocean current in the model's ``current_components`` [m/s]; default
        none (still water, the function without a current argument).
    current_estimated : sequence of str
        The components of ``current`` differentiated (its columns follow the states').

    Returns
    -------
    y : ndarray [N, ny]
        Noise-free outputs from ``x0`` [SI].
    S : ndarray [N, ny, p + len(states) + len(current_estimated)]
        ∂y/∂θ, then ∂y/∂x_0 of ``states``, then ∂y/∂V_c of ``current_estimated``
        [output unit / parameter, state or current unit].

    Examples
    --------
    With the sway model, the speed v at sample i depends on v(0) by about exp(−i dt/τ):

    >>> from auv_excite.models import build_model
    >>> m = build_model("sway")
    >>> y, S = initial_state_sensitivities(m, [[0.0]] * 40, 0.05, x0=[0.2], states=["v"])
    >>> S.shape, float(S[0, 0, 3]), bool(0 < S[-1, 0, 3] < 1)
    ((40, 2, 4), 1.0, True)
    """
    dt = _check_dt(dt)
    idx = tuple(_state_index(model, states))
    theta = np.asarray(model.theta_nominal if theta is None else theta, dtype=float)
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    if theta.shape != (model.n_parameters,) or x0.shape != (model.n_states,):
        raise ValueError(
            f"theta: expected shape [{model.n_parameters}], x0 [{model.n_states}] (states "
            f"{list(model.state_names)}); got {theta.shape} and {x0.shape}"
        )
    p = model.n_parameters

    def build():
        traj = trajectory_function(model, dt, substeps)
        where = np.array(idx, dtype=int)

        def outputs(phi, u, x0):
            return traj(phi[:p], u, x0.at[where].set(phi[p:]))[1]

        return jax.jit(with_jacobian(outputs))

    if current is not None or current_estimated:
        return _current_sensitivities(model, u, dt, theta, x0, idx, substeps, current,
                                      current_estimated)  # fmt: skip
    fn = _compiled(model, ("sens-x0", dt, substeps, idx), build)
    phi = np.concatenate([theta, x0[list(idx)]])
    y, S = fn(jnp.asarray(phi), jnp.asarray(np.asarray(u, dtype=float)), jnp.asarray(x0))
    return np.asarray(y), np.asarray(S)


def with_jacobian(outputs):
    """``(phi, *args) -> (y, ∂y/∂phi)`` of a traced ``outputs(phi, *args)``: the outputs
    and their exact Jacobian in the first argument (forward mode), to be jitted."""

    def one(phi, *args):
        def f(phi):
            y = outputs(phi, *args)
            return y, y

        S, y = jax.jacfwd(f, has_aux=True)(phi)
        return y, S

    return one


def _current_sensitivities(model, u, dt, theta, x0, idx, substeps, current, estimated):
    """:func:`initial_state_sensitivities` in a current, with ∂y/∂V_c of ``estimated``."""
    names = list(model.current_components)
    cidx = tuple(_index(names, estimated, "current components", f"the {model.kind} model's"))
    c = np.zeros(len(names)) if current is None else np.asarray(current, dtype=float)
    if c.shape != (len(names),):
        raise ValueError(f"current: expected shape [{len(names)}] ({names}), got {c.shape}")
    p, k = model.n_parameters, len(idx)

    def build():
        traj = trajectory_function(model, dt, substeps)
        where, cwhere = np.array(idx, dtype=int), np.array(cidx, dtype=int)

        def outputs(phi, u, x0, c):
            xs = x0.at[where].set(phi[p : p + k])
            return traj(phi[:p], u, xs, c.at[cwhere].set(phi[p + k :]))[1]

        return jax.jit(with_jacobian(outputs))

    fn = _compiled(model, ("sens-x0-current", dt, substeps, idx, cidx), build)
    phi = np.concatenate([theta, x0[list(idx)], c[list(cidx)]])
    y, S = fn(jnp.asarray(phi), jnp.asarray(np.asarray(u, dtype=float)), jnp.asarray(x0),
              jnp.asarray(c))  # fmt: skip
    return np.asarray(y), np.asarray(S)


def _state_index(model: Model, states) -> list[int]:
    return _index(list(model.state_names), states, "initial states", f"the {model.kind} "
                  "model's states")  # fmt: skip


def _index(names: list, chosen, label: str, what: str) -> list[int]:
    """Positions of ``chosen`` in ``names``; distinct names of ``names`` or a ValueError."""
    bad = [s for s in chosen if s not in names]
    if bad or len(set(chosen)) != len(chosen):
        raise ValueError(f"{label} {list(chosen)}: choose distinct names of {what} {names}")
    return [names.index(s) for s in chosen]


def output_gram(
    model: Model,
    u,
    dt: float,
    theta=None,
    *,
    substeps: int = 1,
    workers: int | None = None,
    block: int | None = None,
):
    """Outputs and the per-channel Gram matrices of the exact sensitivities.

    G_c = Σ_i (∂y_ic/∂θ)ᵀ (∂y_ic/∂θ), accumulated inside the scan (see
    :func:`gram_function`), so that S [..., N, ny, p] is never stored. For a noise model
    with independent channels (MODEL.md §8) the Fisher information is then
    M = Σ_c G_c / σ_c² (paper Eq. 5) for any σ, e.g. σ from the RMS of ``y``.

    Parameters are those of :func:`output_sensitivities`, and ``block`` of
    :func:`gram_function`.

    Returns
    -------
    y : ndarray [..., N, ny]
        Noise-free outputs [SI].
    G : ndarray [..., ny, p, p]
        Per-channel Gram matrices [output unit² / (parameter unit × parameter unit)].
    """
    dt = _check_dt(dt)
    ub, thb, batched = broadcast_batch(model, u, theta)
    fn = _compiled(
        model,
        ("gram", dt, substeps, block),
        lambda: jax.jit(jax.vmap(gram_function(model, dt, substeps, block=block))),
    )
    y, G = call_split(
        fn, np.asarray(thb, dtype=float), np.asarray(ub, dtype=float), workers=workers
    )
    return (y, G) if batched else (y[0], G[0])


def theta_dependent_leaves(model: Model) -> list[bool]:
    """Which leaves of ``model.prepare(θ)`` vary with θ (exact-zero tangent test at two
    points of the prior box); the others are the vehicle's known constants."""
    lo, hi = model.prior_bounds()
    flags = None
    for frac in (0.3, 0.8):
        th = jnp.asarray(lo + frac * (hi - lo))
        _, tan = jax.jvp(model.prepare, (th,), (jnp.ones_like(th) + jnp.arange(th.size),))
        nz = [bool(np.any(np.asarray(t) != 0)) for t in jax.tree_util.tree_leaves(tan)]
        flags = nz if flags is None else [a or b for a, b in zip(flags, nz)]
    return flags


def _auto_block(model: Model) -> int:
    # Per-step outer products are cheapest for small Gram matrices (the sway model: 2 × 3 × 3);
    # for the 6-DOF model (9 × 30 × 30) updating G every step streams ~2 MB per chunk of the
    # batch through memory each step, and 30-step blocks contracted as matrix products
    # cost a third of that (bench/bench_fim.py).
    return 1 if model.n_outputs * model.n_parameters**2 <= 512 else 30


def gram_function(
    model: Model,
    dt: float,
    substeps: int = 1,
    *,
    block: int | None = None,
    reduce=None,
    states=(),
    biases=(),
):
    """The traced map (theta [p], u [N, m]) -> (y [N, ny], G [ny, p, p]) of one trajectory.

    Forward sensitivities step by step: the state and its tangents X = ∂x/∂θ [p, n] are
    carried through the RK4 scan, X_{i+1} the forward-mode derivative (``jax.jvp``,
    ``vmap``-ed over the p directions) of the same RK4 step as
    :func:`auv_excite.models.simulation.trajectory_function`, so the result is that of
    :func:`output_sensitivities` (the same discretised model) to round-off. The tangents of
    ``model.prepare(θ)`` are computed once per trajectory; its leaves that do not depend
    on θ (:func:`theta_dependent_leaves`) carry none.

    The Gram matrices G_c = Σ_i s_icᵀ s_ic (s_ic = ∂y_ic/∂θ) are accumulated inside the
    scan: every step (``block=1``), or from the ``block`` steps' sensitivities at a time,
    as one batched matrix product (default: 1 for small models, 30 for the 6-DOF model).

    ``reduce = (init, update)`` folds the outputs into ``update(acc, y_i)`` inside the scan
    instead of stacking them (statistics such as Σ y² or max |y|, for a designer that
    evaluates thousands of trajectories); the map then returns (acc, G).

    ``states`` (indices into the state) and ``biases`` (indices into the outputs) append
    nuisance directions after θ, in that order: the initial values of those states (their
    tangents start at the unit vectors, the parameters' at zero) and constant offsets of
    those outputs (∂y_c/∂b = 1 on its own channel). G is then
    [ny, p + len(states) + len(biases), ...], the Gram matrices of the output-error fit
    that estimates them too (:func:`~auv_excite.models.nuisances.nuisance_sensitivities`).
    """
    if block is None:
        block = _auto_block(model)
    if not (isinstance(block, int) and block >= 1):
        raise ValueError(f"block must be an int >= 1 [steps], got {block!r}")
    x0 = jnp.asarray(model.x0, dtype=float)
    ny, p = model.n_outputs, model.n_parameters
    states, biases = [int(i) for i in states], [int(c) for c in biases]
    n_x0, n_b = len(states), len(biases)
    nq = p + n_x0  # directions carried through the scan; the offsets' are constant
    one_hot = np.zeros((ny, n_b))
    one_hot[biases, np.arange(n_b)] = 1.0
    varying = theta_dependent_leaves(model)
    treedef = jax.tree_util.tree_structure(model.prepare(jnp.asarray(model.theta_nominal)))

    def split(aux):
        leaves = jax.tree_util.tree_leaves(aux)
        var = [lf for lf, v in zip(leaves, varying) if v]
        return var, [lf for lf, v in zip(leaves, varying) if not v]

    def merge(var, const):
        it_v, it_c = iter(var), iter(const)
        return jax.tree_util.tree_unflatten(
            treedef, [next(it_v) if v else next(it_c) for v in varying]
        )

    def step(x, ui, aux):
        y = model.observe(x, ui, aux)
        return rk4_step(lambda s, v: model.rhs(s, v, aux), x, ui, dt, substeps), y

    def trajectory(theta, u):
        var, dvar = jax.vmap(
            lambda e: jax.jvp(lambda th: split(model.prepare(th))[0], (theta,), (e,)),
            out_axes=(None, 0),
        )(jnp.eye(nq, p, dtype=theta.dtype))  # the initial states' directions: no dθ
        const = split(model.prepare(theta))[1]
        dx0 = jnp.zeros((nq, x0.size))
        if n_x0:
            dx0 = dx0.at[p + jnp.arange(n_x0), jnp.asarray(states, dtype=int)].set(1.0)

        def one_step(carry, ui):
            x, dx, i = carry

            def tangent(dxj, dvarj):
                return jax.jvp(
                    lambda xx, vv: step(xx, ui, merge(vv, const)), (x, var), (dxj, dvarj)
                )

            with fenced(i >= 0):  # the models' fusion boundaries (see _jax.fence)
                (xn, y), (dxn, dy) = jax.vmap(tangent, out_axes=((None, None), (0, 0)))(dx, dvar)
            s = dy.T if not n_b else jnp.concatenate([dy.T, one_hot], axis=1)
            return (xn, dxn, i + 1), (y, s)  # s: [ny, nq + n_b]

        def fold(acc, y):
            return (None, y) if reduce is None else (reduce[1](acc, y), None)

        def outer_products(carry, ui):
            state, G, acc = carry
            state, (y, s) = one_step(state, ui)
            acc, y = fold(acc, y)
            return (state, G + s[:, :, None] * s[:, None, :], acc), y

        def step_fold(carry, ui):
            state, acc = carry
            state, (y, s) = one_step(state, ui)
            acc, y = fold(acc, y)
            return (state, acc), (y, s)

        def blocked(carry, ub):
            state, G, acc = carry
            (state, acc), (ys, ss) = jax.lax.scan(step_fold, (state, acc), ub)  # ss [K, ny, p]
            d = jnp.transpose(ss, (1, 0, 2))  # [ny, K, p]
            return (state, G + jnp.einsum("ikp,ikq->ipq", d, d), acc), ys

        acc0 = None if reduce is None else reduce[0]
        r = nq + n_b
        carry = ((x0, dx0, jnp.int32(0)), jnp.zeros((ny, r, r)), acc0)
        N = u.shape[0]
        if block == 1:
            carry, y = jax.lax.scan(outer_products, carry, u)
        else:
            q = N // block
            parts = []
            if q:
                carry, yb = jax.lax.scan(blocked, carry, u[: q * block].reshape(q, block, -1))
                parts.append(None if yb is None else yb.reshape(q * block, ny))
            if N - q * block:
                carry, yt = blocked(carry, u[q * block :])
                parts.append(yt)
            if reduce is None:
                y = jnp.concatenate(parts) if parts else jnp.zeros((0, ny))
        return (y if reduce is None else carry[2]), carry[1]

    return trajectory


def _solve_ivp_outputs(model: Model, u: np.ndarray, dt: float, theta: np.ndarray) -> np.ndarray:
    """Outputs at the samples from ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10), ZOH input.

    Integrated piece by piece between the samples where the input changes, restarting
    at each switch, as a careful user of an adaptive integrator would: stepping across
    the input's jumps instead costs the error control hundreds of rejected steps per
    switch. The rhs is the jitted ``model.dynamics``, called from Python per evaluation.
    """

    rhs = _compiled(model, "rhs_jit", lambda: jax.jit(model.dynamics))
    out = _compiled(model, "out_jit", lambda: jax.jit(model.outputs))
    N = u.shape[0]
    t = dt * np.arange(N)
    th = jnp.asarray(theta)
    starts = np.concatenate([[0], 1 + np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1))])
    ends = np.concatenate([starts[1:], [N]])
    xs = np.empty((N, model.n_states))
    x = np.asarray(model.x0, dtype=float)
    for a, b in zip(starts, ends):
        ua = jnp.asarray(u[a])

        def fun(_t, xx, ua=ua):
            return np.asarray(rhs(jnp.asarray(xx), ua, th))

        t_end = t[b] if b < N else t[-1]
        xs[a] = x
        if t_end > t[a]:
            sol = solve_ivp(fun, (t[a], t_end), x, t_eval=t[a + 1 : b + 1], rtol=1e-8, atol=1e-10)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed on [{t[a]}, {t_end}] s: {sol.message}")
            xs[a + 1 : b] = sol.y[:, : b - a - 1].T
            x = sol.y[:, -1]
    return np.stack([np.asarray(out(jnp.asarray(xs[i]), u[i], th)) for i in range(N)])


def output_sensitivities_fd(
    model: Model,
    u,
    dt: float,
    theta=None,
    *,
    rel_step: float = 1e-4,
    integrator: str = "rk4",
    substeps: int = 1,
):
    """Central finite-difference sensitivities of whole trajectories (paper Eq. 7).

    Parameters
    ----------
    model, u, dt, theta, substeps
        As :func:`output_sensitivities` (``u`` and ``theta`` unbatched here).
    rel_step : float
        δθ_j = rel_step · max(|θ_j|, 1e-8) [-].
    integrator : {"rk4", "solve_ivp"}
        The batched RK4 of this package, or scipy's ``solve_ivp`` per trajectory.

    Returns ``(y [N, ny], S [N, ny, p])``, 2p + 1 trajectories.
    """
    if integrator not in ("rk4", "solve_ivp"):
        raise ValueError(f"integrator must be 'rk4' or 'solve_ivp', got {integrator!r}")
    if not (0 < rel_step < 1):
        raise ValueError(f"rel_step must be in (0, 1), got {rel_step}")
    dt = _check_dt(dt)
    ub, thb, batched = broadcast_batch(model, u, theta)
    if batched and (ub.shape[0] > 1):
        raise ValueError("output_sensitivities_fd takes one trajectory (no batch axis)")
    u1, th = np.array(ub[0]), np.array(thb[0])
    p = th.size
    h = rel_step * np.maximum(np.abs(th), 1e-8)
    thetas = np.concatenate([th[None], th + np.diag(h), th - np.diag(h)])
    if integrator == "rk4":
        ys = simulate(model, u1, dt, thetas, substeps=substeps).y
    else:
        ys = np.stack([_solve_ivp_outputs(model, u1, dt, t) for t in thetas])
    S = (ys[1 : p + 1] - ys[p + 1 :]) / (2.0 * h[:, None, None])
    return ys[0], np.moveaxis(S, 0, -1)
