"""Process noise: band-limited random generalized forces acting on the vehicle.

Waves and turbulence push the vehicle; the output-error method, which assumes the only
randomness is measurement noise, then gives biased estimates and intervals that are too
narrow (Jategaonkar 2015, *Flight Vehicle System Identification*, ch. 5; Maine & Iliff
1986). The simulator here adds a disturbance force ``w`` to the equations of motion:

- sway: a force ``Y_w`` [N] on the sway axis, ``(m − Y_v̇) v̇ = … + Y_w``, seen by the
  v̇ output too (an accelerometer measures the acceleration the force causes);
- 6-DOF: forces and moments ``(X_w, Y_w, Z_w, K_w, M_w, N_w)`` [N, N m],
  ``ν̇ = M⁻¹ (τ + τ_w)``, in proportion to the diagonal of the nominal mass matrix
  M_RB + M_A (an equal acceleration on every axis), ``Y_w`` the reference.

Each force is white Gaussian noise through a first-order low-pass of corner ``cutoff``
ω_c [rad/s], sampled at the sample period and held over it (as the inputs are):

    w_{k+1} = a w_k + sqrt(1 − a²) q s ε_k,   a = exp(−ω_c dt),   ε_k ~ N(0, I),

stationary from the start (``w_0 ~ N(0, q² s²)``), with ``q`` the stationary standard
deviation of ``Y_w`` [N] and ``s`` the per-axis shape above (1 for sway).

The intensity is given either as ``q`` or as the ratio ρ of process-induced to measurement
output variance, averaged over the output channels and the run,

    ρ = (1/ny) Σ_c (1/N) Σ_k Var[y_kc from w] / σ_c²,

with the variance that of the model linearised about its initial state and neutral input
(:func:`process_output_variance`), so that ``q = sqrt(ρ / ρ(q = 1 N))``. The levels used
in ``studies/sway_process_noise.py`` are ρ = 0 (none), 0.5 (moderate) and 2 (strong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from auv_excite.core.errors import AuvExciteError
from auv_excite.core.jaxtools import jax, jnp
from auv_excite.core.rng import as_generator
from auv_excite.models.base import Model
from auv_excite.models.current import current_components, split_current
from auv_excite.models.simulation import Trajectory, _check_dt, _compiled, rk4_step

__all__ = [
    "FORCE_NAMES",
    "ForceProcess",
    "PROCESS_NOISE_LEVELS",
    "ProcessNoise",
    "ProcessNoiseError",
    "force_maps",
    "force_sequence",
    "force_shape",
    "forced_functions",
    "make_forced_stepper",
    "markov_coefficient",
    "process_output_variance",
    "simulate_forced",
]

#: The generalized disturbance forces of each model kind, in order [N, N m].
FORCE_NAMES = {
    "sway": ("Y_w",),
    "6dof": ("X_w", "Y_w", "Z_w", "K_w", "M_w", "N_w"),
}
#: Ratios ρ of process-induced to measurement output variance: none, moderate, strong [-].
PROCESS_NOISE_LEVELS = {"none": 0.0, "moderate": 0.5, "strong": 2.0}


class ProcessNoiseError(AuvExciteError):
    """A process-noise setting that cannot be used (negative intensity, bad cutoff)."""


@dataclass(frozen=True)
class ProcessNoise:
    """Band-limited random forces on the vehicle (module doc); off by default.

    Parameters
    ----------
    ratio : float
        Process-induced to measurement output variance ρ [-] (0: off). Not with ``std``.
    cutoff : float
        Corner frequency ω_c of the first-order low-pass [rad/s]; default 2.
    std : float, optional
        Stationary standard deviation ``q`` of the sway force ``Y_w`` [N], instead of
        ``ratio``.

    Examples
    --------
    >>> ProcessNoise(ratio=0.5).active, ProcessNoise().active
    (True, False)
    """

    ratio: float = 0.0
    cutoff: float = 2.0
    std: float | None = None

    def __post_init__(self):
        for name in ("ratio", "cutoff"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
                raise ProcessNoiseError(f"process noise {name}: expected a number, got {v!r}")
        if not (math.isfinite(self.ratio) and self.ratio >= 0):
            raise ProcessNoiseError(
                f"process noise ratio: expected a finite variance ratio >= 0 [-], got {self.ratio}"
            )
        if not (math.isfinite(self.cutoff) and self.cutoff > 0):
            raise ProcessNoiseError(
                f"process noise cutoff: expected a positive finite corner frequency [rad/s], "
                f"got {self.cutoff}"
            )
        if self.std is not None:
            if not (isinstance(self.std, (int, float, np.number)) and math.isfinite(self.std)
                    and self.std >= 0):  # fmt: skip
                raise ProcessNoiseError(
                    f"process noise std: expected a finite force std >= 0 [N], got {self.std!r}"
                )
            if self.ratio:
                raise ProcessNoiseError("process noise: give ratio or std, not both")

    @property
    def active(self) -> bool:
        """Whether any force is applied."""
        return bool(self.ratio > 0 or (self.std or 0.0) > 0)

    def force_std(self, model: Model, dt: float, theta, sigma, n: int) -> float:
        """The stationary std ``q`` of ``Y_w`` [N] for a run of ``n`` samples of period
        ``dt`` [s] at ``theta`` [SI] with measurement noise ``sigma`` [ny] [output units]."""
        if self.std is not None:
            return float(self.std)
        if self.ratio == 0:
            return 0.0
        var = process_output_variance(model, dt, theta, self.cutoff, n)
        sigma = np.asarray(sigma, dtype=float)
        unit = float(np.mean(var / sigma**2))
        if not (np.isfinite(unit) and unit > 0):
            raise ProcessNoiseError(
                f"process noise ratio {self.ratio}: the outputs of the {model.kind} model do "
                "not respond to the disturbance force; give std instead"
            )
        return math.sqrt(self.ratio / unit)


def markov_coefficient(cutoff: float, dt: float) -> float:
    """``a = exp(−ω_c dt)`` of the sampled first-order low-pass [-] (cutoff [rad/s], dt [s])."""
    return math.exp(-float(cutoff) * float(dt))


def force_shape(model: Model) -> np.ndarray:
    """Per-force std relative to ``Y_w`` [-]: 1 for sway; for 6-DOF the diagonal of the
    nominal mass matrix M_RB + M_A divided by its sway entry (an equal acceleration)."""
    if model.kind == "sway":
        return np.ones(1)
    if model.kind == "6dof":
        if any(o.startswith("f_") for o in model.output_names):
            raise ProcessNoiseError(
                "process noise: the 6-DOF model with specific-force outputs (f_x, f_y, f_z) "
                "is not supported (its accelerometer would not feel the disturbance); use "
                "the 6-DOF model without them"
            )
        Minv = np.array(model.prepare(model.theta_nominal)[2], dtype=float)
        diag = np.diag(np.linalg.inv(Minv))
        return diag / diag[1]
    raise ProcessNoiseError(
        f"process noise: the {model.kind} model has no disturbance forces; "
        f"models with them: {list(FORCE_NAMES)}"
    )


def force_maps(model: Model, aux):
    """(G [n, nf], D [ny, nf]) (traced): ẋ gains ``G w`` and the outputs ``D w`` from the
    disturbance forces ``w``, at the prepared parameters ``aux`` of ``model`` (in a
    current or not: the forces act on the body, whatever water it moves in)."""
    aux = split_current(aux)[0]
    if model.kind == "sway":
        inv_mass = 1.0 / aux[0]
        return jnp.reshape(inv_mass, (1, 1)), jnp.stack([0.0 * inv_mass, inv_mass])[:, None]
    if model.kind == "6dof":
        rows = [jnp.stack([jnp.asarray(e, dtype=float) for e in row]) for row in aux[2]]
        k = 3 if model.position else 0
        G = jnp.concatenate([jnp.zeros((k + 3, 6)), jnp.stack(rows)], axis=0)
        return G, jnp.zeros((model.n_outputs, 6))
    force_shape(model)  # raises


def forced_functions(model: Model, dt: float, substeps: int = 1):
    """Traced ``(step, observe)`` of the model with disturbance forces, for ``aux``:
    ``step(x, u, w, aux) -> x_next`` (RK4 with ``u`` and ``w`` held) and
    ``observe(x, u, w, aux) -> y``."""

    def step(x, u, w, aux):
        G = force_maps(model, aux)[0]
        return rk4_step(lambda s, v: model.rhs(s, v, aux) + G @ w, x, u, dt, substeps)

    def observe(x, u, w, aux):
        return model.observe(x, u, aux) + force_maps(model, aux)[1] @ w

    return step, observe


def force_sequence(model: Model, n: int, dt: float, std: float, cutoff: float, rng=None):
    """The disturbance forces of ``n`` samples [n, nf] [N, N m] (module doc).

    Parameters
    ----------
    model : Model
    n : int
        Samples.
    dt : float
        Sample period [s].
    std : float
        Stationary std ``q`` of ``Y_w`` [N].
    cutoff : float
        Corner frequency ω_c [rad/s].
    rng : None, int, SeedSequence or Generator
        A seed reproduces the forces exactly.
    """
    gen = as_generator(rng)
    shape = force_shape(model) * float(std)
    a = markov_coefficient(cutoff, _check_dt(dt))
    eps = gen.standard_normal((int(n), shape.size))
    w = eps.copy()  # w_0 = ε_0: stationary from the start
    if w.shape[0] > 1:
        w[1:] = lfilter([math.sqrt(1.0 - a * a)], [1.0, -a], eps[1:], axis=0, zi=a * eps[:1])[0]
    return w * shape


def simulate_forced(model: Model, u, dt: float, w, theta=None, *, x0=None, substeps: int = 1,
                    current=None):  # fmt: skip
    """:func:`~auv_excite.models.simulation.simulate` of one run with the disturbance
    forces ``w`` [N, nf] [N, N m] held over each sample period.

    Parameters
    ----------
    model : Model
    u : array_like [N, m]
        Inputs [SI].
    dt : float
        Sample period [s].
    w : array_like [N, nf]
        Forces (:func:`force_sequence`), order :data:`FORCE_NAMES` of the model kind.
    theta : array_like [p], optional
        Parameters [SI]; default nominal.
    x0 : array_like [n], optional
        Initial state [SI]; default ``model.x0``.
    substeps : int
        RK4 steps per sample period.
    current : array_like [k] or [3], optional
        A constant ocean current [m/s], as :func:`~auv_excite.models.simulation.simulate`
        takes it; default still water.
    """
    dt = _check_dt(dt)
    u = np.asarray(u, dtype=float)
    if u.ndim == 1 and model.n_inputs == 1:
        u = u[:, None]
    w = np.asarray(w, dtype=float)
    nf = force_shape(model).size
    if u.ndim != 2 or w.shape != (u.shape[0], nf):
        raise ProcessNoiseError(
            f"forces w: expected shape [{u.shape[0]}, {nf}] ({list(FORCE_NAMES[model.kind])}) "
            f"for inputs of shape {u.shape}, got {w.shape}"
        )
    theta = model.theta_nominal if theta is None else np.asarray(theta, dtype=float)
    x0 = np.asarray(model.x0 if x0 is None else x0, dtype=float)

    c = None if current is None else jnp.asarray(current_components(model, current))

    def build():
        step, observe = forced_functions(model, dt, substeps)

        def run(theta, u, w, x0, c):
            aux = model.prepare(theta, c)

            def one(x, inp):
                ui, wi = inp
                return step(x, ui, wi, aux), (x, observe(x, ui, wi, aux))

            return jax.lax.scan(one, x0, (u, w))[1]

        return jax.jit(run)

    fn = _compiled(model, ("simulate_forced", dt, substeps), build)  # jit retraces per c
    xs, ys = fn(jnp.asarray(theta), jnp.asarray(u), jnp.asarray(w), jnp.asarray(x0), c)
    return Trajectory(dt * np.arange(u.shape[0]), np.asarray(xs), np.asarray(ys), u)


def process_output_variance(model: Model, dt: float, theta, cutoff: float, n: int):
    """Mean over ``n`` samples of each output's variance from the forces at ``q = 1 N``
    [output units²], for the model linearised about ``model.x0`` and ``model.u0`` at
    ``theta`` [SI] (the start known; the forces stationary from it)."""
    dt = _check_dt(dt)
    nf = force_shape(model).size

    def build():
        step, observe = forced_functions(model, dt)
        x0, u0 = jnp.asarray(model.x0, dtype=float), jnp.asarray(model.u0, dtype=float)
        w0 = jnp.zeros(nf)

        def linear(theta):
            aux = model.prepare(theta)
            return (*jax.jacfwd(lambda x, w: step(x, u0, w, aux), (0, 1))(x0, w0),
                    *jax.jacfwd(lambda x, w: observe(x, u0, w, aux), (0, 1))(x0, w0))  # fmt: skip

        return jax.jit(linear)

    linear = _compiled(model, ("forced_linearisation", dt), build)
    Fx, Fw, C, D = (np.asarray(J) for J in linear(jnp.asarray(theta, dtype=float)))
    a = markov_coefficient(cutoff, dt)
    s = force_shape(model)
    nx = Fx.shape[0]
    A = np.block([[Fx, Fw], [np.zeros((nf, nx)), a * np.eye(nf)]])
    Q = np.zeros((nx + nf, nx + nf))
    Q[nx:, nx:] = (1.0 - a * a) * np.diag(s**2)
    P = Q / (1.0 - a * a)  # the forces stationary, the state known at the start
    P[:nx, :nx] = 0.0
    H = np.concatenate([C, D], axis=1)
    total = np.zeros(H.shape[0])
    for k in range(int(n)):
        var = np.sum((H @ P) * H, axis=1)
        P_next = A @ P @ A.T + Q
        if np.max(np.abs(P_next - P)) <= 1e-13 * np.max(np.abs(P)):  # settled: the rest alike
            return (total + (int(n) - k) * var) / int(n)
        total += var
        P = P_next
    return total / int(n)


def make_forced_stepper(model: Model, dt: float, *, substeps: int = 1, current=None):
    """A jitted single step ``step(x [n], u [m], w [nf], theta [p]) -> (x_next, y)`` with
    the disturbance forces ``w`` [N, N m] held (the simulator node's, under process noise),
    in a constant ocean ``current`` [m/s] (as :func:`simulate_forced` takes it) or still
    water; numpy arrays in and out. ``step(..., current=c)`` takes one step in the current
    ``c`` instead (a stepper made with a current)."""
    dt = _check_dt(dt)
    c = None if current is None else jnp.asarray(current_components(model, current))

    def build():
        step, observe = forced_functions(model, dt, substeps)

        def one(x, u, w, theta, c):
            aux = model.prepare(theta, c)
            return step(x, u, w, aux), observe(x, u, w, aux)

        return jax.jit(one)

    jitted = _compiled(model, ("forced_stepper", dt, substeps), build)  # retraced per c

    def run(x, u, w, theta, current=None):
        cc = c if current is None else jnp.asarray(current_components(model, current), float)
        xn, y = jitted(*(jnp.asarray(a, float) for a in (x, u, w, theta)), cc)
        return np.asarray(xn), np.asarray(y)

    return run


class ForceProcess:
    """The forces of :func:`force_sequence` drawn one sample at a time (a live simulator):
    the same numbers for the same arguments (``dt`` [s], ``std`` [N], ``cutoff`` [rad/s],
    ``rng``), without the sample count."""

    def __init__(self, model: Model, dt: float, std: float, cutoff: float, rng=None):
        self._gen = as_generator(rng)
        self._shape = force_shape(model) * float(std)
        self._a = markov_coefficient(cutoff, _check_dt(dt))
        self._b = math.sqrt(1.0 - self._a**2)
        self._eps = None

    def next(self) -> np.ndarray:
        """The force of the next sample [nf] [N, N m]."""
        draw = self._gen.standard_normal(self._shape.size)
        self._eps = draw if self._eps is None else self._a * self._eps + self._b * draw
        return self._eps * self._shape
