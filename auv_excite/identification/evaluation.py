"""Monte Carlo evaluation of an input: the paper's Tables 2 and 3 protocol (MODEL.md §8).

Each run ``i`` of a campaign:

1. draws its own generator from ``SeedSequence(seed).spawn(runs)[i]``, so a run's numbers
   depend only on the base seed and ``i`` — not on the executor, the worker or the order;
2. takes the true θ: nominal (``uncertainty == 0``, Table 2) or uniform in the box
   ``θN ± uncertainty · |θN|`` (Table 3);
3. simulates the noise-free outputs y at the true θ (in the configured sea: offsets, start,
   current), sets σ per channel by the noise model (default RMS / 30 of the calm trial's
   outputs at that θ: the sea does not make the sensors noisier) and measures
   ``z = y + noise``;
4. checks the output constraints on the *measured* outputs z (Eq. 3, noise included);
5. estimates θ by output error from the start (nominal by default) with that σ;
6. records θ̂, its own CRLB (for RU, Eq. 25) and the CRLB at the true θ.

A run whose fit raises or does not converge is counted as not converged, its message
kept; it never stops the campaign. Summaries use the converged runs.

Runs are mapped through a :class:`concurrent.futures.Executor` in chunks: by default a
``ProcessPoolExecutor`` with the ``spawn`` start method (JAX must not be forked); a
``dask.distributed`` client's ``get_executor()`` works unchanged. Each worker process
builds the model once and keeps it, with its compiled functions, for the chunks it gets
(a per-process cache keyed by the experiment).
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
import os
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from auv_excite.core.documents import excerpt, is_number, lookup
from auv_excite.core.errors import AuvExciteError, ModelError
from auv_excite.core.jaxtools import jnp
from auv_excite.core.progress import progress_bar
from auv_excite.identification.estimation import METHODS, _crlb, estimate
from auv_excite.identification.filter_error import filter_error_information
from auv_excite.models import build_model
from auv_excite.models.current import CurrentDrift, current_components, current_ned
from auv_excite.models.noise import NoiseModel, add_noise
from auv_excite.models.nuisances import Nuisances, nuisance_sensitivities
from auv_excite.models.process_noise import (
    ProcessNoise,
    force_sequence,
    make_forced_stepper,
    simulate_forced,
)
from auv_excite.models.sensitivity import output_sensitivities
from auv_excite.models.simulation import make_stepper, simulate
from auv_excite.models.vehicle import Parameter, Vehicle
from auv_excite.signals.profiles import load_profile

__all__ = [
    "DEFAULT_OUTPUT_BOUNDS",
    "EvaluationError",
    "Experiment",
    "CampaignInterrupted",
    "MonteCarloConfig",
    "MonteCarloResult",
    "ParameterSummary",
    "RunRecord",
    "format_result",
    "monte_carlo",
]

_DEG = math.pi / 180.0
#: The two-sided 95 % quantile of the standard normal, Φ⁻¹(0.975) [-].
Z_95 = 1.959963984540054

# Output constraints of the paper's designs (MODEL.md §6-7), on the measured outputs:
# sway |v̇| <= 0.05 m/s²; 6-DOF |φ|, |θ| <= 25° (all zero at rest / trim, so symmetric
# about zero). Name -> (lower, upper) [output units]. Used when neither the configuration
# nor the profile's design block gives constraints.
DEFAULT_OUTPUT_BOUNDS: dict[str, dict[str, tuple[float, float]]] = {
    "sway": {"vdot": (-0.05, 0.05)},
    "6dof": {"phi": (-25 * _DEG, 25 * _DEG), "theta": (-25 * _DEG, 25 * _DEG)},
}


class EvaluationError(AuvExciteError):
    """A Monte Carlo campaign was configured with values it cannot use."""


# --- what travels to the workers ---------------------------------------------------------


def _vehicle_state(vehicle) -> tuple:
    """A picklable, hashable description of a :class:`~auv_excite.models.vehicle.Vehicle`."""
    params = tuple((n, p.value, p.unit, p.source) for n, p in sorted(vehicle.parameters.items()))
    identified = tuple(sorted((k, tuple(v)) for k, v in vehicle.identified.items()))
    return (
        vehicle.name,
        params,
        identified,
        float(vehicle.prior_fraction),
        tuple(sorted(vehicle.prior_overrides.items())),
        vehicle.description,
        vehicle.source_path,
    )


def _vehicle_from_state(state):

    name, params, identified, fraction, overrides, description, source = state
    return Vehicle(
        name=name,
        parameters={n: Parameter(n, v, u, s) for n, v, u, s in params},
        identified=dict(identified),
        prior_fraction=fraction,
        prior_overrides=dict(overrides),
        description=description,
        source_path=source,
    )


def _check_bounds(output_bounds) -> tuple:
    """Validate ``{name: (lower, upper)}`` and freeze it as sorted ``(name, (lo, hi))`` pairs."""
    bounds = {}
    items = output_bounds.items() if hasattr(output_bounds, "items") else output_bounds
    for name, lu in items:
        lo, hi = (float(b) for b in lu)
        if not lo < hi:
            raise EvaluationError(f"output_bounds[{name!r}]: lower {lo} must be below upper {hi}")
        bounds[str(name)] = (lo, hi)
    return tuple(sorted(bounds.items()))


@dataclass(frozen=True, eq=False)
class Experiment:
    """A model and an input, in a form that pickles to any worker.

    Build it with :meth:`from_model` or :meth:`from_profile`.

    Attributes
    ----------
    kind : str
        Model kind (``"sway"``, ``"6dof"``).
    vehicle_state : tuple
        The vehicle parameter set, flattened.
    channels, identified : tuple of str
        Input channels and identified parameters of the model.
    u : ndarray [N, m]
        Inputs [SI].
    dt : float
        Sample period [s].
    substeps : int
        RK4 steps per sample period.
    output_bounds : tuple of (name, (lower, upper)), optional
        Output constraints that came with the input (a designed profile's
        ``design.problem.constraints``) [output units]; None: the model kind's default.
    """

    kind: str
    vehicle_state: tuple
    channels: tuple[str, ...]
    identified: tuple[str, ...]
    u: np.ndarray
    dt: float
    substeps: int = 1
    output_bounds: tuple | None = None

    @classmethod
    def from_model(
        cls, model, u, dt: float, *, substeps: int = 1, output_bounds=None
    ) -> Experiment:
        """From a built model, inputs ``u`` [N, m] [SI] and sample period ``dt`` [s].

        ``output_bounds`` maps output names to ``(lower, upper)`` [output units].
        """
        u = np.asarray(u, dtype=float)
        if u.ndim == 1 and model.n_inputs == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != model.n_inputs:
            raise EvaluationError(
                f"u: expected shape [N, {model.n_inputs}] (channels "
                f"{list(model.input_names)}), got {u.shape}"
            )
        if not np.all(np.isfinite(u)):
            raise EvaluationError("u: contains NaN or infinite values")
        dt = float(dt)
        if not (np.isfinite(dt) and dt > 0):
            raise EvaluationError(f"dt: expected a positive sample period [s], got {dt}")
        return cls(
            model.kind,
            _vehicle_state(model.vehicle),
            tuple(model.input_names),
            tuple(model.parameter_names),
            np.ascontiguousarray(u),
            dt,
            int(substeps),
            None if output_bounds is None else _check_bounds(output_bounds),
        )

    @classmethod
    def from_profile(cls, profile, *, substeps: int = 1) -> Experiment:
        """From a :class:`~auv_excite.signals.profiles.Profile` (or the path of a profile file)."""
        if not hasattr(profile, "build_model"):
            profile = load_profile(profile)
        model = profile.build_model()
        bounds = None
        constraints = lookup(profile.design, "problem", "constraints")
        if constraints:
            # The designer's constraints |y_c - y0_c| <= bound, y0 = output at the initial
            # (rest or trim) state with the neutral input (design.OutputConstraint).

            y0 = np.asarray(
                model.outputs(jnp.asarray(model.x0), jnp.asarray(model.u0), model.theta_nominal)
            )
            bounds = {}
            for c in constraints if isinstance(constraints, list) else [constraints]:
                output, lam = lookup(c, "output"), lookup(c, "bound")
                if not (
                    isinstance(output, str)
                    and output in model.output_names
                    and is_number(lam)
                    and math.isfinite(lam)
                    and lam > 0
                ):
                    raise EvaluationError(
                        f"profile design constraint {excerpt(c)}: expected {{'output': one of "
                        f"{list(model.output_names)}, 'bound': a positive number}}"
                    )
                j = model.output_names.index(output)
                bounds[output] = (float(y0[j]) - lam, float(y0[j]) + lam)
        return cls.from_model(
            model, profile.u, profile.sample_period, substeps=substeps, output_bounds=bounds
        )

    @property
    def key(self) -> str:
        """Digest identifying the experiment (for the per-process model cache)."""
        h = hashlib.sha256()
        h.update(repr((self.kind, self.vehicle_state, self.channels, self.identified)).encode())
        h.update(repr((self.u.shape, self.dt, self.substeps, self.output_bounds)).encode())
        h.update(self.u.tobytes())
        return h.hexdigest()

    def build_model(self):
        """The model, rebuilt from the flattened description."""

        return build_model(
            self.kind,
            _vehicle_from_state(self.vehicle_state),
            channels=self.channels,
            identified=self.identified,
        )


# --- configuration and results ------------------------------------------------------------

_STARTS = ("nominal", "truth", "random")


@dataclass(frozen=True)
class MonteCarloConfig:
    """Settings of a campaign. Every field has a default except ``runs``.

    Attributes
    ----------
    runs : int
        Number of independent runs (paper: 1000).
    uncertainty : float
        Half-width of the box the true θ is drawn from, as a fraction of ``|θN|`` [-];
        0 runs at nominal (Table 2), 0.25 is the paper's Table 3.
    snr : float
        Signal-to-noise ratio of the noise model [-, or dB with ``snr_unit="db"``,
        20 log10 of the amplitude ratio].
    snr_unit : {"amplitude", "db"}
        How ``snr`` is given (MODEL.md §8: σ = RMS(y) / snr as an amplitude ratio), y the
        noise-free outputs of the calm trial at the run's θ: sensor offsets, an initial
        state, a current or its drift do not change σ.
    seed : int
        Base seed; run i uses ``SeedSequence(seed).spawn(runs)[i]``.
    start : {"nominal", "truth", "random"}
        Estimator start: nominal θN, the run's true θ, or uniform in the box the truth is
        drawn from (θN ± uncertainty · |θN|; the vehicle's prior box when uncertainty is 0).
    estimate_noise : bool
        Estimate σ from the residuals instead of giving the true σ to the estimator.
    max_nfev : int, optional
        Evaluation limit per fit; default the estimator's.
    output_bounds : mapping output name -> (lower, upper), optional
        Constraints checked on the measured outputs [output units]; default
        :data:`DEFAULT_OUTPUT_BOUNDS` of the model kind. An empty mapping checks nothing.
    sensor_bias : mapping output name -> float, optional
        Constant offset of each named output's sensor [output units], added to every
        measurement (an IMU or DVL bias); default none.
    initial_state : mapping state name -> float, optional
        Where the vehicle starts [SI] (a start away from rest or trim); default the
        model's ``x0``.
    current : sequence of float, optional
        A constant ocean current the vehicle moves in [m/s]: NED (N, E, D), or one value
        per component of the model's ``current_components`` (the sway model's: ``v``,
        across its heading); default still water (:mod:`auv_excite.models.current`).
    nuisances : Nuisances, optional
        What the estimator estimates besides θ
        (:class:`~auv_excite.models.nuisances.Nuisances`); the true CRLB is then the joint
        one. Default none: the
        plain fit, which ignores any bias or start given above.
    current_drift : CurrentDrift, optional
        The current wanders about ``current`` (still water when None) as a first-order
        Gauss–Markov process per horizontal component, held over each sample
        (:class:`~auv_excite.models.current.CurrentDrift`), drawn after the true θ; the
        true CRLB is that of the mean current. Default none: a constant current.
    process_noise : ProcessNoise, optional
        Band-limited random forces on the simulated vehicle
        (:class:`~auv_excite.models.process_noise.ProcessNoise`: its ``ratio`` of
        process-induced to measurement output variance, at each run's true θ and σ, and its
        cutoff); default none.
    method : {"output-error", "filter-error"}
        The estimator's method (:func:`~auv_excite.identification.estimation.estimate`);
        with filter error the true CRLB is that of the innovations' information at the
        true θ and process-noise variance, with the fit's nuisances at the sea's values and
        the vehicle in the sea's current, and the filter takes the forces' cutoff as known.
    """

    runs: int
    uncertainty: float = 0.0
    snr: float = 30.0
    snr_unit: str = "amplitude"
    seed: int = 0
    start: str = "nominal"
    estimate_noise: bool = False
    max_nfev: int | None = None
    output_bounds: Mapping[str, tuple[float, float]] | None = None
    sensor_bias: Mapping[str, float] | None = None
    initial_state: Mapping[str, float] | None = None
    process_noise: ProcessNoise | None = None
    method: str = "output-error"
    nuisances: Nuisances | None = None
    current: tuple[float, ...] | None = None
    current_drift: CurrentDrift | None = None

    def __post_init__(self):
        if self.current_drift is not None and not isinstance(self.current_drift, CurrentDrift):
            raise EvaluationError(
                f"current_drift: expected a CurrentDrift or None, got {self.current_drift!r}"
            )
        if isinstance(self.runs, bool) or not isinstance(self.runs, (int, np.integer)):
            raise EvaluationError(f"runs: expected a positive integer, got {self.runs!r}")
        if self.runs < 1:
            raise EvaluationError(f"runs: expected at least 1, got {self.runs}")
        if not (np.isfinite(self.uncertainty) and 0 <= self.uncertainty < 1):
            raise EvaluationError(
                f"uncertainty: expected a fraction in [0, 1) of |nominal|, got {self.uncertainty}"
            )
        unit = str(self.snr_unit).lower()
        if unit not in ("amplitude", "db"):
            raise EvaluationError(f"snr_unit: expected 'amplitude' or 'db', got {self.snr_unit!r}")
        object.__setattr__(self, "snr_unit", unit)
        if not np.isfinite(self.snr) or (self.snr_unit == "amplitude" and self.snr <= 0):
            raise EvaluationError(f"snr: expected a positive finite ratio, got {self.snr}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise EvaluationError(f"seed: expected a non-negative integer, got {self.seed!r}")
        if self.seed < 0:
            raise EvaluationError(f"seed: expected a non-negative integer, got {self.seed}")
        if self.start not in _STARTS:
            raise EvaluationError(f"start: expected one of {_STARTS}, got {self.start!r}")
        if self.max_nfev is not None and self.max_nfev < 1:
            raise EvaluationError(f"max_nfev: expected a positive integer, got {self.max_nfev}")
        if self.output_bounds is not None:
            object.__setattr__(self, "output_bounds", _check_bounds(self.output_bounds))
        for what in ("sensor_bias", "initial_state"):
            table = getattr(self, what)
            if table is None:
                continue
            bad = {k: v for k, v in dict(table).items()
                   if not (is_number(v) and math.isfinite(v))}  # fmt: skip
            if bad or not isinstance(table, Mapping):
                raise EvaluationError(f"{what}: expected name -> finite number, got {table!r}")
            object.__setattr__(self, what, {str(k): float(v) for k, v in table.items()})
        if self.process_noise is not None and not isinstance(self.process_noise, ProcessNoise):
            raise EvaluationError(
                f"process_noise: expected a ProcessNoise, got {self.process_noise!r}"
            )
        if self.method not in METHODS:
            raise EvaluationError(f"method: expected one of {list(METHODS)}, got {self.method!r}")
        if self.nuisances is not None and not isinstance(self.nuisances, Nuisances):
            raise EvaluationError(f"nuisances: expected a Nuisances, got {self.nuisances!r}")
        if self.current is not None:
            object.__setattr__(self, "current", _check_current(self.current))

    def check_names(self, model) -> None:
        """Refuse a biased output or a start state the model does not have."""
        for what, table, names in (
            ("sensor_bias", self.sensor_bias, model.output_names),
            ("initial_state", self.initial_state, model.state_names),
        ):
            bad = [k for k in table or {} if k not in names]
            if bad:
                raise EvaluationError(
                    f"{what} name(s) {bad} are not of the {model.kind} model ({list(names)})"
                )
        if self.nuisances is not None:
            self.nuisances.check(model)
        if self.current is not None:
            try:
                current_components(model, self.current)
            except ModelError as exc:
                raise EvaluationError(str(exc)) from None

    def bounds_for(self, kind: str, output_names, given=None) -> dict[str, tuple[float, float]]:
        """The output constraints: this config's, else ``given`` (the experiment's), else
        :data:`DEFAULT_OUTPUT_BOUNDS` of the model ``kind``."""
        if self.output_bounds is not None:
            bounds = dict(self.output_bounds)
        elif given is not None:
            bounds = dict(given)
        else:
            bounds = DEFAULT_OUTPUT_BOUNDS.get(kind, {})
        unknown = [n for n in bounds if n not in output_names]
        if unknown:
            raise EvaluationError(
                f"output_bounds name(s) {unknown} are not outputs of the {kind} model "
                f"({list(output_names)})"
            )
        return bounds


@dataclass(frozen=True)
class RunRecord:
    """One run of a campaign (JSON-able: lists and plain numbers).

    With nuisances estimated, ``nuisance_names`` (``x0_<state>``, ``current_<component>``,
    ``bias_<output>``, in that order) name the fit's nuisances, ``nuisance_true`` the sea's values
    (the configured start, sensor offset and current, in the model's frame) [SI],
    ``nuisance_hat`` and ``nuisance_crlb_std_hat`` the fit's estimates and their reported
    std, ``nuisance_crlb_std_true`` the joint CRLB at the truth.
    """

    run: int
    theta_true: list[float]
    theta_hat: list[float] | None
    crlb_std_hat: list[float] | None
    crlb_std_true: list[float] | None
    converged: bool
    constraint_checked: bool
    constraint_kept: bool | None
    nfev: int
    message: str
    process_variance_true: float | None = None
    process_variance_hat: float | None = None
    nuisance_names: list[str] | None = None
    nuisance_true: list[float] | None = None
    nuisance_hat: list[float] | None = None
    nuisance_crlb_std_hat: list[float] | None = None
    nuisance_crlb_std_true: list[float] | None = None

    @classmethod
    def failed(
        cls,
        run: int,
        message: str,
        theta_true=(),
        constraint_checked: bool = False,
        constraint_kept: bool | None = None,
    ) -> RunRecord:
        """A run that produced no estimate (an exception in the run or in its worker)."""
        return cls(
            run=run,
            theta_true=list(theta_true),
            theta_hat=None,
            crlb_std_hat=None,
            crlb_std_true=None,
            converged=False,
            constraint_checked=constraint_checked,
            constraint_kept=constraint_kept,
            nfev=0,
            message=message,
        )


@dataclass(frozen=True)
class ParameterSummary:
    """Per-parameter statistics over the converged runs.

    Attributes
    ----------
    name : str
    nominal : float
        θN [SI].
    mean, std : float
        Mean and standard deviation (n − 1) of θ̂ (Eq. 23–24) [SI]; under uncertainty they
        include the spread of the true θ.
    error_mean, error_std : float
        Mean and std of θ̂ − θ_true [SI] (equal to ``mean − nominal`` and ``std`` at nominal).
    crlb_std : float
        The CRLB std at the true θ [SI]: at nominal, the bound at θN; under uncertainty, the
        RMS over runs of the bound at each run's θ.
    std_over_crlb : float
        ``error_std / crlb_std`` [-]; 1 for an efficient estimator.
    ru_mean, ru_std : float
        Mean and std of RU = 100 · CRLB(θ̂) / |θ̂| [%] (Eq. 25), from each estimate's own bound.
    coverage_95 : float
        Fraction of the converged runs whose reported 95 % interval θ̂ ± 1.96 · CRLB(θ̂)
        contains the true θ [-]. CRLB(θ̂) is the std the estimator reports with its estimate
        (the bound at θ̂, not at the unknown truth), with the true σ or, with
        ``estimate_noise``, σ estimated from that run's residuals as ``auv-excite estimate``
        does; 0.95 means the reported uncertainties are honest. A run without a finite bound
        counts as a miss. The binomial standard error over n runs is sqrt(0.95 · 0.05 / n).
    z_std : float
        Std of the normalised errors (θ̂ − θ_true) / CRLB(θ̂) over the runs with a finite,
        non-zero bound [-]; 1 when the reported uncertainties are honest.
    """

    name: str
    nominal: float
    mean: float | None
    std: float | None
    error_mean: float | None
    error_std: float | None
    crlb_std: float | None
    std_over_crlb: float | None
    ru_mean: float | None
    ru_std: float | None
    coverage_95: float | None = None
    z_std: float | None = None


class CampaignInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGINT) during :func:`monte_carlo`: a ``KeyboardInterrupt`` that carries
    the runs finished so far as ``partial`` (a :class:`MonteCarloResult` whose ``runs`` is
    how many finished and ``runs_requested`` how many were asked for)."""

    def __init__(self, partial: MonteCarloResult):
        super().__init__(f"interrupted after {partial.runs} of {partial.runs_requested} runs")
        self.partial = partial


@dataclass(frozen=True)
class MonteCarloResult:
    """Outcome of a campaign; :meth:`to_dict` gives the JSON of ``auv-excite evaluate``.

    ``nuisances`` summarises the estimated nuisances as ``parameters`` does the derivatives
    (empty when none is estimated), each ``nominal`` being the sea's true value [SI].
    """

    parameters: list[ParameterSummary]
    runs: int
    converged: int
    constraint_kept: int
    constraint_checked: int
    seed: int
    uncertainty: float
    snr: float
    snr_unit: str
    start: str
    estimate_noise: bool
    model: str
    output_bounds: dict
    records: list[RunRecord] = field(repr=False)
    runs_requested: int | None = None  # the configured runs, when fewer were completed
    method: str = "output-error"
    process_noise_ratio: float = 0.0
    nuisances: list[ParameterSummary] = field(default_factory=list)
    current: tuple[float, ...] | None = None
    current_drift: CurrentDrift | None = None

    def to_dict(self, *, include_runs: bool = False) -> dict:
        """JSON-able form; ``include_runs`` adds every run's record under ``"run_records"``."""
        out = {
            "parameters": [asdict(p) for p in self.parameters],
            "runs": self.runs,
            "runs_requested": self.runs if self.runs_requested is None else self.runs_requested,
            "converged": self.converged,
            "constraint_kept": self.constraint_kept,
            "constraint_checked": self.constraint_checked,
            "seed": self.seed,
            "uncertainty": self.uncertainty,
            "snr": self.snr,
            "snr_unit": self.snr_unit,
            "start": self.start,
            "estimate_noise": self.estimate_noise,
            "model": self.model,
            "output_bounds": {k: list(v) for k, v in self.output_bounds.items()},
            "failures": [
                {"run": r.run, "message": r.message} for r in self.records if not r.converged
            ][:50],
        }
        if self.method != "output-error" or self.process_noise_ratio:
            out["method"] = self.method
            out["process_noise_ratio"] = self.process_noise_ratio
        if self.current is not None:  # the sea's current [m/s], as configured
            out["current"] = list(self.current)
        if self.current_drift is not None and self.current_drift.active:
            out["current_drift"] = {"std": self.current_drift.std,
                                    "time_constant": self.current_drift.time_constant}  # fmt: skip
        if self.nuisances:  # "nominal" of a nuisance is the sea's value
            out["nuisances"] = [asdict(p) for p in self.nuisances]
        if include_runs:
            out["run_records"] = [asdict(r) for r in self.records]
        return out

    def array(self, name: str) -> np.ndarray:
        """A per-run field as an array [runs, p] (NaN where a run has none)."""
        p = len(self.parameters)
        rows = [getattr(r, name) for r in self.records]
        return np.array([np.full(p, np.nan) if v is None else v for v in rows], dtype=float)


# --- the work of one run ------------------------------------------------------------------

# Per-process cache: experiment key -> (model, nominal y, nominal CRLB inputs). It holds the
# compiled functions (in ``model._cache``) so that every chunk a worker gets reuses them.
_MODELS: dict[str, object] = {}


def _model_for(experiment: Experiment):
    model = _MODELS.get(experiment.key)
    if model is None:
        if len(_MODELS) > 8:
            _MODELS.clear()
        model = _MODELS[experiment.key] = experiment.build_model()
    return model


def _crlb_at(model, S, sigma) -> np.ndarray:
    """CRLB std of θ and of any nuisance columns of ``S`` beyond it (joint)."""
    nominal = model.theta_nominal
    scale = np.where(np.abs(nominal) > 0, np.abs(nominal), 1.0)
    scale = np.concatenate([scale, np.ones(S.shape[-1] - scale.size)])
    J = (S / sigma[None, :, None] * scale).reshape(-1, scale.size)
    return _crlb(J, scale)[1]


def _check_current(current) -> tuple[float, ...]:
    """A current of finite numbers [m/s] (the model checks how many, in ``check_names``)."""
    try:
        values = tuple(float(c) for c in current)
    except (TypeError, ValueError):
        values = ()
    if not values or not all(math.isfinite(c) for c in values):
        raise EvaluationError(
            f"current: expected finite numbers [m/s], NED (N, E, D) or one per component of "
            f"the model's current, got {current!r}"
        )
    return values


def _sea_truth(experiment, model, config: MonteCarloConfig, theta_true):
    """Noise-free outputs from the configured start, their sensitivities to θ and to the
    nuisances the fit estimates (bias columns one-hot), and the sensor biases [per output]."""
    x0 = _start(model, config)
    nuisances = config.nuisances or Nuisances()
    current = config.current
    if current is not None:  # the truth's current, in the model's components
        current = current_components(model, current)
    y, S = nuisance_sensitivities(model, experiment.u, experiment.dt, theta_true, x0,
                                  nuisances, substeps=experiment.substeps,
                                  current=current)  # fmt: skip
    bias = np.array([(config.sensor_bias or {}).get(o, 0.0) for o in model.output_names])
    return y, S, bias


def _nuisance_truth(model, config: MonteCarloConfig, names) -> list[float]:
    """The sea's value of each of the fit's nuisances ``names`` [SI]: the configured start
    (else the model's x0), sensor offset (else 0) and current component (else 0)."""
    states, x0 = list(model.state_names), _start(model, config)
    current = (np.zeros(len(model.current_components)) if config.current is None
               else np.asarray(current_components(model, config.current), dtype=float))  # fmt: skip
    out = []
    for name in names:
        kind, _, what = name.partition("_")
        if kind == "x0":
            out.append(float(x0[states.index(what)]))
        elif kind == "bias":
            out.append(float((config.sensor_bias or {}).get(what, 0.0)))
        else:
            out.append(float(current[list(model.current_components).index(what)]))
    return out


def _drifting(config: MonteCarloConfig) -> bool:
    return config.current_drift is not None and config.current_drift.active


def _start(model, config: MonteCarloConfig) -> np.ndarray:
    """The truth's initial state [SI]: the model's x0 with the configured states set."""
    x0 = np.asarray(model.x0, dtype=float).copy()
    for name, value in (config.initial_state or {}).items():
        x0[list(model.state_names).index(name)] = value
    return x0


def _drift_outputs(experiment, model, config, theta, current, w=None) -> np.ndarray:
    """Noise-free outputs [N, ny] in the drifting current ``current`` [N, 3] NED (held over
    each sample), from the configured start, with the forces ``w`` [N, nf] if given."""
    if w is None:
        step = make_stepper(model, experiment.dt, substeps=experiment.substeps,
                            current=current[0])  # fmt: skip
    else:
        forced = make_forced_stepper(model, experiment.dt, substeps=experiment.substeps,
                                     current=current[0])  # fmt: skip
    x, ys = _start(model, config), []
    for k, uk in enumerate(np.asarray(experiment.u, dtype=float)):
        if w is None:
            x, y = step(x, uk, theta, current=current[k])
        else:
            x, y = forced(x, uk, w[k], theta, current=current[k])
        ys.append(y)
    return np.array(ys)


def _forced_measurement(experiment, model, config, theta_true, y, bias, sigma, rng,
                        current=None):  # fmt: skip
    """Measurements under the configured process noise (none at ratio 0), drawn after the
    true θ: the forces, then the measurement noise. Returns ``(z, V)``, V = q² [N²].
    ``current`` [N, 3]: the drifting current the forced vehicle moves in."""
    pn = config.process_noise or ProcessNoise()
    n = experiment.u.shape[0]
    q = pn.force_std(model, experiment.dt, theta_true, sigma, n)
    if q > 0:
        w = force_sequence(model, n, experiment.dt, q, pn.cutoff, rng)
        if current is not None:
            y = _drift_outputs(experiment, model, config, theta_true, current, w)
        else:
            y = simulate_forced(model, experiment.u, experiment.dt, w, theta_true,
                                x0=_start(model, config), substeps=experiment.substeps,
                                current=config.current).y  # fmt: skip
    elif current is not None:
        y = _drift_outputs(experiment, model, config, theta_true, current)
    return add_noise(y + bias, sigma, rng), q * q


def _one_run(experiment, model, config: MonteCarloConfig, index: int, seed_seq, bounds, fit):

    rng = np.random.default_rng(seed_seq)
    forced = config.process_noise is not None and config.process_noise.active
    filtered = config.method == "filter-error"
    variance_true = None
    nominal = model.theta_nominal
    half = config.uncertainty * np.abs(nominal)
    theta_true = nominal if config.uncertainty == 0 else rng.uniform(nominal - half, nominal + half)
    if config.start == "nominal":
        theta0 = nominal
    elif config.start == "truth":
        theta0 = theta_true
    elif config.uncertainty > 0:  # the same box as the truth's
        theta0 = rng.uniform(nominal - half, nominal + half)
    else:
        lo, hi = model.prior_bounds()
        theta0 = rng.uniform(lo, hi)
    checked, kept = False, None
    sea = (config.sensor_bias or config.initial_state or config.nuisances or config.current
           or _drifting(config))  # fmt: skip
    try:
        if sea:
            y, S, bias = _sea_truth(experiment, model, config, theta_true)
        else:
            y, S = output_sensitivities(
                model, experiment.u, experiment.dt, theta_true, substeps=experiment.substeps
            )
            bias = 0.0
        if not np.all(np.isfinite(y)):
            raise FloatingPointError("the simulation at the true θ is not finite")
        noise = NoiseModel(snr=config.snr, snr_unit=config.snr_unit)
        # The sensors' noise is that of the calm trial at the same θ, as the sim node sets
        # it (noise_sigma_for_profile): a current, an offset or a moving start adds to the
        # RMS of what a DVL or a gyro measures, but does not make it noisier.
        calm = y if not sea else simulate(model, experiment.u, experiment.dt, theta_true,
                                          substeps=experiment.substeps).y  # fmt: skip
        sigma = np.asarray(noise.sigma(calm), dtype=float)
        drift = None
        if _drifting(config):  # the sea's current, drawn after θ; σ stays the calm trial's
            mean = np.zeros(3) if config.current is None else current_ned(model, config.current)
            drift = config.current_drift.series(mean, experiment.u.shape[0], experiment.dt, rng)
        if forced or filtered:  # simulates in the drifting current itself, forced or not
            z, variance_true = _forced_measurement(experiment, model, config, theta_true, y,
                                                   bias, sigma, rng, drift)  # fmt: skip
        else:
            if drift is not None:
                y = _drift_outputs(experiment, model, config, theta_true, drift)
            z = add_noise(y + bias, sigma, rng) if sea else add_noise(y, sigma, rng)
        checked = True
        kept = True
        for name, (lo_b, hi_b) in bounds.items():
            c = model.output_names.index(name)
            kept = kept and bool(np.all((z[:, c] >= lo_b) & (z[:, c] <= hi_b)))
        p = model.n_parameters
        crlb_joint = _crlb_at(model, S, sigma)
        crlb_true, crlb_nuisances = crlb_joint[:p], crlb_joint[p:]
        extra = {} if config.nuisances is None else {"nuisances": config.nuisances}
        if filtered:  # the innovations' information at the truth, the sea's nuisances in it
            cutoff = (config.process_noise or ProcessNoise()).cutoff
            extra = {**extra, "method": "filter-error", "process_cutoff": cutoff}
            nuis = config.nuisances if config.nuisances and config.nuisances.chosen else None
            names = () if nuis is None else nuis.names(model)
            fim = filter_error_information(
                model, experiment.u, z, experiment.dt, theta_true, variance_true, sigma,
                cutoff=cutoff, substeps=experiment.substeps, x0=_start(model, config),
                nuisances=nuis, current=config.current,
                nuisance_values=_nuisance_truth(model, config, names) if names else None,
            )[2]  # fmt: skip
            crlb_all = np.sqrt(np.diag(np.linalg.inv(fim)))
            crlb_true, crlb_nuisances = crlb_all[:p], crlb_all[p + 1 : p + 1 + len(names)]
        res = fit(
            model,
            experiment.u,
            z,
            experiment.dt,
            theta0=theta0,
            sigma=None if config.estimate_noise else sigma,
            estimate_noise=config.estimate_noise,
            max_nfev=config.max_nfev,
            substeps=experiment.substeps,
            **extra,
        )
        return RunRecord(
            run=index,
            theta_true=theta_true.tolist(),
            theta_hat=res.theta.tolist(),
            crlb_std_hat=res.crlb_std.tolist(),
            crlb_std_true=crlb_true.tolist(),
            converged=bool(res.converged),
            constraint_checked=checked,
            constraint_kept=kept,
            nfev=int(res.nfev),
            message=res.message,
            process_variance_true=variance_true,
            process_variance_hat=float(res.nuisances[0]) if filtered else None,
            **_nuisance_fields(model, config, res, filtered, crlb_nuisances),
        )
    except Exception as exc:  # one failed run never stops the campaign
        return RunRecord.failed(
            index, f"{type(exc).__name__}: {exc}", theta_true.tolist(), checked, kept
        )


def _nuisance_fields(model, config, res, filtered: bool, crlb_true) -> dict:
    """The run record's nuisance fields (none without nuisances): the fit's estimates and
    bounds after filter error's process variance, the sea's values and the bound at them."""
    first = 1 if filtered else 0  # filter error's first nuisance: the process variance
    names = tuple(res.nuisance_names[first:])
    if not names:
        return {}
    return {
        "nuisance_names": list(names),
        "nuisance_true": _nuisance_truth(model, config, names),
        "nuisance_hat": np.asarray(res.nuisances[first:], dtype=float).tolist(),
        "nuisance_crlb_std_hat": np.asarray(res.nuisance_crlb_std[first:], float).tolist(),
        "nuisance_crlb_std_true": np.asarray(crlb_true, dtype=float).tolist(),
    }


def _run_chunk(experiment: Experiment, config: MonteCarloConfig, indices, seeds, fit=None):
    """Worker entry point: the runs ``indices`` with their seed sequences."""
    model = _model_for(experiment)
    bounds = config.bounds_for(model.kind, model.output_names, experiment.output_bounds)
    fit = estimate if fit is None else fit
    return [
        _one_run(experiment, model, config, int(i), s, bounds, fit)
        for i, s in zip(indices, seeds, strict=True)
    ]


# --- the campaign -------------------------------------------------------------------------


def _summaries(names, nominal, hat, true, crlb_hat, crlb_true, ru=True) -> list[ParameterSummary]:
    """Per-column statistics of the converged runs' estimates ``hat`` [n, p] against
    ``true`` [n, p], with their reported stds ``crlb_hat`` and the bounds at the truth
    ``crlb_true`` (see :class:`ParameterSummary`); without ``ru`` (nuisances, whose truth
    may be 0) the relative uncertainties are None."""
    p = len(names)
    hat, true = np.asarray(hat, float).reshape(-1, p), np.asarray(true, float).reshape(-1, p)
    crlb_hat = np.asarray(crlb_hat, float).reshape(-1, p)
    crlb_true = np.asarray(crlb_true, float).reshape(-1, p)
    n = hat.shape[0]

    def stats(a):
        if n == 0:
            return np.full(p, np.nan), np.full(p, np.nan)
        return a.mean(axis=0), (a.std(axis=0, ddof=1) if n > 1 else np.full(p, np.nan))

    mean, std = stats(hat)
    err_mean, err_std = stats(hat - true)
    with np.errstate(divide="ignore", invalid="ignore"):
        ru_mean, ru_std = stats(100.0 * crlb_hat / np.abs(hat))
        z = (hat - true) / crlb_hat
        # a run whose reported std is NaN (no bound: U = 0) covers nothing, and has no z
        coverage = np.mean(np.abs(z) <= Z_95, axis=0) if n else np.full(p, np.nan)
        finite = np.isfinite(z)
        z_std = np.array(
            [
                np.std(z[finite[:, j], j], ddof=1) if finite[:, j].sum() > 1 else np.nan
                for j in range(p)
            ]
        )
        crlb = np.sqrt(np.mean(np.square(crlb_true), axis=0)) if n else np.full(p, np.nan)
        ratio = err_std / crlb

    def num(x):
        x = float(x)
        return x if np.isfinite(x) else None

    return [
        ParameterSummary(
            name=names[j],
            nominal=float(nominal[j]),
            mean=num(mean[j]),
            std=num(std[j]),
            error_mean=num(err_mean[j]),
            error_std=num(err_std[j]),
            crlb_std=num(crlb[j]),
            std_over_crlb=num(ratio[j]),
            ru_mean=num(ru_mean[j]) if ru else None,
            ru_std=num(ru_std[j]) if ru else None,
            coverage_95=num(coverage[j]),
            z_std=num(z_std[j]),
        )
        for j in range(p)
    ]


def _summarise(model, config: MonteCarloConfig, records, bounds) -> MonteCarloResult:
    ok = [r for r in records if r.converged]
    params = _summaries(
        model.parameter_names, model.theta_nominal, [r.theta_hat for r in ok],
        [r.theta_true for r in ok], [r.crlb_std_hat for r in ok], [r.crlb_std_true for r in ok],
    )  # fmt: skip
    n = len(ok)
    with_nuisances = [r for r in ok if r.nuisance_names]
    nuisances = []
    if with_nuisances:  # every run fits the same nuisances: their names and truth are one
        first = with_nuisances[0]
        nuisances = _summaries(
            first.nuisance_names, first.nuisance_true, [r.nuisance_hat for r in with_nuisances],
            [r.nuisance_true for r in with_nuisances],
            [r.nuisance_crlb_std_hat for r in with_nuisances],
            [r.nuisance_crlb_std_true for r in with_nuisances], ru=False,
        )  # fmt: skip
    return MonteCarloResult(
        parameters=params,
        runs=len(records),
        converged=n,
        constraint_kept=sum(1 for r in records if r.constraint_kept),
        constraint_checked=sum(1 for r in records if r.constraint_checked),
        seed=int(config.seed),
        uncertainty=float(config.uncertainty),
        snr=float(config.snr),
        snr_unit=config.snr_unit,
        start=config.start,
        estimate_noise=bool(config.estimate_noise),
        model=model.kind,
        output_bounds={k: tuple(v) for k, v in bounds.items()},
        records=records,
        method=config.method,
        process_noise_ratio=float(config.process_noise.ratio if config.process_noise else 0.0),
        nuisances=nuisances,
        current=None if config.current is None else tuple(config.current),
        current_drift=config.current_drift,
    )


def _default_executor(workers: int | None, runs: int) -> ProcessPoolExecutor:
    workers = workers or os.cpu_count() or 1
    return ProcessPoolExecutor(
        max_workers=max(1, min(workers, runs)), mp_context=multiprocessing.get_context("spawn")
    )


def monte_carlo(
    experiment,
    config: MonteCarloConfig,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    chunk_size: int | None = None,
    progress: bool = True,
    fit: Callable | None = None,
) -> MonteCarloResult:
    """Run a Monte Carlo campaign of noise + estimation (Tables 2 and 3).

    Parameters
    ----------
    experiment : Experiment or Profile or path
        The model and input; a profile is converted with :meth:`Experiment.from_profile`.
    config : MonteCarloConfig
        Runs, uncertainty, SNR, seed and estimator settings.
    executor : concurrent.futures.Executor, optional
        Where the runs go. Default: a ``ProcessPoolExecutor`` (spawn) of ``workers``
        processes, shut down at the end. A given executor is used as is and left open
        (e.g. ``dask.distributed.Client(...).get_executor()``).
    workers : int, optional
        Processes of the default executor; default ``os.cpu_count()``.
    chunk_size : int, optional
        Runs per task; default about a quarter of an even share per worker (at most 50).
    progress : bool
        Show a progress bar on stderr.
    fit : callable, optional
        The estimator, called like
        :func:`~auv_excite.identification.estimation.estimate`; it must be picklable (a
        module-level function) for process executors. Default ``estimate``.

    Returns
    -------
    MonteCarloResult
        Identical, bit for bit, for the same experiment, configuration and seed, whatever
        the executor.

    Examples
    --------
    >>> from concurrent.futures import ThreadPoolExecutor
    >>> from auv_excite.signals.designs import robust_design
    >>> with ThreadPoolExecutor(1) as ex:
    ...     mc = monte_carlo(robust_design("sway"), MonteCarloConfig(runs=4, seed=0),
    ...                      executor=ex, progress=False)
    >>> mc.runs, mc.converged, [p.name for p in mc.parameters]
    (4, 4, ['Yvdot', 'Yv', 'Yvv'])
    """
    if not isinstance(experiment, Experiment):
        experiment = Experiment.from_profile(experiment)
    if not isinstance(config, MonteCarloConfig):
        raise EvaluationError(f"config: expected a MonteCarloConfig, got {type(config).__name__}")
    model = _model_for(experiment)
    bounds = config.bounds_for(model.kind, model.output_names, experiment.output_bounds)
    # Settings that would fail every run are refused here, once, not recorded runs times.
    config.check_names(model)
    NoiseModel(snr=config.snr, snr_unit=config.snr_unit)
    seeds = np.random.SeedSequence(config.seed).spawn(config.runs)
    own = executor is None
    if own:
        executor = _default_executor(workers, config.runs)
    n_workers = getattr(executor, "_max_workers", None) or workers or os.cpu_count() or 1
    if chunk_size is None:
        chunk_size = max(1, min(50, math.ceil(config.runs / (4 * n_workers))))
    chunks = [
        (list(range(a, min(a + chunk_size, config.runs))), seeds[a : a + chunk_size])
        for a in range(0, config.runs, chunk_size)
    ]
    bar = progress_bar(config.runs, desc="evaluate", unit="run", enabled=progress)
    records: list[RunRecord] = []
    interrupted = False
    futures: dict = {}
    try:
        futures = {
            executor.submit(_run_chunk, experiment, config, idx, ss, fit): idx for idx, ss in chunks
        }
        for fut in as_completed(futures):
            idx = futures[fut]
            try:
                got = fut.result()
            except Exception as exc:  # a lost worker loses its chunk, not the campaign
                msg = f"worker failed: {type(exc).__name__}: {exc}"
                got = [RunRecord.failed(i, msg) for i in idx]
            records.extend(got)
            bar.update(len(got))
    except KeyboardInterrupt:  # Ctrl-C reaches the workers too; keep what has finished
        interrupted = True
        for fut in futures:  # also on an executor that is not ours
            fut.cancel()
    finally:
        bar.close()
        if own:
            executor.shutdown(wait=True, cancel_futures=True)
    records.sort(key=lambda r: r.run)
    result = _summarise(model, config, records, bounds)
    if interrupted:
        raise CampaignInterrupted(replace(result, runs_requested=config.runs))
    return result


# --- the campaign's table -----------------------------------------------------------------


def format_result(result: MonteCarloResult) -> str:
    """The per-parameter table of a campaign, as ``auv-excite evaluate`` prints it."""

    def f(x, spec):
        return (
            format(x, spec)
            if x is not None
            else format("-", spec[:-3] + "s" if "." in spec else spec)
        )

    head = (
        f"{'parameter':<10} {'nominal':>11} {'mean':>11} {'std':>10} {'crlb std':>10} "
        f"{'std/crlb':>8} {'RU mean %':>10} {'RU std %':>9} {'cover95 %':>9}"
    )
    lines = [head]
    for p in result.parameters:
        lines.append(
            f"{p.name:<10} {p.nominal:>11.5g} {f(p.mean, '>11.5g')} {f(p.std, '>10.4g')} "
            f"{f(p.crlb_std, '>10.4g')} {f(p.std_over_crlb, '>8.3f')} "
            f"{f(p.ru_mean, '>10.4f')} {f(p.ru_std, '>9.4f')} "
            f"{f(None if p.coverage_95 is None else 100 * p.coverage_95, '>9.1f')}"
        )
    if result.nuisances:
        lines.append("")
        lines.append(f"{'nuisance':<10} {'true':>11} {'mean':>11} {'std':>10} {'crlb std':>10} "
                     f"{'std/crlb':>8} {'cover95 %':>9}")  # fmt: skip
        for p in result.nuisances:
            lines.append(
                f"{p.name:<10} {p.nominal:>11.5g} {f(p.mean, '>11.5g')} {f(p.std, '>10.4g')} "
                f"{f(p.crlb_std, '>10.4g')} {f(p.std_over_crlb, '>8.3f')} "
                f"{f(None if p.coverage_95 is None else 100 * p.coverage_95, '>9.1f')}"
            )
    where = "nominal" if result.uncertainty == 0 else f"+/-{100 * result.uncertainty:g} % box"
    lines.append("")
    lines.append(
        f"{result.model} model, {result.runs} runs"
        + (
            f" (interrupted: of {result.runs_requested} asked for)"
            if result.runs_requested is not None and result.runs_requested != result.runs
            else ""
        )
        + f" at {where}, SNR {result.snr:g}"
        f"{' dB' if result.snr_unit == 'db' else ''}, seed {result.seed}: "
        f"{result.converged} converged; constraint kept in {result.constraint_kept} of "
        f"{result.constraint_checked} runs checked"
    )
    if result.current is not None or result.current_drift is not None:
        drift = result.current_drift
        lines.append(
            f"in a current of {list(result.current or (0.0,))} m/s"
            + (
                f", drifting with std {drift.std:g} m/s, tau {drift.time_constant:g} s"
                if drift is not None and drift.active
                else ""
            )  # fmt: skip
        )
    if result.method != "output-error" or result.process_noise_ratio:
        lines.append(
            f"estimated by {result.method}; process noise at a ratio of "
            f"{result.process_noise_ratio:g} to the measurement output variance"
        )
    lines.append(
        "cover95: share of runs whose reported interval estimate +/- 1.96 crlb std (each "
        "run's own) holds the true value; 95 when the reported uncertainties are honest"
    )
    failures = [r for r in result.records if not r.converged]
    if failures:
        lines.append(
            f"{len(failures)} run(s) not converged; first: run {failures[0].run}: "
            f"{failures[0].message}"
        )
    return "\n".join(lines)
