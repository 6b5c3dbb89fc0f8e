"""The typed results of a reproduction, part by part, as ``results.json`` holds them.

Each record's ``to_dict()`` gives its part of ``results.json`` (the keys in the file's
order, the numbers as computed) and ``from_dict()`` reads that part back, so
``ReproductionResults.from_dict(d).to_dict() == d`` for a ``results.json`` written by
``auv-excite reproduce``. A field that is None where the docstring says *optional* is left
out of ``to_dict()`` (a run writes it only when it computed it); ``from_dict`` takes the
defaults of the fields that results written by earlier versions lack and ignores keys it
does not know.

Units: as the report prints them; each field says its own. Design keys are those of
:func:`auv_excite.reproduce.report.design_problem`; input labels are ``optimal``,
``robust``, ``minimax`` and the standard inputs' kinds (``zigzag``, ``aprbs``, ...).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from auv_excite.identification.evaluation import ParameterSummary
from auv_excite.reproduce.options import Budget

__all__ = [
    "BackedOffOptimal",
    "Claim",
    "DesignRecord",
    "FiniteDifferenceCheck",
    "MonteCarloTable",
    "PairedDifference",
    "PairedRU",
    "ReproductionResults",
    "SensitivityCheck",
    "SixdofInputScore",
    "SixdofStudy",
    "SwayInputScore",
    "SwayStudy",
]


def _flat_from_dict(cls, d: Mapping):
    """``cls(**d)`` over ``cls``'s fields: a missing field takes its default (KeyError
    without one), a key ``cls`` has no field for is ignored."""
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in d:
            kw[f.name] = d[f.name]
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise KeyError(f.name)
    return cls(**kw)


def _flat_to_dict(obj, optional=()) -> dict:
    """The fields of a flat record in their order; those in ``optional`` left out when None."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name in optional and v is None:
            continue
        out[f.name] = dict(v) if isinstance(v, dict) else v
    return out


@dataclass(frozen=True)
class PairedDifference:
    """Means of two per-draw values and of their paired difference (b − a).

    Attributes
    ----------
    a, b : float or None
        The means over the draws used, in the unit of the values (None without a draw).
    diff : float or None
        Mean of b − a over those draws.
    diff_se : float or None
        Its standard error (None for fewer than 2 draws).
    n : int
        Draws used [-] (those where both values are finite).
    """

    a: float | None
    b: float | None
    diff: float | None
    diff_se: float | None
    n: int

    def to_dict(self) -> dict:
        return _flat_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> PairedDifference:
        return _flat_from_dict(cls, d)


@dataclass(frozen=True)
class DesignRecord:
    """Where a design the reproduction used came from, and how good it was found to be.

    Attributes
    ----------
    key : str
        ``sway-optimal``, ``sway-robust``, ``sway-minimax`` or ``6dof-robust``.
    criterion : str
        ``trace``, ``det`` or ``maxeig`` (of M_rel⁻¹).
    noise : str
        Noise R of the design: ``reference`` (known R) or ``own`` (each input's own RMS).
    source : str
        ``designed in this run`` or ``reused (<where>)``.
    path : str
        The profile it was read from or written to.
    pso : dict or None
        The PSO options (particles, iterations, ...) the profile records.
    seed : int or None
        Seed of the design.
    wall_time_s : float or None
        Design time [s].
    criterion_expected, criterion_nominal : float or None
        The criterion over the prior draws / at nominal [-].
    constraint_satisfaction : float or None
        Share of the check's prior draws keeping the output constraints [-].
    maxcv : float, optional
        Largest constraint violation of the PSO's best point (designs made in this run).
    method : str
        The design method that made it (``design --method``): ``pso`` or ``hybrid``; a
        profile that does not name one was made by the PSO (the only method then).
    """

    key: str
    source: str
    path: str
    criterion: str = "trace"
    noise: str = "own"
    pso: dict | None = None
    seed: int | None = None
    wall_time_s: float | None = None
    criterion_expected: float | None = None
    criterion_nominal: float | None = None
    constraint_satisfaction: float | None = None
    maxcv: float | None = None
    method: str = "pso"

    _ORDER = ("key", "criterion", "noise", "source", "path", "method", "pso", "seed",
              "wall_time_s", "criterion_expected", "criterion_nominal",
              "constraint_satisfaction")  # fmt: skip

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self._ORDER}
        if self.maxcv is not None:
            out["maxcv"] = self.maxcv
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> DesignRecord:
        return _flat_from_dict(cls, d)


