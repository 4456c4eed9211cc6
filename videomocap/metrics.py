"""3D motion metrics over the project's one joint set (DESIGN.md "Metrics").

MPJPE and PA-MPJPE over 17 ASF bone ends, and the acceleration error over the same joints.
Functions take positions ``(T, K, 3)`` (any unit; results are in that unit) so that callers
choose the joints; ``metric_positions`` gives the 17 from a skeleton and dofs. Frames where
the target has NaNs are skipped.
"""

from __future__ import annotations

import numpy as np

from videomocap.skeleton import Skeleton, forward_kinematics

METRIC_JOINTS = (
    "root",
    "lhipjoint",
    "rhipjoint",
    "lfemur",
    "rfemur",
    "ltibia",
    "rtibia",
    "lfoot",
    "rfoot",
    "lclavicle",
    "rclavicle",
    "lhumerus",
    "rhumerus",
    "lradius",
    "rradius",
    "lowerneck",
    "head",
)


def metric_positions(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    """``(T, 17, 3)`` metres: the ends of the ``METRIC_JOINTS`` bones for dofs ``(T, D)``."""
    index = [skeleton.index(name) for name in METRIC_JOINTS]
    return forward_kinematics(skeleton, dofs)[..., index, :]


def _check(predicted: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    predicted = np.asarray(predicted, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if predicted.shape != target.shape or predicted.shape[-1] != 3 or predicted.ndim < 2:
        raise ValueError(f"positions must both have shape (..., K, 3); got {predicted.shape} and {target.shape}")
    return predicted, target


def per_joint_error(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(..., K)`` Euclidean distances between ``(..., K, 3)`` positions."""
    predicted, target = _check(predicted, target)
    return np.linalg.norm(predicted - target, axis=-1)


def mpjpe(predicted: np.ndarray, target: np.ndarray, *, root_relative: bool = False) -> float:
    """Mean per-joint position error of ``(T, K, 3)`` positions (in their unit).

    ``root_relative`` subtracts joint 0 (``root`` in ``METRIC_JOINTS``) from both first.
    Joints whose target is NaN are left out; NaN in ``predicted`` where the target is finite
    counts as a failure (``inf``).
    """
    predicted, target = _check(predicted, target)
    if root_relative:
        predicted = predicted - predicted[..., :1, :]
        target = target - target[..., :1, :]
    errors = np.linalg.norm(predicted - target, axis=-1)
    known = np.all(np.isfinite(target), axis=-1)
    if not known.any():
        return float("nan")
    errors = errors[known]
    return float(np.mean(errors)) if np.all(np.isfinite(errors)) else float("inf")


def procrustes_align(predicted: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``predicted`` ``(..., K, 3)`` moved by the best similarity (scale, rotation, shift) per frame.

    Umeyama (1991): the least-squares similarity taking each frame of ``predicted`` onto
    ``target``, reflections excluded.
    """
    predicted, target = _check(predicted, target)
    mu_p = predicted.mean(axis=-2, keepdims=True)
    mu_t = target.mean(axis=-2, keepdims=True)
    p, t = predicted - mu_p, target - mu_t
    cov = np.swapaxes(t, -1, -2) @ p  # (..., 3, 3): sum_k t_k p_k^T
    u, s, vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(u @ vt))
    d = np.ones(s.shape)
    d[..., -1] = sign
    rotation = u @ (d[..., :, None] * vt)
    variance = np.sum(p * p, axis=(-1, -2))
    scale = np.sum(s * d, axis=-1) / np.where(variance > 0, variance, 1.0)
    return scale[..., None, None] * (p @ np.swapaxes(rotation, -1, -2)) + mu_t


def pa_mpjpe(predicted: np.ndarray, target: np.ndarray) -> float:
    """MPJPE after per-frame Procrustes alignment (``procrustes_align``); frames with NaNs skipped."""
    predicted, target = _check(predicted, target)
    flat_p = predicted.reshape(-1, *predicted.shape[-2:])
    flat_t = target.reshape(-1, *target.shape[-2:])
    ok = np.all(np.isfinite(flat_t), axis=(1, 2)) & np.all(np.isfinite(flat_p), axis=(1, 2))
    if not ok.any():
        return float("nan")
    return mpjpe(procrustes_align(flat_p[ok], flat_t[ok]), flat_t[ok])


def acceleration_error(predicted: np.ndarray, target: np.ndarray, *, step: int = 1) -> float:
    """Mean ``|a_pred - a_target|`` with ``a`` the second difference of positions, per frame^2.

    ``(T, K, 3)`` positions at a rate ``fps``; ``step`` subsamples first (every ``step``-th
    frame: 120 fps data with ``step=4`` gives the error at 30 fps, in units per (30 fps frame)^2).
    Triples with a NaN in the target are left out.
    """
    predicted, target = _check(predicted, target)
    predicted, target = predicted[::step], target[::step]
    if len(target) < 3:
        return float("nan")

    def accel(x: np.ndarray) -> np.ndarray:
        return x[2:] - 2 * x[1:-1] + x[:-2]

    errors = np.linalg.norm(accel(predicted) - accel(target), axis=-1)
    known = np.all(np.isfinite(accel(target)), axis=-1)
    if not known.any():
        return float("nan")
    errors = errors[known]
    return float(np.mean(errors)) if np.all(np.isfinite(errors)) else float("inf")
