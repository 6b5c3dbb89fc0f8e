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

In a constant NED current V_c (:mod:`auv_excite.models.current`, Fossen 2011 §10.3) the
added-mass, Coriolis-of-added-mass, damping and fin terms use ν_r = ν − ν_c,
ν_c = [R(Θ)ᵀ V_c; 0], the rigid-body terms ν, and M_A ν̇_c = M_A [−ω × v_c; 0] joins τ;
the outputs stay ν over ground (a DVL) and the attitude. Fin lift uses the relative surge
speed u_r (the flow over the fins).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auv_excite.core.errors import ModelError
from auv_excite.core.jaxtools import fence, jnp
from auv_excite.models.base import Model
from auv_excite.models.current import split_current

__all__ = ["SixDofModel", "mass_matrices", "mass_matrices_rows", "skew"]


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
    """Rigid-body and added-mass matrices M_RB, M_A (6 × 6 arrays) from the parameters P.

    M_RB = [[m I, −m S(r_G)], [m S(r_G), I_o]] (Fossen 2011, Eq. 3.44), inertia about
    the body origin, products of inertia zero (assumed). M_A as in MODEL.md §7.
    """
    M_RB, M_A = mass_matrices_rows(P)
    as_array = lambda rows: jnp.stack([jnp.stack([jnp.asarray(e, float) for e in r]) for r in rows])
    return as_array(M_RB), as_array(M_A)


# --- zero-aware scalar algebra -------------------------------------------------------------
#
# Known (not identified) parameters reach the model as Python floats (Model.full_parameters),
# so a vehicle's structural zeros (r_G = (0, 0, z_G), r_B = 0, B = W, the zero entries of
# M_A and of its inverse) are known when the model is traced. These helpers drop the terms
# they kill instead of emitting `0 * x` operations, which XLA may not remove (NaN
# semantics); the result is the same function, with about half the operations.


def _zero(a) -> bool:
    return isinstance(a, (int, float)) and a == 0


def _mul(*factors):
    """Product of scalars; an exact Python zero factor makes it 0.0 without an operation."""
    if any(_zero(f) for f in factors):
        return 0.0
    out = factors[0]
    for f in factors[1:]:
        out = out * f
    return out


def _add(*terms):
    """Sum of scalars, exact Python zeros dropped."""
    kept = [t for t in terms if not _zero(t)]
    if not kept:
        return 0.0
    out = kept[0]
    for t in kept[1:]:
        out = out + t
    return out


def _neg(a):
    return 0.0 if _zero(a) else -a


def _sub(a, b):
    return _add(a, _neg(b))


def _cross(a, b):
    """a × b for 3-tuples of scalars (kept scalar so that XLA fuses the whole step)."""
    return (
        _sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
        _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
        _sub(_mul(a[0], b[1]), _mul(a[1], b[0])),
    )


def _matvec(A, x):
    """A x for a tuple-of-rows A and a tuple x of scalars (zero entries skipped)."""
    return tuple(_add(*(_mul(a, xi) for a, xi in zip(row, x))) for row in A)


def _spd_inverse(A):
    """Inverse of a symmetric positive-definite matrix given as rows of scalars.

    Gauss–Jordan elimination without pivoting (stable for SPD matrices), with structural
    zeros tracked: entries of the inverse that are zero for every parameter value (the
    couplings between {u, w, q} and {v, p, r} of a vehicle with r_G on the z axis) come
    out as Python zeros, so that M⁻¹ τ costs only its non-zero products.
    """
    n = len(A)
    a = [list(row) + [1.0 if i == j else 0.0 for j in range(n)] for i, row in enumerate(A)]
    for k in range(n):
        if _zero(a[k][k]):
            raise ModelError(
                "the mass matrix M_RB + M_A of the vehicle is singular (a zero pivot, e.g. m = "
                "Xudot); give a positive-definite one: m above Xudot, Yvdot and Zwdot, Ix, Iy "
                "and Iz above Kpdot, Mqdot and Nrdot"
            )
        inv = 1.0 / a[k][k]
        a[k] = [_mul(e, inv) for e in a[k]]
        a[k][k] = 1.0
        for i in range(n):
            if i == k or _zero(a[i][k]):
                continue
            f = a[i][k]
            a[i] = [_sub(e, _mul(f, ek)) for e, ek in zip(a[i], a[k])]
            a[i][k] = 0.0
    return tuple(tuple(row[n:]) for row in a)