@dataclass(frozen=True)
class MonteCarloTable:
    """One Monte Carlo campaign of the report (Tables 2–4): the summary of
    :class:`~auv_excite.identification.evaluation.MonteCarloResult` with its parameters
    by name.

    Attributes
    ----------
    runs, converged : int
        Runs made and runs that converged [-].
    constraint_kept, constraint_checked : int
        Runs whose measured outputs kept the constraints / runs checked [-].
    parameters : dict of str to ParameterSummary
        Per parameter, in the model's order.
    runs_requested, seed, uncertainty, snr, snr_unit, start, estimate_noise, model,
    output_bounds, failures
        As in :meth:`MonteCarloResult.to_dict` (None where earlier results lack them).
    """

    runs: int
    converged: int
    constraint_kept: int
    constraint_checked: int
    parameters: dict[str, ParameterSummary]
    runs_requested: int | None = None
    seed: int | None = None
    uncertainty: float | None = None
    snr: float | None = None
    snr_unit: str | None = None
    start: str | None = None
    estimate_noise: bool | None = None
    model: str | None = None
    output_bounds: dict | None = None
    failures: list | None = None

    _ORDER = ("runs", "runs_requested", "converged", "constraint_kept", "constraint_checked",
              "seed", "uncertainty", "snr", "snr_unit", "start", "estimate_noise", "model",
              "output_bounds", "failures")  # fmt: skip

    @classmethod
    def from_result(cls, result) -> MonteCarloTable:
        """From a :class:`~auv_excite.identification.evaluation.MonteCarloResult`.

        Raises
        ------
        TypeError
            If its ``to_dict()`` has a key this table has no field for (results.json would
            lose it).
        """
        d = result.to_dict()
        known = {f.name for f in dataclasses.fields(cls)}
        if extra := [k for k in d if k not in known]:
            raise TypeError(
                f"MonteCarloResult.to_dict() has key(s) {extra} that MonteCarloTable has no "
                "field for; add them to MonteCarloTable so that results.json keeps them"
            )
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self._ORDER}
        out["parameters"] = {n: asdict(p) for n, p in self.parameters.items()}
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> MonteCarloTable:
        """From results.json's table (parameters by name) or ``MonteCarloResult.to_dict()``
        (parameters as a list)."""
        params = d["parameters"]
        rows = params.values() if isinstance(params, Mapping) else params
        summaries = [_flat_from_dict(ParameterSummary, p) for p in rows]
        return _flat_from_dict(cls, {**d, "parameters": {p.name: p for p in summaries}})


@dataclass(frozen=True)
class PairedRU:
    """Run by run RU [%] of the robust minus the optimal design under ±25 % (Table 3).

    Attributes
    ----------
    paired : bool
        Whether both campaigns drew the same θ and noise in each run.
    parameters : dict of str to PairedDifference
        Per parameter: mean RU of the optimal (a) and robust (b) design [%] and their
        paired difference [%], over the runs both converged.
    """

    paired: bool
    parameters: dict[str, PairedDifference]

    def to_dict(self) -> dict:
        return {"paired": self.paired,
                "parameters": {n: d.to_dict() for n, d in self.parameters.items()}}  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping) -> PairedRU:
        params = {n: PairedDifference.from_dict(v) for n, v in d["parameters"].items()}
        return cls(paired=d["paired"], parameters=params)


