"""2D -> 3D lifting: a temporal network that reads a window of 2D keypoints and predicts the
body's 3D landmarks, a second opinion on depth for the monocular fit.

``Lifter().lift(keypoints, intrinsics)`` with ``keypoints`` ``(T, 24, 3)`` (pixels + confidence,
``KEYPOINT_NAMES`` order) returns ``(T, 24, 3)``: each frame's landmarks in the camera frame
(OpenCV axes, metres), relative to the pelvis landmark, and ``(T,)`` frames it could lift (at
least ``MIN_POINTS`` confident keypoints). Offline: a centred window of the model's receptive
field (its sidecar's ``receptive_field``; ``RECEPTIVE_FIELD`` for a sidecar that does not say)
frames, the clip's ends repeated. Live (``OnlineLifter``): ``models/lifter_live.onnx``, a causal
model (its sidecar's ``future_frames`` 0: the window ends at the frame it lifts), one frame at a
time, in its strided one-window form (``models/lifter_live_window.onnx``: the same weights,
about a tenth of the arithmetic) when that names the model's sha256. The network (``models/lifter.onnx``, trained by
``scripts/train_lifter.py`` on CMU train clips: renders through the keypoint model, and CMU
poses with the detector's errors) is a dilated temporal convolution after VideoPose3D (Pavllo et
al., CVPR 2019), run with onnxruntime.

Input features per frame (``features``): each keypoint in normalised camera coordinates
(``(u - cx) / fx``, ``(v - cy) / fy``), minus the confident keypoints' mean, over their RMS
radius, times its mask; the confidence; the mean itself and the log of the radius. A keypoint
under ``MIN_CONFIDENCE`` is missing (zeros). Left/right mirroring (``mirrored``) is an exact
symmetry of these features and of the output, used for test-time flipping.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from videomocap.body import KEYPOINT_NAMES, MIRROR_INDEX
from videomocap.errors import SourceError

MODEL_PATH = Path(__file__).resolve().parents[2] / "models" / "lifter.onnx"
LIVE_MODEL_PATH = MODEL_PATH.with_name("lifter_live.onnx")
RECEPTIVE_FIELD = 27
MIN_CONFIDENCE = 0.2
MIN_POINTS = 6
N_KEYPOINTS = len(KEYPOINT_NAMES)
N_FEATURES = 3 * N_KEYPOINTS + 3
PELVIS = KEYPOINT_NAMES.index("pelvis")
SWAP = MIRROR_INDEX


def features(keypoints: np.ndarray, intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """``(T, N_FEATURES)`` float32 network inputs and ``(T,)`` frames with enough keypoints."""
    kp = np.nan_to_num(np.asarray(keypoints, dtype=np.float64), nan=0.0)
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    xy = np.stack([(kp[..., 0] - cx) / fx, (kp[..., 1] - cy) / fy], axis=-1)
    mask = kp[..., 2] >= MIN_CONFIDENCE
    count = mask.sum(axis=1)
    ok = count >= MIN_POINTS
    m = mask[..., None].astype(np.float64)
    centre = (xy * m).sum(axis=1) / np.maximum(count, 1)[:, None]
    radius = np.sqrt((((xy - centre[:, None]) ** 2).sum(-1) * mask).sum(1) / np.maximum(count, 1))
    radius = np.maximum(radius, 1e-4)
    local = (xy - centre[:, None]) / radius[:, None, None] * m
    confidence = np.where(mask, kp[..., 2], 0.0)
    out = np.concatenate(
        [local.reshape(len(kp), -1), confidence, centre, np.log(radius)[:, None]], axis=1
    )
    out[~ok] = 0.0
    return out.astype(np.float32), ok


def mirrored(feature_rows: np.ndarray) -> np.ndarray:
    """The features of the left/right mirror image (x -> -x about the principal point, the
    labels exchanged)."""
    f = np.array(feature_rows, copy=True)
    local = f[..., : 2 * N_KEYPOINTS].reshape(*f.shape[:-1], N_KEYPOINTS, 2)[..., SWAP, :]
    local[..., 0] *= -1.0
    f[..., : 2 * N_KEYPOINTS] = local.reshape(*f.shape[:-1], -1)
    f[..., 2 * N_KEYPOINTS : 3 * N_KEYPOINTS] = f[..., 2 * N_KEYPOINTS : 3 * N_KEYPOINTS][..., SWAP]
    f[..., 3 * N_KEYPOINTS] *= -1.0
    return f


def mirrored_output(points: np.ndarray) -> np.ndarray:
    """3D landmarks ``(..., 24, 3)`` of the mirror image (x -> -x, labels exchanged)."""
    out = np.array(points, copy=True)[..., SWAP, :]
    out[..., 0] *= -1.0
    return out


def windows_padded(rows: np.ndarray, receptive_field: int = RECEPTIVE_FIELD, future: int | None = None) -> np.ndarray:
    """``(T, F)`` -> ``(T + receptive_field - 1, F)``: the ends repeated, so that every frame has
    a window of ``future`` frames after it (default: a centred window) and the rest before it."""
    after = receptive_field // 2 if future is None else int(future)
    before = receptive_field - 1 - after
    return np.concatenate([np.repeat(rows[:1], before, 0), rows, np.repeat(rows[-1:], after, 0)], axis=0)


def nearest_true(ok: np.ndarray) -> np.ndarray:
    """``(T,)`` for each frame the index of the nearest frame where ``ok`` holds (the earlier one
    on a tie; itself where it holds). ``ok`` must hold somewhere."""
    good = np.flatnonzero(ok)
    frames = np.arange(len(ok))
    after = good[np.clip(np.searchsorted(good, frames), 0, len(good) - 1)]
    before = good[np.clip(np.searchsorted(good, frames, side="right") - 1, 0, len(good) - 1)]
    return np.where(np.abs(frames - before) <= np.abs(after - frames), before, after)


def _sidecar(path: str | Path) -> tuple[Path, dict]:
    import json

    sidecar = Path(path).with_suffix(".json")
    if not sidecar.exists():
        return sidecar, {}
    try:
        return sidecar, json.loads(sidecar.read_text())
    except json.JSONDecodeError as error:
        raise SourceError(f"{sidecar}: not JSON ({error})") from None


def receptive_field_of(path: str | Path) -> int:
    """The window length of the model at ``path``: its sidecar's ``receptive_field`` (an odd
    number of frames; ``3 ** (blocks + 1)`` for ``train_lifter.py``'s models), or
    ``RECEPTIVE_FIELD`` when there is no sidecar or it does not say."""
    sidecar, document = _sidecar(path)
    value = document.get("receptive_field", RECEPTIVE_FIELD)
    if not isinstance(value, int) or value < 3 or value % 2 == 0:
        raise SourceError(f"{sidecar}: receptive_field must be an odd integer >= 3, got {value!r}")
    return value


def future_frames_of(path: str | Path, receptive_field: int) -> int:
    """How many frames after the one it lifts the model at ``path`` reads: its sidecar's
    ``future_frames`` (0: causal), or half the window (centred) when it does not say."""
    sidecar, document = _sidecar(path)
    value = document.get("future_frames", receptive_field // 2)
    if not isinstance(value, int) or not 0 <= value < receptive_field:
        raise SourceError(f"{sidecar}: future_frames must be an integer in [0, {receptive_field}), got {value!r}")
    return value


def window_model_path(path: str | Path) -> Path:
    """Where the one-window form of the lifter at ``path`` lives: ``<stem>_window.onnx`` beside
    it (``scripts/train_lifter.py --window``)."""
    path = Path(path)
    return path.with_name(f"{path.stem}_window.onnx")


def _session(path: Path, threads: int):
    try:
        import onnxruntime as ort
    except ImportError as error:  # pragma: no cover - a runtime dependency
        raise SourceError("lifting needs onnxruntime (pip install onnxruntime)") from error
    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class Lifter:
    """The shipped lifting network on onnxruntime (one thread by default: the fit runs beside it)."""

    def __init__(self, path: str | Path = MODEL_PATH, threads: int = 1, flip: bool = True):
        path = Path(path)
        if not path.exists():
            raise SourceError(f"{path}: no lifting model (build it with scripts/train_lifter.py)")
        self.path = path
        self.threads = int(threads)
        self.session = _session(path, threads)
        self.input = self.session.get_inputs()[0].name
        self.flip = flip
        self.receptive_field = receptive_field_of(path)
        self.future = future_frames_of(path, self.receptive_field)

    def _run(self, rows: np.ndarray, padded: bool = True) -> np.ndarray:
        """The network on ``rows`` ``(T, F)``: ``(T, 24, 3)`` (``padded``: the clip's ends repeated
        first), or on exactly one window ``(RF, F)`` with ``padded=False``: ``(1, 24, 3)``."""
        x = (windows_padded(rows, self.receptive_field, self.future) if padded else rows).T[None].astype(np.float32)
        y = self.session.run(None, {self.input: x})[0][0]  # (72, T)
        return y.T.reshape(-1, N_KEYPOINTS, 3).astype(np.float64)

    def _predict(self, rows: np.ndarray, padded: bool = True) -> np.ndarray:
        """``_run``, averaged with the mirror image's answer mirrored back when ``flip``."""
        out = self._run(rows, padded)
        if self.flip:
            out = 0.5 * (out + mirrored_output(self._run(mirrored(rows), padded)))
        return out

    def lift(self, keypoints: np.ndarray, intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """``(T, 24, 3)`` pelvis-relative camera-frame landmarks (metres) and ``(T,)`` lifted."""
        rows, ok = features(keypoints, intrinsics)
        if not ok.any():
            return np.full((len(rows), N_KEYPOINTS, 3), np.nan), ok
        rows = rows[nearest_true(ok)]  # frames without enough keypoints: their nearest liftable neighbour's input
        out = self._predict(rows)
        out[~ok] = np.nan
        return out, ok


class OnlineLifter:
    """A causal lifter (``future`` 0, ``models/lifter_live.onnx``) one frame at a time, for live
    capture: ``push(keypoints, intrinsics)`` with one frame's ``(24, 3)`` keypoints returns its
    ``(24, 3)`` pelvis-relative camera-frame landmarks (NaN where it cannot lift the frame). The
    window holds the last ``receptive_field`` frames' features, the first frame repeated before
    it, as ``Lifter.lift`` pads a clip; a frame with too few keypoints enters the window as the
    last liftable one. On a clip whose every frame it can lift it gives what ``Lifter.lift`` gives.

    Each window runs through the model's strided one-window form (``window_model_path``) when its
    sidecar names the model's sha256 (``strided``; the flip test as a batch of two), else through
    the model itself."""

    def __init__(self, lifter: Lifter, strided: bool = True):
        if lifter.future != 0:
            raise SourceError(f"live lifting needs a causal lifter (future_frames 0), not {lifter.future}")
        self.lifter = lifter
        self.window: np.ndarray | None = None  # (RF, F)
        self.strided = _window_session(lifter) if strided else None

    def push(self, keypoints: np.ndarray, intrinsics) -> np.ndarray:
        rows, ok = features(np.asarray(keypoints)[None], intrinsics)
        if self.window is None:
            if not ok[0]:
                return np.full((N_KEYPOINTS, 3), np.nan)
            self.window = np.repeat(rows, self.lifter.receptive_field, axis=0)
        self.window = np.concatenate([self.window[1:], rows if ok[0] else self.window[-1:]], axis=0)
        if not ok[0]:
            return np.full((N_KEYPOINTS, 3), np.nan)
        if self.strided is None:
            return self.lifter._predict(self.window, padded=False)[0]
        x = self.window.T[None] if not self.lifter.flip else np.stack([self.window.T, mirrored(self.window).T])
        y = self.strided.run(None, {"features": np.ascontiguousarray(x, dtype=np.float32)})[0][:, :, 0]
        out = y.reshape(-1, N_KEYPOINTS, 3).astype(np.float64)
        return out[0] if not self.lifter.flip else 0.5 * (out[0] + mirrored_output(out[1]))


def _window_session(lifter: Lifter):
    """An onnxruntime session on ``lifter``'s one-window form, or None when there is none or its
    sidecar does not name ``lifter``'s file (a lifter trained again without ``--window``)."""
    from videomocap.prior.model import sha256

    path = window_model_path(lifter.path)
    if not path.exists():
        return None
    sidecar, document = _sidecar(path)  # no sidecar: {}, which names no model
    if document.get("source_sha256") != sha256(lifter.path):
        return None
    if document.get("receptive_field") != lifter.receptive_field:
        raise SourceError(f"{sidecar}: a {document.get('receptive_field')}-frame window for {lifter.path.name}, "
                          f"whose window is {lifter.receptive_field} frames")
    return _session(path, lifter.threads)


@lru_cache(maxsize=2)
def _loaded(path: str, stamp: int) -> Lifter:
    return Lifter(path)


def shipped(path: Path = MODEL_PATH) -> Lifter:
    """The shipped model (``LIVE_MODEL_PATH`` for the causal one), loaded once per process
    (again if the file changes)."""
    return _loaded(str(path), path.stat().st_mtime_ns)