def _mass_rows(P):
    """(M_RB + M_A) and M_A as tuples of rows of scalars (zeros as Python zeros)."""
    M_RB, M_A = mass_matrices_rows(P)
    M = tuple(tuple(_add(a, b) for a, b in zip(r1, r2)) for r1, r2 in zip(M_RB, M_A))
    return M, M_A


def mass_matrices_rows(P):
    """M_RB and M_A (Fossen 2011, Eq. 3.44; MODEL.md §7) as tuples of rows of scalars."""
    m = P["m"]
    xg, yg, zg = P["xG"], P["yG"], P["zG"]
    mx, my, mz = _mul(m, xg), _mul(m, yg), _mul(m, zg)
    # m S(r_G) with S(a) = [[0, -a3, a2], [a3, 0, -a1], [-a2, a1, 0]]
    mS = ((0.0, _neg(mz), my), (mz, 0.0, _neg(mx)), (_neg(my), mx, 0.0))
    Io = ((P["Ix"], 0.0, 0.0), (0.0, P["Iy"], 0.0), (0.0, 0.0, P["Iz"]))
    eye = ((m, 0.0, 0.0), (0.0, m, 0.0), (0.0, 0.0, m))
    top = tuple(eye[i] + tuple(_neg(e) for e in mS[i]) for i in range(3))
    bottom = tuple(mS[i] + Io[i] for i in range(3))
    M_RB = top + bottom
    z = 0.0
    n = _neg
    M_A = (
        (n(P["Xudot"]), z, z, z, z, z),
        (z, n(P["Yvdot"]), z, z, z, n(P["Yrdot"])),
        (z, z, n(P["Zwdot"]), z, n(P["Zqdot"]), z),
        (z, z, z, n(P["Kpdot"]), z, z),
        (z, z, n(P["Mwdot"]), z, n(P["Mqdot"]), z),
        (z, n(P["Nvdot"]), z, z, z, n(P["Nrdot"])),
    )
    return M_RB, M_A


