"""The keypoint model at run time (onnxruntime; with ``depth_detection`` the only modules importing it).

``KeypointDetector().detect(rgb, roi=None)`` returns the 24 ``KEYPOINT_NAMES`` of one person as
``(24, 3)``: x, y in pixels of ``rgb`` and a confidence in [0, 1]. Without a ``roi`` it first
runs a low-resolution pass over the whole image (letterboxed into the network input) to find
the person, then, unless the person already fills half the image (``PHOTO_FILLS``), passes on
the region around what it found.
``PersonTracker`` does what BlazePose does on video: the region of interest of frame t+1 is
taken from the keypoints of frame t, and the person is found again from the whole frame when
the confidence drops. ``detect_video(source)`` iterates ``(frame, keypoints)``.

Geometry: a region of interest is ``(centre (2,), size (2,) = (w, h))`` in pixels of the image
(pixel (0, 0) is the centre of the top-left pixel, DESIGN.md); ``roi_affine`` maps image pixels
to network-input pixels. The network (``models/keypoints.onnx``, see its sidecar) gives per
keypoint either a heatmap (a spatial distribution at a stride of the input: ``decode_heatmaps``)
or SimCC vectors (a distribution over ``split`` bins per input pixel along x and along y:
``decode_simcc``); either way the peak is refined by a parabola through the log-probabilities
(exact for a Gaussian peak) and the confidence is the probability mass near the peak.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from videomocap.body import KEYPOINT_NAMES, MIRROR_INDEX

MODEL_PATH = Path(__file__).resolve().parent.parent / "models" / "keypoints.onnx"
# ``detect(rgb)`` without a region (photos): a person whose first find spans at least this
# fraction of the image keeps that find, without the passes on its box. On the LSP val crops
# (the selection set; the person fills about 0.8 of a crop) with attempt 10's model: PCK 61.8
# with the passes, 62.6 without them for any threshold from 0.4 to 0.8 (attempt 8: 57.6 / 58.2)
PHOTO_FILLS = 0.5
# ``detect(rgb)`` without a region (photos): the answer's region is passed on again in these
# views, ``(zoom, degrees)``, and the heatmaps averaged (test-time augmentation; video keeps one
# pass for speed). Chosen on the LSP val crops (the selection set) with attempt 12's model: PCK
# 63.5 with one view; zooms 1.0, 1.15: 64.3; 0.9, 1.0, 1.15, 1.3: 65.0; and these, with two
# turned views: 65.5 (turns of 20 or 25 degrees: 65.5; more views: 65.3-65.5)
PHOTO_VIEWS: tuple[tuple[float, float], ...] = ((0.9, 0.0), (1.0, 0.0), (1.15, 0.0), (1.3, 0.0), (1.1, 12.0),
                                                 (1.1, -12.0))
# a tracker that lost its person prefers the confident find nearest to where they were last
# seen only within this many of their heights: farther away a find is no evidence of the same
# person, and the most confident one is the better guess (on the real video, once the person
# walked out of the frame, the nearest confident find was the sun's lens flare, the most
# confident the other person)
NEAR_REACH = 1.5


def roi_from_box(box: tuple[float, float, float, float], aspect: float, scale: float = 1.25
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(centre (2,), size (2,))`` of the box ``(x0, y0, x1, y1)`` pixels, grown to the input
    aspect ``aspect = width / height`` and then by ``scale``."""
    x0, y0, x1, y1 = box
    w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    w, h = max(w, h * aspect), max(h, w / aspect)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2], float), np.array([w, h], float) * scale


def roi_affine(centre: np.ndarray, size: np.ndarray, input_hw: tuple[int, int], rotation_deg: float = 0.0
               ) -> np.ndarray:
    """``(2, 3)`` affine map image pixels -> input pixels: the region ``size = (w, h)`` around
    ``centre`` (rotated by ``rotation_deg``, counter-clockwise in the image) onto ``input_hw``
    (the region's edges onto the input's pixel edges). Use with ``cv2.warpAffine``."""
    height, width = input_hw
    s = width / float(size[0])
    a = math.radians(rotation_deg)
    c, sn = math.cos(a) * s, math.sin(a) * s
    rot = np.array([[c, sn], [-sn, c]])
    offset = np.array([(width - 1) / 2, (height - 1) / 2]) - rot @ np.asarray(centre, float)
    return np.concatenate([rot, offset[:, None]], axis=1)


