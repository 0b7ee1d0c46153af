"""Frames and attitude representations (docs/method.md §3).

Conventions
-----------
* Greenwich frame CY1Y2Y3 = TEME rotated about Z by GMST (IAU-82); polar motion neglected.
* A frame matrix (``orbital_frame``, ``quasi_inertial_frame``) has the frame's unit axes as
  its *rows*, in Greenwich components, so ``F @ v_G`` gives components in that frame.
* Attitude matrices take body components to another frame: ``g`` (to Greenwich),
  ``a = O @ g`` (to orbital), ``b = Z @ g`` (to quasi-inertial); ``g_ij = cos(Y_i, x_j)``.
* Quaternions are scalar first ``[w, x, y, z]``, Hamilton product, and rotate body components
  into Greenwich components: ``quat_to_matrix(q) == g``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from estimator.astro.constants import OMEGA_EARTH
from estimator.astro.timescale import gmst

_EZ = np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotation_z(angle: npt.ArrayLike) -> np.ndarray:
    """Frame rotation about Z: components in the old frame → components in the new frame."""
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros(np.shape(angle) + (3, 3))
    m[..., 0, 0] = c
    m[..., 0, 1] = s
    m[..., 1, 0] = -s
    m[..., 1, 1] = c
    m[..., 2, 2] = 1.0
    return m


def teme_to_greenwich(
    t: npt.ArrayLike, r_I: np.ndarray, v_I: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """TEME position/velocity (r_I, v_I) to the Greenwich frame (r_G, v_G); v_G relative to
    the rotating Earth."""
    rot = rotation_z(gmst(t))
    r_G = np.einsum("...ij,...j->...i", rot, r_I)
    v_G = np.einsum("...ij,...j->...i", rot, v_I) - np.cross(OMEGA_EARTH * _EZ, r_G)
    return r_G, v_G


def greenwich_to_teme(
    t: npt.ArrayLike, r_G: np.ndarray, v_G: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`teme_to_greenwich`: (r_I, v_I) in TEME."""
    rot = rotation_z(gmst(t))
    r_I = np.einsum("...ji,...j->...i", rot, r_G)
    v_I = np.einsum("...ji,...j->...i", rot, v_G + np.cross(OMEGA_EARTH * _EZ, r_G))
    return r_I, v_I


