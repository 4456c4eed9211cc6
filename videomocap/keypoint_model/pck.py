"""2D keypoint metrics (numpy only): PCK@alpha of the torso and the mean pixel error, over the
12 limb joints of DESIGN.md "Metrics" (``LIMB_NAMES``) on the joints the ground truth labels."""

from __future__ import annotations

import numpy as np

from videomocap.body import KEYPOINT_NAMES

LIMB_NAMES = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
              "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle")
LIMB_INDEX = np.array([KEYPOINT_NAMES.index(n) for n in LIMB_NAMES])


def torso_size(truth: np.ndarray) -> np.ndarray:
    """``(N,)`` distance left shoulder -> right hip of ``truth (N, 24, 3)`` (NaN where either is
    unlabelled)."""
    a, b = truth[:, KEYPOINT_NAMES.index("left_shoulder")], truth[:, KEYPOINT_NAMES.index("right_hip")]
    size = np.linalg.norm(a[:, :2] - b[:, :2], axis=1)
    return np.where((a[:, 2] > 0) & (b[:, 2] > 0), size, np.nan)


def pck(predicted: np.ndarray, truth: np.ndarray, alpha: float = 0.2) -> dict:
    """PCK@``alpha`` of the torso over the 12 limb joints: ``{"mean": float, "per_joint":
    {name: float}, "n_joints": int, "n_people": int}``, counting a joint of a person when the
    truth labels it (visibility > 0) and the person's torso is labelled. ``predicted``,
    ``truth``: ``(N, 24, 3)`` pixels (x, y, confidence / visibility); values in [0, 100]."""
    torso = torso_size(truth)
    ok = np.isfinite(torso)
    p, t = predicted[ok][:, LIMB_INDEX], truth[ok][:, LIMB_INDEX]
    labelled = t[..., 2] > 0
    dist = np.linalg.norm(p[..., :2] - t[..., :2], axis=-1)
    hit = (dist <= alpha * torso[ok][:, None]) & labelled
    per_joint = {name: float(100 * hit[:, j].sum() / max(labelled[:, j].sum(), 1))
                 for j, name in enumerate(LIMB_NAMES) if labelled[:, j].any()}
    return {"mean": float(100 * hit.sum() / max(labelled.sum(), 1)), "per_joint": per_joint,
            "n_joints": int(labelled.sum()), "n_people": int(ok.sum())}


def mean_pixel_error(predicted: np.ndarray, truth: np.ndarray, joints: np.ndarray | None = None) -> float:
    """Mean distance in pixels over the labelled ``joints`` (default: all 24) of ``(N, 24, 3)``."""
    idx = np.arange(truth.shape[1]) if joints is None else joints
    labelled = truth[:, idx, 2] > 0
    dist = np.linalg.norm(predicted[:, idx, :2] - truth[:, idx, :2], axis=-1)
    return float(dist[labelled].mean()) if labelled.any() else float("nan")