def coriolis_rigid_body(nu, P):
    """C_RB(ν) ν from the Newton–Euler equations about the body origin.

    [m (ω × v + ω × (ω × r_G));  ω × (I_o ω) + m r_G × (ω × v)]
    (Fossen 2011, Eq. 3.60 times ν). ``nu`` is a 6-tuple of scalars.
    """
    v, w = nu[:3], nu[3:]
    m = P["m"]
    rg = (P["xG"], P["yG"], P["zG"])
    Io_w = (_mul(P["Ix"], w[0]), _mul(P["Iy"], w[1]), _mul(P["Iz"], w[2]))
    wxv = _cross(w, v)
    wxwxr = _cross(w, _cross(w, rg))
    wxIw = _cross(w, Io_w)
    rxwxv = _cross(rg, wxv)
    return tuple(_mul(m, _add(a, b)) for a, b in zip(wxv, wxwxr)) + tuple(
        _add(a, _mul(m, b)) for a, b in zip(wxIw, rxwxv)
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
    return f + tuple(_add(x, y) for x, y in zip(m1, m2))


def damping_forces(nu, P):
    """Hydrodynamic damping forces −D(ν) ν: the linear and quadratic terms of Eq. 21."""
    u, v, w, p, q, r = nu
    au, av, aw, ap, aq, ar = (jnp.abs(c) for c in nu)
    uu, vv, ww, pp, qq, rr = u * au, v * av, w * aw, p * ap, q * aq, r * ar
    M = _mul
    return (
        _add(M(P["Xu"], u), M(P["Xuu"], uu)),
        _add(M(P["Yv"], v), M(P["Yr"], r), M(P["Yvv"], vv), M(P["Yrr"], rr)),
        _add(M(P["Zw"], w), M(P["Zq"], q), M(P["Zww"], ww), M(P["Zqq"], qq)),
        _add(M(P["Kp"], p), M(P["Kpp"], pp)),
        _add(M(P["Mw"], w), M(P["Mq"], q), M(P["Mww"], ww), M(P["Mqq"], qq)),
        _add(M(P["Nv"], v), M(P["Nr"], r), M(P["Nvv"], vv), M(P["Nrr"], rr)),
    )


def restoring_forces(trig, P):
    """g(η): weight W = m g at r_G and buoyancy B at r_B (Fossen 2011, Eq. 4.6).

    ``trig`` = (sin φ, cos φ, sin θ, cos θ), computed once per stage.
    """
    sphi, cphi, sth, cth = trig
    W = _mul(P["m"], P["g"])
    B = P["B"]
    WB = _sub(W, B)
    xw = _sub(_mul(P["xG"], W), _mul(P["xB"], B))
    yw = _sub(_mul(P["yG"], W), _mul(P["yB"], B))
    zw = _sub(_mul(P["zG"], W), _mul(P["zB"], B))
    cs, cc = cth * sphi, cth * cphi
    return (
        _mul(WB, sth),
        _neg(_mul(WB, cs)),
        _neg(_mul(WB, cc)),
        _add(_neg(_mul(yw, cc)), _mul(zw, cs)),
        _add(_mul(zw, sth), _mul(xw, cc)),
        _sub(_neg(_mul(xw, cs)), _mul(yw, sth)),
    )


def control_forces(nu, uact, P):
    """τ(u) from fins and thrust (MODEL.md §7); fin forces scale with u² (u = surge)."""
    dT, dB, dR, dL, X_prop = (uact[i] for i in range(5))
    uu = nu[0] * nu[0]
    rud, sterns = dT + dB, dR + dL
    roll = _add(_mul(P["Kuudr"], dT - dB), _mul(P["Kuuds"], dR - dL))
    return (
        X_prop,
        _mul(P["Yuudr"], uu, rud),
        _mul(P["Zuuds"], uu, sterns),
        _mul(uu, roll),
        _mul(P["Muuds"], uu, sterns),
        _mul(P["Nuudr"], uu, rud),
    )


def euler_rates(trig, pqr):
    """Θ̇ = T(Θ) ω for zyx Euler angles (Fossen 2011, Eq. 2.29); tan θ = sin θ / cos θ."""
    sphi, cphi, sth, cth = trig
    p, q, r = pqr
    a = (sphi * q + cphi * r) / cth
    return (p + a * sth, cphi * q - sphi * r, a)


def body_current(trig, psi, ned):
    """v_c = R(Θ)ᵀ V_c: a NED current ``ned`` (3 scalars) [m/s] in the body frame."""
    sphi, cphi, sth, cth = trig
    cpsi, spsi = jnp.cos(psi), jnp.sin(psi)
    Rt = (
        (cpsi * cth, spsi * cth, -sth),
        (-spsi * cphi + cpsi * sth * sphi, cpsi * cphi + sphi * sth * spsi, cth * sphi),
        (spsi * sphi + cpsi * cphi * sth, -cpsi * sphi + sth * spsi * cphi, cth * cphi),
    )
    return _matvec(Rt, ned)


def position_rates(trig, psi, uvw):
    """ṗ = R(Θ) v, the NED velocity of the body origin (Fossen 2011, Eq. 2.18)."""
    sphi, cphi, sth, cth = trig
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
    current_components = ("N", "E", "D")
    ground_velocity_outputs = ("u", "v", "w")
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

    def current_from_ned(self, ned) -> np.ndarray:
        """The NED current itself [m/s] (the model's components are N, E, D)."""
        return np.asarray(ned, dtype=float).copy()

    def _prepare(self, P):
        M, M_A = _mass_rows(P)
        return P, M_A, _spd_inverse(M)

    def _rhs(self, x, uact, aux):
        (P, MA, Minv), current = split_current(aux)
        k = 3 if self.position else 0
        phi, theta, psi = x[k], x[k + 1], x[k + 2]
        nu = tuple(x[k + 3 + i] for i in range(6))
        trig = (jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta))
        nu_r, extra = nu, (0.0,) * 6
        if current is not None:  # Fossen 2011, §10.3: hydrodynamics on ν_r = ν − ν_c
            vc = body_current(trig, psi, tuple(current[i] for i in range(3)))
            nu_r = tuple(a - b for a, b in zip(nu[:3], vc)) + nu[3:]
            vc_dot = tuple(_neg(e) for e in _cross(nu[3:], vc))
            extra = _matvec(MA, (*vc_dot, 0.0, 0.0, 0.0))  # M_A ν̇_c
        terms = zip(
            control_forces(nu_r, uact, P),
            damping_forces(nu_r, P),
            coriolis_rigid_body(nu, P),
            coriolis_added_mass(nu_r, MA),
            restoring_forces(trig, P),
            extra,
        )
        tau = tuple(_sub(_add(c, d, e), _add(crb, ca, g)) for c, d, crb, ca, g, e in terms)
        tau = fence(tau)  # computed once, not once per row of M⁻¹ τ (see _jax.fence)
        rates = (*euler_rates(trig, nu[3:]), *_matvec(Minv, tau))
        if self.position:
            rates = (*position_rates(trig, psi, nu[:3]), *rates)
        return jnp.stack([jnp.asarray(r, dtype=x.dtype) for r in rates])

    def _observe(self, x, uact, aux):
        k = 3 if self.position else 0
        return jnp.concatenate([x[k + 3 : k + 9], x[k : k + 3]])
