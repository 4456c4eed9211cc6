"""Joints from one depth frame: a small CNN trained on synthetic Kinect depth, run by onnxruntime.

The Kinect approach (Shotton et al. 2011) as a per-frame detector: every frame gets an
independent estimate of the ASF bone end points, so a tracker can (re)initialise and correct
drift. ``DepthJointDetector().detect(depth, mask, intrinsics)`` crops the segmented person
(``crop_depth``: a square around the mask, depth relative to the person's median, background
0), runs ``models/depth_joints.onnx`` (per joint a heatmap and a dense depth-offset map) and
decodes (``decode_joints``: spatial soft-argmax, the offset averaged under the heatmap) to
pixels and depth, back-projected through the intrinsics to camera-frame metres.

The training side (torch) is ``videomocap.keypoint_model.depth_network`` and
``scripts/train_depth_joints.py``; this module imports neither (numpy, OpenCV, onnxruntime).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from videomocap.detection import cpu_session_options
from videomocap.errors import FormatError
from videomocap.sources.base import CameraIntrinsics

MODEL_PATH = Path(__file__).resolve().parents[1] / "models" / "depth_joints.onnx"

# ASF bone names whose end points are predicted (``root``: its position), as in ``joints_3d_camera``
DEPTH_JOINT_NAMES = (
    "root",
    "lhipjoint",
    "rhipjoint",
    "lfemur",
    "rfemur",
    "ltibia",
    "rtibia",
    "lfoot",
    "rfoot",
    "ltoes",
    "rtoes",
    "lowerback",
    "upperback",
    "thorax",
    "lowerneck",
    "upperneck",
    "head",
    "lclavicle",
    "rclavicle",
    "lhumerus",
    "rhumerus",
    "lradius",
    "rradius",
    "lwrist",
    "rwrist",
    "lhand",
    "rhand",
)
INPUT_SIZE = 128  # square crop, pixels
BOX_SCALE = 1.2  # crop side = BOX_SCALE x the mask box's larger side
DEPTH_SCALE_M = 0.5  # input channel 0 = (depth - person median) / DEPTH_SCALE_M
DEPTH_CLIP = 3.0  # ... clipped to +-DEPTH_CLIP
CONFIDENCE_RADIUS = 1.5  # heatmap cells around the soft-argmax whose probability mass is the confidence


@dataclass(frozen=True)
class DepthJoints:
    """One frame's joints: ``positions (J, 3) float64`` metres, camera frame (x right, y down,
    z forward), row ``j`` the end of bone ``DEPTH_JOINT_NAMES[j]`` (NaN when no person);
    ``confidence (J,)`` in [0, 1] (the heatmap's probability mass near its soft-argmax)."""

    positions: np.ndarray
    confidence: np.ndarray


def mask_box(mask: np.ndarray, scale: float = BOX_SCALE) -> tuple[np.ndarray, float] | None:
    """``(centre (2,) pixels, side pixels)`` of the square crop around ``mask (H, W) bool``: the
    box of its pixels (pixel edges) grown to a square of ``scale`` x its larger side; None if
    the mask is empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    x0, x1, y0, y1 = cols[0] - 0.5, cols[-1] + 0.5, rows[0] - 0.5, rows[-1] + 0.5
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2]), float(max(x1 - x0, y1 - y0, 8.0) * scale)


def crop_matrix(centre: np.ndarray, side: float, size: int = INPUT_SIZE) -> np.ndarray:
    """``(2, 3)`` affine image pixels -> crop pixels mapping the square of ``side`` pixels around
    ``centre`` onto ``size x size`` (pixel edges onto pixel edges, OpenCV pixel centres)."""
    s = size / side
    return np.array([[s, 0.0, (size - 1) / 2 - s * centre[0]], [0.0, s, (size - 1) / 2 - s * centre[1]]])


def crop_depth(
    depth: np.ndarray, mask: np.ndarray, matrix: np.ndarray, size: int = INPUT_SIZE
) -> tuple[np.ndarray, float]:
    """The network input for the person ``mask`` of ``depth (H, W) float32`` metres (0 = no
    reading) cut by ``matrix`` (``crop_matrix``): ``(x (2, size, size) float32, z_ref metres)``.
    Channel 0: ``(depth - z_ref) / DEPTH_SCALE_M`` clipped to ``+-DEPTH_CLIP`` on person pixels
    with a reading, 0 elsewhere; channel 1: 1 on those pixels, 0 elsewhere; ``z_ref`` is the
    median depth of the person's readings. Nearest-neighbour resampling (no mixing across
    depth edges)."""
    import cv2

    person = mask & (depth > 0)
    z_ref = float(np.median(depth[person]))
    body = np.where(person, depth - z_ref, np.nan).astype(np.float32)
    warped = cv2.warpAffine(
        body, matrix, (size, size), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan")
    )
    valid = np.isfinite(warped)
    x = np.zeros((2, size, size), np.float32)
    x[0] = np.where(valid, np.clip(warped / DEPTH_SCALE_M, -DEPTH_CLIP, DEPTH_CLIP), 0.0)
    x[1] = valid
    return x, z_ref


def decode_joints(logits: np.ndarray, offsets: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """Soft-argmax decoding of heatmap ``logits (J, h, w)`` and depth ``offsets (J, h, w)``
    (units of ``DEPTH_SCALE_M``): ``(uvz (J, 3), confidence (J,))`` with ``u, v`` crop pixels
    (cell ``(i, j)`` centred on ``(stride j + (stride-1)/2, stride i + (stride-1)/2)``), ``z``
    metres relative to ``z_ref`` (offsets averaged under the heatmap's softmax), and the softmax
    mass within ``CONFIDENCE_RADIUS`` cells of the soft-argmax."""
    j, h, w = logits.shape
    flat = logits.reshape(j, -1).astype(np.float64)
    p = np.exp(flat - flat.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    p = p.reshape(j, h, w)
    gx, gy = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)
    ex = (p.sum(axis=1) * gx).sum(axis=1)
    ey = (p.sum(axis=2) * gy).sum(axis=1)
    ez = (p * offsets).reshape(j, -1).sum(axis=1) * DEPTH_SCALE_M
    near = (gx[None, None, :] - ex[:, None, None]) ** 2 + (gy[None, :, None] - ey[:, None, None]) ** 2
    confidence = np.clip((p * (near <= CONFIDENCE_RADIUS**2)).reshape(j, -1).sum(axis=1), 0.0, 1.0)
    uvz = np.stack([stride * ex + (stride - 1) / 2, stride * ey + (stride - 1) / 2, ez], axis=1)
    return uvz, confidence


def backproject_joints(uvz: np.ndarray, matrix: np.ndarray, z_ref: float, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Crop ``uvz (J, 3)`` (``decode_joints``) -> ``(J, 3) float64`` camera-frame metres: pixels
    mapped back through the inverse of ``matrix``, depth ``z_ref + z``."""
    s, tx, ty = matrix[0, 0], matrix[0, 2], matrix[1, 2]
    u = (uvz[:, 0] - tx) / s
    v = (uvz[:, 1] - ty) / s
    z = z_ref + uvz[:, 2]
    return np.stack([(u - intrinsics.cx) * z / intrinsics.fx, (v - intrinsics.cy) * z / intrinsics.fy, z], axis=1)


def mirror_index(names: tuple[str, ...]) -> np.ndarray:
    """``(J,)`` the index exchanging every left joint (``l...``) with its right (``r...``) mirror."""
    out = []
    for name in names:
        other = {"l": "r", "r": "l"}.get(name[0], "") + name[1:]
        out.append(names.index(other) if other in names and name != "root" else names.index(name))
    return np.array(out)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class DepthJointDetector:
    """The shipped depth joint network in onnxruntime.

    ``DepthJointDetector(model_path=None, threads=1)`` loads ``models/depth_joints.onnx`` (or
    ``model_path``) and its sidecar (same name, ``.json``). ``detect(depth, mask, intrinsics)``
    with ``depth (H, W) float32`` metres (0 or NaN = no reading), ``mask (H, W) bool`` the person's
    pixels and ``CameraIntrinsics`` returns ``DepthJoints`` (``joint_names`` order). Raises
    ``FileNotFoundError`` naming a missing model or sidecar, ``FormatError`` naming a model or
    sidecar that cannot be read, ``ValueError`` for arrays of the wrong shape. ``flip_test``: also
    run the mirrored crop (left and right joints exchanged back) and average (two passes; on
    the validation subject 75.1 -> 70.3 mm mean over all joints, so on by default).
    """

    def __init__(self, model_path: Path | None = None, threads: int = 1, flip_test: bool = True) -> None:
        import onnxruntime as ort

        self.model_path = Path(model_path) if model_path is not None else MODEL_PATH
        sidecar_path = self.model_path.with_suffix(".json")
        if not self.model_path.is_file():
            raise FileNotFoundError(f"{self.model_path}: depth joint model not found")
        if not sidecar_path.is_file():
            raise FileNotFoundError(f"{sidecar_path}: depth joint model sidecar not found")
        try:
            self.sidecar = json.loads(sidecar_path.read_text())
            self.joint_names = tuple(self.sidecar["joint_names"])
            layout = self.sidecar["input"]
            self.input_name = str(layout["name"])
            self.input_size = int(layout["size"])
            self.box_scale = float(layout["box_scale"])
            self.stride = int(self.sidecar["decoding"]["stride"])
            if float(layout["depth_scale_m"]) != DEPTH_SCALE_M or float(layout["depth_clip"]) != DEPTH_CLIP:
                raise ValueError("input normalisation differs from this module's")
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise FormatError(sidecar_path, None, f"not a depth joint model sidecar: {error}") from error
        try:
            self.session = ort.InferenceSession(
                str(self.model_path), cpu_session_options(threads), providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own exception types for a bad file
            raise FormatError(self.model_path, None, f"onnxruntime cannot load the model: {error}") from error
        self.flip_test = bool(flip_test)
        self._mirror = mirror_index(self.joint_names)
        outputs = [o.name for o in self.session.get_outputs()]
        if outputs != ["heatmaps", "depth_offsets"]:
            raise FormatError(self.model_path, None, f"expected outputs ['heatmaps', 'depth_offsets'], got {outputs}")

    def detect(self, depth: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics) -> DepthJoints:
        """``DepthJoints`` of the person ``mask`` in ``depth`` (see the class); all-NaN positions
        and zero confidence when the mask has no pixel with a reading."""
        depth = np.asarray(depth)
        mask = np.asarray(mask)
        if depth.ndim != 2 or mask.shape != depth.shape:
            raise ValueError(f"depth (H, W) and mask (H, W) must match; got {depth.shape} and {mask.shape}")
        depth = depth.astype(np.float32, copy=False)
        person = mask.astype(bool, copy=False) & (depth > 0) & np.isfinite(depth)
        box = mask_box(person, self.box_scale)
        n = len(self.joint_names)
        if box is None:
            return DepthJoints(np.full((n, 3), np.nan), np.zeros(n))
        matrix = crop_matrix(box[0], box[1], self.input_size)
        x, z_ref = crop_depth(depth, person, matrix, self.input_size)
        logits, offsets = self.session.run(None, {self.input_name: x[None]})
        uvz, confidence = decode_joints(logits[0], offsets[0], self.stride)
        if self.flip_test:
            logits, offsets = self.session.run(None, {self.input_name: np.ascontiguousarray(x[None, :, :, ::-1])})
            flipped, flipped_confidence = decode_joints(logits[0], offsets[0], self.stride)
            flipped[:, 0] = self.input_size - 1 - flipped[:, 0]
            uvz = 0.5 * (uvz + flipped[self._mirror])
            confidence = 0.5 * (confidence + flipped_confidence[self._mirror])
        return DepthJoints(backproject_joints(uvz, matrix, z_ref, intrinsics), confidence)