@dataclass(frozen=True)
class BackedOffOptimal:
    """The optimal sway design scaled down until it keeps the envelope, against the robust
    design on the same prior draws.

    Attributes
    ----------
    kept_target : float
        Share of draws [-] the scaled design must keep |v̇| <= 0.05 m/s² on.
    scale : float
        The scaling s of the deflections about the neutral input [-].
    kept, kept_unscaled, kept_robust : float
        Share of draws kept [-] by the scaled, unscaled optimal and robust designs.
    paired : PairedDifference
        Expected tr(M_rel⁻¹) [-] of the scaled optimal (a) and robust (b) design, and the
        paired difference; written flat beside the fields above.
    """

    kept_target: float
    scale: float
    kept: float
    kept_unscaled: float
    kept_robust: float
    paired: PairedDifference

    def to_dict(self) -> dict:
        keys = ("kept_target", "scale", "kept", "kept_unscaled", "kept_robust")
        return {k: getattr(self, k) for k in keys} | self.paired.to_dict()

    @classmethod
    def from_dict(cls, d: Mapping) -> BackedOffOptimal:
        return cls(d["kept_target"], d["scale"], d["kept"], d["kept_unscaled"],
                   d["kept_robust"], PairedDifference.from_dict(d))  # fmt: skip


@dataclass(frozen=True)
class SwayInputScore:
    """The information of one sway input (designed or standard), at nominal and over the prior.

    Attributes
    ----------
    relative_crlb_percent : dict of str to float
        Relative CRLB at nominal per parameter [%].
    trace_nominal, trace_expected, trace_worst : float
        tr(M_rel⁻¹) at nominal, mean and max over the prior draws [-].
    peak_vdot_nominal : float
        Peak |v̇| at nominal [m/s²].
    constraint_fraction_prior : float
        Share of the prior draws whose noise-free |v̇| stays <= 0.05 m/s² [-].
    """

    relative_crlb_percent: dict[str, float]
    trace_nominal: float
    trace_expected: float
    trace_worst: float
    peak_vdot_nominal: float
    constraint_fraction_prior: float

    def to_dict(self) -> dict:
        return _flat_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> SwayInputScore:
        return _flat_from_dict(cls, d)


@dataclass(frozen=True)
class SixdofInputScore:
    """The information of one 6-DOF input (the robust design, the zigzag, standard inputs).

    Attributes
    ----------
    relative_crlb_percent : dict of str to float or None
        Relative CRLB at nominal per parameter [%] (None where not finite).
    trace_nominal, trace_expected, trace_worst : float or None
        tr(M_rel⁻¹) at nominal, mean and max over the prior draws [-].
    peak_phi_deg, peak_theta_deg : float
        Peak |φ|, |θ| at nominal [deg].
    """

    relative_crlb_percent: dict[str, float | None]
    trace_nominal: float | None
    trace_expected: float | None
    trace_worst: float | None
    peak_phi_deg: float
    peak_theta_deg: float

    def to_dict(self) -> dict:
        return _flat_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> SixdofInputScore:
        return _flat_from_dict(cls, d)


def _tables(d: Mapping) -> dict[str, MonteCarloTable]:
    return {k: MonteCarloTable.from_dict(v) for k, v in d.items()}


