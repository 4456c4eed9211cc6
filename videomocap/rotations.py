"""Rotation conversions, batched numpy: Euler angles, matrices, quaternions, axis-angle, 6D.

Conventions (one for the whole project):

- Rotation matrices act on column vectors: ``v' = R @ v``; shapes ``(..., 3, 3)``.
- An Euler ``order`` such as ``"XYZ"`` lists the axes in the order they are *applied*: the first
  axis first, about the fixed (world) axes, so ``euler_to_matrix(a, "XYZ") = Rz(a2) Ry(a1) Rx(a0)``.
  This is the ASF/AMC convention (``dof rx ry rz`` gives ``M = Rz Ry Rx``) and equals scipy's
  *extrinsic* lowercase sequence ``"xyz"``.
- Quaternions are ``(..., 4)`` scalar-first ``(w, x, y, z)``, unit norm, ``w >= 0`` on output.
- The 6D representation (Zhou et al., CVPR 2019) is the first two *columns* of the matrix,
  ``(..., 6)`` = ``(R[:, 0], R[:, 1])``; it has no wrap-around and no double cover.
- Angles are radians.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def _check_order(order: str) -> str:
    order = order.upper()
    if not order or any(axis not in _AXIS_INDEX for axis in order):
        raise ValueError(f"rotation order must be made of X, Y, Z; got {order!r}")
    return order


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products over the last axis of ``a (..., 3)`` and ``b (..., 3)`` (broadcast): the
    same arithmetic as ``np.cross``, which costs several times more on the small arrays of the
    fitters' inner loops."""
    a, b = np.asarray(a), np.asarray(b)
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """Rotation about one coordinate axis: ``axis_rotation("X", a)`` is ``Rx(a)``.

    ``angle`` of shape ``(...)`` (radians) gives ``(..., 3, 3)``.
    """
    angle = np.asarray(angle, dtype=np.float64)
    i = _AXIS_INDEX[axis.upper()]
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Rotation matrices from Euler angles applied in ``order`` (first axis first).

    ``euler_to_matrix(a, "XYZ")`` with ``a`` of shape ``(..., 3)`` returns ``(..., 3, 3)`` equal
    to ``Rz(a[..., 2]) @ Ry(a[..., 1]) @ Rx(a[..., 0])``. ``order`` may have 1 to 3 axes (a bone
    with ``dof rx rz`` has order ``"XZ"``), and ``angles`` as many columns. Raises
    ``ValueError`` when the last dimension does not match ``len(order)``.
    """
    order = _check_order(order)
    angles = np.asarray(angles, dtype=np.float64)
    if angles.shape[-1:] != (len(order),):
        raise ValueError(f"angles must have shape (..., {len(order)}) for order {order!r}, got {angles.shape}")
    if len(order) == 2 and order[0] != order[1]:
        # R_b R_a is the three-axis order (a, b, missing) with a zero last angle.
        missing = ({"X", "Y", "Z"} - set(order)).pop()
        padded = np.concatenate([angles, np.zeros(angles.shape[:-1] + (1,))], axis=-1)
        return euler_to_matrix(padded, order + missing)
    if len(order) == 3 and len(set(order)) == 3:
        return _tait_bryan(angles, order)
    out = axis_rotation(order[0], angles[..., 0])
    for n in range(1, len(order)):
        out = axis_rotation(order[n], angles[..., n]) @ out
    return out


def _tait_bryan(angles: np.ndarray, order: str) -> np.ndarray:
    """Closed form of ``R_c R_b R_a`` for three distinct axes (10x faster than three products).

    With ``P`` the permutation taking ``(x, y, z)`` to ``(a, b, c)``, ``R_order(t) = P
    R_XYZ(s t) P^T``, ``s = -1`` when the permutation is odd (it flips handedness); conjugating
    by a permutation is an index relabelling, so no product is needed.
    """
    perm = [_AXIS_INDEX[axis] for axis in order]
    odd = (perm[1] - perm[0]) % 3 != 1
    if odd:
        angles = -angles
    c, s = np.cos(angles), np.sin(angles)
    cx, cy, cz = c[..., 0], c[..., 1], c[..., 2]
    sx, sy, sz = s[..., 0], s[..., 1], s[..., 2]
    xyz = (
        (cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx),
        (sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx),
        (-sy, cy * sx, cy * cx),
    )
    out = np.empty(angles.shape[:-1] + (3, 3))
    for r in range(3):
        for q in range(3):
            out[..., perm[r], perm[q]] = xyz[r][q]
    return out


def matrix_to_euler(matrix: np.ndarray, order: str) -> np.ndarray:
    """Euler angles of ``matrix`` for a three-axis ``order`` (the inverse of ``euler_to_matrix``).

    ``(..., 3, 3)`` in, ``(..., 3)`` radians out; the middle angle in ``[-pi/2, pi/2]`` (for
    Tait-Bryan orders). At gimbal lock the first angle is set to zero.
    """
    order = _check_order(order)
    if len(order) != 3 or len(set(order)) != 3:
        raise ValueError(f"matrix_to_euler needs three distinct axes, got {order!r}")
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {matrix.shape}")
    # Closed form for M = R_c(g) R_b(b) R_a(a): with (a, b, c) a cyclic or anticyclic
    # permutation, M[c, a] = -sign * sin(b); the rest follows (Shoemake, Graphics Gems IV).
    a, b, c = (_AXIS_INDEX[x] for x in order)
    sign = 1.0 if (b - a) % 3 == 1 else -1.0
    sin_b = np.clip(-sign * matrix[..., c, a], -1.0, 1.0)
    angle_b = np.arcsin(sin_b)
    cos_b = np.sqrt(np.maximum(0.0, 1.0 - sin_b**2))
    regular = cos_b > 1e-9
    angle_a = np.where(regular, np.arctan2(sign * matrix[..., c, b], matrix[..., c, c]), 0.0)
    angle_c = np.where(regular, np.arctan2(sign * matrix[..., b, a], matrix[..., a, a]), 0.0)
    # Gimbal lock: only a -/+ c is defined; put it all into c.
    locked_c = np.arctan2(-sign * matrix[..., a, b], matrix[..., b, b])
    angle_c = np.where(regular, angle_c, locked_c)
    return np.stack([angle_a, angle_b, angle_c], axis=-1)


def project_to_axes(matrix: np.ndarray, order: str) -> np.ndarray:
    """Angles for a joint with fewer than three rotation dofs, closest to ``matrix``.

    ``order`` lists the joint's rotation axes in dof order (``"X"`` for a knee, ``"XZ"`` for a
    CMU foot); returns ``(..., len(order))`` radians such that ``euler_to_matrix(angles, order)``
    reproduces ``matrix`` exactly when ``matrix`` lies in that family. One axis: the exact
    least-squares angle. Two axes ``ab``: the three-axis decomposition in order ``a c b`` (``c``
    the missing axis), dropping ``c``.
    """
    order = _check_order(order)
    matrix = np.asarray(matrix, dtype=np.float64)
    if len(order) == 3:
        return matrix_to_euler(matrix, order)
    if len(order) == 1:
        i = _AXIS_INDEX[order]
        j, k = (i + 1) % 3, (i + 2) % 3
        angle = np.arctan2(matrix[..., k, j] - matrix[..., j, k], matrix[..., j, j] + matrix[..., k, k])
        return angle[..., None]
    if len(order) == 2:
        missing = ({"X", "Y", "Z"} - set(order)).pop()
        full = matrix_to_euler(matrix, order[0] + missing + order[1])
        return full[..., [0, 2]]
    raise ValueError(f"order must have 1 to 3 axes, got {order!r}")


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices to ``(..., 4)`` unit quaternions ``(w, x, y, z)``, ``w >= 0``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {matrix.shape}")
    flat = matrix.reshape(-1, 3, 3)
    xyzw = Rotation.from_matrix(flat).as_quat() if len(flat) else np.zeros((0, 4))
    quat = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)
    return quat.reshape(matrix.shape[:-2] + (4,))


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """``(..., 4)`` quaternions ``(w, x, y, z)`` (normalised here) to ``(..., 3, 3)`` matrices."""
    q = np.asarray(quaternion, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape (..., 4), got {q.shape}")
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def axis_angle_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """``(..., 3)`` rotation vectors (axis times angle, radians) to ``(..., 3, 3)`` (Rodrigues)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    if rotvec.shape[-1:] != (3,):
        raise ValueError(f"rotvec must have shape (..., 3), got {rotvec.shape}")
    angle = np.linalg.norm(rotvec, axis=-1)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0 (Taylor), kept finite for small angles.
    small = angle < 1e-8
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    quat = np.concatenate([np.cos(half)[..., None], rotvec * scale[..., None]], axis=-1)
    return quaternion_to_matrix(quat)


