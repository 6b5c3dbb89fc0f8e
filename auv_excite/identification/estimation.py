"""Output-error maximum-likelihood estimation of the identified parameters.

The output-error method (Jategaonkar 2015, ch. 4; Klein & Morelli 2006, §6.2; SIDPAC's
``oe``): with measured outputs ``z_i`` and simulated outputs ``y_i(θ)`` of the discrete
model (RK4, zero-order-hold input, MODEL.md §6), and white Gaussian noise of known
standard deviation ``σ`` per output channel, the negative log-likelihood is, up to a
constant,

    J(θ) = ½ Σ_i Σ_c ((y_ic(θ) − z_ic) / σ_c)²,

minimised here by Levenberg–Marquardt (``scipy.optimize.least_squares``, MINPACK) on the
weighted residuals with the exact Jacobian ``∂y/∂θ / σ`` from
:func:`auv_excite.models.sensitivity.output_sensitivities` (forward-mode autodiff), not finite
differences. The parameters are scaled by ``|θ_nominal|`` (the solver sees
``θ_j / |θ_nominal,j|``), so every column of the Jacobian has the units and size of a
relative sensitivity and LM is well conditioned.

At the estimate, the Cramér–Rao bound of each parameter is ``sqrt(diag M⁻¹)`` with
``M = Σ_i S_iᵀ R⁻¹ S_i`` (Eq. 4–5), ``R = diag(σ²)``.

With ``estimate_noise=True`` (or no ``sigma``), R is estimated from the residuals as in
SIDPAC's ``oe`` (relaxation): fit with the current σ, set ``σ_c`` to the RMS residual of
channel c, and fit again until σ changes by less than ``noise_rtol``.

With ``nuisances`` (:class:`~auv_excite.models.nuisances.Nuisances`), output biases,
initial states and an ocean current are estimated jointly with θ (Jategaonkar 2015,
§4.13–4.14; Fossen 2011, §10.3 for the current), and the
derivatives' CRLB is that of the joint information (the Schur complement of the
nuisances). Without them the fit is the plain one above, number for number.

With ``method="filter-error"`` the fit is instead the filter-error method of
:mod:`auv_excite.identification.filter_error` (process noise: a Kalman filter inside the
likelihood, the disturbance force's variance estimated with θ).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from auv_excite.core.documents import (
    DocumentError,
    excerpt,
    is_number,
    read_json_file,
    read_text_file,
)
from auv_excite.core.errors import AuvExciteError
from auv_excite.core.files import is_file, write_atomic
from auv_excite.identification.filter_error import fit_filter_error
from auv_excite.models.nuisances import NuisanceError, Nuisances, nuisance_sensitivities
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.models.simulation import simulate

__all__ = [
    "MEASUREMENT_FORMAT",
    "EstimationError",
    "EstimationResult",
    "METHODS",
    "estimate",
    "fit_problem",
    "load_measurement",
    "save_measurement",
]

# Residual used at a trial point where the simulation left the finite numbers: large, so
# LM rejects the step, but finite so MINPACK carries on.
_BLOWUP_RESIDUAL = 1e8
# Up to this many parameters the Jacobian is computed with every residual (see _Problem).
_EAGER_JACOBIAN_MAX_P = 8
#: The estimation methods of :func:`estimate`: output error (the default, the fast path)
#: and filter error (process noise, :mod:`auv_excite.identification.filter_error`).
METHODS = ("output-error", "filter-error")


class EstimationError(AuvExciteError):
    """The data or options given to the estimator cannot be used (shape, NaN, size)."""


@dataclass(frozen=True)
class EstimationResult:
    """What an output-error fit returns.

    Attributes
    ----------
    parameter_names : tuple of str
        Order of ``theta``.
    theta : ndarray [p]
        Estimates [SI, units of the vehicle file].
    crlb_std : ndarray [p]
        Cramér–Rao standard deviations at the estimate [same units as ``theta``].
    theta0 : ndarray [p]
        Starting point [SI].
    output_names : tuple of str
        Order of the output channels.
    sigma : ndarray [ny]
        Noise standard deviation per output channel used in the final fit [output units];
        estimated from the residuals when ``noise_estimated``.
    residual_rms : ndarray [ny]
        RMS of ``z − y(θ̂)`` per output channel [output units] (filter error: of the
        innovations).
    cost : float
        ½ Σ ((y − z)/σ)² at the estimate [-] (filter error: the innovations' negative
        log-likelihood J of :mod:`~auv_excite.identification.filter_error`).
    nfev, njev : int
        Residual and Jacobian evaluations of the final fit (``njev`` counts LM iterations).
    converged : bool
        The solver reported convergence and the estimate, its bound and the cost are finite
        (and σ settled, when estimated).
    status : int
        scipy's ``least_squares`` status (negative: could not start; 0: evaluation limit).
    message : str
        Why the fit stopped.
    noise_estimated : bool
        Whether σ was estimated from the residuals.
    noise_iterations : int
        Number of fits done (1 when σ was given).
    fim : ndarray [p + k, p + k]
        Fisher information at the estimate, of θ and then the ``k`` estimated nuisances.
    nuisance_names : tuple of str
        The estimated nuisances (``x0_<state>``, ``bias_<output>``), in ``fim``'s order.
    nuisances, nuisance_crlb_std : ndarray [k]
        Their estimates and Cramér–Rao standard deviations [state or output units].
    method : str
        ``"output-error"`` or ``"filter-error"``; with filter error the first nuisance is
        ``process_variance_Y_w``, the variance of the disturbance force [N²], then those
        chosen; ``fim`` is the innovations' information of (θ, V, the chosen nuisances)
        and then σ² per output when σ was estimated, and ``process_cutoff`` the forces'
        corner frequency [rad/s].
    """

    parameter_names: tuple[str, ...]
    theta: np.ndarray
    crlb_std: np.ndarray
    theta0: np.ndarray
    output_names: tuple[str, ...]
    sigma: np.ndarray
    residual_rms: np.ndarray
    cost: float
    nfev: int
    njev: int
    converged: bool
    status: int
    message: str
    noise_estimated: bool = False
    noise_iterations: int = 1
    fim: np.ndarray = field(default=None, repr=False)
    nuisance_names: tuple[str, ...] = ()
    nuisances: np.ndarray = field(default_factory=lambda: np.zeros(0))
    nuisance_crlb_std: np.ndarray = field(default_factory=lambda: np.zeros(0))
    method: str = "output-error"
    process_cutoff: float | None = None

    @property
    def nit(self) -> int:
        """LM iterations (Jacobian evaluations)."""
        return self.njev

    @property
    def relative_crlb_percent(self) -> np.ndarray:
        """``100 · crlb_std / |θ̂|`` [%], the paper's RU of Eq. 25."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return 100.0 * self.crlb_std / np.abs(self.theta)

    def to_dict(self) -> dict:
        """JSON-able form (NaN and inf written as None)."""

        def num(x):
            x = float(x)
            return x if np.isfinite(x) else None

        out = {
            "parameters": [
                {
                    "name": n,
                    "estimate": num(th),
                    "start": num(t0),
                    "crlb_std": num(c),
                    "relative_crlb_percent": num(r),
                }
                for n, th, t0, c, r in zip(
                    self.parameter_names,
                    self.theta,
                    self.theta0,
                    self.crlb_std,
                    self.relative_crlb_percent,
                    strict=True,
                )
            ],
            "outputs": [
                {"name": n, "sigma": num(s), "residual_rms": num(r)}
                for n, s, r in zip(self.output_names, self.sigma, self.residual_rms, strict=True)
            ],
            "cost": num(self.cost),
            "nfev": int(self.nfev),
            "njev": int(self.njev),
            "converged": bool(self.converged),
            "status": int(self.status),
            "message": self.message,
            "noise_estimated": bool(self.noise_estimated),
            "noise_iterations": int(self.noise_iterations),
        }
        if self.nuisance_names:
            out["nuisances"] = [
                {"name": n, "estimate": num(v), "crlb_std": num(c)}
                for n, v, c in zip(
                    self.nuisance_names, self.nuisances, self.nuisance_crlb_std, strict=True
                )
            ]
        if self.method != "output-error":
            out["method"] = self.method
            var, var_std = self.nuisances[0], self.nuisance_crlb_std[0]
            out["process_noise"] = {
                "force": "Y_w",
                "variance": num(var),
                "variance_crlb_std": num(var_std),
                "std": num(np.sqrt(max(var, 0.0))),
                "cutoff": num(self.process_cutoff),
            }
        return out