@dataclass(frozen=True)
class SwayStudy:
    """The sway study: Figs. 4–7, Tables 2–3, the design objectives and the input comparison.

    Attributes
    ----------
    nominal_peak_vdot : dict of str to float
        Peak |v̇| at nominal per design [m/s²].
    table2, table3 : dict of str to MonteCarloTable
        The Monte Carlo campaigns at nominal / under ±25 %, per design.
    table3_paired_ru : PairedRU, optional
        Table 3's RU run by run.
    expected_criterion_common : PairedDifference, optional
        Expected tr(M_rel⁻¹) [-] of the optimal (a) and robust (b) design on common prior
        draws with the designs' known R.
    backed_off_optimal : BackedOffOptimal, optional
        The optimal design scaled to keep the envelope, against the robust one.
    table3_peak_vdot_quantiles : dict of str to list of float, optional
        50, 90, 99 and 100 % quantiles of the noise-free peak |v̇| [m/s²] over Table 3's runs.
    inputs : dict of str to SwayInputScore
        Designed and standard inputs of the same length and bounds.
    prior_draws : int
        Prior draws of the inputs' expected and worst criterion [-].
    """

    nominal_peak_vdot: dict[str, float]
    table2: dict[str, MonteCarloTable]
    table3: dict[str, MonteCarloTable]
    inputs: dict[str, SwayInputScore]
    prior_draws: int
    table3_paired_ru: PairedRU | None = None
    expected_criterion_common: PairedDifference | None = None
    backed_off_optimal: BackedOffOptimal | None = None
    table3_peak_vdot_quantiles: dict[str, list[float]] | None = None

    def to_dict(self) -> dict:
        out = {
            "nominal_peak_vdot": dict(self.nominal_peak_vdot),
            "table2": {k: v.to_dict() for k, v in self.table2.items()},
            "table3": {k: v.to_dict() for k, v in self.table3.items()},
        }
        for k in ("table3_paired_ru", "expected_criterion_common", "backed_off_optimal"):
            if (v := getattr(self, k)) is not None:
                out[k] = v.to_dict()
        if self.table3_peak_vdot_quantiles is not None:
            out["table3_peak_vdot_quantiles"] = dict(self.table3_peak_vdot_quantiles)
        out["inputs"] = {k: v.to_dict() for k, v in self.inputs.items()}
        out["prior_draws"] = self.prior_draws
        return out

    @classmethod
    def from_dict(cls, d: Mapping) -> SwayStudy:
        def opt(key, kind):
            return None if d.get(key) is None else kind.from_dict(d[key])

        return cls(
            nominal_peak_vdot=d["nominal_peak_vdot"],
            table2=_tables(d["table2"]),
            table3=_tables(d["table3"]),
            inputs={k: SwayInputScore.from_dict(v) for k, v in d["inputs"].items()},
            prior_draws=d["prior_draws"],
            table3_paired_ru=opt("table3_paired_ru", PairedRU),
            expected_criterion_common=opt("expected_criterion_common", PairedDifference),
            backed_off_optimal=opt("backed_off_optimal", BackedOffOptimal),
            table3_peak_vdot_quantiles=d.get("table3_peak_vdot_quantiles"),
        )


