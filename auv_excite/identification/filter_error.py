"""The filter-error method: maximum likelihood with a Kalman filter inside (process noise).

Under process noise (:mod:`auv_excite.models.process_noise`) the simulated outputs of the
output-error method drift away from the measured ones by more than the measurement noise,
and its estimates and intervals go wrong. The filter-error method (Jategaonkar 2015,
*Flight Vehicle System Identification*, ch. 5; Maine & Iliff 1986, NASA RP-1168 ch. 5)
runs a Kalman filter through the data for every trial parameter set and maximises the
likelihood of its innovations,

    J(φ) = ½ Σ_k (e_kᵀ B_k⁻¹ e_k + log det B_k),   e_k = z_k − ŷ_k|k−1,   B_k = Cov e_k,

over φ = (θ, V, R): the derivatives θ, the process-noise variance V = q² of the sway force
``Y_w`` [N²], and, when not given, the measurement variances R = σ² per output.

The filter is an extended Kalman filter of the discrete model (RK4, inputs and forces held
over each sample period, MODEL.md §6) with the state augmented by the disturbance forces,
whose first-order low-pass (corner ``cutoff`` [rad/s], known) is part of the model:

    s = [x; w],   x_{k+1} = RK4(x_k, u_k, w_k),   w_{k+1} = a w_k + sqrt(1 − a²) q s ε_k,

linearised about the filtered trajectory at every sample (time-varying gain; the
nonlinear sway model has no single steady state). The filter starts from the known
initial state and stationary forces. At V = 0 the gain is zero, e_k = z_k − y_k(θ) and
B_k = R: J is the output-error cost plus a constant, and the estimates are output error's.

J is minimised by Fisher scoring with Levenberg–Marquardt damping (Gauss–Newton on the
innovations, the log-determinant's curvature included), with the exact gradient and
information from forward-mode autodiff through the whole filter (the gain's dependence
on φ included):

    g_i = Σ_k eᵀB⁻¹ ∂_i e + ½ tr(B⁻¹ ∂_i B) − ½ eᵀ B⁻¹ ∂_i B B⁻¹ e,
    M_ij = Σ_k ∂_i eᵀ B⁻¹ ∂_j e + ½ tr(B⁻¹ ∂_i B B⁻¹ ∂_j B),

V and R kept non-negative (an active bound is held while the gradient pushes into it).
The Cramér–Rao bound is ``sqrt(diag M⁻¹)`` of the innovations' information at the
estimate, of θ jointly with V (and R): the derivatives' bound accounts for the
process-noise intensity being estimated.

With ``nuisances`` (:class:`~auv_excite.models.nuisances.Nuisances`) φ also holds the
estimated initial states (the filter's initial mean), current components (the model in
that constant current) and output offsets (subtracted from every innovation), after V,
in the order of ``Nuisances.names``; known ones are used as given. Their bounds are of
the same joint information.

Offered for the sway model (proved by ``tests/test_filter_error.py``); the code is
generic in the model and runs on the 6-DOF one too, without a Monte Carlo proof there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.models.base import Model
from auv_excite.models.current import current_components
from auv_excite.models.nuisances import Nuisances
from auv_excite.models.process_noise import (
    force_shape,
    forced_functions,
    markov_coefficient,
    process_output_variance,
)
from auv_excite.models.simulation import _compiled, simulate

__all__ = [
    "FilterErrorError",
    "FilterErrorFit",
    "filter_error_cost",
    "filter_error_information",
    "fit_filter_error",
    "innovations",
]


class FilterErrorError(AuvExciteError):
    """Options the filter-error method cannot use."""


def _layout(model: Model, nuisances: Nuisances | None, in_current: bool) -> tuple:
    """What the filter estimates besides (θ, V), as a hashable key: the indices of the
    estimated initial states, current components and output biases, and whether the
    vehicle moves in a current (given, known or estimated)."""
    if nuisances is None or not nuisances.chosen:
        return ((), (), (), in_current)
    states, outs = list(model.state_names), list(model.output_names)
    comps = list(model.current_components)
    return (
        tuple(states.index(n) for n in nuisances.estimated_states(model)),
        tuple(comps.index(n) for n in nuisances.estimated_current(model)),
        tuple(outs.index(n) for n in nuisances.estimated_biases(model)),
        in_current,
    )


def _filter_function(model: Model, dt: float, substeps: int, cutoff: float, n_r: int,
                     layout: tuple = ((), (), (), False)):  # fmt: skip
    """The traced map ``(phi, u, z, x0, r, c) -> (e [N, ny], B [N, ny, ny])`` of the EKF.

    ``phi`` = (θ [p], V [1], the nuisances of ``layout`` (:func:`_layout`: initial states,
    current components, output biases), and R [ny] when ``n_r``); ``r`` [ny] is R when it
    is not in phi, ``x0`` [n] the initial state and ``c`` the current [model components]
    where phi does not replace them.
    """
    p, nx, ny = model.n_parameters, model.n_states, model.n_outputs
    i_x0, i_cur, i_bias = (np.asarray(ix, dtype=int) for ix in layout[:3])
    in_current = layout[3]
    k0 = p + 1  # phi[k0:k1] initial states, [k1:k2] current, [k2:k3] biases, [k3:] R
    k1 = k0 + i_x0.size
    k2 = k1 + i_cur.size
    k3 = k2 + i_bias.size
    shape = jnp.asarray(force_shape(model) ** 2)
    nf = int(shape.size)
    a = markov_coefficient(cutoff, dt)
    step, observe = forced_functions(model, dt, substeps)
    eye = jnp.eye(nx + nf)

    def run(phi, u, z, x0, r, c):
        theta, var = phi[:p], phi[p]
        R = jnp.diag(phi[k3 : k3 + ny] if n_r else r)
        x0 = x0.at[i_x0].set(phi[k0:k1]) if i_x0.size else x0
        bias = jnp.zeros(ny).at[i_bias].set(phi[k2:k3]) if i_bias.size else jnp.zeros(ny)
        if in_current:
            aux = model.prepare(theta, c.at[i_cur].set(phi[k1:k2]) if i_cur.size else c)
        else:
            aux = model.prepare(theta)
        Qw = (1.0 - a * a) * var * jnp.diag(shape)
        Q = jnp.zeros((nx + nf, nx + nf)).at[nx:, nx:].set(Qw)

        def h(s, ui):
            return observe(s[:nx], ui, s[nx:], aux)

        def f(s, ui):
            return jnp.concatenate([step(s[:nx], ui, s[nx:], aux), a * s[nx:]])

        def one(carry, inp):
            s, P = carry  # predicted state and covariance
            ui, zi = inp
            H = jax.jacfwd(h)(s, ui)
            e = zi - h(s, ui) - bias
            B = H @ P @ H.T + R
            K = jnp.linalg.solve(B, H @ P).T  # P Hᵀ B⁻¹ (B, P symmetric)
            IKH = eye - K @ H
            Pu = IKH @ P @ IKH.T + K @ R @ K.T  # Joseph form
            su = s + K @ e
            F = jax.jacfwd(f)(su, ui)
            Pn = F @ Pu @ F.T + Q
            return (f(su, ui), 0.5 * (Pn + Pn.T)), (e, B)

        s0 = jnp.concatenate([x0, jnp.zeros(nf)])
        P0 = jnp.zeros((nx + nf, nx + nf)).at[nx:, nx:].set(var * jnp.diag(shape))
        return jax.lax.scan(one, (s0, P0), (u, z))[1]

    return run


def _kernels(model: Model, dt: float, substeps: int, cutoff: float, n_r: int,
             layout: tuple = ((), (), (), False)):  # fmt: skip
    """Jitted (cost, scoring) of the filter: ``cost(phi, u, z, x0, r, c) -> J`` and
    ``scoring(...) -> (J, g [q], M [q, q], e [N, ny])``."""

    def build():
        run = _filter_function(model, dt, substeps, cutoff, n_r, layout)

        def cost_of(e, B):
            L = jnp.linalg.cholesky(B)
            y = jax.scipy.linalg.solve_triangular(L, e[..., None], lower=True)[..., 0]
            logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)))
            return 0.5 * (jnp.sum(y * y) + logdet)

        def cost(phi, u, z, x0, r, c):
            return cost_of(*run(phi, u, z, x0, r, c))

        def scoring(phi, u, z, x0, r, c):
            def f(ph):
                out = run(ph, u, z, x0, r, c)
                return out, out

            (de, dB), (e, B) = jax.jacfwd(f, has_aux=True)(phi)
            Binv = jnp.linalg.inv(B)
            Be = jnp.einsum("kij,kj->ki", Binv, e)  # B⁻¹ e
            BdB = jnp.einsum("kij,kjlq->kilq", Binv, dB)  # B⁻¹ ∂B
            g = (
                jnp.einsum("ki,kiq->q", Be, de)
                + 0.5 * jnp.einsum("kiiq->q", BdB)
                - 0.5 * jnp.einsum("ki,kijq,kj->q", Be, dB, Be)
            )
            M = jnp.einsum("kiq,kij,kjr->qr", de, Binv, de) + 0.5 * jnp.einsum(
                "kijq,kjir->qr", BdB, BdB
            )
            return cost_of(e, B), g, 0.5 * (M + M.T), e

        return jax.jit(cost), jax.jit(scoring)

    key = ("filter_error", float(dt), int(substeps), float(cutoff), n_r, layout)
    return _compiled(model, key, build)


def _phi(model, theta, variance, sigma, estimate_r, eta=()):
    theta = np.asarray(theta, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    parts = [theta, [float(variance)], np.asarray(eta, dtype=float)]
    parts += [sigma**2] if estimate_r else []
    return np.concatenate(parts), (np.zeros(model.n_outputs) if estimate_r else sigma**2)


@dataclass(frozen=True)
class _Sea:
    """What the filter takes from the nuisances: the data with the known offsets taken
    off, the initial state, the current [model components], the layout key and the
    nuisances' values where the caller gives none (their starts)."""

    z: np.ndarray
    x0: np.ndarray
    current: np.ndarray
    layout: tuple
    names: tuple
    eta: np.ndarray


