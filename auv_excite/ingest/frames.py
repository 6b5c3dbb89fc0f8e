"""Frame and unit conversions between ROS logs and the models' SNAME/Fossen conventions.

Conventions (REP 103, REP 105; Fossen 2011, §2.1):

- ROS body ``flu`` (``base_link``): x forward, y left, z up. Model body ``frd``: x forward,
  y starboard (right), z down. A body vector or angular rate goes FLU → FRD as
  (x, y, z) → (x, −y, −z): a rotation of π about x, its own inverse.
- ROS world ``enu`` (``map``, ``odom``): x east, y north, z up. Model world ``ned``: x north,
  y east, z down. A world vector goes ENU → NED as (e, n, u) → (n, e, −u): a rotation of π
  about (1, 1, 0)/√2, its own inverse.
- Quaternions are (x, y, z, w) as in ``geometry_msgs/Quaternion``, Hamilton product, and
  rotate body vectors into the world: a ROS orientation is q_ENU←FLU and the model's
  attitude is q_NED←FRD = q_NED←ENU ⊗ q_ENU←FLU ⊗ q_FLU←FRD. Its ZYX Euler angles (φ, θ, ψ)
  are the model's attitude states, ψ from north, positive clockwise seen from above
  (ψ_NED = π/2 − ψ_ENU, wrapped).

``python -c "from auv_excite.ingest.frames import *; import numpy as np;
print(euler_from_quaternion(quaternion_to_ned_frd([0, 0, 0, 1], 'enu')))"`` prints the
attitude of a vehicle whose ROS orientation is the identity (facing east, level):
``[0. 0. 1.5708]`` to rounding (ψ = 90°, east).
"""

from __future__ import annotations

import math

import numpy as np

from auv_excite.core.errors import AuvExciteError

__all__ = [
    "BODY_FRAMES",
    "QUATERNION_FRAMES",
    "UNITS",
    "WORLD_FRAMES",
    "FrameError",
    "body_vector_to_frd",
    "euler_from_quaternion",
    "quaternion_from_euler",
    "quaternion_from_ned_frd",
    "quaternion_multiply",
    "quaternion_to_ned_frd",
    "unit_factor",
    "world_vector_to_ned",
]

#: Body frames a body vector may be given in.
BODY_FRAMES = ("flu", "frd")
#: World frames a world vector may be given in.
WORLD_FRAMES = ("enu", "ned")
#: Frames of an orientation quaternion: ``enu`` is q_ENU←FLU (ROS), ``ned`` is q_NED←FRD.
QUATERNION_FRAMES = ("enu", "ned")

_S = math.sqrt(0.5)
#: π about x: q_FLU←FRD = q_FRD←FLU (up to sign).
_Q_BODY = np.array([1.0, 0.0, 0.0, 0.0])
#: π about (1, 1, 0)/√2: q_NED←ENU = q_ENU←NED (up to sign).
_Q_WORLD = np.array([_S, _S, 0.0, 0.0])

#: For each SI unit a model channel has, the units a log may give it in and their factor
#: to SI. ``g`` is standard gravity, 9.80665 m/s² (CGPM 1901); a knot is 1852 m / 3600 s.
UNITS: dict[str, dict[str, float]] = {
    "rad": {"rad": 1.0, "deg": math.pi / 180.0},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0},
    "m/s": {"m/s": 1.0, "cm/s": 0.01, "mm/s": 1e-3, "knot": 1852.0 / 3600.0},
    "m/s^2": {"m/s^2": 1.0, "g": 9.80665},
    "m": {"m": 1.0, "cm": 0.01, "mm": 1e-3},
    "N": {"N": 1.0, "kN": 1e3},
}


class FrameError(AuvExciteError):
    """A frame or unit name that is not known, or an array of the wrong shape."""


def unit_factor(unit: str, si_unit: str, what: str = "channel") -> float:
    """Factor from ``unit`` to ``si_unit`` (``deg`` → ``rad``: π/180).

    Raises :class:`FrameError` naming the units allowed for ``si_unit``.

    >>> round(unit_factor("deg", "rad"), 6)
    0.017453
    """
    allowed = UNITS.get(si_unit)
    if allowed is None:
        raise FrameError(f"{what}: the model unit {si_unit!r} has no conversion table")
    if unit not in allowed:
        raise FrameError(
            f"{what}: unit {unit!r} is not known for a quantity in {si_unit}; "
            f"allowed: {list(allowed)}"
        )
    return allowed[unit]


