"""Depth capture: a depth source (OpenNI2 camera, ``.oni``, depth image sequence) in, ASF/AMC out.

``capture_depth(spec, "take.amc", joints="take.json", overlay="take.mp4")`` runs the Kinect
path of DESIGN.md's flow per frame: ``sources.open_source`` -> ``fitting.segmentation``
(the person's points) -> the depth joint model (``detect_person``: joints, and before a track
starts a check that the region is a person) -> ``fitting.depth.DepthFitter`` (capsule body
on the CMU skeleton, bone lengths from the first seconds) -> the prior (offline: ``prior.denoise``
over the whole track; live: ``prior.OnlineDenoiser`` with a fixed lag, the AMC written as the
frames come once the lengths are calibrated, ``_LiveStream``) -> writers: AMC (streamed, atomic;
Ctrl-C keeps what was fitted), the ASF with the fitted lengths, the joints JSON
(``viewer.joints_json``: metres, camera frame) and an H.264 overlay (depth shaded, the per-frame
fit drawn).

The AMC's world frame is the fitter's: Y up along the floor normal (the camera's -y when no
floor is seen), origin on the floor below the camera.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from videomocap import acclaim
from videomocap.atomic import atomic_path
from videomocap.skeleton import Skeleton, amc_bone_order, forward_kinematics, load_asf, rate_comment, save_asf

TEMPLATE_ASF = Path(__file__).resolve().parent / "data" / "07.asf.gz"
DEPTH_MODEL = Path(__file__).resolve().parents[1] / "models" / "depth_joints.onnx"  # the shipped detector
# a track starts only on a region the depth joint model finds a person in (mean joint confidence,
# shipped model: a box alone 0.085; segmented val people >= 0.25, real UTD-MHAD people >= 0.32;
# 0.08 or 0.15 give the same val and occluded-val results)
MIN_PERSON_CONFIDENCE = 0.15

_LEFT = (70, 160, 255)
_RIGHT = (255, 110, 70)
_CENTRE = (240, 240, 240)


class DepthCaptureSummary(dict):
    """``capture_depth``'s summary: a plain dict (JSON-ready) with ``line()`` for a one-line
    report and ``outputs`` (name -> path of each file written), as ``videomocap capture`` prints."""

    def line(self) -> str:
        how = " (stopped by Ctrl-C)" if self["interrupted"] else ""
        fps = f", {self['fps']:.1f} frames/s" if self["fps"] else ""
        return (
            f"{self['fitted']}/{self['frames']} depth frames fitted{fps}; {self['amc_frames']} AMC frames"
            f"{', prior' if self['prior'] else ''}{', live' if self['live'] else ''}{how}"
        )

    @property
    def outputs(self) -> dict[str, str]:
        return {name: self[name] for name in ("amc", "asf", "joints", "overlay") if self.get(name)}


def amc_values(skeleton: Skeleton, dofs: np.ndarray) -> dict[str, np.ndarray]:
    """One frame's AMC line values in file units (degrees; ASF length units) for ``dofs (D,)``."""
    values = {}
    for name in amc_bone_order(skeleton):
        j = skeleton.index(name)
        channels = skeleton.joint_channels(j)
        scale = np.array([180.0 / np.pi if c[0] == "r" else 1.0 / skeleton.unit_m for c in channels])
        values[name] = dofs[skeleton.dof_slices[j]] * scale
    return values