def _check_data(model, u, z, dt, theta0, sigma):
    p, ny, m = model.n_parameters, model.n_outputs, model.n_inputs
    u = np.asarray(u, dtype=float)
    z = np.asarray(z, dtype=float)
    if u.ndim == 1 and m == 1:
        u = u[:, None]
    if z.ndim == 1 and ny == 1:
        z = z[:, None]
    if u.ndim != 2 or u.shape[1] != m:
        raise EstimationError(
            f"u: expected shape [N, {m}] (channels {list(model.input_names)}), got {u.shape}"
        )
    if z.ndim != 2 or z.shape[1] != ny:
        raise EstimationError(
            f"z: expected shape [N, {ny}] (outputs {list(model.output_names)}), got {z.shape}"
        )
    if u.shape[0] != z.shape[0]:
        raise EstimationError(
            f"u has {u.shape[0]} samples but z has {z.shape[0]}; they must share the time grid"
        )
    n = u.shape[0]
    # LM needs more residuals than parameters; ask for twice as many, and 2 samples.
    if n < 2 or n * ny < 2 * p:
        raise EstimationError(
            f"too few samples: {n} sample(s) of {ny} output(s) give {n * ny} residuals; "
            f"estimating {p} parameters needs at least {2 * p} (and 2 samples)"
        )
    for name, arr in (("u", u), ("z", z)):
        bad = np.argwhere(~np.isfinite(arr))
        if bad.size:
            i, c = bad[0]
            raise EstimationError(
                f"{name} has {len(bad)} non-finite value(s) (NaN or inf), first at sample {i}, "
                f"channel {c}; remove or interpolate them before estimating"
            )
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0):
        raise EstimationError(f"dt: expected a positive finite sample period [s], got {dt}")
    if theta0 is None:
        theta0 = model.theta_nominal
    theta0 = np.asarray(theta0, dtype=float)
    if theta0.shape != (p,) or not np.all(np.isfinite(theta0)):
        raise EstimationError(
            f"theta0: expected {p} finite values ({list(model.parameter_names)}), "
            f"got {theta0.tolist() if theta0.size < 50 else theta0.shape}"
        )
    if sigma is not None:
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape not in ((), (1,), (ny,)):
            raise EstimationError(
                f"sigma: expected one noise std for every output or one per output "
                f"({ny}: {list(model.output_names)}), got {sigma.size} value(s)"
            )
        sigma = np.broadcast_to(sigma, (ny,)).copy()
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            raise EstimationError(
                f"sigma: expected a positive finite noise std per output "
                f"({list(model.output_names)}), got {sigma.tolist()}"
            )
    return u, z, dt, theta0, sigma