def _sea(model, z, x0, nuisances, current, values=None) -> _Sea:
    z = np.asarray(z, dtype=float)
    chosen = nuisances is not None and nuisances.chosen
    known = current if current is not None or not chosen else nuisances.known_current(model)
    c = np.zeros(max(len(model.current_components), 1))
    if known is not None:  # a current given, or the nuisances' (known or estimated)
        c = np.asarray(current_components(model, known), dtype=float)
    layout = _layout(model, nuisances, known is not None)
    names, eta = (), np.zeros(0)
    if chosen:
        nuisances.check(model)
        z = z - nuisances.known_bias(model)
        names = nuisances.names(model)
        eta = nuisances.start(model, z)
        if x0 is None:
            x0 = nuisances.initial_state(model, z)
        else:  # the estimated states start where the given x0 says
            eta[: len(layout[0])] = np.asarray(x0, dtype=float)[list(layout[0])]
    if values is not None:
        eta = np.asarray(values, dtype=float)
        if eta.shape != (len(names),):
            raise FilterErrorError(
                f"nuisance values: expected {len(names)} ({list(names)}), got {eta.shape}"
            )
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    return _Sea(z, x0, c, layout, names, eta)


def _current_of(sea: _Sea):
    """The current of ``sea`` for :func:`simulate` (None in still water)."""
    return sea.current if sea.layout[3] else None