def invert_affine(matrix: np.ndarray) -> np.ndarray:
    """The inverse of a ``(2, 3)`` affine map."""
    a = np.linalg.inv(matrix[:, :2])
    return np.concatenate([a, -a @ matrix[:, 2:]], axis=1)


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _refine(prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Peak bin with sub-bin offset ``(K,)`` and the mass within 8 bins of it ``(K,)``."""
    n = prob.shape[-1]
    peak = prob.argmax(axis=-1)
    rows = np.arange(prob.shape[0])
    logp = np.log(np.maximum(prob, 1e-30))
    left = logp[rows, np.clip(peak - 1, 0, n - 1)]
    mid = logp[rows, peak]
    right = logp[rows, np.clip(peak + 1, 0, n - 1)]
    curvature = left - 2 * mid + right
    inner = (peak > 0) & (peak < n - 1) & (curvature < 0)
    offset = np.where(inner, 0.5 * (left - right) / np.where(inner, curvature, -1.0), 0.0)
    cumulative = np.concatenate([np.zeros((prob.shape[0], 1)), np.cumsum(prob, axis=-1)], axis=1)
    lo, hi = np.clip(peak - 8, 0, n), np.clip(peak + 9, 0, n)
    mass = cumulative[rows, hi] - cumulative[rows, lo]
    return peak + np.clip(offset, -0.5, 0.5), mass


def decode_simcc(logits_x: np.ndarray, logits_y: np.ndarray, split: float) -> np.ndarray:
    """SimCC logits ``(K, W*split)``, ``(K, H*split)`` -> ``(K, 3)``: x, y in input pixels
    (bin ``b`` is input pixel ``b / split``) and confidence ``sqrt(mass_x * mass_y)``, the
    probability within 8 bins of each peak."""
    bx, mx = _refine(_softmax(np.asarray(logits_x, np.float64)))
    by, my = _refine(_softmax(np.asarray(logits_y, np.float64)))
    return np.stack([bx / split, by / split, np.sqrt(mx * my)], axis=1)


CONFIDENCE_RADIUS_PX = 16  # a heatmap peak's confidence: its probability within this many input pixels


def heatmap_peaks(prob: np.ndarray, stride: int) -> np.ndarray:
    """Spatial probabilities ``(K, h, w)`` (each summing to 1) -> ``(K, 3)``: x, y in input
    pixels (cell (i, j) is centred on ``(stride * j + (stride - 1) / 2, stride * i + ...)``),
    the peak refined by a parabola through the log-probabilities along its row and its column
    (exact for a Gaussian peak), and the confidence: the probability within ``CONFIDENCE_RADIUS_PX``
    input pixels of it (a square of cells: 2 cells either side at stride 8, 4 at stride 4), so that
    the person score means the same whatever the stride."""
    k, h, w = prob.shape
    r = max(1, round(CONFIDENCE_RADIUS_PX / stride))
    flat = prob.reshape(k, -1).argmax(axis=1)
    i, j = flat // w, flat % w
    rows = np.arange(k)

    def logp(ii, jj):  # the log-probability of the cells (ii, jj), one per keypoint
        return np.log(np.maximum(prob[rows, ii, jj], 1e-30))

    def offset(a, m, b, inner):
        curvature = a - 2 * m + b
        ok = inner & (curvature < 0)
        return np.clip(np.where(ok, 0.5 * (a - b) / np.where(ok, curvature, -1.0), 0.0), -0.5, 0.5)

    m = logp(i, j)
    dx = offset(logp(i, np.maximum(j - 1, 0)), m, logp(i, np.minimum(j + 1, w - 1)), (j > 0) & (j < w - 1))
    dy = offset(logp(np.maximum(i - 1, 0), j), m, logp(np.minimum(i + 1, h - 1), j), (i > 0) & (i < h - 1))
    padded = np.pad(prob, ((0, 0), (r, r), (r, r)))
    mass = np.array([padded[n, i[n]:i[n] + 2 * r + 1, j[n]:j[n] + 2 * r + 1].sum() for n in rows])
    return np.stack([stride * (j + dx) + (stride - 1) / 2, stride * (i + dy) + (stride - 1) / 2, mass], axis=1)


def decode_heatmaps(logits: np.ndarray, stride: int) -> np.ndarray:
    """Heatmap logits ``(K, h, w)`` -> ``(K, 3)`` (spatial softmax, then ``heatmap_peaks``)."""
    k, h, w = logits.shape
    return heatmap_peaks(_softmax(np.asarray(logits, np.float64).reshape(k, -1)).reshape(k, h, w), stride)


# ----------------------------------------------------------------------------- the model


def resampled_onto(prob: np.ndarray, affine: np.ndarray, stride: int) -> np.ndarray:
    """Heatmap probabilities ``(K, h, w)`` of another view of a region (the same image through
    another ``roi_affine``) resampled bilinearly onto the cells of the region itself:
    ``affine (2, 3)`` maps the region's input pixels to the view's. The result is a probability
    per cell of the region (the view's per-cell mass times the ratio of the cell areas), zero
    where the view does not reach."""
    k, h, w = prob.shape
    centres_x = stride * np.arange(w) + (stride - 1) / 2  # cell centres, input pixels
    centres_y = stride * np.arange(h) + (stride - 1) / 2
    gx, gy = np.meshgrid(centres_x, centres_y)
    u = (affine[0, 0] * gx + affine[0, 1] * gy + affine[0, 2] - (stride - 1) / 2) / stride  # in the view's cells
    v = (affine[1, 0] * gx + affine[1, 1] * gy + affine[1, 2] - (stride - 1) / 2) / stride
    outside = (u < -1) | (u > w) | (v < -1) | (v > h)
    j0, i0 = np.floor(np.clip(u, -1, w)).astype(int), np.floor(np.clip(v, -1, h)).astype(int)
    fu, fv = np.clip(u, -1, w) - j0, np.clip(v, -1, h) - i0
    padded = np.pad(prob, ((0, 0), (1, 2), (1, 2)))  # zero outside the view
    j0, i0 = j0 + 1, i0 + 1
    out = (padded[:, i0, j0] * (1 - fu) * (1 - fv) + padded[:, i0, j0 + 1] * fu * (1 - fv)
           + padded[:, i0 + 1, j0] * (1 - fu) * fv + padded[:, i0 + 1, j0 + 1] * fu * fv)
    return np.where(outside, 0.0, out) * abs(np.linalg.det(affine[:, :2]))


def read_sidecar(model_path: str | Path) -> dict:
    """The model's sidecar (``NAME.json`` beside ``NAME.onnx``) as a dict."""
    path = Path(model_path).with_suffix(".json")
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: the keypoint model's sidecar is missing") from None


# the limbs drawn on overlays (over KEYPOINT_NAMES)
_DRAWN = [("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"), ("left_shoulder", "left_hip"),
          ("right_shoulder", "right_hip"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
          ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("left_hip", "left_knee"),
          ("left_knee", "left_ankle"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
          ("neck", "head_top"), ("left_ankle", "left_heel"), ("right_ankle", "right_heel"),
          ("left_ankle", "left_big_toe"), ("right_ankle", "right_big_toe"), ("nose", "left_eye"),
          ("nose", "right_eye"), ("left_eye", "left_ear"), ("right_eye", "right_ear")]
LIMB_PAIRS = [(KEYPOINT_NAMES.index(a), KEYPOINT_NAMES.index(b)) for a, b in _DRAWN]
# points that score a detection (torso, limbs, head): not the small face and foot points
# each keypoint's mirror image (left <-> right)
FLIP_INDEX = MIRROR_INDEX
_SCORED = np.array([KEYPOINT_NAMES.index(n) for n in KEYPOINT_NAMES[5:17] + ("neck", "head_top", "nose")])


def search_windows(height: int, width: int, aspect: float, scales: tuple[float, ...] = (1.0,)
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The regions ``(centre (2,), size (2,))`` of a whole-frame person search: the frame
    letterboxed, then for each of ``scales`` windows of that fraction of the frame's height
    (the input's ``aspect``), half overlapping, that tile the frame (scale 1.0 only when the
    frame is wider than 1.2 windows: otherwise the letterboxed pass is that window)."""
    out = [roi_from_box((0.0, 0.0, float(width), float(height)), aspect, 1.0)]
    for fraction in scales:
        win_h = height * float(fraction)
        win_w = win_h * aspect
        if fraction >= 1.0 and width <= win_w * 1.2:
            continue
        nx = int(math.ceil((width - win_w) / (win_w / 2))) + 1 if width > win_w else 1
        ny = int(math.ceil((height - win_h) / (win_h / 2))) + 1 if height > win_h else 1
        xs = np.linspace(win_w / 2, width - win_w / 2, nx) if nx > 1 else [width / 2]
        ys = np.linspace(win_h / 2, height - win_h / 2, ny) if ny > 1 else [height / 2]
        out += [(np.array([cx, cy], float), np.array([win_w, win_h], float)) for cy in ys for cx in xs]
    return out


def person_score(keypoints: np.ndarray) -> float:
    """How sure a detection is that it found a person: the mean confidence of the limb, torso
    and head points of ``keypoints (24, 3)``."""
    return float(np.mean(keypoints[_SCORED, 2]))


def box_from_keypoints(keypoints: np.ndarray, min_confidence: float = 0.2, margin: float = 0.1
                       ) -> tuple[float, float, float, float] | None:
    """``(x0, y0, x1, y1)``: the extent of the points with confidence >= ``min_confidence``
    plus ``margin`` of its larger side (the training crops' box rule); None if under 3 points."""
    good = keypoints[keypoints[:, 2] >= min_confidence, :2]
    if len(good) < 3:
        return None
    (x0, y0), (x1, y1) = good.min(axis=0), good.max(axis=0)
    pad = margin * max(x1 - x0, y1 - y0, 1.0)
    return float(x0 - pad), float(y0 - pad), float(x1 + pad), float(y1 + pad)


def cpu_session_options(threads: int):
    """onnxruntime options for a model in the capture loop: ``threads`` intra-op threads, one
    inter-op, sequential, quiet, and no busy-waiting threads (on 2 shared cores spinning threads
    starve the video decoder and the fit: measured 2-4x slower)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    return options


class KeypointDetector:
    """The shipped keypoint network in onnxruntime.

    ``KeypointDetector(model_path=None, threads=2)`` loads ``models/keypoints.onnx`` (or
    ``model_path``) with its sidecar. ``detect(rgb, roi=None)`` -> ``(24, 3)``: x, y pixels of
    ``rgb (H, W, 3) uint8`` and confidence in [0, 1], ``KEYPOINT_NAMES`` order; ``roi`` is a
    person box ``(x0, y0, x1, y1)`` pixels (grown 1.25 x as in training), or None to search the
    whole image. ``track(rgb)`` is the same for consecutive video frames (an internal
    ``PersonTracker``). ``flip_test``: also run the mirrored crop and average (two passes).
    Raises ``FileNotFoundError`` naming a missing model or sidecar.
    """

    def __init__(self, model_path: str | Path | None = None, threads: int = 2, flip_test: bool = True) -> None:
        import onnxruntime as ort

        self.model_path = Path(model_path) if model_path is not None else MODEL_PATH
        if not self.model_path.exists():
            raise FileNotFoundError(f"{self.model_path}: keypoint model not found")
        self.sidecar = read_sidecar(self.model_path)
        if list(self.sidecar["joint_names"]) != list(KEYPOINT_NAMES):
            raise ValueError(f"{self.model_path}: sidecar joint_names differ from KEYPOINT_NAMES")
        self.session = ort.InferenceSession(
            str(self.model_path), cpu_session_options(threads), providers=["CPUExecutionProvider"]
        )
        layout = self.sidecar["input"]
        self.input_name = layout["name"]
        self.input_hw = (int(layout["height"]), int(layout["width"]))
        decoding = self.sidecar["decoding"]
        self.method = decoding["method"]
        if self.method not in ("simcc", "heatmap"):
            raise ValueError(f"{self.model_path}: unknown decoding method {self.method!r}")
        self.split = float(decoding.get("split_ratio", 0.0))
        self.stride = int(decoding.get("stride", 0))
        self.aspect = self.input_hw[1] / self.input_hw[0]
        self._tracker: PersonTracker | None = None
        self.flip_test = bool(flip_test)
        # the whole-frame search's window heights (fractions of the frame's): the frame's height
        # and half of it. Tracking the val renders of scripts/bench_capture.py with attempt 9's
        # model, adding 0.5 lowers the 2D error from 0.097 to 0.069 of the person's height
        # (docs/monocular_capture.md)
        self.search_scales: tuple[float, ...] = (1.0, 0.5)

    def infer(self, rgb: np.ndarray, centre: np.ndarray, size: np.ndarray,
              views: tuple[tuple[float, float], ...] = ((1.0, 0.0),)) -> np.ndarray:
        """One pass on the region ``size = (w, h)`` around ``centre`` (pixels; aspect as the
        input's): ``(24, 3)`` in image pixels + confidence. ``views`` (heatmap models): passes
        on the region grown by ``zoom`` and turned by ``degrees`` (counter-clockwise) for each
        ``(zoom, degrees)``, their heatmaps resampled onto this region's and averaged
        (test-time augmentation, for photographs; video makes one pass)."""
        matrix = roi_affine(centre, size, self.input_hw)
        inverse = invert_affine(matrix)
        if self.method == "heatmap":
            to_image = np.vstack([inverse, [0.0, 0.0, 1.0]])  # this region's input pixels -> image pixels
            prob = 0.0
            for zoom, degrees in views:
                view = roi_affine(centre, np.asarray(size, float) * zoom, self.input_hw, degrees)
                seen = self._heatmap_pass(rgb, view)
                prob = prob + (seen if (zoom, degrees) == (1.0, 0.0) else resampled_onto(seen, view @ to_image,
                                                                                          self.stride))
            kp = heatmap_peaks(prob / len(views), self.stride)
        else:
            if tuple(views) != ((1.0, 0.0),):
                raise ValueError(f"{self.model_path}: test-time views need a heatmap model")
            x = self._input(rgb, matrix)
            outputs = self.session.run(None, {self.input_name: x})
            if self.flip_test:
                kp = self._flip_averaged(x, outputs[0][0], outputs[1][0])
            else:
                kp = decode_simcc(outputs[0][0], outputs[1][0], self.split)
        kp[:, :2] = kp[:, :2] @ inverse[:, :2].T + inverse[:, 2]
        return kp

    def _input(self, rgb: np.ndarray, matrix: np.ndarray) -> np.ndarray:
        """The network input ``(1, 3, H, W) float32``: ``rgb`` warped by ``matrix``."""
        import cv2

        crop = cv2.warpAffine(np.asarray(rgb), matrix, (self.input_hw[1], self.input_hw[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        return np.ascontiguousarray(crop.transpose(2, 0, 1)[None], dtype=np.float32)

    def _heatmap_pass(self, rgb: np.ndarray, matrix: np.ndarray) -> np.ndarray:
        """The heatmap probabilities ``(24, h, w)`` of ``rgb`` warped by ``matrix`` (``roi_affine``),
        flip-averaged with ``flip_test``."""
        x = self._input(rgb, matrix)
        (logits,) = self.session.run(None, {self.input_name: x})
        prob = self._heatmap_probabilities(logits[0])
        if self.flip_test:
            (flipped,) = self.session.run(None, {self.input_name: np.ascontiguousarray(x[..., ::-1])})
            # cell j of the mirror is cell w-1-j here (the input width is a multiple of the stride)
            prob = 0.5 * (prob + self._heatmap_probabilities(flipped[0][FLIP_INDEX][..., ::-1]))
        return prob

    @staticmethod
    def _heatmap_probabilities(logits: np.ndarray) -> np.ndarray:
        k, h, w = logits.shape
        return _softmax(np.asarray(logits, np.float64).reshape(k, -1)).reshape(k, h, w)

    def _flip_averaged(self, x: np.ndarray, logits_x: np.ndarray, logits_y: np.ndarray) -> np.ndarray:
        """Decode the mean of the probabilities of the crop and of its mirror image (flipped
        back: left/right names swapped, x bins reversed; bin b of the mirror is 2W-2-b here,
        with split 2, so the reversed vector moves by one bin)."""
        fx, fy = self.session.run(None, {self.input_name: np.ascontiguousarray(x[..., ::-1])})
        fx, fy = fx[0][FLIP_INDEX], fy[0][FLIP_INDEX]
        shift = int(round(self.split)) - 1  # u -> W-1-u is bin b -> W*split - split - b
        reversed_x = fx[:, ::-1]
        fx = np.concatenate([reversed_x[:, shift:], np.repeat(reversed_x[:, -1:], shift, axis=1)], axis=1)
        px = 0.5 * (_softmax(np.asarray(logits_x, np.float64)) + _softmax(np.asarray(fx, np.float64)))
        py = 0.5 * (_softmax(np.asarray(logits_y, np.float64)) + _softmax(np.asarray(fy, np.float64)))
        bx, mx = _refine(px)
        by, my = _refine(py)
        return np.stack([bx / self.split, by / self.split, np.sqrt(mx * my)], axis=1)

    def _check(self, rgb: np.ndarray) -> np.ndarray:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an RGB image (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        return rgb

    def find_person(self, rgb: np.ndarray, scales: tuple[float, ...] | None = None,
                    near: tuple[float, float, float, float] | None = None, min_score: float = 0.4,
                    fills: float | None = None, views: tuple[tuple[float, float], ...] = ((1.0, 0.0),)
                    ) -> np.ndarray:
        """Search the whole image: a pass over it (letterboxed) and over the windows of
        ``search_windows`` at ``scales`` (default ``search_scales``), keep the most confident,
        then twice a pass on the box of the last keypoints; the most confident of these
        (``person_score``) is the answer. With ``near`` (a box ``x0, y0, x1, y1``: where the
        person was last seen), the windows' finds scoring ``min_score`` or more and within
        ``NEAR_REACH`` of its heights compete on their distance to it instead, so that a tracker
        that lost its person picks it up again rather than the most confident other person in
        the frame; with no such find nearby (the person left the frame), the most confident
        find anywhere is the answer, as without ``near``. With ``fills``, a find whose
        keypoint box spans at least that fraction of the image's width or height is the
        answer as it is: it was seen at about the scale the network was trained at, and the
        passes on its box only re-frame it (see ``PHOTO_FILLS``). ``views``: the answer's region is
        passed on again with these test-time views (``infer``)."""
        h, w = rgb.shape[:2]
        candidates = search_windows(h, w, self.aspect, self.search_scales if scales is None else scales)
        finds = [self.infer(rgb, c, s) for c, s in candidates]
        best = max(range(len(finds)), key=lambda n: person_score(finds[n]))
        nearby = False
        if near is not None:
            reach = NEAR_REACH * (near[3] - near[1])
            boxes = [box_from_keypoints(kp) if person_score(kp) >= min_score else None for kp in finds]
            distances = [(box_distance(box, near), n) for n, box in enumerate(boxes) if box is not None]
            confident = [(d, n) for d, n in distances if d <= reach]
            if confident:
                best, nearby = min(confident)[1], True
        tried = [(finds[best], candidates[best])]
        box = box_from_keypoints(tried[0][0])
        if fills is None or box is None or max((box[2] - box[0]) / w, (box[3] - box[1]) / h) < fills:
            for _ in range(2):
                box = box_from_keypoints(tried[-1][0])
                if box is None:
                    break
                region = roi_from_box(box, self.aspect, 1.25)
                tried.append((self.infer(rgb, *region), region))
        # else: the find fills the image; it was seen at about the scale the network was trained at
        if nearby and person_score(tried[-1][0]) >= min_score:
            answer = tried[-1]  # the refined find near the person, not a more confident one elsewhere
        else:
            answer = max(tried, key=lambda t: person_score(t[0]))
        return answer[0] if tuple(views) == ((1.0, 0.0),) else self.infer(rgb, *answer[1], views=views)

    def detect(self, rgb: np.ndarray, roi: tuple[float, float, float, float] | None = None) -> np.ndarray:
        """Keypoints ``(24, 3)`` of the one person in ``rgb`` (see the class docstring)."""
        rgb = self._check(rgb)
        if roi is None:
            return self.find_person(rgb, fills=PHOTO_FILLS, views=PHOTO_VIEWS)
        return self.infer(rgb, *roi_from_box(roi, self.aspect, 1.25))

    def track(self, rgb: np.ndarray) -> np.ndarray:
        """``detect`` for the next frame of a video: the region comes from the last frame."""
        if self._tracker is None:
            self._tracker = PersonTracker(self)
        return self._tracker.update(rgb)

    def follow(self, box: tuple[float, float, float, float] | None) -> None:
        """Start ``track`` afresh on the person inside ``box`` (``x0, y0, x1, y1`` pixels of the
        next frame; None: the most confident person the whole-frame search finds)."""
        self._tracker = PersonTracker(self, box=box)


class PersonTracker:
    """Single-person tracking as BlazePose does: the region of interest of each frame is the
    box of the previous frame's keypoints; when the person score (``person_score``) falls
    under ``keep_score`` the person is searched again in the whole frame (``find_person``),
    and a find there must score ``min_score`` to count (hysteresis: a person being tracked
    through a hard pose is not searched for on every frame; on the real video 15 whole-frame
    searches instead of 34, on the val renders no change).
    ``update(rgb) -> (24, 3)``; ``redetections`` counts the whole-frame searches. While
    nobody is found, only every ``full_search_every``-th frame searches at all the detector's
    ``search_scales`` (the others at the frame's height only), so that an empty scene does
    not slow a live capture down to a few frames per second.

    ``box`` (``x0, y0, x1, y1``, pixels of the first frame) says which person to follow in a
    frame with several. Once the person has been seen, a whole-frame search prefers the
    confident find nearest to where they were last seen (``find_person(near=...)``) over the
    most confident one, so the tracker does not jump to another person when it loses its own
    for a few frames."""

    def __init__(self, detector: KeypointDetector, min_score: float = 0.4, full_search_every: int = 3,
                 box: tuple[float, float, float, float] | None = None, keep_score: float = 0.3) -> None:
        self.detector = detector
        self.min_score = float(min_score)
        self.keep_score = min(float(keep_score), self.min_score)
        self.full_search_every = max(1, int(full_search_every))
        self.box: tuple[float, float, float, float] | None = None if box is None else check_box(box)
        self.last_seen = self.box  # where the person was last found: kept across losses
        self.redetections = 0
        self._lost = 0  # frames since the person was last found

    def reset(self) -> None:
        self.box = self.last_seen = None
        self._lost = 0

    def update(self, rgb: np.ndarray) -> np.ndarray:
        rgb = self.detector._check(rgb)
        kp, needed = None, self.keep_score  # a tracked person needs keep_score, a find min_score
        if self.box is not None:
            kp = self.detector.detect(rgb, self.box)
        if kp is None or person_score(kp) < self.keep_score:
            self.redetections += 1
            full = self._lost % self.full_search_every == 0
            found = self.detector.find_person(rgb, None if full else (1.0,), near=self.last_seen,
                                              min_score=self.min_score)
            if kp is None or person_score(found) > person_score(kp):
                kp, needed = found, self.min_score
        self.box = box_from_keypoints(kp) if person_score(kp) >= needed else None
        if self.box is not None:
            self.last_seen = self.box
        self._lost = 0 if self.box is not None else self._lost + 1
        return kp


def check_box(box) -> tuple[float, float, float, float]:
    """``box`` as ``(x0, y0, x1, y1)`` floats; ``ValueError`` unless x0 < x1 and y0 < y1."""
    try:
        x0, y0, x1, y1 = (float(v) for v in box)
    except (TypeError, ValueError):
        raise ValueError(f"a person box is x0,y0,x1,y1 (pixels), got {box!r}") from None
    if not (np.isfinite([x0, y0, x1, y1]).all() and x0 < x1 and y0 < y1):
        raise ValueError(f"a person box needs x0 < x1 and y0 < y1, got {box!r}")
    return x0, y0, x1, y1


def box_distance(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """The distance between the centres of boxes ``a`` and ``b`` (pixels)."""
    return float(np.hypot((a[0] + a[2] - b[0] - b[2]) / 2, (a[1] + a[3] - b[1] - b[3]) / 2))


def detect_video(source, detector: KeypointDetector | None = None,
                 person: tuple[float, float, float, float] | None = None) -> Iterator[tuple[object, np.ndarray]]:
    """``(frame, keypoints (24, 3))`` for each frame of ``source`` (a ``FrameSource`` or
    anything ``open_source`` opens), tracked with a ``PersonTracker`` (from the ``person``
    box of the first frame, if given)."""
    from videomocap.sources import FrameSource, open_source

    detector = detector or KeypointDetector()
    tracker = PersonTracker(detector, box=person)
    own = not isinstance(source, FrameSource)
    src = open_source(source) if own else source
    try:
        for frame in src:
            if frame.color is None:
                from videomocap.errors import SourceError

                raise SourceError(f"{src.name}: frame {frame.index} has no colour image (a depth source?)")
            yield frame, tracker.update(frame.color)
    finally:
        if own:
            src.close()


IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


def image_files(folder: str | Path) -> list[Path]:
    """The image files of ``folder``, sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def draw_keypoints(rgb: np.ndarray, keypoints: np.ndarray, min_confidence: float = 0.2) -> np.ndarray:
    """A copy of ``rgb`` with the skeleton of ``keypoints (24, 3)`` drawn (left blue, right red)."""
    import cv2

    out = np.ascontiguousarray(rgb).copy()
    thick = max(1, int(round(max(out.shape[:2]) / 320)))
    for a, b in LIMB_PAIRS:
        if keypoints[a, 2] >= min_confidence and keypoints[b, 2] >= min_confidence:
            name = KEYPOINT_NAMES[a] + KEYPOINT_NAMES[b]
            colour = (40, 90, 255) if "left" in name else (255, 60, 40) if "right" in name else (60, 220, 60)
            cv2.line(out, tuple(int(v) for v in keypoints[a, :2]), tuple(int(v) for v in keypoints[b, :2]), colour,
                     thick, cv2.LINE_AA)
    for x, y, c in keypoints:
        if c >= min_confidence:
            cv2.circle(out, (int(x), int(y)), thick + 1, (255, 255, 255), -1, cv2.LINE_AA)
    return out


def write_keypoints_json(path: str | Path, frames: Iterable[dict]) -> Path:
    """Write KP.json atomically: ``{"joint_names": [...], "frames": [{"index", "image",
    "keypoints": [[x, y, c], ...]}]}``; ``frames`` yields those frame dicts."""
    import os
    import tempfile

    path = Path(path)
    document = {"joint_names": list(KEYPOINT_NAMES), "frames": list(frames)}
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(document, handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _frame_record(index: int, image: str | None, keypoints: np.ndarray) -> dict:
    return {"index": int(index), "image": image,
            "keypoints": [[round(float(x), 2), round(float(y), 2), round(float(c), 4)] for x, y, c in keypoints]}


def run_detect(input_path: str | Path, output: str | Path, overlay: str | Path | None = None,
               model_path: str | Path | None = None, threads: int = 2,
               person: tuple[float, float, float, float] | None = None) -> dict:
    """``videomocap detect``: keypoints of ``input_path`` (a folder of images, one person each,
    or anything ``open_source`` reads: tracked, from the ``person`` box of the first frame if
    given) written to ``output`` (KP.json), and with ``overlay`` an H.264 mp4 of the skeletons
    drawn on the frames (streamed, not held in memory). Returns ``{"frames": n, "seconds": s,
    "fps": n / s}``."""
    import time

    detector = KeypointDetector(model_path, threads=threads)
    records: list[dict] = []
    start = time.perf_counter()
    path = Path(input_path)
    folder_images = image_files(path) if path.is_dir() else []
    if folder_images and person is not None:
        raise ValueError(f"{path}: a person box picks the person to follow in a video, not in a folder of photos")
    if folder_images:  # photos, one person each: searched one by one, no tracking
        size = _largest(folder_images)
        drawn = _detect_folder(detector, folder_images, records, bool(overlay))
        _consume(drawn, overlay, size, 30.0)
    else:
        from videomocap.sources import open_source

        with open_source(input_path) as source:
            drawn = (draw_keypoints(frame.color, kp) if overlay else None
                     for frame, kp in _recorded(detect_video(source, detector, person), records))
            _consume(drawn, overlay, (source.width, source.height), source.fps or 30.0)
    seconds = time.perf_counter() - start
    write_keypoints_json(output, records)
    return {"frames": len(records), "seconds": seconds, "fps": len(records) / max(seconds, 1e-9)}


def _recorded(pairs, records: list[dict]):
    for frame, kp in pairs:
        records.append(_frame_record(frame.index, None, kp))
        yield frame, kp


def _read_rgb(file: Path) -> np.ndarray:
    import cv2

    bgr = cv2.imread(str(file), cv2.IMREAD_COLOR)
    if bgr is None:
        from videomocap.errors import FormatError

        raise FormatError(file, None, "cannot decode image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _largest(files: list[Path]) -> tuple[int, int]:
    import cv2

    w = h = 0
    for f in files:
        im = cv2.imread(str(f), cv2.IMREAD_REDUCED_COLOR_8)
        if im is not None:  # reduced decode: the size to within 8 px, cheap
            w, h = max(w, im.shape[1] * 8), max(h, im.shape[0] * 8)
    return w, h


def _detect_folder(detector: KeypointDetector, files: list[Path], records: list[dict], draw: bool):
    for i, file in enumerate(files):
        rgb = _read_rgb(file)
        kp = detector.detect(rgb)
        records.append(_frame_record(i, file.name, kp))
        yield draw_keypoints(rgb, kp) if draw else None


def _consume(images, overlay: str | Path | None, size: tuple[int, int], fps: float) -> None:
    """Run the detection generator ``images``; with ``overlay``, encode what it yields."""
    if not overlay:
        for _ in images:
            pass
        return
    import os

    import cv2

    from videomocap.render import write_mp4

    w, h = size
    w, h = w + w % 2, h + h % 2  # yuv420p wants even sizes

    def fitted():
        for im in images:
            if im.shape[:2] != (h, w):  # photos of other sizes: scaled into the frame, padded
                scale = min(w / im.shape[1], h / im.shape[0])
                im = cv2.resize(im, (max(1, int(im.shape[1] * scale)), max(1, int(im.shape[0] * scale))))
                canvas = np.zeros((h, w, 3), np.uint8)
                canvas[: im.shape[0], : im.shape[1]] = im
                im = canvas
            yield im

    path = Path(overlay)
    tmp = path.with_name(f".{path.stem}.tmp.mp4")
    try:
        write_mp4(tmp, fitted(), (w, h), fps)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