@dataclass(frozen=True)
class SixdofStudy:
    """The 6-DOF study: Figs. 8–10, Tables 4–5 and the input comparison.

    Attributes
    ----------
    inputs : dict of str to SixdofInputScore
        The robust design, the zigzag and the standard inputs.
    table4 : dict of str to MonteCarloTable
        The Monte Carlo campaigns at nominal of the robust design and the zigzag.
    """

    inputs: dict[str, SixdofInputScore]
    table4: dict[str, MonteCarloTable]

    def to_dict(self) -> dict:
        return {
            "inputs": {k: v.to_dict() for k, v in self.inputs.items()},
            "table4": {k: v.to_dict() for k, v in self.table4.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> SixdofStudy:
        inputs = {k: SixdofInputScore.from_dict(v) for k, v in d["inputs"].items()}
        return cls(inputs=inputs, table4=_tables(d["table4"]))


@dataclass(frozen=True)
class FiniteDifferenceCheck:
    """Finite-difference sensitivities through one integrator, against the exact ones.

    Attributes
    ----------
    seconds : float
        Their wall time [s].
    cost_ratio : float
        That time over the exact sensitivities' [-].
    max_relative_difference : float
        Largest difference of S, relative to each parameter's largest |S| [-].
    max_crlb_difference_percent : float
        Largest relative difference of the CRLB they give [%].
    """

    seconds: float
    cost_ratio: float
    max_relative_difference: float
    max_crlb_difference_percent: float

    def to_dict(self) -> dict:
        return _flat_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> FiniteDifferenceCheck:
        return _flat_from_dict(cls, d)


@dataclass(frozen=True)
class SensitivityCheck:
    """Exact vs finite-difference sensitivities of one model's robust design at nominal.

    Attributes
    ----------
    exact_s : float
        Wall time of the exact (forward-mode) sensitivities, compiled and warm [s].
    fd : dict of str to FiniteDifferenceCheck
        Per integrator (``rk4``, ``solve_ivp``).
    """

    exact_s: float
    fd: dict[str, FiniteDifferenceCheck]

    def to_dict(self) -> dict:
        return {"exact_s": self.exact_s, "fd": {k: v.to_dict() for k, v in self.fd.items()}}

    @classmethod
    def from_dict(cls, d: Mapping) -> SensitivityCheck:
        fd = {k: FiniteDifferenceCheck.from_dict(v) for k, v in d["fd"].items()}
        return cls(exact_s=d["exact_s"], fd=fd)


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims with the verdict computed from a reproduction's numbers.

    Attributes
    ----------
    id : str
        Its name (``table2_optimal_better_at_nominal``, ...).
    claim : str
        The paper's claim.
    paper : str
        What the paper reports.
    reproduced : bool
        The verdict.
    sentence : str
        The verdict with the numbers it was computed from.
    """

    id: str
    claim: str
    paper: str
    reproduced: bool
    sentence: str

    def to_dict(self) -> dict:
        return _flat_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> Claim:
        return _flat_from_dict(cls, d)


@dataclass(frozen=True)
class ReproductionResults:
    """Everything ``auv-excite reproduce`` found: the content of ``results.json``.

    Attributes
    ----------
    command : str
        The command line that made it.
    quick : bool
        Whether the :data:`~auv_excite.reproduce.options.QUICK` budget was used.
    seed : int
        Base seed.
    budget : Budget
        The work budget.
    cpus : int or None
        ``os.cpu_count()`` of the machine.
    designs : dict of str to DesignRecord
        The designs used, in the report's order.
    sway : SwayStudy
    sixdof : SixdofStudy
    timings_s : dict of str to float
        Wall time of each part (``sway``, ``6dof``, ``sensitivities``) [s].
    sensitivities : dict of str to SensitivityCheck
        Per model (``sway``, ``6dof``).
    claims : tuple of Claim
        The verdicts (empty until computed: :func:`~auv_excite.reproduce.claims.compute_claims`).
    wall_time_s : float or None
        Wall time of the whole run up to the report [s].
    """

    command: str
    quick: bool
    seed: int
    budget: Budget
    cpus: int | None
    designs: dict[str, DesignRecord]
    sway: SwayStudy
    sixdof: SixdofStudy
    timings_s: dict[str, float]
    sensitivities: dict[str, SensitivityCheck]
    claims: tuple[Claim, ...] = field(default=())
    wall_time_s: float | None = None

    def to_dict(self) -> dict:
        """The content of results.json (the keys in the file's order)."""
        return {
            "command": self.command,
            "quick": self.quick,
            "seed": self.seed,
            "budget": asdict(self.budget),
            "cpus": self.cpus,
            "designs": {k: d.to_dict() for k, d in self.designs.items()},
            "sway": self.sway.to_dict(),
            "sixdof": self.sixdof.to_dict(),
            "timings_s": dict(self.timings_s),
            "sensitivities": {k: s.to_dict() for k, s in self.sensitivities.items()},
            "claims": [c.to_dict() for c in self.claims],
            "wall_time_s": self.wall_time_s,
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> ReproductionResults:
        """From the content of results.json (KeyError, TypeError or ValueError where it is
        not one)."""
        return cls(
            command=d["command"],
            quick=d["quick"],
            seed=d["seed"],
            budget=Budget(**d["budget"]),
            cpus=d["cpus"],
            designs={k: DesignRecord.from_dict(v) for k, v in d["designs"].items()},
            sway=SwayStudy.from_dict(d["sway"]),
            sixdof=SixdofStudy.from_dict(d["sixdof"]),
            timings_s=d["timings_s"],
            sensitivities={
                k: SensitivityCheck.from_dict(v) for k, v in d["sensitivities"].items()
            },  # fmt: skip
            claims=tuple(Claim.from_dict(c) for c in d.get("claims", ())),
            wall_time_s=d.get("wall_time_s"),
        )