def _arrays(model, u, sea: _Sea):
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    return jnp.asarray(u), jnp.asarray(sea.z), jnp.asarray(sea.x0)


def filter_error_cost(model: Model, u, z, dt: float, theta, variance: float, sigma, *,
                      cutoff: float = 2.0, x0=None, substeps: int = 1, nuisances=None,
                      nuisance_values=None, current=None) -> float:  # fmt: skip
    """The negative log-likelihood J of the innovations (module doc), up to a constant.

    Parameters
    ----------
    model : Model
    u : array_like [N, m]
        Inputs [SI].
    z : array_like [N, ny]
        Measured outputs [SI].
    dt : float
        Sample period [s].
    theta : array_like [p]
        Parameters [SI].
    variance : float
        Process-noise variance V = q² of ``Y_w`` [N²].
    sigma : array_like [ny]
        Measurement noise std per output [output units].
    cutoff : float
        Corner of the forces' low-pass [rad/s].
    x0 : array_like [n], optional
        Initial state [SI] (its estimated entries replaced); default the nuisances'
        :meth:`~auv_excite.models.nuisances.Nuisances.initial_state`, else ``model.x0``.
    substeps : int
        RK4 steps per sample period.
    nuisances : Nuisances, optional
        Initial states, output offsets and current components estimated with θ and V
        (the order of ``Nuisances.names``), and the known ones; default none.
    nuisance_values : array_like [k], optional
        Their values [SI]; default their starts (``Nuisances.start``).
    current : array_like [3] or [k], optional
        The current the vehicle moves in [m/s] (NED or the model's components), its
        estimated components replaced; default the nuisances' known current.
    """
    sea = _sea(model, z, x0, nuisances, current, nuisance_values)
    phi, r = _phi(model, theta, variance, sigma, False, sea.eta)
    cost, _ = _kernels(model, dt, substeps, cutoff, 0, sea.layout)
    return float(cost(jnp.asarray(phi), *_arrays(model, u, sea), jnp.asarray(r),
                      jnp.asarray(sea.current)))  # fmt: skip


