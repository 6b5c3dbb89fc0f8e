"""Output sensitivities ∂y_i/∂θ of whole trajectories.

Two methods, with a test that they agree (``tests/test_sensitivity.py``):

- :func:`output_sensitivities` — exact, the default: forward-mode automatic
  differentiation (``jax.jacfwd``) through the RK4 ``lax.scan`` of
  :mod:`auv_excite.simulation`, ``vmap``-ed over the batch. This is the derivative of
  the discretised model, i.e. the forward sensitivity equations (paper Eq. 6) integrated
  with the same RK4 scheme, with no Jacobian derived by hand.
- :func:`output_sensitivities_fd` — the paper's reference (Eq. 7): central differences
  of whole trajectories, ``(y(θ+δθ_j) − y(θ−δθ_j)) / (2 δθ_j)``, with δθ_j relative to
  |θ_j|; either through the same RK4 (``integrator="rk4"``, batched) or through
  ``scipy.integrate.solve_ivp`` one trajectory at a time (``integrator="solve_ivp"``,
  the paper's way, used as the benchmark baseline).
"""

from __future__ import annotations

import numpy as np

from ._jax import jax, jnp
from .models import Model
from .simulation import (
    _check_dt,
    _compiled,
    broadcast_batch,
    call_split,
    simulate,
    trajectory_function,
)

__all__ = ["output_gram", "output_sensitivities", "output_sensitivities_fd"]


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
        :func:`auv_excite.simulation.call_split`).

    Returns
    -------
    y : ndarray [..., N, ny]
        Noise-free outputs [SI].
    S : ndarray [..., N, ny, p]
        ∂y/∂θ [output unit / parameter unit].
    """
    return _exact(model, u, dt, theta, substeps, "sens", lambda S: S, workers)


def _exact(model: Model, u, dt, theta, substeps: int, name: str, contract, workers=None):
    """Run jacfwd through the RK4 scan, batched; ``contract(S [N, ny, p])`` is applied
    inside the compiled call (the identity, or a reduction such as the Gram matrices)."""
    dt = _check_dt(dt)
    ub, thb, batched = broadcast_batch(model, u, theta)

    def build():
        traj = trajectory_function(model, dt, substeps)

        def one(theta, u):
            def f(th):
                y = traj(th, u)[1]
                return y, y

            S, y = jax.jacfwd(f, has_aux=True)(theta)
            return y, contract(S)

        return jax.jit(jax.vmap(one))

    fn = _compiled(model, (name, dt, substeps), build)
    y, out = call_split(
        fn, np.asarray(thb, dtype=float), np.asarray(ub, dtype=float), workers=workers
    )
    return (y, out) if batched else (y[0], out[0])


def output_gram(
    model: Model, u, dt: float, theta=None, *, substeps: int = 1, workers: int | None = None
):
    """Outputs and the per-channel Gram matrices of the exact sensitivities.

    G_c = Σ_i (∂y_ic/∂θ)ᵀ (∂y_ic/∂θ), contracted inside the same compiled call as the
    sensitivities, so that S [..., N, ny, p] never reaches numpy. For a noise model with
    independent channels (MODEL.md §8) the Fisher information is then
    M = Σ_c G_c / σ_c² (paper Eq. 5) for any σ, e.g. σ from the RMS of ``y``.

    Parameters are those of :func:`output_sensitivities`.

    Returns
    -------
    y : ndarray [..., N, ny]
        Noise-free outputs [SI].
    G : ndarray [..., ny, p, p]
        Per-channel Gram matrices [output unit² / (parameter unit × parameter unit)].
    """
    return _exact(model, u, dt, theta, substeps, "gram", _gram, workers)


def _gram(S):
    return jnp.einsum("nip,niq->ipq", S, S)


def _solve_ivp_outputs(model: Model, u: np.ndarray, dt: float, theta: np.ndarray) -> np.ndarray:
    """Outputs at the samples from ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10), ZOH input.

    Integrated piece by piece between the samples where the input changes, restarting
    at each switch, as a careful user of an adaptive integrator would: stepping across
    the input's jumps instead costs the error control hundreds of rejected steps per
    switch. The rhs is the jitted ``model.dynamics``, called from Python per evaluation.
    """
    from scipy.integrate import solve_ivp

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