class _Problem:
    """Weighted residuals and their exact Jacobian in scaled parameters, evaluated once."""

    def __init__(self, model, u, z, dt, scale, substeps):
        self.model, self.u, self.z, self.dt = model, u, z, dt
        self.scale = scale
        self.substeps = substeps
        self._key = self._ykey = None
        self._value = self._y = None
        self.inv_sigma = None

    def evaluate(self, theta):
        """Outputs and sensitivities at ``theta`` (computed once per point)."""
        key = theta.tobytes()
        if key != self._key:
            y, S = output_sensitivities(self.model, self.u, self.dt, theta, substeps=self.substeps)
            self._key, self._value = key, (y, S)
            self._ykey, self._y = key, y
        return self._value

    def outputs(self, theta):
        """Outputs at ``theta``.

        With few parameters the sensitivities cost about one simulation more, and LM asks
        for the Jacobian at almost every trial point (accepted steps), so they are computed
        together; with many (``p > _EAGER_JACOBIAN_MAX_P``) a rejected trial point would
        waste most of the work, so the outputs alone are simulated until LM asks.
        """
        key = theta.tobytes()
        if key == self._key:
            return self._value[0]
        if self.scale.size <= _EAGER_JACOBIAN_MAX_P:
            return self.evaluate(theta)[0]
        if key != self._ykey:
            y = simulate(self.model, self.u, self.dt, theta, substeps=self.substeps).y
            self._ykey, self._y = key, y
        return self._y

    def residual_rms(self, theta):
        """RMS of ``z − y(θ)`` per output channel."""
        return _rms(self.z - self.outputs(theta))

    def residuals(self, x):
        y = self.outputs(x * self.scale)
        r = ((y - self.z) * self.inv_sigma).ravel()
        if not np.all(np.isfinite(r)):
            return np.full(r.size, _BLOWUP_RESIDUAL)
        return r

    def jacobian(self, x):
        _, S = self.evaluate(x * self.scale)
        J = (S * self.inv_sigma[None, :, None] * self.scale).reshape(-1, self.scale.size)
        if not np.all(np.isfinite(J)):
            return np.zeros_like(J)
        return J