def filter_error_information(model: Model, u, z, dt: float, theta, variance: float, sigma,
                             *, cutoff: float = 2.0, x0=None, substeps: int = 1,
                             estimate_sigma: bool = False, nuisances=None,
                             nuisance_values=None, current=None):  # fmt: skip
    """Cost J, its exact gradient g and the innovations' Fisher information M at
    φ = (θ, V, the nuisances[, σ²]) (module doc; arguments as :func:`filter_error_cost`).

    Returns
    -------
    cost : float
    gradient : ndarray [q]
        ∂J/∂φ [1 / φ units].
    fim : ndarray [q, q]
        [1 / (φ_i φ_j units)]; q = p + 1 + k (k nuisances), and ny more with
        ``estimate_sigma``.
    """
    sea = _sea(model, z, x0, nuisances, current, nuisance_values)
    phi, r = _phi(model, theta, variance, sigma, estimate_sigma, sea.eta)
    _, scoring = _kernels(model, dt, substeps, cutoff,
                          model.n_outputs if estimate_sigma else 0, sea.layout)  # fmt: skip
    J, g, M, _ = scoring(jnp.asarray(phi), *_arrays(model, u, sea), jnp.asarray(r),
                         jnp.asarray(sea.current))  # fmt: skip
    return float(J), np.asarray(g), np.asarray(M)


def innovations(model: Model, u, z, dt: float, theta, variance: float, sigma, *,
                cutoff: float = 2.0, x0=None, substeps: int = 1, nuisances=None,
                nuisance_values=None, current=None):  # fmt: skip
    """The filter's innovations e [N, ny] and their covariances B [N, ny, ny] [output
    units, squared] (arguments as :func:`filter_error_cost`)."""
    sea = _sea(model, z, x0, nuisances, current, nuisance_values)
    phi, r = _phi(model, theta, variance, sigma, False, sea.eta)
    run = _compiled(
        model,
        ("innovations", float(dt), int(substeps), float(cutoff), sea.layout),
        lambda: jax.jit(_filter_function(model, dt, substeps, cutoff, 0, sea.layout)),
    )
    e, B = run(jnp.asarray(phi), *_arrays(model, u, sea), jnp.asarray(r),
               jnp.asarray(sea.current))  # fmt: skip
    return np.asarray(e), np.asarray(B)


