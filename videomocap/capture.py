"""The capture pipeline: source -> 2D keypoints -> skeleton fit -> prior -> ASF/AMC (+ JSON, overlay).

``capture(spec, "out.amc")`` runs the whole job for a colour input (video file, image sequence,
webcam; ``spec=None`` is the default webcam) and returns a ``CaptureSummary``; depth inputs
(``.oni``, ``openni2:``, depth image sequences) go to ``capture_depth.capture_depth``.

* offline (default): every frame's keypoints first, then ``fitting.monocular.fit_clip`` (bone
  lengths from the clip, floor and contacts, the prior's whole-clip smoothing), then the files;
* live (``live=True``): frame by frame, causal: the template skeleton at ``height_m``, the
  fitter tracking from the last frame with the causal lifting network's landmarks
  (``models/lifter_live.onnx``, when shipped), the prior's ``OnlineDenoiser`` (fixed lag of
  ``LIVE_LAG`` frames); the AMC is streamed (``acclaim.AmcWriter``), so Ctrl-C keeps it.

Keypoints come from ``videomocap.detection`` (the keypoint model) or, with ``keypoints_in``,
from a file: the keypoints JSON that ``--keypoints`` writes, or a ``videomocap synth``
``annotations.json``. Outputs: the AMC and its ASF in CMU units and conventions; ``joints``
(``viewer.joints_json``: per frame, metres, camera frame, keyed by ASF bone name = the bone's
end point, plus ``root``); ``keypoints`` JSON; ``overlay`` (H.264 mp4 of the input with the
keypoints and the reprojected skeleton). Ctrl-C keeps what was read (offline) or fitted (live).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from videomocap.ahead import run_ahead
from videomocap.atomic import atomic_path, write_text_atomic
from videomocap.body import KEYPOINT_NAMES
from videomocap.errors import FormatError, SourceError

DEFAULT_FOV_DEG = 60.0  # a typical webcam's horizontal field of view
LIVE_LAG = 4  # frames the live denoiser holds back (133 ms at 30 fps)
# live capture reads, detects and lifts up to this many frames ahead of the fit, in a worker
# thread (ahead.run_ahead): on two cores a frame costs the longer stage, not both
LIVE_AHEAD = 2
# and the keypoint model there runs on one thread: the fit has the other core (on the 640x480
# sample, 29-34 fps against 24-27 with two threads fighting the fit for it)
LIVE_DETECTOR_THREADS = 1
LIVE_FLOOR_FRAMES = 30  # fitted frames before the live floor (and the AMC's level) is fixed
DEFAULT_WEBCAM = "v4l2:0"


@dataclass
class CaptureSummary:
    """What a capture did: frame counts, wall time, output paths."""

    frames: int = 0
    fitted: int = 0
    failures: int = 0
    reinitialised: int = 0
    seconds: float = 0.0
    loop_seconds: float = 0.0  # live: from the first frame on (start-up excluded)
    loop_cpu_seconds: float = 0.0  # live: the process's CPU time over the same span (all threads)
    # live: each frame's wall time from its read (the pipeline's, after the source's queue) to its fit
    frame_seconds: list[float] = field(default_factory=list)
    interrupted: bool = False
    live: bool = False
    dropped: int = 0  # live: frames a camera's reader thread discarded because the capture was behind
    outputs: dict[str, str] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        how = " (stopped by Ctrl-C)" if self.interrupted else ""
        behind = f", {self.dropped} camera frames dropped (the capture fell behind)" if self.dropped else ""
        return (f"{self.frames} frames in {self.seconds:.1f} s ({self.fps:.1f} fps), {self.fitted} fitted, "
                f"{self.failures} failures, {self.reinitialised} re-initialisations{behind}{how}")


def is_depth_input(spec) -> bool:
    """``.oni`` files, ``openni2:`` devices and depth image sequences go to the depth pipeline
    (a ``FrameSource`` the caller opened goes to the colour one)."""
    from videomocap.sources import FrameSource

    if spec is None or isinstance(spec, FrameSource):
        return False
    text = os.fspath(spec) if not isinstance(spec, int) else str(spec)
    if text.startswith("openni2:") or text.lower().endswith(".oni"):
        return True
    path = Path(text)
    if path.is_dir() or "%" in path.name:
        from videomocap.sources.images import is_depth_sequence

        return bool(is_depth_sequence(text))
    return False


# ------------------------------------------------------------------------------------- keypoints


def read_keypoints(path: str | Path) -> dict[int, np.ndarray]:
    """Frame index -> keypoints ``(24, 3)`` (``KEYPOINT_NAMES`` order; x, y pixels, confidence)
    from a keypoints JSON (``write_keypoints``) or a ``videomocap synth`` ``annotations.json``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        if isinstance(error, FileNotFoundError):
            raise
        raise FormatError(path, getattr(error, "lineno", None), f"not a keypoints JSON file: {error}") from None
    if not isinstance(data, dict) or not ("joint_names" in data or "keypoint_names" in data):
        raise FormatError(path, None, 'expected an object with "joint_names" and "frames" (or COCO "annotations")')
    names = list(data.get("joint_names", data.get("keypoint_names")))
    order = [names.index(n) if n in names else -1 for n in KEYPOINT_NAMES]
    out: dict[int, np.ndarray] = {}

    def reorder(values) -> np.ndarray:
        array = np.asarray(values, dtype=np.float64).reshape(len(names), 3)
        result = np.zeros((len(KEYPOINT_NAMES), 3))
        for k, i in enumerate(order):
            if i >= 0:
                result[k] = array[i]
        return result

    try:
        if "frames" in data:
            for frame in data["frames"]:
                out[int(frame["index"])] = reorder(frame["keypoints"])
        else:  # COCO (videomocap synth): visibility 2 seen, 1 occluded, 0 unlabelled; frames in
            # image order (the n-th colour image is frame n of rgb.mp4 and of the rgb/ folder)
            colour = [im for im in data["images"] if im.get("modality", "rgb") == "rgb"]
            frame_of = {im["id"]: n for n, im in enumerate(colour)}
            for annotation in data["annotations"]:
                if annotation["image_id"] not in frame_of:
                    continue
                values = reorder(annotation["keypoints"])
                values[:, 2] = np.select([values[:, 2] >= 2, values[:, 2] >= 1], [1.0, 0.5], 0.0)
                out[frame_of[annotation["image_id"]]] = values
    except (KeyError, TypeError, ValueError) as error:
        raise FormatError(path, None, f"bad keypoints entry: {error}") from None
    return out


