"""Nuisance parameters of the output-error method: output biases, initial states and an
ocean current.

A real trial starts where the last manoeuvre left the vehicle, and its sensors have
offsets. The output-error method then estimates these jointly with the hydrodynamic
derivatives (Jategaonkar 2015, *Flight Vehicle System Identification*, §4.13 and §4.14:
bias and initial-condition parameters; Klein & Morelli 2006, §6.2):

    y_c(t_i) = g_c(x(t_i; θ, x_0), u_i, θ) + b_c,

with the biases ``b_c`` of the chosen outputs and the chosen components of ``x_0`` among
the unknowns. The derivatives' Cramér–Rao bound is then that of the joint Fisher
information, ``sqrt(diag(M⁻¹))`` of the full matrix: the Schur complement
``M_θθ − M_θη M_ηη⁻¹ M_ηθ`` of the nuisances ``η``, never the smaller bound that pretends
they are known (:func:`marginal_information`).

Each nuisance is chosen per output or state, as the mapping file of a log import writes it:
``"estimate"`` (estimated), a number (known: a bias is subtracted, an initial state used),
or, for an initial state that is also an output, ``"measured"`` (its first sample).

A constant ocean current (:mod:`auv_excite.models.current`) is chosen per component of the
model's ``current_components`` the same way (``"estimate"`` or a known value [m/s]). It is
seen only through an output of velocity over ground (a DVL), and an output's bias is
indistinguishable from it where that output is the current's only witness: the sway model's
``bias_v`` and ``current_v`` with ``x0_v`` estimated too are one unknown, which the fit
refuses (``tests/test_current.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from auv_excite.core.documents import excerpt, is_number
from auv_excite.core.errors import AuvExciteError
from auv_excite.models.current import current_components
from auv_excite.models.sensitivity import initial_state_sensitivities

__all__ = ["Nuisances", "NuisanceError", "marginal_information", "nuisance_sensitivities"]

_ALL = "all"

_CHOICES = ("estimate", "measured")


class NuisanceError(AuvExciteError):
    """A nuisance that does not exist in the model, or cannot be identified from the data."""


@dataclass(frozen=True)
class Nuisances:
    """The output biases and initial states of a fit, each estimated, known or measured.

    Parameters
    ----------
    bias : mapping of str to float or "estimate"
        Output name -> its bias [output unit]: ``"estimate"``, or a known value (subtracted
        from the data). Outputs not named have no bias.
    initial : mapping of str to float, "estimate" or "measured"
        State name -> its initial value [SI]: ``"estimate"`` (starting from the model's
        rest/trim state, or from the first sample where the state is an output),
        ``"measured"`` (the first sample of the output of that name, held fixed), or a
        known value. States not named start from the model's ``x0``.
    current : mapping of str to float or "estimate", or "estimate"
        Component of the model's ``current_components`` -> the constant ocean current's
        component [m/s]: ``"estimate"`` or a known value; unnamed components are 0. The
        bare string ``"estimate"`` estimates every component. Default: still water.

    Examples
    --------
    >>> from auv_excite.models import build_model
    >>> n = Nuisances(bias={"vdot": "estimate"}, initial={"v": "estimate"})
    >>> n.names(build_model("sway"))
    ('x0_v', 'bias_vdot')
    >>> Nuisances(current="estimate", initial={"v": "estimate"}).names(build_model("sway"))
    ('x0_v', 'current_v')
    """

    bias: Mapping[str, float | str] = field(default_factory=dict)
    initial: Mapping[str, float | str] = field(default_factory=dict)
    current: Mapping[str, float | str] | str = field(default_factory=dict)

    def __post_init__(self):
        for what, table, allowed in (
            ("bias", self.bias, ("estimate",)),
            ("initial", self.initial, _CHOICES),
        ):
            if not isinstance(table, Mapping):
                raise NuisanceError(f"{what}: expected a table of name -> value, got {table!r}")
            for name, value in table.items():
                if isinstance(value, str) and value in allowed:
                    continue
                if is_number(value) and np.isfinite(float(value)):
                    continue
                raise NuisanceError(
                    f"{what} of {excerpt(str(name))}: expected a finite number or one of "
                    f"{list(allowed)}, got {excerpt(repr(value))}"
                )
        object.__setattr__(self, "bias", dict(self.bias))
        object.__setattr__(self, "initial", dict(self.initial))
        current = self.current
        if isinstance(current, str):
            if current != "estimate":
                raise NuisanceError(
                    f"current: expected 'estimate', a table of component -> value, got "
                    f"{excerpt(repr(current))}"
                )
            current = {_ALL: "estimate"}
        if not isinstance(current, Mapping):
            raise NuisanceError(f"current: expected a table of component -> value, got "
                                f"{excerpt(repr(current))}")  # fmt: skip
        for name, value in current.items():
            if not (value == "estimate" or is_number(value) and np.isfinite(float(value))):
                raise NuisanceError(
                    f"current {excerpt(str(name))}: expected a finite number [m/s] or "
                    f"'estimate', got {excerpt(repr(value))}"
                )
        object.__setattr__(self, "current", dict(current))

    def current_table(self, model) -> dict:
        """Component -> ``"estimate"`` or value [m/s] of the model's current (``"all"``
        resolved)."""
        if _ALL in self.current:
            return {c: self.current[_ALL] for c in model.current_components}
        return dict(self.current)

    # -- which

    @property
    def chosen(self) -> bool:
        """Whether any bias, initial state or current is named (estimated or known)."""
        return bool(self.bias or self.initial or self.current)

    def check(self, model, outputs=None) -> None:
        """Refuse an output or state the model does not have, ``"measured"`` for a state
        that is no output, a current component the model does not have, and an estimated
        current with no output of velocity over ground among ``outputs`` (default the
        model's)."""
        bad = [o for o in self.bias if o not in model.output_names]
        if bad:
            raise NuisanceError(
                f"bias of {bad}: the {model.kind} model has no such output; its outputs are "
                f"{list(model.output_names)}"
            )
        bad = [s for s in self.initial if s not in model.state_names]
        if bad:
            raise NuisanceError(
                f"initial state {bad}: the {model.kind} model has no such state; its states "
                f"are {list(model.state_names)}"
            )
        bad = [
            s for s, v in self.initial.items() if v == "measured" and s not in model.output_names
        ]
        if bad:
            raise NuisanceError(
                f"initial state {bad} = 'measured': no output of that name measures it "
                f"(outputs {list(model.output_names)}); estimate it or give its value"
            )
        names = [n for n in self.current if n != _ALL]
        bad = [c for c in names if c not in model.current_components]
        if bad or (self.current and not model.current_components):
            raise NuisanceError(
                f"current {bad or list(self.current)}: the {model.kind} model has no such "
                f"current component; its components are {list(model.current_components)}"
            )
        seen = [o for o in (model.output_names if outputs is None else outputs)
                if o in model.ground_velocity_outputs]  # fmt: skip
        if self.estimated_current(model) and not seen:
            raise NuisanceError(
                f"current {list(self.estimated_current(model))}: not identifiable from "
                f"outputs {list(model.output_names if outputs is None else outputs)}, none of "
                f"which measures velocity over ground ({list(model.ground_velocity_outputs)}, "
                "a DVL); give the current's value instead of estimating it"
            )

    def estimated_biases(self, model) -> tuple[str, ...]:
        """Outputs whose bias is estimated, in the model's output order."""
        return tuple(o for o in model.output_names if self.bias.get(o) == "estimate")

    def estimated_states(self, model) -> tuple[str, ...]:
        """States whose initial value is estimated, in the model's state order."""
        return tuple(s for s in model.state_names if self.initial.get(s) == "estimate")

    def estimated_current(self, model) -> tuple[str, ...]:
        """Current components estimated, in the model's component order."""
        table = self.current_table(model)
        return tuple(c for c in model.current_components if table.get(c) == "estimate")

    def known_current(self, model) -> np.ndarray | None:
        """The current the fit starts from [m/s] (known values, 0 where estimated or not
        named), in the model's components; None in still water (no current chosen)."""
        if not self.current:
            return None
        table = self.current_table(model)
        values = (table.get(c, 0.0) for c in model.current_components)
        return np.array([float(v) if is_number(v) else 0.0 for v in values])

    def names(self, model) -> tuple[str, ...]:
        """Names of the estimated nuisances, in the order of the fit's vector: the initial
        states (``x0_<state>``), the current (``current_<component>``), then the biases
        (``bias_<output>``)."""
        return (
            tuple(f"x0_{s}" for s in self.estimated_states(model))
            + tuple(f"current_{c}" for c in self.estimated_current(model))
            + tuple(f"bias_{o}" for o in self.estimated_biases(model))
        )

    def count(self, model) -> int:
        return len(self.names(model))

    def arguments(self) -> list[str]:
        """The command-line form, ``--bias OUT[=VALUE]``, ``--initial STATE[=VALUE|measured]``
        and ``--current-estimate COMP[=VALUE]`` (what the trial launcher passes to the
        identifier node).

        Examples
        --------
        >>> Nuisances(bias={"vdot": "estimate"}, initial={"v": 0.15}).arguments()
        ['--bias', 'vdot', '--initial', 'v=0.15']
        """
        out = []
        for flag, table in (("--bias", self.bias), ("--initial", self.initial),
                            ("--current-estimate", self.current)):  # fmt: skip
            for name, value in table.items():
                if value == "estimate":
                    out += [flag, name]
                else:
                    out += [
                        flag,
                        f"{name}={value if isinstance(value, str) else repr(float(value))}",
                    ]
        return out

    # -- values

    def known_bias(self, model) -> np.ndarray:
        """The known biases per output [output units] (0 where none or estimated)."""
        return np.array(
            [float(v) if is_number(v) else 0.0 for v in (self.bias.get(o, 0.0)
                                                         for o in model.output_names)]
        )  # fmt: skip

    def initial_state(self, model, z: np.ndarray) -> np.ndarray:
        """The initial state the fit starts from [SI]: known values and measured first
        samples where given, the first sample for an estimated state that is an output,
        else the model's ``x0``."""
        x0 = np.asarray(model.x0, dtype=float).copy()
        outputs = list(model.output_names)
        for i, s in enumerate(model.state_names):
            value = self.initial.get(s)
            if value is None:
                continue
            if is_number(value):
                x0[i] = float(value)
            elif s in outputs:  # "measured", or the start of an estimated state
                x0[i] = float(z[0, outputs.index(s)])
        return x0

    def scale(self, model, z: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The solvers' scale of each estimated nuisance [SI], in the order of
        :meth:`names`: max(|start|, 1) for the initial states and current components
        (``start`` [k] the nuisances' starts), the RMS of its output in ``z`` [N, ny] for
        an offset (1 where that is 0)."""
        k0 = len(self.estimated_states(model)) + len(self.estimated_current(model))
        rms = np.sqrt(np.mean(np.asarray(z, dtype=float) ** 2, axis=0))
        outs = list(model.output_names)
        return np.array([max(abs(v), 1.0) for v in start[:k0]]
                        + [float(rms[outs.index(o)]) or 1.0
                           for o in self.estimated_biases(model)], dtype=float)  # fmt: skip

    def start(self, model, z: np.ndarray) -> np.ndarray:
        """Start of the estimated nuisances: initial states as :meth:`initial_state`, the
        current still water (0), and each estimated bias the mean output error of the first
        samples would suggest: 0."""
        x0 = self.initial_state(model, z)
        idx = [list(model.state_names).index(s) for s in self.estimated_states(model)]
        rest = len(self.estimated_current(model)) + len(self.estimated_biases(model))
        return np.concatenate([x0[idx], np.zeros(rest)])


def nuisance_sensitivities(model, u, dt: float, theta, x0, nuisances: Nuisances, *,
                           substeps: int = 1, current=None):  # fmt: skip
    """Noise-free outputs from ``x0`` (no bias added) and their exact sensitivities to θ,
    then to the estimated initial states, the estimated current components, then to the
    estimated biases (one-hot columns): the Jacobian of the output-error fit with
    ``nuisances``.

    Parameters
    ----------
    model : Model
    u : array_like [N, m]
        Inputs [SI].
    dt : float
        Sample period [s].
    theta : array_like [p]
        Parameters [SI].
    x0 : array_like [n]
        Initial state [SI].
    nuisances : Nuisances
    substeps : int
        RK4 steps per sample period.
    current : array_like [k] or [3], optional
        The ocean current the outputs are simulated in [m/s] (the model's components or
        NED), its estimated components included; default ``nuisances.known_current``.

    Returns
    -------
    y : ndarray [N, ny]
    S : ndarray [N, ny, p + k]
    """
    if current is None:
        current = nuisances.known_current(model)
    elif not nuisances.current and not np.any(np.asarray(current, dtype=float)):
        current = None  # still water: the function without a current
    if current is not None:
        current = current_components(model, current)
    y, S = initial_state_sensitivities(
        model, np.asarray(u, dtype=float), dt, theta, x0,
        states=nuisances.estimated_states(model), substeps=substeps, current=current,
        current_estimated=nuisances.estimated_current(model),
    )  # fmt: skip
    biased = [list(model.output_names).index(o) for o in nuisances.estimated_biases(model)]
    Sb = np.zeros((*y.shape, len(biased)))
    for j, c in enumerate(biased):
        Sb[:, c, j] = 1.0
    return y, np.concatenate([S, Sb], axis=2)


def marginal_information(fim: np.ndarray, p: int) -> np.ndarray:
    """The derivatives' information once the nuisances are estimated too: the Schur
    complement ``M_θθ − M_θη M_ηη⁻¹ M_ηθ`` of the last ``fim.shape[0] − p`` rows and columns.

    Its inverse is the θ block of ``M⁻¹`` (the derivatives' CRLB with the nuisances
    unknown); it is never larger than ``M_θθ`` (the information if they were known).
    Leading axes of ``fim`` are a batch.

    Examples
    --------
    >>> import numpy as np
    >>> M = np.array([[4.0, 2.0], [2.0, 2.0]])
    >>> float(marginal_information(M, 1)[0, 0]), float(np.linalg.inv(M)[0, 0]) ** -1
    (2.0, 2.0)
    """
    fim = np.asarray(fim, dtype=float)
    a, b, d = fim[..., :p, :p], fim[..., :p, p:], fim[..., p:, p:]
    if d.shape[-1] == 0:
        return a.copy()
    return a - b @ np.linalg.solve(d, np.swapaxes(b, -1, -2))