def camera_joints(skeleton: Skeleton, dofs: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """Joint positions ``(..., J, 3)`` metres in the camera frame (bone end points; root)."""
    world = forward_kinematics(skeleton, dofs)
    return (world - world_from_camera[:, 3]) @ world_from_camera[:, :3]


def draw_overlay(
    depth: np.ndarray,
    mask: np.ndarray | None,
    joints: np.ndarray | None,
    skeleton: Skeleton,
    intrinsics,
    *,
    scale: int = 1,
    label: str = "",
    observed: np.ndarray | None = None,
) -> np.ndarray:
    """An RGB ``(H*scale, W*scale, 3) uint8`` image: ``depth (H, W)`` metres shaded (near bright),
    the person ``mask`` tinted, the skeleton ``joints (J, 3)`` (camera frame) drawn over it, and
    ``observed (K, 3)`` (a joint detector's confident joints, camera frame) as yellow rings."""
    import cv2

    valid = np.isfinite(depth)
    image = np.zeros(depth.shape + (3,), np.uint8)
    if valid.any():
        near, far = np.percentile(depth[valid], [1, 99])
        shade = 1.0 - np.clip((depth - near) / max(far - near, 1e-3), 0, 1)
        grey = np.where(valid, 40 + 170 * shade, 0).astype(np.uint8)
        image[:] = grey[..., None]
    if mask is not None and mask.any():
        image[mask] = (0.6 * image[mask] + np.array([0, 70, 40])).astype(np.uint8)
    if scale != 1:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if joints is not None and np.all(np.isfinite(joints)):
        z = np.maximum(joints[:, 2], 1e-3)
        u = (intrinsics.fx * joints[:, 0] / z + intrinsics.cx + 0.5) * scale - 0.5
        v = (intrinsics.fy * joints[:, 1] / z + intrinsics.cy + 0.5) * scale - 0.5
        for j, parent in enumerate(skeleton.parents):
            if parent < 0:
                continue
            name = skeleton.names[j]
            colour = (
                _LEFT
                if name.startswith("l") and name != "lowerback" and name != "lowerneck"
                else (_RIGHT if name.startswith("r") and name != "root" else _CENTRE)
            )
            a = (int(round(u[parent])), int(round(v[parent])))
            b = (int(round(u[j])), int(round(v[j])))
            cv2.line(image, a, b, colour, max(1, scale), cv2.LINE_AA)
        for j in range(len(u)):
            cv2.circle(image, (int(round(u[j])), int(round(v[j]))), max(1, scale), (255, 255, 255), -1, cv2.LINE_AA)
    if observed is not None and len(observed):
        z = np.maximum(observed[:, 2], 1e-3)
        u = (intrinsics.fx * observed[:, 0] / z + intrinsics.cx + 0.5) * scale - 0.5
        v = (intrinsics.fy * observed[:, 1] / z + intrinsics.cy + 0.5) * scale - 0.5
        for x, y in zip(u, v, strict=True):
            if abs(x) < 1e5 and abs(y) < 1e5:
                cv2.circle(image, (int(round(x)), int(round(y))), 2 * max(1, scale), (255, 230, 0), 1, cv2.LINE_AA)
    if label:
        cv2.putText(
            image,
            label,
            (4, 12 * max(1, scale // 1)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35 * scale,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    return image


def _bound_prior(skeleton: Skeleton):
    from videomocap.prior import default_prior_path, load_default

    if not default_prior_path().exists():
        return None
    return load_default().bind(skeleton)


def capture_depth(
    spec: str | os.PathLike,
    output_amc: str | os.PathLike,
    *,
    asf: str | os.PathLike | None = None,
    joints: str | os.PathLike | None = None,
    overlay: str | os.PathLike | None = None,
    use_prior: bool = True,
    live: bool = False,
    progress: bool = True,
    template: str | os.PathLike | None = None,
    max_frames: int | None = None,
    settings=None,
    depth_model: bool | str | os.PathLike = True,
    joint_detector=None,
    **source_options,
) -> dict:
    """Capture the person in depth source ``spec`` into ``output_amc`` (and its ASF).

    ``asf``: where the ASF goes (default: beside the AMC, same stem); ``joints``: a joints JSON
    (metres, camera frame, one entry per ASF bone end plus ``root``); ``overlay``: an H.264 mp4
    of the fit; ``use_prior``: smooth with the shipped motion prior (offline: whole track;
    ``live``: fixed-lag, causal, and the AMC streams as frames come); ``template``: the ASF
    whose topology and limits are kept (default: the bundled CMU subject 07); ``max_frames``:
    stop after this many frames; ``settings``: ``fitting.depth.DepthFitSettings``;
    ``depth_model``: the learned depth joint detector (``depth_detection.DepthJointDetector``)
    starts and steers the fit: True uses ``models/depth_joints.onnx`` when it exists, a path
    names another model, False fits the surface alone; ``joint_detector``: any object with
    ``joint_names`` and ``detect(depth, mask, intrinsics)`` used instead (a benchmark's oracle);
    ``source_options`` go to ``open_source``. Ctrl-C stops and writes what was fitted.

    Returns a summary dict: frames, fitted, fraction_fitted, seconds, fps, outputs, bone
    lengths, whether the prior ran and whether it was interrupted. Raises ``SourceError`` for
    a source that cannot be opened or is not depth.
    """
    from tqdm import tqdm

    from videomocap.errors import SourceError
    from videomocap.fitting.depth import DepthFitter, fit_plane_ransac
    from videomocap.fitting.segmentation import PersonSegmenter
    from videomocap.sources import open_source

    output_amc = Path(output_amc)
    asf_path = Path(asf) if asf is not None else output_amc.with_name(output_amc.name.split(".amc")[0] + ".asf")
    base = load_asf(template or TEMPLATE_ASF)
    started = time.perf_counter()
    source = open_source(spec, **source_options)
    stream = None
    try:
        if not source.has_depth:
            raise SourceError(f"{source.name}: no depth stream (capture_depth needs a depth source)")
        fps = float(source.fps or 30.0)
        detector = joint_detector if joint_detector is not None else _depth_detector(depth_model)
        names = tuple(detector.joint_names) if detector is not None else None
        fitter = DepthFitter(base, settings=settings, joint_names=names)
        stream = _LiveStream(fitter, output_amc, asf_path, fps, use_prior) if live else None
        on_record = stream.feed if stream is not None else None
        frames = _run(
            source, fitter, PersonSegmenter, fit_plane_ransac, overlay, progress, max_frames, tqdm, detector, on_record
        )
    except BaseException:
        if stream is not None:
            stream.discard()
        raise
    finally:
        source.close()
    records, interrupted, intrinsics = frames["records"], frames["interrupted"], frames["intrinsics"]
    n = len(records)
    fitted = np.array([r["fitted"] for r in records], dtype=bool)
    if stream is not None:
        dofs, prior_used = stream.finish(records)
        skeleton = fitter.skeleton
        first = int(np.argmax(fitted)) if fitted.any() else n
    else:
        # the performer's lengths: frozen at the end of calibration, or now (a clip too short for it)
        fitter.freeze_lengths()
        skeleton = fitter.skeleton
        dofs = np.array([r["dofs"] for r in records]) if n else np.zeros((0, base.n_dofs))
        prior_used = False
        if use_prior and fitted.sum() >= 3:
            bound = _bound_prior(skeleton)
            if bound is not None:
                dofs = _smooth(bound, dofs, fitted, fps)
                prior_used = True
        # the AMC: every frame from the first fitted one; without the prior an unfitted frame holds
        # the last fitted pose
        first = int(np.argmax(fitted)) if fitted.any() else n
        if not prior_used:
            for t in range(first + 1, n):
                if not fitted[t]:
                    dofs[t] = dofs[t - 1]
        with acclaim.AmcWriter(output_amc, amc_bone_order(skeleton), comments=_amc_comments(asf_path, fps)) as writer:
            for t in range(first, n):
                writer.write_frame(t - first + 1, amc_values(skeleton, dofs[t]))
        save_asf(asf_path, skeleton)
    if joints is not None:
        from videomocap.viewer.joints_json import JointsTrack, write_joints_json

        positions = np.full((n, skeleton.n_joints, 3), np.nan)
        # fitted frames, and with the prior the short gaps it bridged (a lost track stays empty)
        shown = fitted | (prior_used & (_gap_lengths(fitted) <= MAX_BRIDGED_GAP) & (np.arange(n) >= first))
        for t, record in enumerate(records):
            if shown[t]:
                positions[t] = camera_joints(skeleton, dofs[t], record["world_from_camera"])
        write_joints_json(
            joints,
            JointsTrack(
                fps,
                skeleton.names,
                np.array([r["index"] for r in records], np.int64),
                np.array([r["timestamp"] for r in records]),
                positions,
                tuple(int(p) for p in skeleton.parents),
            ),
        )
    seconds = time.perf_counter() - started
    lengths = {name: round(float(skeleton.lengths[j]), 4) for j, name in enumerate(skeleton.names) if j}
    return DepthCaptureSummary(
        {
            "source": str(spec),
            "frames": n,
            "fitted": int(fitted.sum()),
            "fraction_fitted": float(fitted.mean()) if n else 0.0,
            "amc_frames": max(0, n - first),
            "seconds": round(seconds, 3),
            "fps": round(n / frames["fit_seconds"], 2) if frames["fit_seconds"] else None,
            "cpu_ms_per_frame": round(1e3 * frames["fit_cpu_seconds"] / n, 2) if n else None,
            "detect_ms_per_frame": round(1e3 * frames["detect_seconds"] / n, 2) if n and detector else None,
            "joint_detector": getattr(detector, "name", type(detector).__name__) if detector is not None else None,
            "reinitialised": int(fitter.state.reinitialised),
            "amc": str(output_amc),
            "asf": str(asf_path),
            "joints": str(joints) if joints else None,
            "overlay": str(overlay) if overlay else None,
            "prior": prior_used,
            "live": bool(live),
            "interrupted": interrupted,
            "bone_lengths_m": lengths,
            "image_size": [intrinsics.width, intrinsics.height] if intrinsics else None,
        }
    )


def _amc_comments(asf_path: Path, fps: float) -> tuple[str, ...]:
    return ("#!OML:ASF " + asf_path.name, "# videomocap capture_depth", rate_comment(fps))


LIVE_LAG = 8  # frames the live prior holds back (267 ms at 30 fps)


class _LiveStream:
    """Live capture's AMC, written as the frames come. The AMC needs the performer's ASF, so
    the frames are held while the fitter calibrates the bone lengths (``calibration_frames``,
    1.5 s at 30 fps) or competing start hypotheses may still rewrite them; then the lengths are
    frozen, the ASF written, and from there every frame goes through the prior's
    ``OnlineDenoiser`` (``LIVE_LAG`` frames behind; without the prior at once, an unfitted
    frame holding the last fitted pose) into the AMC; Ctrl-C keeps them (``AmcWriter``)."""

    def __init__(self, fitter, output_amc: Path, asf_path: Path, fps: float, use_prior: bool):
        self.fitter, self.output_amc, self.asf_path = fitter, Path(output_amc), Path(asf_path)
        self.fps, self.use_prior = float(fps), bool(use_prior)
        self.writer = None
        self.denoiser = None
        self.skeleton = None
        self.out: list = []  # per record given to the stream: the dofs written (None before the first fitted)
        self.waiting: list[int] = []  # records pushed into the denoiser, not yet out
        self.given = 0  # records given to the stream
        self.first: int | None = None  # the first fitted record
        self.last: np.ndarray | None = None

    def feed(self, records: list, final: bool = False) -> None:
        """Give the stream every record that can no longer change."""
        if not final and (self.fitter.calibrating or self.fitter.competing):
            return
        while self.given < len(records):
            record = records[self.given]
            self.given += 1
            self.out.append(None)
            if self.first is None:
                if not record["fitted"]:
                    continue
                self._start(len(self.out) - 1)
            self._push(record)

    def _start(self, first: int) -> None:
        self.first = first
        self.fitter.freeze_lengths()
        self.skeleton = self.fitter.skeleton
        save_asf(self.asf_path, self.skeleton)
        bound = _bound_prior(self.skeleton) if self.use_prior else None
        if bound is not None:
            from videomocap.prior import OnlineDenoiser

            self.denoiser = OnlineDenoiser(bound.skeleton, self.fps, bound, lag=LIVE_LAG)
        self.writer = acclaim.AmcWriter(
            self.output_amc, amc_bone_order(self.skeleton), comments=_amc_comments(self.asf_path, self.fps)
        )

    def _push(self, record: dict) -> None:
        t = len(self.out) - 1
        if self.denoiser is None:
            if record["fitted"] or self.last is None:
                self.last = np.asarray(record["dofs"], float)
            self._write(t, self.last)
            return
        self.waiting.append(t)
        value = self.denoiser.push(np.asarray(record["dofs"], float) if record["fitted"] else None)
        if value is not None:
            self._write(self.waiting.pop(0), value)

    def _write(self, t: int, dofs: np.ndarray) -> None:
        self.out[t] = np.asarray(dofs, float)
        self.writer.write_frame(t - self.first + 1, amc_values(self.skeleton, self.out[t]))
        self.writer.flush()

    def finish(self, records: list) -> tuple[np.ndarray, bool]:
        """The rest of the take (held frames, the denoiser's lag), the AMC closed: ``(dofs (T, D)``
        as written, raw before the first fitted frame``, whether the prior ran)``."""
        self.feed(records, final=True)
        if self.denoiser is not None:
            for value in self.denoiser.flush():
                self._write(self.waiting.pop(0), value)
        if self.writer is not None:
            self.writer.close()
        else:  # nothing fitted: an empty AMC and the template's ASF, as offline
            self.fitter.freeze_lengths()
            self.skeleton = self.fitter.skeleton
            with acclaim.AmcWriter(
                self.output_amc, amc_bone_order(self.skeleton), comments=_amc_comments(self.asf_path, self.fps)
            ):
                pass
            save_asf(self.asf_path, self.skeleton)
        dofs = np.array(
            [o if o is not None else np.asarray(r["dofs"], float) for o, r in zip(self.out, records, strict=True)]
        ).reshape(len(records), -1)
        return dofs, self.denoiser is not None

    def discard(self) -> None:
        """An error (not Ctrl-C): no AMC is left behind."""
        if self.writer is not None:
            self.writer.abort()


def detect_person(segmenter, detector, fitter, seg):
    """The detector's joints for the segmented person ``seg``: ``(seg, joints)`` (None without
    a detector or a person). Before a track starts the detection also vets the region: a mean
    confidence under ``MIN_PERSON_CONFIDENCE`` (a box or a chair the segmenter took for the
    person) makes the segmenter refuse the region and the frame count as no person."""
    if detector is None or not seg.found:
        return seg, None
    # the detector's convention: 0 = no reading
    joints = detector.detect(np.nan_to_num(seg.depth, nan=0.0), seg.mask, seg.intrinsics)
    if fitter.starting and float(np.mean(joints.confidence)) < MIN_PERSON_CONFIDENCE:
        segmenter.refuse(seg)
        return replace(seg, found=False), None
    return seg, joints


def _depth_detector(depth_model):
    """The learned depth joint detector ``depth_model`` asks for (see ``capture_depth``), or None."""
    if depth_model is False or depth_model is None:
        return None
    path = DEPTH_MODEL if depth_model is True else Path(depth_model)
    if depth_model is True and not path.exists():
        return None
    from videomocap.depth_detection import DepthJointDetector

    return DepthJointDetector(path)


def _run(
    source, fitter, segmenter_class, floor_finder, overlay, progress, max_frames, tqdm, detector=None, on_record=None
) -> dict:
    """The per-frame loop; with an overlay it runs inside the mp4 encoder's image iterator.
    ``on_record(records)`` is called after each frame (live capture's streaming output)."""
    out = {
        "records": [],
        "interrupted": False,
        "intrinsics": source.intrinsics,
        "fit_seconds": 0.0,
        "fit_cpu_seconds": 0.0,
        "detect_seconds": 0.0,
    }
    state = {"segmenter": None}

    def frames():
        total = source.frame_count if max_frames is None else min(max_frames, source.frame_count or max_frames)
        bar = tqdm(total=total, unit="frame", desc="capture", disable=not progress, leave=False)
        try:
            for frame in source:
                if max_frames is not None and len(out["records"]) >= max_frames:
                    break
                if frame.depth is None:
                    continue
                intrinsics = frame.intrinsics or source.intrinsics
                if intrinsics is None:
                    from videomocap.errors import SourceError

                    raise SourceError(f"{source.name}: depth without intrinsics (add an intrinsics.json)")
                out["intrinsics"] = intrinsics
                if state["segmenter"] is None:
                    state["segmenter"] = segmenter_class(intrinsics, floor_finder=floor_finder)
                tick, cpu = time.perf_counter(), time.process_time()
                seg = state["segmenter"].segment(frame.depth)
                before = time.process_time()
                seg, joints = detect_person(state["segmenter"], detector, fitter, seg)
                out["detect_seconds"] += time.process_time() - before
                result = fitter.fit(seg, intrinsics, frame.depth, joints)
                joints_seen = joints
                out["fit_seconds"] += time.perf_counter() - tick
                out["fit_cpu_seconds"] += time.process_time() - cpu
                out["records"].append(
                    {
                        "index": frame.index,
                        "timestamp": frame.timestamp,
                        "dofs": result.dofs,
                        "fitted": result.fitted,
                        "world_from_camera": seg.world_from_camera,
                    }
                )
                settled = fitter.pop_settled()
                if settled:  # the start hypothesis that won: its fits for the frames it competed over
                    for record, fit in zip(out["records"][-len(settled) :], settled, strict=True):
                        record["dofs"], record["fitted"] = fit.dofs, fit.fitted
                if on_record is not None:
                    on_record(out["records"])
                bar.update(1)
                bar.set_postfix(fitted=sum(r["fitted"] for r in out["records"]))
                if overlay is not None:
                    joints = None
                    if result.fitted:
                        joints = camera_joints(fitter.skeleton, result.dofs, seg.world_from_camera)
                    scale = 2 if intrinsics.width <= 320 else 1
                    yield draw_overlay(
                        frame.depth,
                        seg.full_mask(frame.depth.shape),
                        joints,
                        fitter.skeleton,
                        intrinsics,
                        scale=scale,
                        label=f"frame {frame.index}  {'fit' if result.fitted else 'no fit'}",
                        observed=None
                        if joints_seen is None
                        else joints_seen.positions[np.asarray(joints_seen.confidence) >= 0.3],
                    )
        except KeyboardInterrupt:
            out["interrupted"] = True
        finally:
            bar.close()

    if overlay is None:
        for _ in frames():
            pass
        return out
    from videomocap.render import write_mp4

    images = frames()
    first = next(images, None)
    if first is None:
        return out

    def chain():
        yield first
        yield from images

    overlay = Path(overlay)
    with atomic_path(overlay, suffix=".mp4") as temp:
        try:
            write_mp4(temp, chain(), (first.shape[1], first.shape[0]), float(source.fps or 30.0))
        except KeyboardInterrupt:  # between frames, inside the encoder: keep what was fitted
            out["interrupted"] = True
    return out


MAX_BRIDGED_GAP = 6  # frames without a fit that the prior's interpolation stands in for in the joints JSON


def _gap_lengths(fitted: np.ndarray) -> np.ndarray:
    """Per frame, the length of the run of unfitted frames it belongs to (0 where fitted)."""
    out = np.zeros(len(fitted), dtype=int)
    t = 0
    while t < len(fitted):
        if fitted[t]:
            t += 1
            continue
        end = t
        while end < len(fitted) and not fitted[end]:
            end += 1
        out[t:end] = end - t
        t = end
    return out


def _smooth(bound, dofs: np.ndarray, fitted: np.ndarray, fps: float) -> np.ndarray:
    """The prior over the whole track (offline): unfitted frames are gaps (NaN) it fills."""
    from videomocap.prior import denoise_dofs

    noisy = dofs.copy()
    noisy[~fitted] = np.nan
    first = int(np.argmax(fitted))
    out = dofs.copy()
    out[first:] = denoise_dofs(bound, noisy[first:], fps)
    return out