def write_keypoints(path: str | Path, indices, timestamps, keypoints: np.ndarray, fps: float,
                    size: tuple[int, int]) -> None:
    """Write keypoints ``(T, 24, 3)`` as JSON, atomically, in the layout ``videomocap detect``
    writes (``{"joint_names", "frames": [{"index", "image", "keypoints"}]}``) plus each frame's
    ``timestamp`` and the clip's ``fps``, ``width``, ``height``."""
    frames = [{"index": int(i), "image": None, "timestamp": round(float(t), 6),
               "keypoints": [[round(float(x), 2), round(float(y), 2), round(float(c), 4)] for x, y, c in kp]}
              for i, t, kp in zip(indices, timestamps, keypoints, strict=True)]
    _write_json(path, {"joint_names": list(KEYPOINT_NAMES), "fps": float(fps), "width": int(size[0]),
                       "height": int(size[1]), "frames": frames})


def _write_json(path: str | Path, value: object) -> None:
    write_text_atomic(path, json.dumps(value, separators=(",", ":")))


def make_detector(person: tuple[float, float, float, float] | None = None, threads: int = 2):
    """The keypoint model (``videomocap.detection``): a callable RGB image -> ``(24, 3)``,
    tracking from frame to frame (the person inside the ``person`` box of the first frame, if
    given); ``threads``: ONNX Runtime's intra-op threads."""
    try:
        from videomocap import detection
    except ImportError:
        raise SourceError("no keypoint model: videomocap.detection is not available; give keypoints with "
                          "--keypoints-in FILE") from None
    try:
        model = detection.KeypointDetector(threads=threads)
    except (OSError, ValueError) as error:
        raise SourceError(f"the keypoint model cannot be loaded ({error}); give keypoints with --keypoints-in FILE"
                          ) from None
    if person is not None:
        model.follow(person)
    for name in ("track", "detect", "__call__"):
        if hasattr(model, name):
            method = getattr(model, name)
            return lambda image: _as_keypoints(method(image))
    raise SourceError("videomocap.detection.KeypointDetector has no detect method")