@dataclass(frozen=True)
class FilterErrorFit:
    """What :func:`fit_filter_error` returns.

    Attributes
    ----------
    theta, crlb_std : ndarray [p]
        Estimates [SI] and their Cramér–Rao std (of the innovations' joint information).
    variance, variance_crlb_std : float
        Process-noise variance V of ``Y_w`` [N²] and its Cramér–Rao std [N²].
    sigma : ndarray [ny]
        Measurement noise std, given or estimated [output units].
    sigma_estimated : bool
    fim : ndarray [q, q]
        Information of (θ, V, the nuisances[, σ²]) at the estimate.
    cost : float
        J at the estimate [-].
    innovation_rms : ndarray [ny]
        RMS of the innovations per output [output units].
    iterations, evaluations : int
        Scoring iterations (information evaluations) and cost evaluations.
    converged : bool
    message : str
    nuisance_names : tuple of str
        The nuisances estimated with θ and V (``x0_<state>``, ``current_<component>``,
        ``bias_<output>``), in ``fim``'s order after V.
    nuisances, nuisance_crlb_std : ndarray [k]
        Their estimates and Cramér–Rao stds [state, m/s or output units].
    """

    theta: np.ndarray
    crlb_std: np.ndarray
    variance: float
    variance_crlb_std: float
    sigma: np.ndarray
    sigma_estimated: bool
    fim: np.ndarray
    cost: float
    innovation_rms: np.ndarray
    iterations: int
    evaluations: int
    converged: bool
    message: str
    nuisance_names: tuple = ()
    nuisances: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nuisance_crlb_std: np.ndarray = field(default_factory=lambda: np.zeros(0))