def _vec(v, n: int, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape[-1:] != (n,):
        raise FrameError(f"{what}: expected a last axis of {n} components, got shape {v.shape}")
    return v


def body_vector_to_frd(v, frame: str) -> np.ndarray:
    """A body vector (or angular rate) [..., 3] given in ``frame`` ("flu" or "frd") in FRD.

    >>> body_vector_to_frd([1.0, 2.0, 3.0], "flu").tolist()
    [1.0, -2.0, -3.0]
    """
    v = _vec(v, 3, "body vector")
    if frame == "frd":
        return v.copy()
    if frame == "flu":
        return v * np.array([1.0, -1.0, -1.0])
    raise FrameError(f"body frame {frame!r} is not known; allowed: {list(BODY_FRAMES)}")


def world_vector_to_ned(v, frame: str) -> np.ndarray:
    """A world vector [..., 3] given in ``frame`` ("enu" or "ned") in NED.

    >>> world_vector_to_ned([1.0, 2.0, 3.0], "enu").tolist()
    [2.0, 1.0, -3.0]
    """
    v = _vec(v, 3, "world vector")
    if frame == "ned":
        return v.copy()
    if frame == "enu":
        return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)
    raise FrameError(f"world frame {frame!r} is not known; allowed: {list(WORLD_FRAMES)}")


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product a ⊗ b of quaternions (x, y, z, w) [..., 4]."""
    a, b = _vec(a, 4, "quaternion"), _vec(b, 4, "quaternion")
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quaternion_to_ned_frd(q, frame: str) -> np.ndarray:
    """An orientation quaternion [..., 4] (x, y, z, w) as q_NED←FRD, normalised.

    ``frame = "enu"``: ``q`` is q_ENU←FLU (a ROS ``pose.orientation``);
    ``"ned"``: ``q`` is already q_NED←FRD. A zero quaternion is refused.
    """
    q = _vec(q, 4, "quaternion")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(norm)) or np.any(norm < 1e-9):
        raise FrameError("quaternion: a zero or non-finite quaternion is no orientation")
    q = q / norm
    if frame == "ned":
        return q
    if frame == "enu":
        return quaternion_multiply(quaternion_multiply(_Q_WORLD, q), _Q_BODY)
    raise FrameError(f"quaternion frame {frame!r} is not known; allowed: {list(QUATERNION_FRAMES)}")


def euler_from_quaternion(q) -> np.ndarray:
    """ZYX Euler angles (φ, θ, ψ) [rad] [..., 3] of a rotation q (x, y, z, w) [..., 4].

    Fossen 2011, Eq. 2.40 (body to world); θ in [−π/2, π/2], φ and ψ in (−π, π].
    """
    q = _vec(q, 4, "quaternion")
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    phi = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)


def quaternion_from_euler(euler) -> np.ndarray:
    """Quaternion (x, y, z, w) [..., 4] of ZYX Euler angles (φ, θ, ψ) [rad] [..., 3]."""
    e = _vec(euler, 3, "Euler angles")
    h = 0.5 * e
    cr, sr = np.cos(h[..., 0]), np.sin(h[..., 0])
    cp, sp = np.cos(h[..., 1]), np.sin(h[..., 1])
    cy, sy = np.cos(h[..., 2]), np.sin(h[..., 2])
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quaternion_from_ned_frd(q, frame: str) -> np.ndarray:
    """The inverse of :func:`quaternion_to_ned_frd`: q_NED←FRD as an orientation in ``frame``
    (``"enu"``: q_ENU←FLU), for writing logs in ROS conventions."""
    q = _vec(q, 4, "quaternion")
    if frame == "ned":
        return q.copy()
    if frame == "enu":
        return quaternion_multiply(quaternion_multiply(_Q_WORLD, q), _Q_BODY)
    raise FrameError(f"quaternion frame {frame!r} is not known; allowed: {list(QUATERNION_FRAMES)}")