class _NuisanceProblem(_Problem):
    """:class:`_Problem` of the vector (θ, estimated initial states, estimated current
    components, estimated biases)."""

    def __init__(self, model, u, z, dt, scale, substeps, nuisances: Nuisances):
        super().__init__(model, u, z, dt, scale, substeps)
        self.p = model.n_parameters
        self.nuisances = nuisances
        self.k0 = len(nuisances.estimated_states(model))
        self.where = [list(model.state_names).index(s) for s in nuisances.estimated_states(model)]
        self.biased = [list(model.output_names).index(o) for o in
                       nuisances.estimated_biases(model)]  # fmt: skip
        self.x0 = nuisances.initial_state(model, z)
        self.known_bias = nuisances.known_bias(model)
        self.current = nuisances.known_current(model)
        self.cwhere = [list(model.current_components).index(c) for c in
                       nuisances.estimated_current(model)]  # fmt: skip

    def evaluate(self, phi):
        key = phi.tobytes()
        if key != self._key:
            p, k0, kc = self.p, self.k0, len(self.cwhere)
            x0 = self.x0.copy()
            x0[self.where] = phi[p : p + k0]
            current = None
            if self.current is not None:
                current = self.current.copy()
                current[self.cwhere] = phi[p + k0 : p + k0 + kc]
            y, S = nuisance_sensitivities(self.model, self.u, self.dt, phi[:p], x0,
                                          self.nuisances, substeps=self.substeps,
                                          current=current)  # fmt: skip
            bias = self.known_bias.copy()
            bias[self.biased] += phi[p + k0 + kc :]
            value = (y + bias, S)
            self._key, self._value = key, value
            self._ykey, self._y = key, value[0]
        return self._value

    def outputs(self, phi):
        return self.evaluate(phi)[0]


def _not_identifiable(J: np.ndarray, names, p: int) -> list[str]:
    """The nuisances (columns ``p:`` of the weighted Jacobian) whose sensitivity is zero or
    lies in the span of the other columns: the data cannot tell them apart."""
    out = []
    for j in range(p, J.shape[1]):
        col = J[:, j]
        norm = float(np.linalg.norm(col))
        others = np.delete(J, j, axis=1)
        if norm > 0 and others.size:
            coef = np.linalg.lstsq(others, col, rcond=None)[0]
            norm_left = float(np.linalg.norm(col - others @ coef))
        else:
            norm_left = norm
        if not norm_left > 1e-8 * max(norm, 1e-300):
            out.append(names[j - p])
    return out


def _refuse_unidentifiable(model, J: np.ndarray, names) -> None:
    """Raise :class:`NuisanceError` naming the nuisances (columns after θ of the weighted
    Jacobian ``J``) the data cannot identify (:func:`_not_identifiable`)."""
    lost = _not_identifiable(J, names, model.n_parameters)
    if lost:
        raise NuisanceError(
            f"nuisance(s) {lost} cannot be identified from outputs "
            f"{list(model.output_names)} with this input: their sensitivity is zero or "
            "that of other unknowns; give their values instead of estimating them"
        )


