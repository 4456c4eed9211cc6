"""Benchmark the depth capture path; prints one JSON object.

- synthetic: Kinect-like depth renders (``videomocap.synth.clip.synthesize_clip``, fixed seeds,
  cached under ``build/bench_depth``), 90 frames at 30 fps each: ``--split test`` (default) the
  held-out CMU subjects 03, 17 and 29 (never tuned on), ``--split val`` subjects 07, 13, 14 and
  02 (for tuning), ``--split occluded`` / ``occluded-val`` four clips of each with a box or a
  pillar between the camera and the person (furniture: a stress test, not a target); mean
  joint error (mm, 17 METRIC_JOINTS, camera frame), % of joints within 10 cm (and of the
  joints the sensor saw, ``within_10cm_visible``: not behind the body's far side, an occluder
  or the image edge) and acceleration error (mm/frame^2), over the fitted frames: without the
  prior (``no_prior``), with it offline (``with_prior``) and live (``live_prior``: causal, the
  prior ``LIVE_LAG`` frames behind);
- ``--joints-source``: what steers the fit: ``none`` (the surface alone), ``model`` (the learned
  ``DepthJointDetector``, ``models/depth_joints.onnx``) or ``oracle`` (the render's true joints
  with seeded 3D noise, drop-outs and left/right swaps: what the tracker does with good joints);
- real: the Kinect v1 depth of ``real/depth`` (UTD-MHAD): fps, fraction of frames fitted, the
  spread of the frozen bone lengths across sequences of the same subject (mm), the distance to
  the Kinect SDK's skeleton, and how often the fit and the SDK face the camera (every
  UTD-MHAD performer does: front/back confusion);
- speed: the per-frame path (segmentation + joints + fit), wall fps and CPU ms per frame: of
  every capture above (``cpu_ms_per_frame``, all frames) and of the second clip alone at
  320 x 240 and upsampled to 640 x 480 (``speed``, all frames but the first).

    .venv/bin/python scripts/bench_depth.py [--split test|val|occluded|occluded-val] [--joints-source none|oracle|model]
        [--clips N] [--real N] [--only synthetic|real|speed] [--overlay DIR] [--model ONNX]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))
CLIPS = [("03", "02", 18), ("17", "03", 10), ("17", "10", 10), ("29", "02", 10), ("29", "03", 10)]
CLIPS += [("03", "01", 31), ("29", "14", 32), ("29", "22", 33)]  # three more (the first five: earlier sessions')
VAL_CLIPS = [("07", "05", 21), ("13", "29", 23), ("14", "24", 25), ("02", "05", 26)]
# the same people behind furniture: a box or a pillar between the camera and them
# (``synthesize_clip(occluder=True)``); held-out subjects, and validation ones for tuning
OCCLUDED_CLIPS = [("03", "01", 51), ("17", "10", 52), ("29", "14", 53), ("29", "22", 54)]
OCCLUDED_VAL_CLIPS = [("14", "24", 41), ("07", "05", 42), ("02", "05", 43), ("13", "29", 44)]

# the oracle's joints: every ASF bone end a depth detector reports
ORACLE_JOINTS = (
    "root", "lhipjoint", "rhipjoint", "lfemur", "rfemur", "ltibia", "rtibia", "lfoot", "rfoot", "ltoes", "rtoes",
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle", "rclavicle", "lhumerus",
    "rhumerus", "lradius", "rradius", "lwrist", "rwrist", "lhand", "rhand",
)  # fmt: skip


@dataclass(frozen=True)
class OracleDetection:
    """What ``DepthJointDetector.detect`` returns: ``positions (J, 3)`` metres, camera frame, and
    ``confidence (J,)``."""

    positions: np.ndarray
    confidence: np.ndarray


class OracleJoints:
    """A stand-in depth joint detector: the render's true ``joints_3d_camera`` of the frame
    (found by its depth image) with seeded noise (``noise`` metres per axis), drop-outs
    (confidence 0 with probability ``drop``) and, in a fraction ``swap`` of the frames, the
    left and right of the legs, the arms or both exchanged (a detector's typical mistake)."""

    name = "oracle"

    def __init__(self, truth, depths, *, seed=0, noise=0.016, drop=0.1, swap=0.05):
        self.joint_names = ORACLE_JOINTS
        self.truth = np.asarray(truth, dtype=np.float64)  # (T, J, 3)
        # the frame by its depth image (as given, or subsampled as a segmenter does for large frames)
        self._frame = {
            np.ascontiguousarray(np.nan_to_num(d, nan=0.0)[::step, ::step]).tobytes(): t
            for t, d in enumerate(depths)
            for step in (1, 2, 3)
        }
        self.seed, self.noise, self.drop, self.swap = seed, noise, drop, swap
        names = list(ORACLE_JOINTS)
        self._legs = np.arange(len(names))
        self._arms = np.arange(len(names))
        for perm, parts in ((self._legs, ("hipjoint", "femur", "tibia", "foot", "toes")),
                            (self._arms, ("clavicle", "humerus", "radius", "wrist", "hand"))):  # fmt: skip
            for part in parts:
                a, b = names.index("l" + part), names.index("r" + part)
                perm[a], perm[b] = b, a

    def detect(self, depth, mask, intrinsics):
        t = self._frame[np.asarray(depth, dtype=np.float32).tobytes()]
        rng = np.random.default_rng((self.seed, t))
        positions = self.truth[t] + rng.normal(0.0, self.noise, self.truth[t].shape)
        confidence = rng.uniform(0.6, 1.0, len(positions))
        confidence[rng.random(len(positions)) < self.drop] = 0.0
        # a detector sees nothing outside the image
        z = np.maximum(self.truth[t][:, 2], 1e-3)
        u = intrinsics.fx * self.truth[t][:, 0] / z + intrinsics.cx
        v = intrinsics.fy * self.truth[t][:, 1] / z + intrinsics.cy
        confidence[(u < 0) | (u > intrinsics.width - 1) | (v < 0) | (v > intrinsics.height - 1)] = 0.0
        if rng.random() < self.swap:
            kind = rng.integers(3)
            perm = self._legs if kind == 0 else (self._arms if kind == 1 else self._legs[self._arms])
            positions, confidence = positions[perm], confidence[perm]
        return OracleDetection(positions, confidence)


def truth_joints(folder: Path, names) -> np.ndarray:
    """``(T, len(names), 3)`` metres: the render's true joints, camera frame."""
    doc = json.loads((folder / "annotations.json").read_text())
    return np.array([[a["joints_3d_camera"][name] for name in names] for a in doc["annotations"]])


ORACLE = {"noise": 0.016, "drop": 0.1, "swap": 0.05}  # --oracle-noise/-drop/-swap
MODEL: list[Path | None] = [None]  # --model (None: the shipped models/depth_joints.onnx)


def make_detector(source: str, folder: Path | None = None, depths=None, truth=None):
    """The joint detector for ``--joints-source`` (None for ``none``)."""
    if source == "none":
        return None
    if source == "model":
        from videomocap.depth_detection import DepthJointDetector

        return DepthJointDetector(MODEL[0])
    if depths is None:
        from videomocap.sources import open_source

        with open_source(folder) as frames:
            depths = [f.depth for f in frames]
    if truth is None:
        truth = truth_joints(folder, ORACLE_JOINTS)
    seed = int(hashlib.sha256(folder.name.encode()).hexdigest()[:8], 16) if folder else 0  # not the path
    return OracleJoints(truth, depths, seed=seed, **ORACLE)


def render(sub: str, trial: str, seed: int, occluder: bool = False) -> Path:
    from videomocap.synth.clip import synthesize_clip

    out = REPO / "build" / "bench_depth" / f"{sub}_{trial}_s{seed}{'_occluded' if occluder else ''}"
    if not (out / "annotations.json").exists():
        cmu = DATA / "cmu" / sub
        synthesize_clip(
            cmu / f"{sub}.asf.gz",
            cmu / f"{sub}_{trial}.amc.gz",
            out,
            modalities=("depth",),
            every=4,
            seed=seed,
            max_frames=90,
            occluder=occluder,
        )
    return out


def hidden_joints(folder: Path, truth: np.ndarray, margin: float = 0.12) -> np.ndarray:
    """``(T, J) bool``: the true joints ``truth (T, J, 3)`` (camera frame) the sensor cannot see:
    outside the image, or behind a surface it saw more than ``margin`` metres nearer at their
    pixel (the median of the 3 x 3 readings there; the body's own far side or an occluder)."""
    from videomocap.sources import open_source

    with open_source(folder) as source:
        depths = [frame.depth for frame in source]
        k = source.intrinsics
    hidden = np.ones(truth.shape[:2], dtype=bool)
    for t, depth in enumerate(depths[: len(truth)]):
        z = truth[t, :, 2]
        u = np.rint(k.fx * truth[t, :, 0] / z + k.cx).astype(int)
        v = np.rint(k.fy * truth[t, :, 1] / z + k.cy).astype(int)
        for j in np.flatnonzero((u >= 0) & (u < k.width) & (v >= 0) & (v < k.height) & (z > 0)):
            patch = depth[max(v[j] - 1, 0) : v[j] + 2, max(u[j] - 1, 0) : u[j] + 2]
            seen = np.nanmedian(patch) if np.isfinite(patch).any() else np.inf
            hidden[t, j] = seen < z[j] - margin
    return hidden


def score(
    folder: Path, use_prior: bool, joints_source: str = "none", overlay: Path | None = None, live: bool = False
) -> dict:
    from videomocap.capture_depth import capture_depth
    from videomocap.metrics import METRIC_JOINTS, acceleration_error
    from videomocap.viewer.joints_json import read_joints_json

    truth = truth_joints(folder, METRIC_JOINTS)
    detector = make_detector(joints_source, folder)
    with tempfile.TemporaryDirectory() as tmp:
        summary = capture_depth(
            folder,
            Path(tmp) / "t.amc",
            joints=Path(tmp) / "t.json",
            use_prior=use_prior,
            live=live,
            progress=False,
            depth_model=False,
            joint_detector=detector,
            overlay=overlay,
        )
        track = read_joints_json(Path(tmp) / "t.json")
    index = [track.joint_names.index(name) for name in METRIC_JOINTS]
    predicted = track.positions[:, index]
    ok = np.all(np.isfinite(predicted), axis=(1, 2))
    errors = np.linalg.norm(predicted[ok] - truth[ok], axis=-1)
    hidden = hidden_joints(folder, truth)
    return {
        "frames": int(len(truth)),
        "fitted": int(ok.sum()),
        "mean_mm": float(1e3 * errors.mean()) if ok.any() else None,
        "within_10cm": float((errors < 0.1).mean()) if ok.any() else None,
        # the joints the sensor saw (not behind the body's far side, an occluder or the image edge)
        "within_10cm_visible": float((errors[~hidden[ok]] < 0.1).mean()) if (~hidden[ok]).any() else None,
        "hidden_fraction": float(hidden[ok].mean()) if ok.any() else None,
        # acceleration over triples of fitted frames (the target is blanked where the fit is missing)
        "accel_mm": float(
            1e3
            * acceleration_error(
                np.where(ok[:, None, None], predicted, 0.0), np.where(ok[:, None, None], truth, np.nan)
            )
        )
        if ok.sum() > 3
        else None,
        "fps": summary["fps"],
        "cpu_ms_per_frame": summary["cpu_ms_per_frame"],
        "reinitialised": summary["reinitialised"],
    }


def speed(folder: Path, scale: int, joints_source: str = "none") -> dict:
    """The per-frame path (segmentation, joints, fit) on the clip at its size times ``scale``:
    wall frames/s and CPU ms per frame over every frame but the first (its start is timed
    apart), in one process, nothing else in the loop."""
    import cv2

    from videomocap.capture_depth import TEMPLATE_ASF, detect_person
    from videomocap.fitting.depth import DepthFitter, fit_plane_ransac
    from videomocap.fitting.segmentation import PersonSegmenter
    from videomocap.skeleton import load_asf
    from videomocap.sources import CameraIntrinsics, open_source

    with open_source(folder) as source:
        frames = [f.depth for f in source]
        k = source.intrinsics
    intrinsics = CameraIntrinsics(
        k.width * scale,
        k.height * scale,
        k.fx * scale,
        k.fy * scale,
        (k.cx + 0.5) * scale - 0.5,
        (k.cy + 0.5) * scale - 0.5,
    )
    if scale != 1:
        frames = [cv2.resize(d, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST) for d in frames]
    detector = make_detector(joints_source, folder, frames)
    names = tuple(detector.joint_names) if detector is not None else None
    fitter = DepthFitter(load_asf(TEMPLATE_ASF), joint_names=names)
    segmenter = PersonSegmenter(intrinsics, floor_finder=fit_plane_ransac)

    def step(depth):
        seg, joints = detect_person(segmenter, detector, fitter, segmenter.segment(depth))
        fitter.fit(seg, intrinsics, depth, joints)

    first = time.process_time()
    step(frames[0])
    first = time.process_time() - first
    wall, cpu = time.perf_counter(), time.process_time()
    for depth in frames[1:]:
        step(depth)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    n = len(frames) - 1
    return {
        "size": f"{intrinsics.width}x{intrinsics.height}",
        "fps_wall": round(n / wall, 2),
        "cpu_ms_per_frame": round(1e3 * cpu / n, 2),
        "first_frame_cpu_ms": round(1e3 * first, 1),
    }


# Kinect SDK joint -> ASF bone end (person-centric sides in both); spine, hands and feet differ
# too much in definition to compare
SDK_TO_ASF = {
    "head": "head",
    "shoulder_center": "lowerneck",
    "hip_center": "root",
    "left_shoulder": "lclavicle",
    "left_elbow": "lhumerus",
    "left_wrist": "lradius",
    "right_shoulder": "rclavicle",
    "right_elbow": "rhumerus",
    "right_wrist": "rradius",
    "left_hip": "lhipjoint",
    "left_knee": "lfemur",
    "left_ankle": "ltibia",
    "right_hip": "rhipjoint",
    "right_knee": "rfemur",
    "right_ankle": "rtibia",
}


def _faces_camera(joints: np.ndarray, names: list[str]) -> np.ndarray:
    """``(T,) bool``: does the skeleton ``joints (T, J, 3)`` (camera frame, joints named
    ``names``: ASF or Kinect SDK) face the camera: its left hip and shoulder to the right (+x)
    of the right ones."""
    pairs = (("lhipjoint", "rhipjoint"), ("lclavicle", "rclavicle"), ("left_hip", "right_hip"))
    pairs += (("left_shoulder", "right_shoulder"),)
    across = np.zeros(len(joints))
    for left, right in pairs:
        if left in names and right in names:
            across += joints[:, names.index(left), 0] - joints[:, names.index(right), 0]
    return across > 0


def real(limit: int, joints_source: str = "none", overlay: Path | None = None) -> dict:
    """The UTD-MHAD Kinect v1 sequences: fps, fraction fitted, length spread per subject, and the
    distance to the Kinect SDK's own skeleton (an estimate, not ground truth: a different joint
    definition and its own errors) on the joints both define."""
    from videomocap.capture_depth import capture_depth
    from videomocap.viewer.joints_json import read_joints_json

    folders = sorted((DATA / "real" / "depth").glob("utdmhad_*"))[:limit]
    per, lengths, sdk_errors, facing = [], {}, [], []
    with tempfile.TemporaryDirectory() as tmp:
        for folder in folders:
            summary = capture_depth(
                folder,
                Path(tmp) / "t.amc",
                joints=Path(tmp) / "t.json",
                progress=False,
                depth_model=False,
                # no true joints on real data: the oracle is synthetic only
                joint_detector=make_detector(joints_source) if joints_source == "model" else None,
                overlay=overlay / f"{folder.name}.mp4" if overlay else None,
            )
            track = read_joints_json(Path(tmp) / "t.json")
            doc = json.loads((folder / "skeleton.json").read_text())
            names = doc["joint_names"]
            # SDK skeleton space (X, Y, Z) is (-X, -Y, Z) in the un-mirrored camera frame (sidecar note)
            sdk = np.array([f["joints_3d_m"] for f in doc["frames"]]) * [-1.0, -1.0, 1.0]
            ours = track.positions[:, [track.joint_names.index(a) for a in SDK_TO_ASF.values()]]
            theirs = sdk[:, [names.index(k) for k in SDK_TO_ASF]]
            n = min(len(ours), len(theirs))
            error = np.linalg.norm(ours[:n] - theirs[:n], axis=-1)
            ok = np.isfinite(error)
            sdk_errors.append(error[ok])
            fitted = np.isfinite(ours[:n, 0, 0])
            ours_facing = _faces_camera(ours[:n][fitted], list(SDK_TO_ASF.values()))
            sdk_facing = _faces_camera(theirs[:n][fitted], list(SDK_TO_ASF))
            facing.append((ours_facing, sdk_facing))
            subject = folder.name.split("_")[2]
            legs = summary["bone_lengths_m"]
            lengths.setdefault(subject, []).append(
                [legs["lfemur"], legs["ltibia"], legs["lhumerus"], legs["lradius"], legs["thorax"]]
            )
            per.append(
                {
                    "sequence": folder.name,
                    "frames": summary["frames"],
                    "fraction_fitted": round(summary["fraction_fitted"], 3),
                    "fps": summary["fps"],
                    "vs_kinect_sdk_mm": round(float(1e3 * error[ok].mean()), 1) if ok.any() else None,
                    "facing_camera": round(float(ours_facing.mean()), 3) if len(ours_facing) else None,
                    "sdk_facing_camera": round(float(sdk_facing.mean()), 3) if len(sdk_facing) else None,
                }
            )
    spread = [np.std(np.array(v), axis=0).mean() * 1e3 for v in lengths.values() if len(v) > 1]
    errors = np.concatenate(sdk_errors) if sdk_errors else np.zeros(0)
    return {
        "sequences": per,
        "fraction_fitted": float(np.mean([p["fraction_fitted"] for p in per])),
        "fps": float(np.mean([p["fps"] for p in per if p["fps"]])),
        "vs_kinect_sdk_mm": float(1e3 * errors.mean()) if len(errors) else None,
        "vs_kinect_sdk_within_10cm": float((errors < 0.1).mean()) if len(errors) else None,
        "bone_length_spread_mm_same_subject": float(np.mean(spread)) if spread else None,
        # the fraction of fitted frames whose skeleton faces the camera (front/back confusion)
        "facing_camera": float(np.concatenate([f for f, _ in facing]).mean()) if facing else None,
        "sdk_facing_camera": float(np.concatenate([f for _, f in facing]).mean()) if facing else None,
        "note": "lengths are frozen after calibration, so within a sequence they do not change; "
        "the spread is the std across sequences of one subject (femur, tibia, humerus, radius, "
        "thorax), averaged; the SDK comparison is agreement with another tracker",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=("test", "val", "occluded", "occluded-val"), default="test")
    parser.add_argument("--joints-source", choices=("none", "oracle", "model"), default="none")
    parser.add_argument("--clips", type=int, default=None, help="first N clips of the split")
    parser.add_argument("--real", type=int, default=12, help="real sequences to run")
    parser.add_argument("--only", choices=("real", "synthetic", "speed"), help="run one part only")
    parser.add_argument("--no-prior-only", action="store_true", help="skip the runs with the prior")
    parser.add_argument("--overlay", type=Path, help="write each capture's overlay mp4 into this folder")
    parser.add_argument("--model", type=Path, help="the depth joint ONNX for --joints-source model (default: shipped)")
    parser.add_argument("--oracle-noise", type=float, default=ORACLE["noise"], help="metres per axis")
    parser.add_argument("--oracle-drop", type=float, default=ORACLE["drop"], help="fraction of joints dropped")
    parser.add_argument("--oracle-swap", type=float, default=ORACLE["swap"], help="fraction of frames L/R swapped")
    args = parser.parse_args()
    ORACLE.update(noise=args.oracle_noise, drop=args.oracle_drop, swap=args.oracle_swap)
    MODEL[0] = args.model
    if not DATA.exists():
        print(json.dumps({"error": f"no data at {DATA}"}))
        return 1
    result: dict = {
        "machine": os.uname().nodename,
        "load": os.getloadavg()[0],
        "split": args.split,
        "joints_source": args.joints_source,
        "model": str(args.model) if args.model else "models/depth_joints.onnx",
        "oracle": dict(ORACLE) if args.joints_source == "oracle" else None,
        "synthetic": {},
    }
    if args.overlay:
        args.overlay.mkdir(parents=True, exist_ok=True)
    if args.only == "real":
        result["real"] = real(args.real, args.joints_source, args.overlay)
        result["load_end"] = os.getloadavg()[0]
        print(json.dumps(result, indent=1))
        return 0
    splits = {"test": CLIPS, "val": VAL_CLIPS, "occluded": OCCLUDED_CLIPS, "occluded-val": OCCLUDED_VAL_CLIPS}
    clips = splits[args.split]
    folders = [render(*clip, occluder=args.split.startswith("occluded")) for clip in clips[: args.clips]]
    # speed on a clip whose person is in view throughout (03_02's walks behind a box at frame ~44)
    speed_clip = folders[1] if len(folders) > 1 else folders[0]
    if args.only == "speed":
        result["speed"] = {
            "clip": speed_clip.name,
            "320x240": speed(speed_clip, 1, args.joints_source),
            "640x480": speed(speed_clip, 2, args.joints_source),
        }
        result["load_end"] = os.getloadavg()[0]
        print(json.dumps(result, indent=1))
        return 0
    runs = {"no_prior": (False, False), "with_prior": (True, False), "live_prior": (True, True)}
    for key, (use_prior, live) in runs.items():
        if args.no_prior_only and use_prior:
            continue
        per_clip = {}
        for folder in folders:
            overlay = args.overlay / f"{folder.name}_{key}.mp4" if args.overlay else None
            per_clip[folder.name] = score(folder, use_prior, args.joints_source, overlay, live)
        fitted = [c for c in per_clip.values() if c["mean_mm"] is not None]
        weights = np.array([c["fitted"] for c in fitted], float)
        frames = np.array([c["frames"] for c in per_clip.values()], float)
        result["synthetic"][key] = {
            "clips": per_clip,
            "mean_mm": float(np.average([c["mean_mm"] for c in fitted], weights=weights)),
            "within_10cm": float(np.average([c["within_10cm"] for c in fitted], weights=weights)),
            "within_10cm_visible": float(
                np.average(
                    [c["within_10cm_visible"] for c in fitted],
                    weights=[w * (1.0 - c["hidden_fraction"]) for w, c in zip(weights, fitted, strict=True)],
                )
            ),
            "hidden_fraction": float(np.average([c["hidden_fraction"] for c in fitted], weights=weights)),
            "accel_mm": float(np.mean([c["accel_mm"] for c in fitted if c["accel_mm"] is not None])),
            "fraction_fitted": float(weights.sum() / frames.sum()),
            # the capture loop (segmentation, joints, fit; not decoding, not the prior), all frames
            "cpu_ms_per_frame": float(np.average([c["cpu_ms_per_frame"] for c in per_clip.values()], weights=frames)),
        }
    result["speed"] = {
        "clip": speed_clip.name,
        "320x240": speed(speed_clip, 1, args.joints_source),
        "640x480": speed(speed_clip, 2, args.joints_source),
    }
    if args.only != "synthetic":
        result["real"] = real(args.real, args.joints_source, args.overlay)
    result["load_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