def matrix_to_axis_angle(matrix: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices to ``(..., 3)`` rotation vectors, angle in ``[0, pi]``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    flat = matrix.reshape(-1, 3, 3)
    out = Rotation.from_matrix(flat).as_rotvec() if len(flat) else np.zeros((0, 3))
    return out.reshape(matrix.shape[:-2] + (3,))


def matrix_to_6d(matrix: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` to ``(..., 6)``: the first two columns, ``(R[:, 0], R[:, 1])``."""
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"matrix must have shape (..., 3, 3), got {matrix.shape}")
    return np.concatenate([matrix[..., :, 0], matrix[..., :, 1]], axis=-1)


def sixd_to_matrix(sixd: np.ndarray) -> np.ndarray:
    """``(..., 6)`` to ``(..., 3, 3)`` by Gram-Schmidt (Zhou et al. 2019); any input is valid."""
    sixd = np.asarray(sixd, dtype=np.float64)
    if sixd.shape[-1:] != (6,):
        raise ValueError(f"sixd must have shape (..., 6), got {sixd.shape}")
    a, b = sixd[..., :3], sixd[..., 3:]
    x = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - np.sum(x * b, axis=-1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=-1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def geodesic_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (radians, ``[0, pi]``) of ``a^T b`` for ``(..., 3, 3)`` pairs: the rotation distance."""
    rel = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))
