"""What every model is: pure dynamics and outputs of (state, input, parameters).

A model holds no integrator and no controller (python-control's ``f(t, x, u, params)``
separation). Its functions are JAX-traceable, so that exact sensitivities come from
forward-mode autodiff for any model a user writes.

Two levels are offered:

- ``prepare(theta) -> aux`` does the per-parameter-set work once (assembling and
  factorising the mass matrix, say), and ``rhs(x, u, aux)`` / ``observe(x, u, aux)`` are
  cheap per sample. Integrators use these.
- ``dynamics(x, u, theta)`` and ``outputs(x, u, theta)`` are the plain one-call forms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from auv_excite.core.documents import excerpt
from auv_excite.core.errors import ModelError
from auv_excite.core.jaxtools import jnp
from auv_excite.models.current import InCurrent
from auv_excite.models.vehicle import Vehicle

__all__ = ["Model"]


@dataclass(frozen=True, eq=False)
class Model:
    """Base of the vehicle models.

    Parameters
    ----------
    vehicle : Vehicle
        The parameter set; every numeric parameter becomes an entry of the full
        parameter vector, the identified ones are replaced by ``theta``.
    channels : tuple of str
        The input channels given to :meth:`dynamics`, in order.
    identified : tuple of str
        The parameters in ``theta``, in order.

    Subclasses define ``kind``, ``state_names``, ``output_names``, ``all_channels``,
    :meth:`x0`, and the traced ``_prepare``, ``_rhs``, ``_observe``.
    """

    vehicle: Vehicle
    channels: tuple[str, ...]
    identified: tuple[str, ...]
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    kind: ClassVar[str] = "base"
    state_names: ClassVar[tuple[str, ...]] = ()
    output_names: ClassVar[tuple[str, ...]] = ()
    output_units: ClassVar[tuple[str, ...]] = ()
    all_channels: ClassVar[tuple[str, ...]] = ()
    channel_units: ClassVar[dict] = {}
    #: Components of an ocean current the model moves in (:mod:`auv_excite.models.current`).
    current_components: ClassVar[tuple[str, ...]] = ()
    #: Outputs that measure velocity over ground (a DVL), which a current needs to be seen.
    ground_velocity_outputs: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self):
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "identified", tuple(self.identified))
        bad = [c for c in self.channels if c not in self.all_channels]
        if bad or not self.channels or len(set(self.channels)) != len(self.channels):
            raise ModelError(
                f"{self.kind} model: channels {list(self.channels)} are not allowed; "
                f"choose distinct names from {list(self.all_channels)}"
            )
        names = tuple(self.vehicle.parameters)
        unknown = [n for n in self.identified if n not in names]
        if unknown or not self.identified or len(set(self.identified)) != len(self.identified):
            raise ModelError(
                f"{self.kind} model: identified parameters {list(self.identified)} are not "
                f"allowed; choose distinct names of vehicle {self.vehicle.name!r}"
            )
        object.__setattr__(self, "_names", names)
        object.__setattr__(self, "_full_nominal", self.vehicle.values(names))
        object.__setattr__(
            self, "_theta_index", np.array([names.index(n) for n in self.identified])
        )

    # --- names and sizes --------------------------------------------------------------
    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Identified parameter names, the order of ``theta``."""
        return self.identified

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input channel names, the order of ``u``."""
        return self.channels

    @property
    def input_units(self) -> tuple[str, ...]:
        return tuple(self.channel_units[c] for c in self.channels)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_inputs(self) -> int:
        return len(self.channels)

    @property
    def n_outputs(self) -> int:
        return len(self.output_names)

    @property
    def n_parameters(self) -> int:
        return len(self.identified)

    @property
    def theta_nominal(self) -> np.ndarray:
        """Nominal values of the identified parameters [SI]."""
        return self._full_nominal[self._theta_index].copy()

    def prior_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Edges of the uniform prior box of ``theta`` [SI]."""
        return self.vehicle.prior_bounds(self.identified)

    def parameter_units(self) -> tuple[str, ...]:
        return tuple(self.vehicle.parameters[n].unit for n in self.identified)

    # --- inputs ---------------------------------------------------------------------------
    def full_input_neutral(self) -> np.ndarray:
        """Neutral value of every actuator of ``all_channels`` [SI]."""
        return np.zeros(len(self.all_channels))

    @property
    def u0(self) -> np.ndarray:
        """Neutral input of the model's channels [SI] (fins at zero, thrust at trim)."""
        full = self.full_input_neutral()
        return np.array([full[self.all_channels.index(c)] for c in self.channels])

    def _channel_limits(self) -> dict[str, tuple[float, float]]:
        raise NotImplementedError

    @property
    def input_lower(self) -> np.ndarray:
        lim = self._channel_limits()
        return np.array([lim[c][0] for c in self.channels])

    @property
    def input_upper(self) -> np.ndarray:
        lim = self._channel_limits()
        return np.array([lim[c][1] for c in self.channels])

    def _expand(self, u):
        """Input of the model's channels -> every actuator (others held neutral)."""
        if self.channels == self.all_channels:
            return u
        full = jnp.asarray(self.full_input_neutral(), dtype=jnp.result_type(u, float))
        idx = np.array([self.all_channels.index(c) for c in self.channels])
        return full.at[idx].set(u)

    # --- parameters -------------------------------------------------------------------
    def full_parameters(self, theta) -> dict[str, Any]:
        """Name -> value of every vehicle parameter, with ``theta`` substituted (traced).

        Identified parameters are the traced entries of ``theta``; the known ones are
        plain Python floats, constants of the traced function, so that a model can drop
        the terms a known zero kills (and autodiff carries no tangent for them).
        """
        theta = jnp.asarray(theta)
        P = {n: float(v) for n, v in zip(self._names, self._full_nominal)}
        for j, i in enumerate(self._theta_index):
            P[self._names[i]] = theta[j]
        return P

    # --- the dynamics -------------------------------------------------------------------
    @property
    def x0(self) -> np.ndarray:
        raise NotImplementedError

    def prepare(self, theta, current=None):
        """Per-parameter-set work done once (traced): returns the ``aux`` of :meth:`rhs`.

        With ``current`` [k] (the model's :attr:`current_components`, m/s; traced or not)
        the ``aux`` is an :class:`~auv_excite.models.current.InCurrent` and the dynamics
        are those in that constant current; without it, those in still water.

        Raises :class:`~auv_excite.core.errors.ModelError` where the vehicle's values leave the
        floating-point range in this work (``U ** 2`` of ``U = 1e300``, a zero divisor).
        """
        try:
            aux = self._prepare(self.full_parameters(theta))
        except ArithmeticError as exc:  # Python floats raise where arrays give inf
            raise ModelError(
                f"the {self.kind} model of vehicle {excerpt(self.vehicle.name)}: its parameter "
                f"values leave the floating-point range ({type(exc).__name__}: {exc}); give "
                "values of physical size"
            ) from None
        if current is None:
            return aux
        return InCurrent(aux, jnp.asarray(current, dtype=float))

    def current_from_ned(self, ned) -> np.ndarray:
        """A NED current (N, E, D) [m/s] in the model's :attr:`current_components`."""
        raise ModelError(f"the {self.kind} model has no ocean current")

    def rhs(self, x, u, aux):
        """State derivative ẋ for input ``u`` of the model's channels (traced)."""
        return self._rhs(x, self._expand(u), aux)

    def observe(self, x, u, aux):
        """Outputs y (traced)."""
        return self._observe(x, self._expand(u), aux)

    def dynamics(self, x, u, theta, current=None):
        """ẋ = f(x, u, θ) (traced; one sample), in ``current`` [m/s] if given."""
        return self.rhs(x, u, self.prepare(theta, current))

    def outputs(self, x, u, theta, current=None):
        """y = g(x, u, θ) (traced; one sample), in ``current`` [m/s] if given."""
        return self.observe(x, u, self.prepare(theta, current))

    def describe(self) -> str:
        return (
            f"{self.kind} model of {self.vehicle.name}: inputs {list(self.channels)}, "
            f"outputs {list(self.output_names)}, {self.n_parameters} identified parameters"
        )
