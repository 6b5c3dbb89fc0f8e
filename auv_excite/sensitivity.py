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
from .simulation import _check_dt, _compiled, broadcast_batch, simulate, trajectory_function

__all__ = ["output_sensitivities", "output_sensitivities_fd"]


def output_sensitivities(model: Model, u, dt: float, theta=None, *, substeps: int = 1):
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
    y, S = fn(jnp.asarray(thb), jnp.asarray(ub))
    y, S = np.asarray(y), np.asarray(S)
    return (y, S) if batched else (y[0], S[0])


def _solve_ivp_outputs(model: Model, u: np.ndarray, dt: float, theta: np.ndarray) -> np.ndarray:
    """Outputs at the samples from ``solve_ivp`` (RK45) with the ZOH input."""
    from scipy.integrate import solve_ivp

    rhs = _compiled(model, "rhs_jit", lambda: jax.jit(model.dynamics))
    out = _compiled(model, "out_jit", lambda: jax.jit(model.outputs))
    N = u.shape[0]
    t = dt * np.arange(N)
    th = jnp.asarray(theta)

    def fun(ti, x):
        i = min(int(ti / dt + 1e-9), N - 1)
        return np.asarray(rhs(jnp.asarray(x), jnp.asarray(u[i]), th))

    sol = solve_ivp(fun, (0.0, t[-1]), model.x0, t_eval=t, rtol=1e-8, atol=1e-10, max_step=dt)
    return np.stack([np.asarray(out(jnp.asarray(sol.y[:, i]), u[i], th)) for i in range(N)])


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
