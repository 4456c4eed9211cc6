"""Random plausible motion from the prior: smooth Gaussian processes in its principal coordinates.

Each principal pose coordinate ``z_i`` becomes Gaussian-smoothed white noise with the prior's
variance ``var_i`` and the time scale its acceleration variance implies (for a squared-
exponential process ``var(d2 z) = 3 var / L^4`` with ``L = sqrt(2) * kernel width``); only the
leading coordinates (``variance_kept`` of the pose variance) move, the rest stay at the mean,
and ``temperature`` scales the spread. The root stays upright at the origin, grounded.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from videomocap.prior.model import REFERENCE_FPS, MotionPrior
from videomocap.skeleton import Motion, Skeleton, clip_dofs


def sample_motion(
    prior: MotionPrior,
    skeleton: Skeleton,
    frames: int = 240,
    fps: float = REFERENCE_FPS,
    *,
    seed: int = 0,
    temperature: float = 0.7,
    variance_kept: float = 0.9,
) -> Motion:
    """A ``frames``-long ``Motion`` on ``skeleton`` at ``fps`` drawn from ``prior`` (deterministic per seed)."""
    if frames < 1:
        raise ValueError(f"frames must be positive, got {frames}")
    rng = np.random.default_rng(seed)
    bound = prior.bind(skeleton)
    var = prior.var
    keep = int(np.searchsorted(np.cumsum(var) / np.sum(var), variance_kept)) + 1
    accel = bound.accel_var(fps)[: prior.n_pose]
    width = np.clip((3.0 * var / (4.0 * accel)) ** 0.25, 1.0, 2.0 * fps)
    z = np.zeros((frames, prior.n_pose))
    pad = int(4 * width[:keep].max()) + 1
    for i in range(keep):
        noise = gaussian_filter1d(rng.standard_normal(frames + 2 * pad), width[i], mode="wrap")[pad:-pad]
        noise /= max(np.std(noise), 1e-12) if frames > 1 else 1.0
        z[:, i] = temperature * np.sqrt(var[i]) * noise
    u = np.zeros((frames, bound.features.n_features))
    u[:, : prior.n_pose] = z
    features = bound.from_coordinates(u)
    # Root: identity rotation (upright, facing +z), hip height at the leg length.
    features[:, bound.root[:6]] = np.array([1.0, 0, 0, 0, 1.0, 0])
    features[:, -3:] = np.array([0.0, 1.0, 0.0])  # root position in leg lengths
    dofs = clip_dofs(skeleton, bound.features.to_dofs(features))
    return Motion(skeleton, dofs, fps).grounded()