def inertial_velocity(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Velocity relative to inertial space, in Greenwich components: v + ωe × r."""
    return v + np.cross(OMEGA_EARTH * _EZ, r)


def orbital_frame(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows X1, X2, X3 of OX1X2X3: X3 along r, X2 along r × v_I, X1 = X2 × X3.

    ``r``, ``v`` are Greenwich position and Earth-relative velocity (..., 3).
    """
    x3 = _unit(np.asarray(r, dtype=float))
    x2 = _unit(np.cross(r, inertial_velocity(r, v)))
    x1 = np.cross(x2, x3)
    return np.stack([x1, x2, x3], axis=-2)


def quasi_inertial_frame(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows Z1, Z2, Z3 of CZ1Z2Z3: Z2 = X2, Z3 to the ascending node, Z1 = Z2 × Z3."""
    z2 = _unit(np.cross(r, inertial_velocity(r, v)))
    z3 = _unit(np.cross(_EZ, z2))
    z1 = np.cross(z2, z3)
    return np.stack([z1, z2, z3], axis=-2)


def argument_of_latitude(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u, rad in [0, 2π): angle from the ascending node to r in the orbit plane."""
    z = quasi_inertial_frame(r, v)
    rhat = _unit(np.asarray(r, dtype=float))
    u = np.arctan2(
        np.einsum("...i,...i", rhat, z[..., 0, :]), np.einsum("...i,...i", rhat, z[..., 2, :])
    )
    return np.mod(u, 2 * np.pi)


def matrix_from_angles(gamma: np.ndarray, delta: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """The matrix a_ij(γ, δ, β) of docs/method.md §3 (body → reference frame), shape (..., 3, 3).

    The same formulas give g from (γg, δg, βg) and b from (γ, δ', β).
    """
    sg, cg = np.sin(gamma), np.cos(gamma)
    sd, cd = np.sin(delta), np.cos(delta)
    sb, cb = np.sin(beta), np.cos(beta)
    m = np.empty(np.broadcast(gamma, delta, beta).shape + (3, 3))
    m[..., 0, 0] = -sd * cb
    m[..., 0, 1] = cd * sg + sd * sb * cg
    m[..., 0, 2] = cd * cg - sd * sb * sg
    m[..., 1, 0] = sb
    m[..., 1, 1] = cb * cg
    m[..., 1, 2] = -cb * sg
    m[..., 2, 0] = -cd * cb
    m[..., 2, 1] = -sd * sg + cd * sb * cg
    m[..., 2, 2] = -sd * cg - cd * sb * sg
    return m


def angles_from_matrix(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(γ, δ, β) from a rotation matrix, inverse of :func:`matrix_from_angles`.

    β ∈ [−π/2, π/2]; γ, δ ∈ (−π, π]. Singular at β = ±π/2 (only γ ± δ is defined there).
    """
    m = np.asarray(m, dtype=float)
    beta = np.arcsin(np.clip(m[..., 1, 0], -1.0, 1.0))
    gamma = np.arctan2(-m[..., 1, 2], m[..., 1, 1])
    delta = np.arctan2(-m[..., 0, 0], -m[..., 2, 0])
    return gamma, delta, beta


def nominal_matrix(nominal: Sequence[str] = ("+X1", "+X3", "-X2")) -> np.ndarray:
    """Body → orbital matrix a of a nominal orientation.

    ``nominal[j]`` names the orbital axis (``"+X1"``, ``"-X2"``, ...) along body axis Ox_{j+1};
    the default is the Foton nominal (Ox1, Ox2, Ox3 along OX1, OX3, −OX2).
    """
    a = np.zeros((3, 3))
    for j, name in enumerate(nominal):
        name = name.strip().upper()
        if len(name) != 3 or name[0] not in "+-" or name[1] != "X" or name[2] not in "123":
            raise ValueError(f"nominal axis {name!r}: expected one of +X1 -X1 +X2 -X2 +X3 -X3")
        a[int(name[2]) - 1, j] = 1.0 if name[0] == "+" else -1.0
    if not np.allclose(a @ a.T, np.eye(3)) or np.linalg.det(a) < 0:
        raise ValueError(f"nominal {list(nominal)} is not a right-handed set of distinct axes")
    return a


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]×, so that skew(v) @ w == v × w."""
    v = np.asarray(v, dtype=float)
    m = np.zeros(v.shape[:-1] + (3, 3))
    m[..., 0, 1], m[..., 0, 2] = -v[..., 2], v[..., 1]
    m[..., 1, 0], m[..., 1, 2] = v[..., 2], -v[..., 0]
    m[..., 2, 0], m[..., 2, 1] = -v[..., 1], v[..., 0]
    return m


def rotvec_to_matrix(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix exp([φ]×) of a rotation vector (Rodrigues), shape (..., 3, 3)."""
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi, axis=-1)[..., None, None]
    k = skew(phi)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0 - angle**2 / 6, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix (inverse of :func:`rotvec_to_matrix`).

    Uses the skew part directly (cheap, also for a single matrix); rotations within 0.01 rad
    of π, where that loses precision, go through the quaternion.
    """
    m = np.asarray(m, dtype=float)
    w = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )
    cos_angle = np.clip((m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    angle = np.arccos(cos_angle)
    if np.all(angle < np.pi - 0.01):
        sin_angle = np.sqrt(1.0 - cos_angle * cos_angle)
        small = angle < 1e-6
        scale = np.where(small, 0.5 + angle**2 / 12, angle / (2 * np.where(small, 1.0, sin_angle)))
        return w * scale[..., None]
    return quat_to_rotvec(matrix_to_quat(m))


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis × angle, angle ∈ [0, π]) of a unit quaternion."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    vn = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2 * np.arctan2(vn, q[..., 0])
    scale = np.where(vn < 1e-12, 2.0, angle / np.where(vn < 1e-12, 1.0, vn))
    return q[..., 1:] * scale[..., None]


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion [w, x, y, z] (body → Greenwich: the matrix g)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] (w ≥ 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(m, dtype=float)
    tr = np.trace(m, axis1=-2, axis2=-1)
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    k = np.argmax(diag, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    c0 = k == 0
    c1 = k == 1
    c2 = k == 2
    c3 = k == 3
    s = np.sqrt(np.maximum(1 + tr, 0)) * 2
    s = np.where(c1, np.sqrt(np.maximum(1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], 0)) * 2, s)
    s = np.where(c2, np.sqrt(np.maximum(1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2], 0)) * 2, s)
    s = np.where(c3, np.sqrt(np.maximum(1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2], 0)) * 2, s)
    d21, d02, d10 = (
        m[..., 2, 1] - m[..., 1, 2],
        m[..., 0, 2] - m[..., 2, 0],
        m[..., 1, 0] - m[..., 0, 1],
    )
    s01, s02, s12 = (
        m[..., 0, 1] + m[..., 1, 0],
        m[..., 0, 2] + m[..., 2, 0],
        m[..., 1, 2] + m[..., 2, 1],
    )
    q[..., 0] = np.select([c0, c1, c2, c3], [s / 4, d21 / s, d02 / s, d10 / s])
    q[..., 1] = np.select([c0, c1, c2, c3], [d21 / s, s / 4, s01 / s, s02 / s])
    q[..., 2] = np.select([c0, c1, c2, c3], [d02 / s, s01 / s, s / 4, s12 / s])
    q[..., 3] = np.select([c0, c1, c2, c3], [d10 / s, s02 / s, s12 / s, s / 4])
    q = np.where(q[..., :1] < 0, -q, q)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p ⊗ q (apply q first, then p)."""
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse for a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def rotvec_to_quat(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector."""
    phi = np.asarray(phi, dtype=float)
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle < 1e-12, 0.5, np.sin(half) / np.where(angle < 1e-12, 1.0, angle))
    return np.concatenate([np.cos(half), phi * scale], axis=-1)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation matrix R with R @ a = b, for unit vectors a and b (3,)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return rotvec_to_matrix(np.pi * perp / np.linalg.norm(perp))
    return rotvec_to_matrix(axis / s * np.arctan2(s, c))


def rotation_angle_between(m1: np.ndarray, m2: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation m1ᵀ m2: the attitude error between two attitude matrices."""
    r = np.einsum("...ji,...jk->...ik", m1, m2)
    c = (np.trace(r, axis1=-2, axis2=-1) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))
