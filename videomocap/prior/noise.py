"""Noise that resembles real capture, applied to clean dofs: the denoiser's test conditions.

Each function takes clean ``(T, D)`` dofs and a ``numpy.random.Generator`` and returns
``(noisy dofs, confidence (T, J))``; NaN marks what a capture would not have (dropped frames,
occluded joints), and the confidence is 0 there and 1 elsewhere.

- ``gaussian``: i.i.d. angle noise on every rotation dof, a little on the root position;
- ``ik_jitter``: per-frame jitter of the joint positions turned into angles by a one-pass IK
  (each bone re-aimed at its jittered end, twist kept), the way a keypoint fit errs;
- ``spikes``: short bursts where the left and right limbs swap or one joint flips by 90 degrees;
- ``dropped``: missing frames in bursts;
- ``occluded``: a limb unseen for a while (its dofs NaN);
- ``mix``: all of the above in turn.
"""

from __future__ import annotations

import numpy as np

from videomocap.prior.features import _nearest_branch, _wrap_near
from videomocap.rotations import axis_angle_to_matrix
from videomocap.skeleton import Skeleton, dofs_from_global_rotations, fk, root_positions

LIMBS = {
    "left_leg": ("lfemur", "ltibia", "lfoot", "ltoes"),
    "right_leg": ("rfemur", "rtibia", "rfoot", "rtoes"),
    "left_arm": ("lclavicle", "lhumerus", "lradius", "lwrist", "lhand", "lfingers", "lthumb"),
    "right_arm": ("rclavicle", "rhumerus", "rradius", "rwrist", "rhand", "rfingers", "rthumb"),
}


def _confidence(skeleton: Skeleton, dofs: np.ndarray) -> np.ndarray:
    conf = np.ones((len(dofs), skeleton.n_joints))
    for j in range(skeleton.n_joints):
        cols = skeleton.dof_slices[j]
        if cols.stop > cols.start:
            conf[:, j] = np.all(np.isfinite(dofs[:, cols]), axis=1)
    return conf


def _rotation_columns(skeleton: Skeleton) -> np.ndarray:
    return np.array([c for c, (_, channel) in enumerate(skeleton.channels) if channel[0] == "r"])


