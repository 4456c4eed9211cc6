"""The floor and the feet: floor plane from the fitted feet, contact detection, the world frame.

A floor is ``(normal (3,), offset)`` with height ``normal . p + offset`` (metres) in the
fitter's camera-aligned world (``monocular.CAMERA_FROM_WORLD``). ``estimate_floor`` fits it to
the lowest foot points of a clip; ``detect_contacts`` marks a foot point standing when it is
low and slow; ``contact_anchors`` gives each standing run one still point on the floor (the
fitter's contact rows pull the point there: no sliding, no sinking); ``level_dofs`` turns the
fit into CMU's world frame (Y up, floor at y = 0); ``foot_skating`` is the benchmark's metric.
"""

from __future__ import annotations

import numpy as np

from videomocap.skeleton import Skeleton, dofs_from_global_rotations, fk

CONTACT_HEIGHT = 0.05  # metres above the floor
CONTACT_SPEED = 0.4  # metres per second


UP = np.array([0.0, 1.0, 0.0])


def estimate_floor(foot_points: np.ndarray, up: np.ndarray = UP) -> tuple[np.ndarray, float]:
    """Floor ``(normal, offset)`` from foot points ``(T, F, 3)`` (NaN rows: not fitted).

    Per frame the lowest point along ``up``; a plane through the lower half of them (robust to
    jumps) when they spread (standard deviation) over 10 cm both ways, else the plane normal to ``up``
    through their 10th percentile height (a person standing still shows no floor tilt).
    """
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    points = np.asarray(foot_points, dtype=np.float64)
    valid = np.all(np.isfinite(points), axis=(1, 2))
    if not valid.any():
        return up, 0.0
    points = points[valid]
    lowest = points[np.arange(len(points)), np.argmin(points @ up, axis=1)]  # (T, 3)
    heights = lowest @ up
    normal = up
    low = lowest[heights <= np.percentile(heights, 50)]
    if len(low) >= 10:
        centred = low - low.mean(0)
        _, singular, vt = np.linalg.svd(centred, full_matrices=False)
        spread = singular[:2] / np.sqrt(len(low))
        candidate = vt[2] * np.sign(vt[2] @ up)
        if spread.min() > 0.1 and candidate @ up > np.cos(np.radians(30)):
            normal = candidate
    offset = -float(np.percentile(lowest @ normal, 10))
    return normal, offset


def detect_contacts(
    foot_points: np.ndarray, floor: tuple[np.ndarray, float], fps: float, speed: float = CONTACT_SPEED
) -> np.ndarray:
    """``(T, F)`` bool: the point is within ``CONTACT_HEIGHT`` of the floor and slower than
    ``speed`` m/s (central differences, NaN frames never in contact)."""
    normal, offset = floor
    points = np.asarray(foot_points, dtype=np.float64)
    height = points @ normal + offset
    velocity = np.gradient(points, axis=0) * fps if len(points) > 1 else np.zeros_like(points)
    contact = (height < CONTACT_HEIGHT) & (np.linalg.norm(velocity, axis=-1) < speed)
    return np.where(np.isfinite(height) & np.isfinite(velocity).all(axis=-1), contact, False)


def contact_runs(contacts: np.ndarray, min_frames: int = 2):
    """``(point, start, end)`` of every run of at least ``min_frames`` consecutive contact frames
    of each point of ``contacts`` ``(T, F)`` bool (frames ``start .. end - 1``)."""
    T, F = contacts.shape
    for f in range(F):
        t = 0
        while t < T:
            if not contacts[t, f]:
                t += 1
                continue
            end = t
            while end < T and contacts[end, f]:
                end += 1
            if end - t >= min_frames:
                yield f, t, end
            t = end