def _crlb(J_scaled: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """FIM [θ units] and CRLB std from the weighted Jacobian in scaled parameters."""
    Mx = J_scaled.T @ J_scaled
    fim = Mx / np.outer(scale, scale)
    try:
        L = np.linalg.cholesky(Mx)
        Linv = np.linalg.solve(L, np.eye(L.shape[0]))
        var_x = np.sum(Linv**2, axis=0)  # diag((L Lᵀ)⁻¹) = column sums of L⁻ᵀ L⁻¹
    except np.linalg.LinAlgError:
        var_x = np.full(scale.size, np.inf)
    return fim, scale * np.sqrt(var_x)


def estimate(
    model,
    u,
    z,
    dt: float,
    *,
    theta0=None,
    sigma=None,
    estimate_noise: bool = False,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    gtol: float = 1e-10,
    max_nfev: int | None = None,
    noise_rtol: float = 1e-3,
    max_noise_iterations: int = 10,
    substeps: int = 1,
    method: str = "output-error",
    process_cutoff: float = 2.0,
    nuisances: Nuisances | None = None,
) -> EstimationResult:
    """Fit the identified parameters of ``model`` to measured outputs (output error, ML).

    Parameters
    ----------
    model : auv_excite.models.Model
        The model; its identified parameters are estimated, the rest are known.
    u : array [N, m]
        Inputs held over each sample period [SI: rad, N], channels ``model.input_names``.
    z : array [N, ny]
        Measured outputs at the samples [SI], channels ``model.output_names``.
    dt : float
        Sample period [s].
    theta0 : array [p], optional
        Start [SI]; default nominal. Any start in the ±25 % prior box converges for the
        shipped models.
    sigma : float or array [ny], optional
        Noise standard deviation per output channel [output units]. Without it σ is
        estimated from the residuals (``estimate_noise`` is then implied).
    estimate_noise : bool
        Estimate σ from the residuals (starting from ``sigma`` if given, else from the
        residuals at ``theta0``).
    ftol, xtol, gtol : float
        Tolerances of ``least_squares`` [-] (on the cost, the scaled step, the gradient).
    max_nfev : int, optional
        Evaluation limit per fit; default ``100 * p``.
    noise_rtol : float
        Relative change of σ below which the noise estimate has settled [-].
    max_noise_iterations : int
        Most fits done while estimating σ.
    substeps : int
        RK4 steps per sample period of the simulated model.
    method : {"output-error", "filter-error"}
        Output error (the default), or filter error for data with process noise
        (:mod:`auv_excite.identification.filter_error`): a Kalman filter in the
        likelihood, the variance of the sway disturbance force estimated with θ (and σ
        when not given), and the ``nuisances`` with them; ``ftol`` is its tolerance and
        ``max_nfev`` its iteration limit.
    process_cutoff : float
        Filter error: the corner frequency of the disturbance forces' first-order
        low-pass [rad/s] (known; :mod:`auv_excite.models.process_noise`).
    nuisances : Nuisances, optional
        Output biases, initial states and an ocean current estimated (or known) with θ;
        default none (the data start from ``model.x0``, have no bias and no current).

    Returns
    -------
    EstimationResult
        Non-convergence is reported in ``converged`` and ``message``, never raised.

    Raises
    ------
    EstimationError
        On NaN or inf in the data, mismatched lengths or shapes, too few samples, or a bad
        ``theta0`` or ``sigma``.
    NuisanceError
        On a nuisance the model does not have, or one the data cannot identify (its
        sensitivity is zero or that of other unknowns).

    Examples
    --------
    Thirty seconds of a random APRBS on the sway model, with measurement noise:

    >>> import numpy as np
    >>> from auv_excite.models import build_model
    >>> from auv_excite.signals import time_grid
    >>> from auv_excite.signals.aprbs import random_aprbs
    >>> from auv_excite.models.simulation import simulate
    >>> m = build_model("sway")
    >>> u = random_aprbs(time_grid(30.0, 0.05), -0.17, 0.17, 0.5, channels=1, rng=1)
    >>> z = simulate(m, u, 0.05).y + np.random.default_rng(0).normal(0, [1e-3, 3e-3], (600, 2))
    >>> r = estimate(m, u, z, 0.05)
    >>> r.converged, bool(np.all(np.abs(r.theta - m.theta_nominal) < 3 * r.crlb_std))
    (True, True)
    """
    u, z, dt, theta0, sigma = _check_data(model, u, z, dt, theta0, sigma)
    if method not in METHODS:
        raise EstimationError(f"method: expected one of {list(METHODS)}, got {method!r}")
    if method == "filter-error":
        return _filter_error(model, u, z, dt, theta0, sigma, estimate_noise, ftol, max_nfev,
                             substeps, process_cutoff, nuisances)  # fmt: skip
    prob, start, names = _output_error_problem(model, u, z, dt, theta0, nuisances, substeps)
    return fit_problem(
        prob, model, start, sigma, estimate_noise=estimate_noise, ftol=ftol, xtol=xtol,
        gtol=gtol, max_nfev=max_nfev, noise_rtol=noise_rtol,
        max_noise_iterations=max_noise_iterations, nuisance_names=names,
    )  # fmt: skip


def _output_error_problem(model, u, z, dt, theta0, nuisances, substeps):
    """The output-error problem of θ (and of the estimated ``nuisances``), its start and
    the nuisances' names -> ``(prob, start, names)``."""
    nominal = model.theta_nominal
    scale = np.where(np.abs(nominal) > 0, np.abs(nominal), 1.0)
    if nuisances is None or not nuisances.chosen:
        return _Problem(model, u, z, dt, scale, substeps), theta0, ()
    p = model.n_parameters
    nuisances.check(model)
    names = nuisances.names(model)
    if z.size < 2 * (p + len(names)):
        raise EstimationError(
            f"too few samples: {z.size} residuals for {p} parameters and {len(names)} "
            f"nuisances; at least {2 * (p + len(names))} are needed"
        )
    eta = nuisances.start(model, z)
    scale = np.concatenate([scale, nuisances.scale(model, z, eta)])
    prob = _NuisanceProblem(model, u, z, dt, scale, substeps, nuisances)
    return prob, np.concatenate([theta0, eta]), names


def _filter_error(model, u, z, dt, theta0, sigma, estimate_noise, tol, max_iterations,
                  substeps, cutoff, nuisances=None) -> EstimationResult:  # fmt: skip
    """:func:`estimate` by the filter-error method, with the nuisances refused where the
    data cannot identify them, by output error's own check at the start."""
    prob, start, names = _output_error_problem(model, u, z, dt, theta0, nuisances, substeps)
    if names:
        sig = prob.residual_rms(start) if sigma is None else sigma
        prob.inv_sigma = 1.0 / np.where(np.isfinite(sig) & (sig > 0), sig, 1.0)
        _refuse_unidentifiable(model, prob.jacobian(start / prob.scale), names)
    fit = fit_filter_error(
        model, u, z, dt, theta0=theta0, sigma=None if estimate_noise else sigma, cutoff=cutoff,
        substeps=substeps, tol=tol, max_iterations=max_iterations or 100, nuisances=nuisances,
    )  # fmt: skip
    return EstimationResult(
        parameter_names=tuple(model.parameter_names),
        theta=fit.theta,
        crlb_std=fit.crlb_std,
        theta0=np.asarray(theta0, dtype=float),
        output_names=tuple(model.output_names),
        sigma=fit.sigma,
        residual_rms=fit.innovation_rms,
        cost=fit.cost,
        nfev=fit.evaluations,
        njev=fit.iterations,
        converged=fit.converged,
        status=1 if fit.converged else 0,
        message=fit.message,
        noise_estimated=fit.sigma_estimated,
        noise_iterations=1,
        fim=fit.fim,
        nuisance_names=("process_variance_Y_w", *fit.nuisance_names),
        nuisances=np.concatenate([[fit.variance], fit.nuisances]),
        nuisance_crlb_std=np.concatenate([[fit.variance_crlb_std], fit.nuisance_crlb_std]),
        method="filter-error",
        process_cutoff=float(cutoff),
    )


def fit_problem(
    prob,
    model,
    start: np.ndarray,
    sigma,
    *,
    estimate_noise: bool,
    ftol: float,
    xtol: float,
    gtol: float,
    max_nfev: int | None,
    noise_rtol: float,
    max_noise_iterations: int,
    output_names=None,
    nuisance_names=(),
) -> EstimationResult:
    """The output-error fit of :func:`estimate` on any problem ``prob`` that has
    ``scale`` [q], ``inv_sigma`` [ny] (set here), ``outputs(phi)``, ``evaluate(phi)``,
    ``residuals(x)``, ``jacobian(x)`` (scaled unknowns ``x = phi / scale``) and
    ``residual_rms(phi)`` [ny] (RMS of z − y per output channel): the noise relaxation,
    Levenberg–Marquardt and the CRLB at the estimate, shared with
    :mod:`auv_excite.identification.multirate`.

    The unknowns ``phi`` [q] are θ [p] and then the ``q − p`` nuisances named by
    ``nuisance_names``, starting from ``start`` [q]; the CRLB is that of the joint
    information, so the derivatives' accounts for the nuisances being estimated."""
    p = model.n_parameters
    scale = prob.scale
    names = tuple(nuisance_names)
    estimate_noise = estimate_noise or sigma is None
    if sigma is None:
        sigma = prob.residual_rms(start)
        if not np.all(np.isfinite(sigma) & (sigma > 0)):
            sigma = np.where(np.isfinite(sigma) & (sigma > 0), sigma, 1.0)
    x = start / scale
    if names:
        prob.inv_sigma = 1.0 / sigma
        _refuse_unidentifiable(model, prob.jacobian(x), names)
    total_nfev = total_njev = 0
    iterations = 0
    settled = not estimate_noise
    while True:
        iterations += 1
        prob.inv_sigma = 1.0 / sigma
        sol = _solve(prob, x, ftol, xtol, gtol, max_nfev or 100 * scale.size)
        total_nfev += sol.nfev
        total_njev += sol.njev or 0
        x = sol.x
        if not estimate_noise or sol.status < 0:
            break
        new_sigma = prob.residual_rms(x * scale)
        if not np.all(np.isfinite(new_sigma) & (new_sigma > 0)):
            break
        change = np.max(np.abs(new_sigma - sigma) / sigma)
        sigma = new_sigma
        if change < noise_rtol:
            settled = True
            break
        if iterations >= max_noise_iterations:
            break
    # Cost, CRLB and the reported σ all use the last σ (also when the noise loop stopped
    # at max_noise_iterations before settling).
    prob.inv_sigma = 1.0 / sigma
    phi = x * scale
    prob.evaluate(phi)
    r = prob.residuals(x)
    cost = 0.5 * float(r @ r)
    fim, crlb_all = _crlb(prob.jacobian(x), scale)
    theta, crlb = phi[:p], crlb_all[:p]
    finite = bool(np.all(np.isfinite(phi)) and np.all(np.isfinite(crlb_all)) and np.isfinite(cost))
    blown_up = bool(np.all(r == _BLOWUP_RESIDUAL))
    converged = sol.status > 0 and finite and not blown_up and settled
    message = sol.message
    if blown_up:
        message = "the simulation is not finite at the estimate; " + message
    elif not finite:
        message = "the Fisher information at the estimate is singular; " + message
    if estimate_noise and not settled:
        message = f"noise estimate not settled after {iterations} fit(s); " + message
    return EstimationResult(
        parameter_names=tuple(model.parameter_names),
        theta=theta,
        crlb_std=crlb,
        theta0=np.asarray(start[:p], dtype=float),
        output_names=tuple(model.output_names if output_names is None else output_names),
        sigma=np.asarray(sigma, dtype=float),
        residual_rms=prob.residual_rms(phi),
        cost=cost,
        nfev=int(total_nfev),
        njev=int(total_njev),
        converged=bool(converged),
        status=int(sol.status),
        message=message,
        noise_estimated=bool(estimate_noise),
        noise_iterations=iterations,
        fim=fim,
        nuisance_names=names,
        nuisances=phi[p:],
        nuisance_crlb_std=crlb_all[p:],
    )


def _rms(e: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(e**2, axis=0))


class _Failed:
    """Stand-in for a ``least_squares`` result when the fit could not start."""

    def __init__(self, x, message):
        self.x, self.status, self.message, self.nfev, self.njev = x, -1, message, 1, 0


def _solve(prob: _Problem, x0, ftol, xtol, gtol, max_nfev):
    r0 = prob.residuals(x0)
    if np.all(r0 == _BLOWUP_RESIDUAL):
        return _Failed(x0, "the simulation is not finite at the starting point")
    return least_squares(
        prob.residuals,
        x0,
        jac=prob.jacobian,
        method="lm",
        ftol=ftol,
        xtol=xtol,
        gtol=gtol,
        max_nfev=max_nfev,
        x_scale=1.0,
    )


# --- measurement files and the ``auv-excite estimate`` command -----------------------------

MEASUREMENT_FORMAT = "auv-excite.measurement/1"


def save_measurement(path, t, z, output_names) -> None:
    """Write measured outputs as JSON (``.json``) or CSV (any other suffix).

    Parameters
    ----------
    path : str or Path
        Destination.
    t : array [N]
        Sample times [s].
    z : array [N, ny]
        Measured outputs [SI], columns ``output_names``.
    output_names : sequence of str
        Output channel names (the model's ``output_names``).
    """

    path = Path(path)
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    names = list(output_names)
    if z.shape != (t.size, len(names)):
        raise EstimationError(f"z: expected shape [{t.size}, {len(names)}], got {z.shape}")
    if path.suffix.lower() == ".json":
        doc = {"format": MEASUREMENT_FORMAT, "outputs": names, "t": t.tolist(), "z": z.tolist()}
        text = json.dumps(doc)
    else:
        buf = io.StringIO()
        header = ",".join(["t", *names])
        np.savetxt(buf, np.column_stack([t, z]), delimiter=",", header=header, comments="")
        text = buf.getvalue()
    write_atomic(path, text, "measurement")


def load_measurement(path, output_names) -> tuple[np.ndarray | None, np.ndarray]:
    """Read measured outputs written by :func:`save_measurement` (or by hand).

    JSON: ``{"format": "auv-excite.measurement/1", "outputs": [...], "t": [...],
    "z": [[...], ...]}``. CSV: a header row naming the columns, every name of
    ``output_names`` present (any order) and optionally ``t`` [s]; other columns ignored.

    Returns
    -------
    t : array [N] or None
        Sample times [s] when the file has them.
    z : array [N, ny]
        Outputs in the order of ``output_names`` [SI].
    """

    path = Path(path)
    if not is_file(path):
        raise EstimationError(f"measurement file {str(path)!r} does not exist")
    names = list(output_names)
    try:
        if path.suffix.lower() == ".json":
            cols, t, data = _measurement_json(read_json_file(path, what=str(path)), path)
        else:
            cols, t, data = _measurement_csv(read_text_file(path, what=str(path)), path)
    except DocumentError as exc:
        hint = "; measurement files are UTF-8 text" if exc.kind == "utf8" else ""
        raise EstimationError(f"{exc}{hint}") from None
    missing = [n for n in names if n not in cols]
    if missing:
        raise EstimationError(
            f"{path}: output column(s) {missing} missing; it has {excerpt(cols, 200)}"
        )
    z = data[:, [cols.index(n) for n in names]]
    if t is not None and t.shape != (z.shape[0],):
        raise EstimationError(f"{path}: {t.size} times but {z.shape[0]} rows of outputs")
    return t, z


def _numbers(value, path, what: str, ndim: int) -> np.ndarray:
    """``value`` as a float array of ``ndim`` dimensions, refused unless it is lists of
    numbers (not booleans, strings or objects) of that nesting."""
    level = [value]
    for _ in range(ndim):
        if not all(isinstance(v, list) for v in level):
            break
        level = [x for v in level for x in v]
    else:
        if all(is_number(x) for x in level):
            try:
                return np.array(value, dtype=float)
            except ValueError:  # ragged rows
                pass
    shape = "a list of numbers" if ndim == 1 else "a list of rows, each a list of numbers"
    raise EstimationError(f"{path}: {what!r} must be {shape}")


def _measurement_json(doc, path):
    """Columns, times (or None) and data [N, len(columns)] of a measurement JSON object."""
    if not isinstance(doc, dict):
        raise EstimationError(
            f"{path}: a JSON {type(doc).__name__}, expected an object "
            f'{{"format": "{MEASUREMENT_FORMAT}", "outputs": [...], "t": [...], "z": [...]}}'
        )
    if doc.get("format") != MEASUREMENT_FORMAT:
        raise EstimationError(
            f"{path}: format tag {excerpt(doc.get('format'))} is not {MEASUREMENT_FORMAT!r}"
        )
    cols = doc.get("outputs", [])
    if not isinstance(cols, list) or not all(isinstance(c, str) for c in cols):
        raise EstimationError(f"{path}: 'outputs' must be a list of output names")
    if "z" not in doc:
        raise EstimationError(f"{path}: 'z' must be N rows of {len(cols)} numbers")
    data = _numbers(doc["z"], path, "z", 2)
    if data.ndim != 2 or data.shape[1] != len(cols):
        raise EstimationError(
            f"{path}: 'z' has shape {data.shape}, expected [N, {len(cols)}] ({excerpt(cols)})"
        )
    t = _numbers(doc["t"], path, "t", 1) if "t" in doc else None
    return cols, t, data


def _measurement_csv(text: str, path):
    """Columns, times (or None) and data [N, len(columns)] of a measurement CSV text."""

    header, _, body = text.partition("\n")
    cols = [c.strip() for c in header.strip().split(",")]
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise EstimationError(
            f"{path}: not a numeric CSV after the header: {str(exc)[:200]}"
        ) from None
    if data.shape[1] != len(cols):
        raise EstimationError(f"{path}: {len(cols)} header names but {data.shape[1]} columns")
    bad = np.argwhere(~np.isfinite(data))
    if bad.size:
        i, j = (int(k) for k in bad[0])
        raise EstimationError(
            f"{path}: row {i + 2}, column {excerpt(cols[j])} is {data[i, j]} (NaN, infinite, or "
            "beyond ±1.8e308); every value must be a finite number"
        )
    t = data[:, cols.index("t")] if "t" in cols else None
    return cols, t, data