def _as_keypoints(result) -> np.ndarray:
    array = getattr(result, "keypoints", result)
    array = np.asarray(array, dtype=np.float64)
    if array.ndim == 3:
        array = array[0] if len(array) else np.zeros((len(KEYPOINT_NAMES), 3))
    return array.reshape(len(KEYPOINT_NAMES), 3)


# ------------------------------------------------------------------------------------- intrinsics


def resolve_intrinsics(size: tuple[int, int], *, intrinsics: str | Path | None = None, fov_deg: float | None = None,
                       source_intrinsics=None) -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` pixels for images of ``size`` ``(W, H)``: from an intrinsics JSON
    (scaled when its size differs), else the source's own, else a ``fov_deg`` guess (default
    ``DEFAULT_FOV_DEG``)."""
    from videomocap.sources import CameraIntrinsics

    width, height = size
    if intrinsics is not None:
        try:
            cam = CameraIntrinsics.from_json(intrinsics)
        except (KeyError, TypeError, ValueError) as error:
            if isinstance(error, FormatError):
                raise
            raise FormatError(intrinsics, None, f"not an intrinsics JSON ({error})") from None
        sx, sy = width / cam.width, height / cam.height
        return cam.fx * sx, cam.fy * sy, (cam.cx + 0.5) * sx - 0.5, (cam.cy + 0.5) * sy - 0.5
    if source_intrinsics is not None and fov_deg is None:
        cam = source_intrinsics
        return cam.fx, cam.fy, cam.cx, cam.cy
    fov = DEFAULT_FOV_DEG if fov_deg is None else float(fov_deg)
    if not 1.0 < fov < 179.0:
        raise ValueError(f"field of view must be between 1 and 179 degrees, got {fov}")
    fx = (width / 2.0) / math.tan(math.radians(fov) / 2.0)
    return fx, fx, (width - 1) / 2.0, (height - 1) / 2.0


# ------------------------------------------------------------------------------------- drawing


def draw_overlay(image: np.ndarray, keypoints: np.ndarray | None, joints_camera: np.ndarray | None,
                 parents: np.ndarray, intrinsics: tuple[float, float, float, float],
                 names: tuple[str, ...] = ()) -> np.ndarray:
    """The frame with the skeleton reprojected (bones; left blue, right red, centre white) and
    the keypoints (yellow dots, size by confidence). ``joints_camera`` ``(J, 3)`` metres."""
    import cv2

    out = np.ascontiguousarray(image).copy()
    fx, fy, cx, cy = intrinsics
    if joints_camera is not None and np.all(np.isfinite(joints_camera)):
        z = np.maximum(joints_camera[:, 2], 1e-3)
        uv = np.stack([fx * joints_camera[:, 0] / z + cx, fy * joints_camera[:, 1] / z + cy], axis=1)
        for j, parent in enumerate(parents):
            if parent < 0:
                continue
            name = names[j] if names else ""
            colour = (80, 140, 255) if name.startswith("l") and name != "lowerback" and name != "lowerneck" \
                else (255, 80, 80) if name.startswith("r") and name != "root" else (240, 240, 240)
            a, b = uv[parent], uv[j]
            if np.all(np.abs(np.r_[a, b]) < 1e5):
                cv2.line(out, (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))), colour, 2,
                         cv2.LINE_AA)
    if keypoints is not None:
        for x, y, c in keypoints:
            if c > 0.2 and abs(x) < 1e5 and abs(y) < 1e5:
                cv2.circle(out, (int(round(x)), int(round(y))), 2 + int(2 * c), (255, 230, 0), -1, cv2.LINE_AA)
    return out


# ------------------------------------------------------------------------------------- the pipeline


def _open(spec, source_options):
    from videomocap.sources import FrameSource, open_source

    if isinstance(spec, FrameSource):  # opened by the caller (e.g. a paced LiveSource); closed here
        return spec
    if spec is None:
        try:
            return open_source(DEFAULT_WEBCAM, **source_options)
        except SourceError as error:
            raise SourceError(f"no webcam found ({error}); give a video file, an image folder or a device") from None
    return open_source(spec, **source_options)


def capture(spec, output_amc: str | Path, *, asf: str | Path | None = None, joints: str | Path | None = None,
            keypoints: str | Path | None = None, overlay: str | Path | None = None, use_prior: bool = True,
            live: bool = False, height_m: float = 1.70, fov_deg: float | None = None,
            intrinsics: str | Path | None = None, keypoints_in: str | Path | None = None, detector=None,
            max_frames: int | None = None, progress: bool = True, depth_model: bool = True,
            person: tuple[float, float, float, float] | None = None, lift: bool = True,
            **source_options) -> CaptureSummary:
    """Capture ``spec`` into ``output_amc`` (ASF at ``asf`` or beside it); see the module docstring.

    ``lift``: colour inputs add the lifting network's 3D landmarks to the fit
    (``fitting.lifting``): offline ``models/lifter.onnx``, live the causal
    ``models/lifter_live.onnx``, each when it is shipped.
    ``depth_model``: depth inputs use the learned depth joint detector when it is shipped
    (False: the surface fit alone). ``person``: a box ``(x0, y0, x1, y1)`` in the first frame
    around the person to capture (colour inputs; default: the most confident person). Raises
    ``SourceError`` for a missing source / webcam / keypoint model, ``FormatError`` for bad
    intrinsics or keypoint files, ``ValueError`` for bad numbers.
    """
    if is_depth_input(spec):
        from videomocap.capture_depth import capture_depth

        if person is not None:
            raise ValueError("person: a box picks whom the colour keypoint model follows; depth inputs have none")

        return capture_depth(spec, output_amc, asf=asf, joints=joints, overlay=overlay, use_prior=use_prior,
                             live=live, progress=progress, max_frames=max_frames, depth_model=depth_model,
                             **source_options)
    if not 0.5 < height_m < 2.6:
        raise ValueError(f"--height-m must be between 0.5 and 2.6, got {height_m}")
    if person is not None:
        from videomocap.detection import check_box

        person = check_box(person)
    output_amc = Path(output_amc)
    asf_path = Path(asf) if asf else output_amc.with_suffix(".asf")
    for path in (output_amc, asf_path, joints, keypoints, overlay):
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
    given = read_keypoints(keypoints_in) if keypoints_in else None
    run = _capture_live if live else _capture_offline
    from videomocap.fitting.monocular import one_blas_thread

    with one_blas_thread():  # the fitter's tiny matrices: BLAS threads only spin
        return run(spec, output_amc, asf_path, joints=joints, keypoints_out=keypoints, overlay=overlay,
                   use_prior=use_prior, height_m=height_m, fov_deg=fov_deg, intrinsics=intrinsics, given=given,
                   detector=detector, max_frames=max_frames, progress=progress, source_options=source_options,
                   person=person, lift=lift)


def _bar(total, progress: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", disable=not progress, leave=False, file=sys.stderr)


def _keypoints_of(frame, given, detector) -> np.ndarray:
    if given is not None:
        return given.get(frame.index, np.zeros((len(KEYPOINT_NAMES), 3)))
    if frame.color is None:
        raise SourceError(f"frame {frame.index} has no colour image")
    return detector(frame.color)


def _capture_offline(spec, output_amc: Path, asf_path: Path, *, joints, keypoints_out, overlay, use_prior, height_m,
                     fov_deg, intrinsics, given, detector, max_frames, progress, source_options,
                     person=None, lift: bool = True) -> CaptureSummary:
    from videomocap.fitting.monocular import fit_clip
    from videomocap.skeleton import Motion, save_amc, save_asf

    summary = CaptureSummary()
    start = time.perf_counter()
    indices, stamps, points = [], [], []
    with _open(spec, source_options) as source:
        if given is None and detector is None:  # after the source: "no webcam" comes first
            detector = make_detector(person)
        size = source.size if source.width else None
        fps = float(source.fps or 30.0)
        source_intrinsics = source.intrinsics
        bar = _bar(source.frame_count if max_frames is None else max_frames, progress, "keypoints")
        try:
            for frame in source:
                if max_frames is not None and len(indices) >= max_frames:
                    break
                size = size or frame.size
                indices.append(frame.index)
                stamps.append(frame.timestamp)
                points.append(_keypoints_of(frame, given, detector))
                bar.update(1)
        except KeyboardInterrupt:
            summary.interrupted = True
        finally:
            bar.close()
    if not points:
        raise SourceError(f"{spec}: no frames")
    kp = np.asarray(points)
    cam = resolve_intrinsics(size, intrinsics=intrinsics, fov_deg=fov_deg, source_intrinsics=source_intrinsics)
    bar = _bar(2 * len(kp), progress, "fit")  # the fit, then the refinement with the feet anchored
    try:
        fit = fit_clip(kp, cam, fps, height_m=height_m, use_prior=use_prior, progress=bar.update, lift=lift)
    finally:
        bar.close()
    motion = Motion(fit.skeleton, fit.dofs, fps)
    save_asf(asf_path, fit.skeleton)
    save_amc(output_amc, motion)
    summary.outputs.update(amc=str(output_amc), asf=str(asf_path))
    positions = fit.camera_positions()
    if joints is not None:
        _write_joints(joints, fit.skeleton, positions, fit.fitted | use_prior, indices, stamps, fps)
        summary.outputs["joints"] = str(joints)
    if keypoints_out is not None:
        write_keypoints(keypoints_out, indices, stamps, kp, fps, size)
        summary.outputs["keypoints"] = str(keypoints_out)
    if overlay is not None:
        _write_overlay_offline(spec, overlay, source_options, indices, kp, positions, fit.skeleton, cam, fps,
                               progress)
        summary.outputs["overlay"] = str(overlay)
    summary.frames = len(kp)
    summary.fitted = int(fit.fitted.sum())
    summary.failures = summary.frames - summary.fitted
    summary.reinitialised = int(fit.reinitialised.sum())
    summary.seconds = time.perf_counter() - start
    return summary


def _write_joints(path, skeleton, positions: np.ndarray, keep: np.ndarray, indices, stamps, fps: float) -> None:
    from videomocap.viewer.joints_json import JointsTrack, write_joints_json

    positions = np.where(np.asarray(keep)[:, None, None], positions, np.nan)
    track = JointsTrack(float(fps), tuple(skeleton.names), np.asarray(indices, dtype=np.int64),
                        np.asarray(stamps, dtype=np.float64), positions, tuple(int(p) for p in skeleton.parents))
    write_joints_json(path, track)


def _write_overlay_offline(spec, path, source_options, indices, kp, positions, skeleton, cam, fps, progress) -> None:
    from videomocap.render import write_mp4

    row = {index: t for t, index in enumerate(indices)}
    with _open(spec, source_options) as source:
        size = source.size

        def images():
            for frame in source:
                t = row.get(frame.index)
                if t is None:
                    if frame.index > indices[-1]:
                        return
                    continue
                yield draw_overlay(frame.color, kp[t], positions[t], skeleton.parents, cam, skeleton.names)

        _encode(path, images(), size, fps, write_mp4)


def _encode(path, images, size, fps, write_mp4) -> None:
    """H.264 through ``render.write_mp4`` into a temporary file, renamed at the end (atomic)."""
    path = Path(path)
    width, height = size
    even = (width - width % 2, height - height % 2)
    with atomic_path(path, suffix=".mp4") as tmp:
        write_mp4(tmp, (image[: even[1], : even[0]] for image in images), even, fps)


def _capture_live(spec, output_amc: Path, asf_path: Path, *, joints, keypoints_out, overlay, use_prior, height_m,
                  fov_deg, intrinsics, given, detector, max_frames, progress, source_options,
                  person=None, lift: bool = True) -> CaptureSummary:
    from videomocap import acclaim
    from videomocap.body import Body
    from videomocap.fitting import bones, contacts
    from videomocap.fitting.monocular import CAMERA_FROM_WORLD, FOOT_POINTS, LIVE_SETTINGS, MonocularFitter, live_lift
    from videomocap.render import write_mp4
    from videomocap.skeleton import Motion, amc_bone_order, forward_kinematics, rate_comment, save_asf

    summary = CaptureSummary(live=True)
    start = time.perf_counter()
    skeleton = bones.template_skeleton(height_m)
    save_asf(asf_path, skeleton)
    prior = None
    if use_prior:
        from videomocap.prior import OnlineDenoiser, load_default

        prior = load_default()
    rows: dict[str, list] = {"index": [], "stamp": [], "kp": [], "camera_dofs": []}
    with _open(spec, source_options) as source:
        if given is None and detector is None:
            detector = make_detector(person, threads=LIVE_DETECTOR_THREADS)
        fps = float(source.fps or 30.0)
        first = None
        frames = iter(source)
        try:
            first = next(frames)
        except StopIteration:
            raise SourceError(f"{spec}: no frames") from None
        size = first.size
        cam = resolve_intrinsics(size, intrinsics=intrinsics, fov_deg=fov_deg, source_intrinsics=source.intrinsics)
        fitter = MonocularFitter(Body.from_skeleton(skeleton), cam, fps, prior.bind(skeleton) if prior else None,
                                 LIVE_SETTINGS)
        denoiser = OnlineDenoiser(skeleton, fps, prior, lag=LIVE_LAG) if prior else None
        lifting = live_lift(fitter, cam) if lift else None  # the causal lifter, when shipped
        writer = acclaim.AmcWriter(output_amc, amc_bone_order(skeleton),
                                   comments=("#!OML:ASF videomocap capture", rate_comment(fps)))
        pending: list[np.ndarray] = []  # clean camera-aligned dofs waiting for the floor
        state = {"floor": None, "written": 0, "last": None}
        feet: list[np.ndarray] = []

        def emit(dofs: np.ndarray | None, final: bool = False) -> None:
            if dofs is not None:
                pending.append(dofs)
            if state["floor"] is None and not final:
                return
            floor = state["floor"] or contacts.estimate_floor(np.asarray(feet).reshape(-1, len(FOOT_POINTS), 3)
                                                               if feet else np.full((1, 4, 3), np.nan))
            if not pending:
                return
            block = np.array(pending, dtype=np.float64)
            # a frame without a pose (before the first fit: the heading search) holds the last
            # pose written, or, before any, the first pose of the block
            finite = np.isfinite(block).all(axis=1)
            last = state["last"] if state["last"] is not None else (block[np.argmax(finite)] if finite.any() else None)
            for t in range(len(block)):
                if finite[t]:
                    last = block[t]
                else:
                    block[t] = last if last is not None else 0.0
            state["last"] = block[-1]
            world, _ = contacts.level_dofs(skeleton, block, floor)
            amc = Motion(skeleton, world, fps).to_amc()
            for t in range(len(block)):
                state["written"] += 1
                writer.write_frame(state["written"], {b: amc.values[b][t] for b in amc.bones})
            rows["camera_dofs"].extend(block)
            pending.clear()

        def detected():
            # the first stage, in a worker thread (ahead.run_ahead): read the frame, find its
            # keypoints and lift them; none of it depends on the fit of the frames before
            reads = 0
            for frame in itertools.chain([first], frames):
                taken = time.perf_counter()
                kp = _keypoints_of(frame, given, detector)
                observed, lifted = lifting.step(kp) if lifting is not None else (kp, None)
                yield frame, taken, kp, observed, lifted
                reads += 1
                if max_frames is not None and reads >= max_frames:
                    return

        def step(frame, taken, kp, observed, lifted):
            result = fitter.fit(observed, lifted=lifted)
            rows["index"].append(frame.index)
            rows["stamp"].append(frame.timestamp)
            rows["kp"].append(kp)
            summary.frames += 1
            summary.fitted += int(result.fitted)
            summary.reinitialised += int(result.reinitialised and result.fitted)
            if result.fitted:
                feet.append((result.landmarks @ CAMERA_FROM_WORLD)[list(FOOT_POINTS)])
                if state["floor"] is None and len(feet) >= LIVE_FLOOR_FRAMES:
                    # the floor levels the AMC; the fitter's causal contact rows stay off (on the
                    # val clips of scripts/bench_capture.py they raised MPJPE: 73.6 -> 77.2 mm)
                    state["floor"] = contacts.estimate_floor(np.asarray(feet))
            dofs = result.dofs if result.fitted else None
            state["started"] = state.get("started", False) or dofs is not None
            if denoiser is not None and state["started"]:  # (it would start from a zero pose)
                emit(denoiser.push(dofs, result.joint_confidence))
            else:
                emit(dofs if dofs is not None else np.full(skeleton.n_dofs, np.nan))
            summary.frame_seconds.append(time.perf_counter() - taken)  # from the frame's read to its fit
            return kp, result

        def images():
            bar = _bar(max_frames or source.frame_count, progress, "capture")
            state["loop_start"] = time.perf_counter()
            state["loop_cpu"] = time.process_time()
            stages = run_ahead(detected(), depth=LIVE_AHEAD)
            try:
                for frame, taken, kp, observed, lifted in stages:
                    kp, result = step(frame, taken, kp, observed, lifted)
                    bar.update(1)
                    if overlay is not None:
                        positions = forward_kinematics(skeleton, result.dofs) @ CAMERA_FROM_WORLD.T
                        yield draw_overlay(frame.color, kp, positions if result.fitted else None, skeleton.parents,
                                           cam, skeleton.names)
            except KeyboardInterrupt:
                summary.interrupted = True
            finally:
                stages.close()  # the worker stops before the source closes
                bar.close()
                summary.dropped = int(getattr(source, "dropped", 0))

        try:
            if overlay is not None:
                _encode(overlay, images(), size, fps, write_mp4)
                summary.outputs["overlay"] = str(overlay)
            else:
                for _ in images():
                    pass
            if denoiser is not None:
                for dofs in denoiser.flush():
                    emit(dofs)
            emit(None, final=True)
            writer.close()
        except BaseException as error:
            if isinstance(error, KeyboardInterrupt):
                summary.interrupted = True
                emit(None, final=True)
                writer.close()
            else:
                writer.abort()
                raise
    summary.loop_seconds = time.perf_counter() - state.get("loop_start", start)
    summary.loop_cpu_seconds = time.process_time() - state.get("loop_cpu", time.process_time())
    summary.outputs.update(amc=str(output_amc), asf=str(asf_path))
    summary.failures = summary.frames - summary.fitted
    n = len(rows["camera_dofs"])
    if joints is not None and n:
        positions = forward_kinematics(skeleton, np.asarray(rows["camera_dofs"])) @ CAMERA_FROM_WORLD.T
        _write_joints(joints, skeleton, positions, np.ones(n, dtype=bool), rows["index"][:n], rows["stamp"][:n], fps)
        summary.outputs["joints"] = str(joints)
    if keypoints_out is not None and rows["kp"]:
        write_keypoints(keypoints_out, rows["index"], rows["stamp"], np.asarray(rows["kp"]), fps, size)
        summary.outputs["keypoints"] = str(keypoints_out)
    summary.seconds = time.perf_counter() - start
    return summary


# ------------------------------------------------------------------------------------- batch hooks


def batch_item(item: dict, options: dict) -> dict:
    """``videomocap batch``'s capture task on one input: ``item`` = ``{"input", "outputs":
    {"amc", "asf", "joints"[, "overlay"]}}`` (absolute paths); ``options`` the CLI's
    (``height_m``, ``fov_deg``, ``intrinsics``, ``no_prior``, ``overlay``, ``fps``)."""
    outputs = item["outputs"]
    for path in outputs.values():
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    kwargs = {k: options[k] for k in ("height_m", "fov_deg", "intrinsics") if options.get(k) is not None}
    summary = capture(item["input"], outputs["amc"], asf=outputs.get("asf"), joints=outputs.get("joints"),
                      overlay=outputs.get("overlay") if options.get("overlay") else None,
                      use_prior=not options.get("no_prior", False), progress=False, **kwargs)
    return {"frames": summary.frames, "outputs": dict(summary.outputs),
            "timings": {"capture_s": summary.seconds}, "fitted": summary.fitted, "failures": summary.failures}


def versions(options: dict) -> dict:
    """What decides a capture's output: the prior's, the keypoint model's and the lifters' files."""
    from videomocap.prior import default_prior_path
    from videomocap.prior.model import sha256

    out = {}
    prior = default_prior_path()
    if not options.get("no_prior") and prior.exists():
        out["prior_sha256"] = sha256(prior)
    models = Path(__file__).resolve().parents[1] / "models"
    for path in sorted(models.glob("keypoint*.onnx")) + sorted(models.glob("lifter*.onnx")):
        out[f"{path.name}_sha256"] = sha256(path)
    return out
