"""The performer's skeleton: a CMU template scaled to ``height_m``, proportions from the keypoints.

``template_skeleton(height_m)`` is the bundled CMU skeleton (``videomocap/data/07.asf.gz``)
scaled so that its skinned body (``body.Body``) stands ``height_m`` tall, head top to sole.
``estimate_lengths(skeleton, keypoints, root_depth, fx)`` rescales the limb and torso bones
from the clip: a segment drawn between two keypoints is seen at its full length when it lies
across the view, so the upper percentile over the clip of its image length, brought to metres
at the person's depth, measures it; each ratio to the template is clamped (monocular depth
leaves these estimates rough), left and right share theirs, and the whole skeleton is scaled
back to ``height_m`` (the absolute scale comes from the height alone).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from videomocap.body import KEYPOINT_NAMES, Body
from videomocap.skeleton import Skeleton, load_asf

TEMPLATE_ASF = Path(__file__).resolve().parents[1] / "data" / "07.asf.gz"
_K = {name: k for k, name in enumerate(KEYPOINT_NAMES)}

# (keypoint a, keypoint b, bones whose lengths scale with that segment); mirrored for the right.
SEGMENTS = (
    ("left_shoulder", "left_elbow", ("lhumerus", "rhumerus")),
    ("left_elbow", "left_wrist", ("lradius", "lwrist", "rradius", "rwrist")),
    ("left_hip", "left_knee", ("lfemur", "rfemur")),
    ("left_knee", "left_ankle", ("ltibia", "rtibia")),
)
WIDTHS = (
    ("left_shoulder", "right_shoulder", ("lclavicle", "rclavicle")),
    ("left_hip", "right_hip", ("lhipjoint", "rhipjoint")),
)
MAX_RATIO = 0.12  # proportions move at most 12 % from the template's


def body_height(body: Body) -> float:
    """Rest height of a skinned body (metres): ``head_top`` above the lowest foot landmark."""
    rest = body.landmarks(np.zeros(body.skeleton.n_dofs))
    feet = [_K[n] for n in ("left_heel", "right_heel", "left_big_toe", "right_big_toe", "left_ankle", "right_ankle")]
    return float(rest[_K["head_top"], 1] - rest[feet, 1].min())


def scaled_to_height(skeleton: Skeleton, height_m: float) -> Skeleton:
    """``skeleton`` scaled so that its default skinned body is ``height_m`` metres tall."""
    if not 0.5 < height_m < 2.6:
        raise ValueError(f"height must be between 0.5 and 2.6 m, got {height_m}")
    return skeleton.scaled(height_m / body_height(Body.from_skeleton(skeleton)))


def template_skeleton(height_m: float = 1.70) -> Skeleton:
    """The bundled CMU skeleton scaled to ``height_m`` (named ``videomocap``)."""
    from dataclasses import replace

    skeleton = load_asf(TEMPLATE_ASF)
    return replace(scaled_to_height(skeleton, height_m), name="videomocap")


def _right(name: str) -> str:
    return name.replace("left_", "right_")


def segment_ratios(skeleton: Skeleton, body: Body, keypoints: np.ndarray, root_depth: np.ndarray,
                   fx: float, *, percentile: float = 90.0, min_confidence: float = 0.3) -> dict[str, float]:
    """Per bone, the measured / template length ratio (unclamped) from the clip.

    ``keypoints`` ``(T, K, 3)`` pixels + confidence; ``root_depth`` ``(T,)`` metres (NaN: frame
    not fitted); ``fx`` pixels. Bones with too few observations are left out.
    """
    rest = body.landmarks(np.zeros(skeleton.n_dofs))
    ratios: dict[str, float] = {}
    ok_frames = np.isfinite(root_depth)
    for a, b, bones in SEGMENTS + WIDTHS:
        values = []
        template = []
        pairs = [(a, b)] if b.startswith("right_") else [(a, b), (_right(a), _right(b))]
        for pa, pb in pairs:
            ka, kb = _K[pa], _K[pb]
            seen = ok_frames & (keypoints[:, ka, 2] >= min_confidence) & (keypoints[:, kb, 2] >= min_confidence)
            if seen.sum() < 5:
                continue
            pixels = np.linalg.norm(keypoints[seen, ka, :2] - keypoints[seen, kb, :2], axis=1)
            values.append(np.percentile(pixels * root_depth[seen] / fx, percentile))
            template.append(np.linalg.norm(rest[ka] - rest[kb]))
        if values:
            ratio = float(np.mean(values) / np.mean(template))
            for bone in bones:
                if bone in skeleton.names:
                    ratios[bone] = ratio
    return ratios


def estimate_lengths(skeleton: Skeleton, keypoints: np.ndarray, root_depth: np.ndarray, fx: float,
                     height_m: float) -> Skeleton:
    """The performer's skeleton: ``skeleton`` with limb/torso proportions from the clip (see the
    module docstring), scaled to ``height_m``. Falls back to ``skeleton`` when nothing is seen."""
    body = Body.from_skeleton(skeleton)
    ratios = segment_ratios(skeleton, body, keypoints, root_depth, fx)
    if not ratios:
        return skeleton
    # proportions only: divide out the common scale (the height fixes it)
    common = float(np.median(list(ratios.values())))
    lengths = skeleton.lengths.copy()
    for bone, ratio in ratios.items():
        relative = float(np.clip(ratio / common, 1.0 - MAX_RATIO, 1.0 + MAX_RATIO))
        lengths[skeleton.index(bone)] *= relative
    return scaled_to_height(skeleton.with_lengths(lengths), height_m)