def fit_filter_error(model: Model, u, z, dt: float, *, theta0, sigma=None, variance0=None,
                     cutoff: float = 2.0, x0=None, substeps: int = 1, tol: float = 1e-9,
                     max_iterations: int = 100, nuisances=None,
                     current=None) -> FilterErrorFit:  # fmt: skip
    """Minimise J over (θ, V, the nuisances[, σ²]) by damped Fisher scoring (module doc).

    Parameters
    ----------
    model : Model
    u, z : array [N, m], [N, ny]
        Inputs and measured outputs [SI], already checked.
    dt : float
        Sample period [s].
    theta0 : array [p]
        Start [SI].
    sigma : array [ny], optional
        Measurement noise std [output units]; estimated (R among the unknowns) when None.
    variance0 : float, optional
        Start of V [N²]; default that of a process-to-measurement output variance ratio
        of 0.1 at ``theta0``.
    cutoff : float
        Corner of the forces' low-pass [rad/s] (known).
    x0 : array [n], optional
        Initial state [SI]; the estimated states start from its entries. Default as
        :func:`filter_error_cost`.
    substeps : int
        RK4 steps per sample period.
    nuisances : Nuisances, optional
        Initial states, output offsets and current components estimated too, starting
        from ``Nuisances.start`` (the states from ``x0`` where given); their CRLB is of
        the joint information. Default none.
    current : array_like, optional
        As :func:`filter_error_cost`.
    tol : float
        Convergence when the Newton decrement gᵀ M⁻¹ g of the free unknowns, or the
        relative cost change of an accepted step, falls below this [-].
    max_iterations : int
        Most scoring iterations.
    """
    if not (np.isfinite(cutoff) and cutoff > 0):
        raise FilterErrorError(
            f"cutoff: expected a positive corner frequency [rad/s] of the process noise, got "
            f"{cutoff}"
        )
    p, ny = model.n_parameters, model.n_outputs
    theta0 = np.asarray(theta0, dtype=float)
    sea = _sea(model, z, x0, nuisances, current)
    k = len(sea.names)
    z = sea.z
    estimate_r = sigma is None
    if estimate_r:
        c = _current_of(sea)
        y0 = simulate(model, u, dt, theta0, substeps=substeps, x0=sea.x0, current=c).y
        sigma0 = np.sqrt(np.mean((np.asarray(z) - y0) ** 2, axis=0))
        sigma0 = np.where(np.isfinite(sigma0) & (sigma0 > 0), sigma0, 1.0)
    else:
        sigma0 = np.asarray(sigma, dtype=float)
    unit = float(np.mean(process_output_variance(model, dt, theta0, cutoff, len(z)) / sigma0**2))
    v_ref = 1.0 / unit if np.isfinite(unit) and unit > 0 else 1.0
    if variance0 is None:
        variance0 = 0.1 * v_ref
    phi, r = _phi(model, theta0, variance0, sigma0, estimate_r, sea.eta)
    nominal = model.theta_nominal
    n_scale = nuisances.scale(model, z, sea.eta) if k else []
    scale = np.concatenate(
        [np.where(np.abs(nominal) > 0, np.abs(nominal), 1.0), [v_ref], n_scale]
        + ([sigma0**2] if estimate_r else [])
    )
    lower = np.concatenate([np.full(p, -np.inf), [0.0], np.full(k, -np.inf)]
                           + ([1e-12 * sigma0**2] if estimate_r else []))  # fmt: skip
    cost_fn, scoring = _kernels(model, dt, substeps, cutoff, ny if estimate_r else 0,
                                sea.layout)  # fmt: skip
    ua, za, xa = _arrays(model, u, sea)
    ra, ca = jnp.asarray(r), jnp.asarray(sea.current)

    def cost(ph):
        c = float(cost_fn(jnp.asarray(ph), ua, za, xa, ra, ca))
        return c if np.isfinite(c) else np.inf

    def score(ph):
        J, g, M, e = scoring(jnp.asarray(ph), ua, za, xa, ra, ca)
        return float(J), np.asarray(g) * scale, np.asarray(M) * np.outer(scale, scale), e

    J, g, M, e = score(phi)
    evaluations, iterations = 1, 1
    lam, converged, message = 1e-3, False, "iteration limit reached"
    if not np.isfinite(J):
        message = "the filter is not finite at the starting point"
        max_iterations = 0
    while iterations <= max_iterations:
        bound = (phi <= lower) & (g > 0)  # held at a bound the gradient pushes into
        free = ~bound
        Mf, gf = M[np.ix_(free, free)], g[free]
        try:
            decrement = float(gf @ np.linalg.solve(Mf, gf))
        except np.linalg.LinAlgError:
            message = "the information of the innovations is singular"
            break
        if decrement < tol:
            converged, message = True, "Newton decrement below tolerance"
            break
        accepted = False
        while lam < 1e12:
            step = np.zeros_like(phi)
            try:
                step[free] = -np.linalg.solve(Mf + lam * np.diag(np.diag(Mf)), gf)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = np.maximum(phi + step * scale, lower)
            Jt = cost(trial)
            evaluations += 1
            if Jt <= J:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = decrement < 1e3 * tol
            message = "no step lowers the cost" + (" (at the minimum)" if converged else "")
            break
        change = (J - Jt) / max(1.0, abs(J))
        phi = trial
        J, g, M, e = score(phi)
        evaluations += 1
        iterations += 1
        lam = max(lam / 10.0, 1e-9)
        if change < tol * 1e-3:
            converged, message = True, "relative cost change below tolerance"
            break
    fim = M / np.outer(scale, scale)
    try:
        cov = np.linalg.inv(fim)
        crlb = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    except np.linalg.LinAlgError:
        crlb = np.full(phi.size, np.nan)
    bounds = np.concatenate([crlb[:p], crlb[p + 1 : p + 1 + k]])  # θ and the nuisances
    finite = bool(np.all(np.isfinite(phi)) and np.all(np.isfinite(bounds)) and np.isfinite(J))
    if converged and not finite:
        converged, message = False, "the information at the estimate is singular; " + message
    sig = np.sqrt(phi[p + 1 + k :]) if estimate_r else np.asarray(sigma0, dtype=float)
    return FilterErrorFit(
        theta=phi[:p].copy(),
        crlb_std=crlb[:p],
        variance=float(phi[p]),
        variance_crlb_std=float(crlb[p]),
        sigma=sig,
        sigma_estimated=estimate_r,
        fim=fim,
        cost=J,
        innovation_rms=np.sqrt(np.mean(np.asarray(e) ** 2, axis=0)),
        iterations=iterations,
        evaluations=evaluations,
        converged=converged,
        message=message,
        nuisance_names=sea.names,
        nuisances=phi[p + 1 : p + 1 + k].copy(),
        nuisance_crlb_std=crlb[p + 1 : p + 1 + k],
    )