def gaussian(
    skeleton: Skeleton, dofs: np.ndarray, rng: np.random.Generator, std_deg: float = 5.0, position_std_m: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    noisy = np.array(dofs, dtype=np.float64)
    cols = _rotation_columns(skeleton)
    noisy[:, cols] += rng.normal(0.0, np.radians(std_deg), (len(noisy), len(cols)))
    t_cols = [c for c, (j, ch) in enumerate(skeleton.channels) if j == 0 and ch[0] == "t"]
    noisy[:, t_cols] += rng.normal(0.0, position_std_m, (len(noisy), len(t_cols)))
    return noisy, _confidence(skeleton, noisy)


def ik_jitter(
    skeleton: Skeleton, dofs: np.ndarray, rng: np.random.Generator, std_m: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Jitter every bone end by ``N(0, std_m)`` per axis, then aim each bone at its jittered end."""
    dofs = np.asarray(dofs, dtype=np.float64)
    positions, rotations = fk(skeleton, dofs)
    jittered = positions + rng.normal(0.0, std_m, positions.shape)
    out = rotations.copy()
    for j in range(1, skeleton.n_joints):
        parent = skeleton.parents[j]
        if skeleton.lengths[j] <= 0:
            continue
        # The bone's direction now and the one the jittered points ask for (world frame).
        current = positions[:, j] - positions[:, parent]
        wanted = jittered[:, j] - jittered[:, parent]
        a = current / np.linalg.norm(current, axis=-1, keepdims=True)
        b = wanted / np.linalg.norm(wanted, axis=-1, keepdims=True)
        axis = np.cross(a, b)
        sin = np.linalg.norm(axis, axis=-1, keepdims=True)
        angle = np.arctan2(sin, np.sum(a * b, axis=-1, keepdims=True))
        rotvec = np.where(sin > 1e-12, axis / np.maximum(sin, 1e-12) * angle, 0.0)
        # p_j = p_parent + R_j (length_j direction_j): re-aiming the segment re-aims R_j.
        out[:, j] = axis_angle_to_matrix(rotvec) @ rotations[:, j]
    root = root_positions(skeleton, dofs) + (jittered[:, 0] - positions[:, 0])
    noisy = dofs_from_global_rotations(skeleton, out, root)
    # A tracking fit stays on the Euler branch of the motion it follows (no 360-degree jumps).
    for j in skeleton.rotating_joints:
        cols = np.array([c for c, (joint, ch) in enumerate(skeleton.channels) if joint == j and ch[0] == "r"])
        if len(cols) == 3:
            noisy[:, cols] = _nearest_branch(noisy[:, cols], dofs[:, cols], "XYZ")
        else:
            noisy[:, cols] = _wrap_near(noisy[:, cols], dofs[:, cols])
    return noisy, _confidence(skeleton, noisy)


def _bursts(rng: np.random.Generator, T: int, rate: float, low: int, high: int) -> list[tuple[int, int]]:
    """Random ``[start, stop)`` bursts: about ``rate`` of the frames start one, ``low..high`` long."""
    starts = np.flatnonzero(rng.random(T) < rate)
    return [(int(s), int(min(T, s + rng.integers(low, high + 1)))) for s in starts]


def spikes(
    skeleton: Skeleton, dofs: np.ndarray, rng: np.random.Generator, rate: float = 0.01, longest: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Bursts of 1..``longest`` frames: left/right limbs swapped, or one joint turned 90 degrees."""
    noisy = np.array(dofs, dtype=np.float64)
    pairs = [("left_leg", "right_leg"), ("left_arm", "right_arm")]
    rotating = [j for j in skeleton.rotating_joints if j != 0]
    for start, stop in _bursts(rng, len(noisy), rate, 1, longest):
        if rng.random() < 0.5:
            left, right = pairs[rng.integers(len(pairs))]
            for a, b in zip(LIMBS[left], LIMBS[right], strict=True):
                sa, sb = skeleton.dof_slices[skeleton.index(a)], skeleton.dof_slices[skeleton.index(b)]
                noisy[start:stop, sa], noisy[start:stop, sb] = dofs[start:stop, sb], dofs[start:stop, sa]
        else:
            j = rotating[rng.integers(len(rotating))]
            s = skeleton.dof_slices[j]
            column = s.start + rng.integers(s.stop - s.start)
            noisy[start:stop, column] += np.radians(90.0) * rng.choice([-1.0, 1.0])
    return noisy, _confidence(skeleton, noisy)


def dropped(
    skeleton: Skeleton, dofs: np.ndarray, rng: np.random.Generator, rate: float = 0.02, longest: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Whole frames missing (NaN rows) in bursts of 1..``longest`` frames (about 10 % in all)."""
    noisy = np.array(dofs, dtype=np.float64)
    for start, stop in _bursts(rng, len(noisy), rate, 1, longest):
        noisy[start:stop] = np.nan
    noisy[0] = dofs[0]  # a capture starts with a frame
    return noisy, _confidence(skeleton, noisy)


def occluded(
    skeleton: Skeleton,
    dofs: np.ndarray,
    rng: np.random.Generator,
    rate: float = 0.005,
    shortest: int = 10,
    longest: int = 60,
) -> tuple[np.ndarray, np.ndarray]:
    """A limb (its dofs NaN) unseen for ``shortest..longest`` frames, bursts starting at ``rate``."""
    noisy = np.array(dofs, dtype=np.float64)
    names = list(LIMBS)
    for start, stop in _bursts(rng, len(noisy), rate, shortest, longest):
        limb = LIMBS[names[rng.integers(len(names))]]
        # The far end of the limb goes first: hide from a random joint down.
        first = rng.integers(1, len(limb)) if len(limb) > 1 else 0
        for name in limb[first:] if rng.random() < 0.5 else limb:
            noisy[start:stop, skeleton.dof_slices[skeleton.index(name)]] = np.nan
    return noisy, _confidence(skeleton, noisy)


def mix(skeleton: Skeleton, dofs: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """IK jitter, Gaussian angle noise, spikes, occlusions and dropped frames, in that order."""
    noisy, _ = ik_jitter(skeleton, dofs, rng, std_m=0.015)
    noisy, _ = gaussian(skeleton, noisy, rng, std_deg=3.0, position_std_m=0.005)
    noisy, _ = spikes(skeleton, noisy, rng)
    noisy, _ = occluded(skeleton, noisy, rng)
    noisy, conf = dropped(skeleton, noisy, rng)
    return noisy, conf


NOISE_MODELS = {
    "gaussian": gaussian,
    "ik_jitter": ik_jitter,
    "spikes": spikes,
    "dropped": dropped,
    "occluded": occluded,
    "mix": mix,
}
