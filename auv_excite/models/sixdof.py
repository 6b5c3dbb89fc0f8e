"""The 6-DOF AUV model in matrix form (Nouri & Valadi 2017, Eq. 20–21; MODEL.md §7).

    (M_RB + M_A) ν̇ + C_RB(ν) ν + C_A(ν) ν + D(ν) ν + g(η) = τ(u),   η̇ = J(η) ν

State x = [φ, θ, ψ, u, v, w, p, q, r] (zyx Euler angles [rad], body velocities [m/s] and
rates [rad/s]), preceded by the NED position [x, y, z] [m] when ``position=True``.
Outputs (IMU + DVL) are [u, v, w, p, q, r, φ, θ, ψ]. Inputs: fins δrT, δrB, δsR, δsL
[rad] and thrust X_prop [N]; a channel not designed is held neutral (fins 0, thrust at
its trim value, a known input).

**Errata.** The paper's printed Eq. 21 has every added-mass Coriolis term and the pitch
restoring term with the wrong sign (Munk moment stabilising, bottom-heavy vehicle
unstable). The standard signs of Fossen (2011) are used here, as in Prestero (2001);
``tests/test_models.py`` shows the Munk moment destabilising and the vehicle righting itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jax import jnp
from .base import Model

__all__ = ["SixDofModel", "mass_matrices", "skew"]


def skew(a):
    """S(a) with S(a) b = a × b (Fossen 2011, Eq. 2.10)."""
    return jnp.array(
        [
            [0.0 * a[0], -a[2], a[1]],
            [a[2], 0.0 * a[0], -a[0]],
            [-a[1], a[0], 0.0 * a[0]],
        ]
    )


def mass_matrices(P):
    """Rigid-body and added-mass matrices M_RB, M_A (6 × 6) from the parameters P.

    M_RB = [[m I, −m S(r_G)], [m S(r_G), I_o]] (Fossen 2011, Eq. 3.44), inertia about
    the body origin, products of inertia zero (assumed). M_A as in MODEL.md §7.
    """
    m = P["m"]
    rg = jnp.stack([P["xG"], P["yG"], P["zG"]])
    Io = jnp.diag(jnp.stack([P["Ix"], P["Iy"], P["Iz"]]))
    S = skew(rg)
    eye = jnp.eye(3)
    M_RB = jnp.block([[m * eye, -m * S], [m * S, Io]])
    z = 0.0 * m
    M_A = -jnp.array(
        [
            [P["Xudot"], z, z, z, z, z],
            [z, P["Yvdot"], z, z, z, P["Yrdot"]],
            [z, z, P["Zwdot"], z, P["Zqdot"], z],
            [z, z, z, P["Kpdot"], z, z],
            [z, z, P["Mwdot"], z, P["Mqdot"], z],
            [z, P["Nvdot"], z, z, z, P["Nrdot"]],
        ]
    )
    return M_RB, M_A


def _cross(a, b):
    """a × b for 3-tuples of scalars (kept scalar so that XLA fuses the whole step)."""
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def _matvec(A, x):
    """A x for a tuple-of-rows A and a tuple x of scalars."""
    return tuple(sum(a * xi for a, xi in zip(row, x)) for row in A)


def coriolis_rigid_body(nu, P):
    """C_RB(ν) ν from the Newton–Euler equations about the body origin.

    [m (ω × v + ω × (ω × r_G));  ω × (I_o ω) + m r_G × (ω × v)]
    (Fossen 2011, Eq. 3.60 times ν). ``nu`` is a 6-tuple of scalars.
    """
    v, w = nu[:3], nu[3:]
    m = P["m"]
    rg = (P["xG"], P["yG"], P["zG"])
    Io_w = (P["Ix"] * w[0], P["Iy"] * w[1], P["Iz"] * w[2])
    wxv = _cross(w, v)
    wxwxr = _cross(w, _cross(w, rg))
    wxIw = _cross(w, Io_w)
    rxwxv = _cross(rg, wxv)
    return tuple(m * (a + b) for a, b in zip(wxv, wxwxr)) + tuple(
        a + m * b for a, b in zip(wxIw, rxwxv)
    )


def coriolis_added_mass(nu, MA):
    """C_A(ν) ν with C_A from the blocks of M_A (Fossen 2011, Eq. 6.43).

    C_A = [[0, −S(a1)], [−S(a1), −S(a2)]] with a1 = A11 ν1 + A12 ν2,
    a2 = A21 ν1 + A22 ν2, so C_A ν = [ν2 × a1; ν1 × a1 + ν2 × a2].
    This is the general form; it conserves kinetic energy when M_A is symmetric.
    ``MA`` is M_A as a tuple of rows of scalars.
    """
    a = _matvec(MA, nu)
    v, w = nu[:3], nu[3:]
    a1, a2 = a[:3], a[3:]
    f = _cross(w, a1)
    m1, m2 = _cross(v, a1), _cross(w, a2)
    return f + tuple(x + y for x, y in zip(m1, m2))


def damping_forces(nu, P):
    """Hydrodynamic damping forces −D(ν) ν: the linear and quadratic terms of Eq. 21."""
    u, v, w, p, q, r = nu
    au, av, aw, ap, aq, ar = (jnp.abs(c) for c in nu)
    return (
        P["Xu"] * u + P["Xuu"] * u * au,
        P["Yv"] * v + P["Yr"] * r + P["Yvv"] * v * av + P["Yrr"] * r * ar,
        P["Zw"] * w + P["Zq"] * q + P["Zww"] * w * aw + P["Zqq"] * q * aq,
        P["Kp"] * p + P["Kpp"] * p * ap,
        P["Mw"] * w + P["Mq"] * q + P["Mww"] * w * aw + P["Mqq"] * q * aq,
        P["Nv"] * v + P["Nr"] * r + P["Nvv"] * v * av + P["Nrr"] * r * ar,
    )


def restoring_forces(phi, theta, P):
    """g(η): weight W = m g at r_G and buoyancy B at r_B (Fossen 2011, Eq. 4.6)."""
    W = P["m"] * P["g"]
    B = P["B"]
    sphi, cphi = jnp.sin(phi), jnp.cos(phi)
    sth, cth = jnp.sin(theta), jnp.cos(theta)
    xg, yg, zg = P["xG"], P["yG"], P["zG"]
    xb, yb, zb = P["xB"], P["yB"], P["zB"]
    return (
        (W - B) * sth,
        -(W - B) * cth * sphi,
        -(W - B) * cth * cphi,
        -(yg * W - yb * B) * cth * cphi + (zg * W - zb * B) * cth * sphi,
        (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cphi,
        -(xg * W - xb * B) * cth * sphi - (yg * W - yb * B) * sth,
    )


def control_forces(nu, uact, P):
    """τ(u) from fins and thrust (MODEL.md §7); fin forces scale with u² (u = surge)."""
    dT, dB, dR, dL, X_prop = (uact[i] for i in range(5))
    uu = nu[0] ** 2
    rud, sterns = dT + dB, dR + dL
    return (
        X_prop,
        P["Yuudr"] * uu * rud,
        P["Zuuds"] * uu * sterns,
        P["Kuudr"] * uu * (dT - dB) + P["Kuuds"] * uu * (dR - dL),
        P["Muuds"] * uu * sterns,
        P["Nuudr"] * uu * rud,
    )


def euler_rates(phi, theta, pqr):
    """Θ̇ = T(Θ) ω for zyx Euler angles (Fossen 2011, Eq. 2.29)."""
    p, q, r = pqr
    cphi, sphi = jnp.cos(phi), jnp.sin(phi)
    cth, tth = jnp.cos(theta), jnp.tan(theta)
    return (
        p + (sphi * q + cphi * r) * tth,
        cphi * q - sphi * r,
        (sphi * q + cphi * r) / cth,
    )


def position_rates(phi, theta, psi, uvw):
    """ṗ = R(Θ) v, the NED velocity of the body origin (Fossen 2011, Eq. 2.18)."""
    cphi, sphi = jnp.cos(phi), jnp.sin(phi)
    cth, sth = jnp.cos(theta), jnp.sin(theta)
    cpsi, spsi = jnp.cos(psi), jnp.sin(psi)
    R = (
        (cpsi * cth, -spsi * cphi + cpsi * sth * sphi, spsi * sphi + cpsi * cphi * sth),
        (spsi * cth, cpsi * cphi + sphi * sth * spsi, -cpsi * sphi + sth * spsi * cphi),
        (-sth, cth * sphi, cth * cphi),
    )
    return _matvec(R, uvw)


@dataclass(frozen=True, eq=False)
class SixDofModel(Model):
    position: bool = False

    kind = "6dof"
    output_names = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
    output_units = ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s", "rad", "rad", "rad")
    all_channels = ("delta_rT", "delta_rB", "delta_sR", "delta_sL", "X_prop")
    channel_units = {
        "delta_rT": "rad",
        "delta_rB": "rad",
        "delta_sR": "rad",
        "delta_sL": "rad",
        "X_prop": "N",
    }

    @property
    def state_names(self) -> tuple[str, ...]:
        """[φ, θ, ψ, u, v, w, p, q, r], with [x, y, z] first when ``position`` is on.

        Position feeds back into nothing (g(η) needs only φ and θ) and is no output, so
        it is left out unless asked for (the simulator node asks, for the 3-D pose);
        this halves the cost of the sensitivities.
        """
        core = ("phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
        return ("x", "y", "z", *core) if self.position else core

    @property
    def trim_thrust(self) -> float:
        """X_prop that balances surge damping at the trim speed U [N] (nominal vehicle).

        X_prop = −(X_u U + X_{u|u|} U|U|); held at this value when not designed, and not
        re-trimmed for other parameter sets (MODEL.md §7: a known input).
        """
        v = self.vehicle
        U = v.value("U")
        return -(v.value("Xu") * U + v.value("Xuu") * U * abs(U))

    def full_input_neutral(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.0, 0.0, self.trim_thrust])

    def _channel_limits(self):
        d = self.vehicle.value("delta_max")
        band = self.vehicle.value("X_prop_band")
        lim = {c: (-d, d) for c in self.all_channels[:4]}
        lim["X_prop"] = (self.trim_thrust - band, self.trim_thrust + band)
        return lim

    @property
    def x0(self) -> np.ndarray:
        """Trim: straight and level at the cruise speed U (at the origin)."""
        x = np.zeros(self.n_states)
        x[self.state_names.index("u")] = self.vehicle.value("U")
        return x

    def _prepare(self, P):
        M_RB, M_A = mass_matrices(P)
        Minv = jnp.linalg.inv(M_RB + M_A)
        rows = lambda A: tuple(tuple(A[i, j] for j in range(6)) for i in range(6))
        return P, rows(M_A), rows(Minv)

    def _rhs(self, x, uact, aux):
        P, MA, Minv = aux
        k = 3 if self.position else 0
        phi, theta, psi = x[k], x[k + 1], x[k + 2]
        nu = tuple(x[k + 3 + i] for i in range(6))
        terms = zip(
            control_forces(nu, uact, P),
            damping_forces(nu, P),
            coriolis_rigid_body(nu, P),
            coriolis_added_mass(nu, MA),
            restoring_forces(phi, theta, P),
        )
        tau = tuple(c + d - crb - ca - g for c, d, crb, ca, g in terms)
        rates = (*euler_rates(phi, theta, nu[3:]), *_matvec(Minv, tau))
        if self.position:
            rates = (*position_rates(phi, theta, psi, nu[:3]), *rates)
        return jnp.stack(rates)

    def _observe(self, x, uact, aux):
        k = 3 if self.position else 0
        return x[np.array([3, 4, 5, 6, 7, 8, 0, 1, 2]) + k]
