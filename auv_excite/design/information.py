"""Fisher information, Cramér–Rao bounds and design criteria (paper Eq. 4, 5, 8).

    M = Σ_i (∂y_i/∂θ)ᵀ R⁻¹ (∂y_i/∂θ),   R = diag(σ²),   cov(θ̂) ≥ M⁻¹

**Scaling.** Criteria are computed on the information of the *relative* parameters
θ_j/|θ_j,N| (``scaling="relative"``, the default): M_rel = D M D with D = diag(|θ_ref|),
so that tr(M_rel⁻¹) = Σ_j (σ_j/θ_j)², the sum of squared relative CRLBs, and no parameter
dominates by its unit. ``scaling="none"`` uses M itself (the paper's raw tr(M⁻¹)).
All criteria are "smaller is better" and are evaluated on M⁻¹ by eigenvalues of the
symmetric M_rel, equilibrated by its diagonal (no explicit inverse):

- ``"trace"`` (A-optimal, the paper's choice): tr(M_rel⁻¹) = Σ 1/λ_k;
- ``"maxeig"`` (E-optimal): λ_max(M_rel⁻¹) = 1/λ_min;
- ``"det"`` (D-optimal): log det(M_rel⁻¹) = −Σ log λ_k.

A singular M (a parameter without sensitivity, or λ_min ≤ 1e-14·λ_max of the
equilibrated matrix) gives ``inf`` (criteria) or NaN (bounds).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auv_excite.core.documents import excerpt
from auv_excite.core.errors import AuvExciteError
from auv_excite.models import Model
from auv_excite.models.noise import NoiseModel
from auv_excite.models.nuisances import Nuisances, marginal_information, nuisance_sensitivities
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.models.simulation import simulate

__all__ = [
    "CRITERIA",
    "InformationResult",
    "analyse",
    "crlb_covariance",
    "crlb_std",
    "criterion",
    "fisher_information",
    "relative_crlb",
]

CRITERIA = ("trace", "maxeig", "det")
_RCOND = 1e-14


def fisher_information(S, sigma) -> np.ndarray:
    """M = Σ_i S_iᵀ diag(1/σ²) S_i (Eq. 5).

    Parameters
    ----------
    S : array_like [..., N, ny, p]
        Output sensitivities [output unit / parameter unit].
    sigma : array_like [..., ny]
        Noise standard deviation per channel [output unit].

    Returns
    -------
    ndarray [..., p, p]
        Symmetric positive semi-definite information [1 / parameter unit²].
    """
    S = np.asarray(S, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    if S.ndim < 3 or sigma.shape[-1] != S.shape[-2]:
        raise AuvExciteError(
            f"S must be [..., N, ny, p] and sigma [..., ny]; got {S.shape} and {sigma.shape}"
        )
    if np.any(sigma <= 0):
        raise AuvExciteError("sigma must be positive in every channel")
    W = S / sigma[..., None, :, None]
    W = W.reshape(*W.shape[:-3], -1, W.shape[-1])  # [..., N·ny, p]: one BLAS product
    M = np.swapaxes(W, -1, -2) @ W
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def _jacobi(M):
    """M = D M_s D with D = sqrt(diag M): eigen-decomposition of the equilibrated M_s.

    Equilibration makes the decomposition independent of the parameters' units (the
    30 derivatives span six orders of magnitude); a zero diagonal (a parameter with no
    sensitivity at all) marks M singular. Returns (d, lam, V, singular).
    """
    diag = np.diagonal(M, axis1=-2, axis2=-1)
    singular = np.any(diag <= 0, axis=-1)
    d = np.sqrt(np.where(diag > 0, diag, 1.0))
    Ms = M / (d[..., :, None] * d[..., None, :])
    lam, V = np.linalg.eigh(Ms)
    singular = singular | (lam[..., 0] <= _RCOND * np.maximum(lam[..., -1], 0.0))
    return d, lam, V, singular


def crlb_covariance(M) -> np.ndarray:
    """M⁻¹, the Cramér–Rao lower bound on cov(θ̂) (Eq. 4); NaN where M is singular.

    Computed as D⁻¹ M_s⁻¹ D⁻¹ from the equilibrated M_s (see :func:`_jacobi`).
    """
    M = np.asarray(M, dtype=float)
    d, lam, V, singular = _jacobi(M)
    with np.errstate(divide="ignore", invalid="ignore"):
        Cs = np.einsum("...ik,...k,...jk->...ij", V, 1.0 / lam, V)
        C = Cs / (d[..., :, None] * d[..., None, :])
    return np.where(singular[..., None, None], np.nan, C)


def crlb_std(M) -> np.ndarray:
    """sqrt(diag(M⁻¹)): the CRLB standard deviation of each parameter [parameter unit]."""
    return np.sqrt(np.diagonal(crlb_covariance(M), axis1=-2, axis2=-1))


def relative_crlb(M, theta) -> np.ndarray:
    """100 · sqrt(diag(M⁻¹)) / |θ| [%] (MODEL.md §8, Table 5)."""
    return 100.0 * crlb_std(M) / np.abs(np.asarray(theta, dtype=float))


def criterion(M, theta_ref=None, kind: str = "trace", scaling: str = "relative"):
    """Design criterion F(M⁻¹) (Eq. 8), smaller is better; ``inf`` where M is singular.

    Parameters
    ----------
    M : array_like [..., p, p]
        Fisher information.
    theta_ref : array_like [p], optional
        Reference values for ``scaling="relative"`` (normally the nominal θ) [SI].
    kind : {"trace", "maxeig", "det"}
        A-, E- or D-optimality, on M_rel⁻¹ (see the module docstring).
    scaling : {"relative", "none"}
    """
    if kind not in CRITERIA:
        raise AuvExciteError(f"criterion must be one of {CRITERIA}, got {kind!r}")
    if scaling not in ("relative", "none"):
        raise AuvExciteError(f"scaling must be 'relative' or 'none', got {scaling!r}")
    M = np.asarray(M, dtype=float)
    if scaling == "relative":
        if theta_ref is None:
            raise AuvExciteError("scaling='relative' needs theta_ref (the nominal θ)")
        r = np.abs(np.asarray(theta_ref, dtype=float))
        M = M * r[..., :, None] * r[..., None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == "maxeig":
            # E-optimality is a property of the scaled matrix itself: no equilibration.
            lam = np.linalg.eigvalsh(M)
            singular = lam[..., 0] <= _RCOND * np.maximum(lam[..., -1], 0.0)
            val = 1.0 / lam[..., 0]
        else:
            d, lam, V, singular = _jacobi(M)
            if kind == "trace":
                # tr(M⁻¹) = Σ_j Σ_k V_jk² / (λ_k d_j²)
                val = np.einsum("...jk,...k,...j->...", V**2, 1.0 / lam, 1.0 / d**2)
            else:
                val = -(np.sum(np.log(lam), axis=-1) + 2.0 * np.sum(np.log(d), axis=-1))
    val = np.where(singular, np.inf, val)
    return float(val) if np.ndim(val) == 0 else val


@dataclass(frozen=True)
class InformationResult:
    """What an input is worth at one parameter set.

    Attributes
    ----------
    parameter_names : tuple of str
    theta : ndarray [p]
        Where the information was evaluated [SI].
    fim : ndarray [p, p]
        Fisher information [1 / parameter unit²].
    crlb_std : ndarray [p]
        sqrt(diag(M⁻¹)) [parameter unit].
    relative_crlb_percent : ndarray [p]
        100 · crlb_std / |θ| [%].
    criteria : dict
        ``trace``, ``maxeig``, ``det`` on the scaling relative to ``theta`` (module
        docstring), consistent with ``relative_crlb_percent``.
    sigma : ndarray [ny]
        Noise standard deviation per output channel [output unit].
    y : ndarray [N, ny]
        Noise-free outputs [SI].
    """

    parameter_names: tuple
    theta: np.ndarray
    fim: np.ndarray
    crlb_std: np.ndarray
    relative_crlb_percent: np.ndarray
    criteria: dict
    sigma: np.ndarray
    y: np.ndarray

    def to_dict(self) -> dict:
        """JSON-able form; a bound that does not exist (NaN or inf, e.g. at U = 0) is None."""

        def num(x):
            x = float(x)
            return x if np.isfinite(x) else None

        return {
            "parameters": [
                {
                    "name": n,
                    "nominal": float(t),
                    "crlb_std": num(s),
                    "relative_crlb_percent": num(r),
                }
                for n, t, s, r in zip(
                    self.parameter_names, self.theta, self.crlb_std, self.relative_crlb_percent
                )
            ],
            "criteria": {k: num(v) for k, v in self.criteria.items()},
            "sigma": [num(s) for s in self.sigma],
        }


def _nuisance_sensitivities(model, u, dt, theta, nuisances, x0, substeps, current=None):
    """Outputs from ``x0`` (with the known biases) in ``current``, and sensitivities to θ,
    then to the estimated initial states, current components and biases."""
    nuisances.check(model)
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)
    y, S = nuisance_sensitivities(model, u, dt, theta, x0, nuisances, substeps=substeps,
                                  current=current)  # fmt: skip
    return y + nuisances.known_bias(model), S


def analyse(
    model: Model,
    u,
    dt: float,
    theta=None,
    *,
    noise: NoiseModel | None = None,
    sigma=None,
    substeps: int = 1,
    nuisances: Nuisances | None = None,
    x0=None,
    current=None,
) -> InformationResult:
    """Fisher information, CRLB and criteria of the input ``u`` at ``theta``.

    Parameters
    ----------
    model : Model
    u : array_like [N, m]
        Input [SI].
    dt : float
        Sample period [s].
    theta : array_like [p], optional
        Parameters [SI]; default nominal.
    noise : NoiseModel, optional
        Noise level from the noise-free output of the calm trial: from the model's x0, in
        still water, without offsets, since none of those makes a sensor noisier (default
        SNR 30, amplitude ratio; the Monte Carlo and the sim node set σ the same way).
    sigma : array_like [ny], optional
        Absolute noise standard deviation per channel [SI]; overrides ``noise``.
    nuisances : Nuisances, optional
        Output biases, initial states and a current the estimator will estimate too: the result is
        then the derivatives' information with them marginalised (the Schur complement of
        :func:`~auv_excite.models.nuisances.marginal_information`), so its CRLB is the one
        a fit that estimates them attains.
    x0 : array_like [n], optional
        Initial state of the trajectory [SI]; default the model's ``x0``.
    current : array_like [3] or [k], optional
        The sea's ocean current the trajectory runs in [m/s] (NED, or the model's
        ``current_components``), where an estimated current's sensitivities are evaluated
        too; default the known current of ``nuisances`` (still water without one).

    Examples
    --------
    The relative CRLB [% of nominal] of the shipped robust sway design:

    >>> from auv_excite.signals.profiles import load_profile
    >>> from auv_excite.signals.designs import robust_design
    >>> p = load_profile(robust_design("sway"))
    >>> r = analyse(p.build_model(), p.u, p.sample_period)
    >>> [round(float(x), 2) for x in r.relative_crlb_percent]
    [0.24, 0.21, 7.85]

    With an unknown start and unknown sensor offsets on both outputs estimated too:

    >>> from auv_excite.models.nuisances import Nuisances
    >>> n = Nuisances(bias={"v": "estimate", "vdot": "estimate"}, initial={"v": "estimate"})
    >>> r = analyse(p.build_model(), p.u, p.sample_period, nuisances=n)
    >>> [round(float(x), 2) for x in r.relative_crlb_percent]
    [0.26, 0.5, 13.15]
    """
    theta = model.theta_nominal if theta is None else np.asarray(theta, dtype=float)
    calm = None
    if nuisances is None and x0 is None and current is None:
        y, S = output_sensitivities(model, u, dt, theta, substeps=substeps)
        calm = y
    else:
        y, S = _nuisance_sensitivities(model, u, dt, theta, nuisances or Nuisances(), x0,
                                       substeps, current)  # fmt: skip
    if y.ndim != 2:
        raise AuvExciteError("analyse takes one input and one theta (no batch axis)")
    with np.errstate(over="ignore", invalid="ignore"):  # refused below, not warned of
        if sigma is None and calm is None:  # the sea's sensors are as noisy as in calm water
            calm = simulate(model, u, dt, theta, substeps=substeps).y
        sig = (noise or NoiseModel()).sigma(calm) if sigma is None else np.asarray(sigma, float)
        M = fisher_information(S, sig) if np.all(np.isfinite(sig)) else np.full((1, 1), np.nan)
        if S.shape[-1] > model.n_parameters and np.all(np.isfinite(M)):
            M = marginal_information(M, model.n_parameters)
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(M))):
        raise AuvExciteError(
            f"the response of the {model.kind} model of {excerpt(model.vehicle.name)} to this "
            f"input at dt = {dt:.6g} s is not finite (the simulation diverges or overflows); use "
            "a smaller sample period, a smaller input, or check the vehicle's parameters"
        )
    crit = {k: criterion(M, theta, k) for k in CRITERIA}  # relative to this θ
    return InformationResult(
        tuple(model.parameter_names),
        theta,
        M,
        crlb_std(M),
        relative_crlb(M, theta),
        crit,
        sig,
        y,
    )