def contact_anchors(
    foot_points: np.ndarray, contacts: np.ndarray, floor: tuple[np.ndarray, float], keypoints: tuple[int, ...]
) -> list[dict[int, np.ndarray]]:
    """Per frame ``{keypoint index: anchor (3,)}``: each run of contact frames of a point gets the
    median of its positions, dropped onto the floor."""
    normal, offset = floor
    anchors: list[dict[int, np.ndarray]] = [{} for _ in range(contacts.shape[0])]
    for f, t, end in contact_runs(contacts):
        anchor = np.median(foot_points[t:end, f], axis=0)
        anchor = anchor - (anchor @ normal + offset) * normal
        for u in range(t, end):
            anchors[u][keypoints[f]] = anchor
    return anchors


def foot_lock_offsets(foot_points: np.ndarray, contacts: np.ndarray, floor: tuple[np.ndarray, float]) -> np.ndarray:
    """``(T, 3)`` horizontal shifts of the whole body that hold every standing foot point still.

    Each run of contact frames of a point (``contacts`` ``(T, F)``) gets the median of its
    positions as its anchor; a frame's shift is the mean, over its standing points, of anchor
    minus position, with the floor's normal component removed (sliding only: sinking is the
    fitter's floor rows' job). Frames without a standing point take the shift interpolated
    linearly between their neighbours (held at the ends), so the body never jumps. The anchors
    are medians of the runs, so the shifts are local (zero-mean over each run): the path of the
    body is kept, only the slide of the planted feet is taken out.
    """
    normal, _ = floor
    points = np.asarray(foot_points, dtype=np.float64)
    T = contacts.shape[0]
    total = np.zeros((T, 3))
    count = np.zeros(T)
    for f, t, end in contact_runs(contacts):
        run = points[t:end, f]
        offset = np.median(run, axis=0) - run
        total[t:end] += offset - (offset @ normal)[:, None] * normal
        count[t:end] += 1
    held = count > 0
    out = np.zeros((T, 3))
    if not held.any():
        return out
    out[held] = total[held] / count[held, None]
    frames = np.arange(T)
    for axis in range(3):
        out[~held, axis] = np.interp(frames[~held], frames[held], out[held, axis])
    return out


def level_rotation(normal: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation taking ``normal`` to +Y with the least turn (keeps the heading)."""
    normal = np.asarray(normal, dtype=np.float64) / np.linalg.norm(normal)
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(normal, y)
    s, c = np.linalg.norm(axis), float(normal @ y)
    if s < 1e-12:
        return np.eye(3)
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def level_dofs(skeleton: Skeleton, dofs: np.ndarray, floor: tuple[np.ndarray, float]) -> tuple[np.ndarray, np.ndarray]:
    """``(dofs, Q)``: camera-aligned-world dofs ``(T, D)`` re-expressed in a world with Y up and
    the floor at y = 0 (``p_world = Q p + floor_shift``); only the root's columns change."""
    normal, offset = floor
    Q = level_rotation(normal)
    dofs = np.asarray(dofs, dtype=np.float64)
    positions, rotations = fk(skeleton, dofs)
    # height above the floor becomes y: p' = Q p + offset * e_y
    root = positions[:, 0] @ Q.T + np.array([0.0, offset, 0.0])
    leveled = dofs_from_global_rotations(skeleton, Q @ rotations, root)
    out = dofs.copy()
    root_columns = [c for c, (j, _) in enumerate(skeleton.channels) if j == 0]
    out[:, root_columns] = leveled[:, root_columns]
    return out, Q


def foot_skating(positions: np.ndarray, fps: float, feet: tuple[int, ...], *, height: float = CONTACT_HEIGHT) -> float:
    """Mean horizontal speed (m/s) of the ``feet`` joints of ``positions`` ``(T, J, 3)`` (world,
    Y up, floor y = 0) over the frames in which they are within ``height`` of the floor."""
    points = positions[:, list(feet)]
    floor_y = np.nanpercentile(points[..., 1], 5)
    speed = np.linalg.norm(np.diff(points[..., [0, 2]], axis=0), axis=-1) * fps
    low = (points[1:, :, 1] - floor_y < height) & (points[:-1, :, 1] - floor_y < height)
    return float(np.nanmean(speed[low])) if low.any() else 0.0
