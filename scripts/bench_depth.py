"""Benchmark the depth capture path; prints one JSON object.

- synthetic: Kinect-like depth renders (``videomocap.synth.clip.synthesize_clip``, fixed seeds,
  cached under ``build/bench_depth``) of CMU val subjects 03, 17 and 29, 90 frames at 30 fps
  each; mean joint error (mm, 17 METRIC_JOINTS, camera frame), % of joints within 10 cm and
  acceleration error (mm/frame^2), with and without the prior, over the fitted frames;
- real: the Kinect v1 depth of ``real/depth`` (UTD-MHAD): fps, fraction of frames fitted and the
  spread of the frozen bone lengths across sequences of the same subject (mm);
- speed: fitting fps of one synthetic clip at 320 x 240 and upsampled to 640 x 480.

    .venv/bin/python scripts/bench_depth.py [--clips N] [--real N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))
CLIPS = [("03", "02", 18), ("17", "03", 10), ("17", "10", 10), ("29", "02", 10), ("29", "03", 10)]


def render(sub: str, trial: str, seed: int) -> Path:
    from videomocap.synth.clip import synthesize_clip

    out = REPO / "build" / "bench_depth" / f"{sub}_{trial}_s{seed}"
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
        )
    return out


def score(folder: Path, use_prior: bool) -> dict:
    from videomocap.capture_depth import capture_depth
    from videomocap.metrics import METRIC_JOINTS, acceleration_error
    from videomocap.viewer.joints_json import read_joints_json

    truth_doc = json.loads((folder / "annotations.json").read_text())
    truth = np.array([[a["joints_3d_camera"][name] for name in METRIC_JOINTS] for a in truth_doc["annotations"]])
    with tempfile.TemporaryDirectory() as tmp:
        summary = capture_depth(
            folder, Path(tmp) / "t.amc", joints=Path(tmp) / "t.json", use_prior=use_prior, progress=False
        )
        track = read_joints_json(Path(tmp) / "t.json")
    index = [track.joint_names.index(name) for name in METRIC_JOINTS]
    predicted = track.positions[:, index]
    ok = np.all(np.isfinite(predicted), axis=(1, 2))
    errors = np.linalg.norm(predicted[ok] - truth[ok], axis=-1)
    return {
        "frames": int(len(truth)),
        "fitted": int(ok.sum()),
        "mean_mm": float(1e3 * errors.mean()) if ok.any() else None,
        "within_10cm": float((errors < 0.1).mean()) if ok.any() else None,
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
    }


def speed(folder: Path, scale: int) -> float:
    """Fitting frames/s (segmentation + fit) at the clip's size times ``scale``."""
    import cv2

    from videomocap.capture_depth import TEMPLATE_ASF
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
    fitter = DepthFitter(load_asf(TEMPLATE_ASF))
    segmenter = PersonSegmenter(intrinsics, floor_finder=fit_plane_ransac)
    fitter.fit(segmenter.segment(frames[0]), intrinsics, frames[0])  # the first frame's search
    start = time.perf_counter()
    for depth in frames[1:]:
        fitter.fit(segmenter.segment(depth), intrinsics, depth)
    return (len(frames) - 1) / (time.perf_counter() - start)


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


def real(limit: int) -> dict:
    """The UTD-MHAD Kinect v1 sequences: fps, fraction fitted, length spread per subject, and the
    distance to the Kinect SDK's own skeleton (an estimate, not ground truth: a different joint
    definition and its own errors) on the joints both define."""
    from videomocap.capture_depth import capture_depth
    from videomocap.viewer.joints_json import read_joints_json

    folders = sorted((DATA / "real" / "depth").glob("utdmhad_*"))[:limit]
    per, lengths, sdk_errors = [], {}, []
    with tempfile.TemporaryDirectory() as tmp:
        for folder in folders:
            summary = capture_depth(folder, Path(tmp) / "t.amc", joints=Path(tmp) / "t.json", progress=False)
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
        "note": "lengths are frozen after calibration, so within a sequence they do not change; "
        "the spread is the std across sequences of one subject (femur, tibia, humerus, radius, "
        "thorax), averaged; the SDK comparison is agreement with another tracker",
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=len(CLIPS))
    parser.add_argument("--real", type=int, default=12, help="real sequences to run")
    parser.add_argument("--only", choices=("real", "synthetic"), help="run one part only")
    args = parser.parse_args()
    if not DATA.exists():
        print(json.dumps({"error": f"no data at {DATA}"}))
        return 1
    result: dict = {"machine": os.uname().nodename, "load": os.getloadavg()[0], "synthetic": {}}
    if args.only == "real":
        result["real"] = real(args.real)
        print(json.dumps(result, indent=1))
        return 0
    folders = [render(*clip) for clip in CLIPS[: args.clips]]
    for use_prior in (False, True):
        key = "with_prior" if use_prior else "no_prior"
        clips = {folder.name: score(folder, use_prior) for folder in folders}
        fitted = [c for c in clips.values() if c["mean_mm"] is not None]
        weights = np.array([c["fitted"] for c in fitted], float)
        result["synthetic"][key] = {
            "clips": clips,
            "mean_mm": float(np.average([c["mean_mm"] for c in fitted], weights=weights)),
            "within_10cm": float(np.average([c["within_10cm"] for c in fitted], weights=weights)),
            "accel_mm": float(np.mean([c["accel_mm"] for c in fitted if c["accel_mm"] is not None])),
            "fraction_fitted": float(weights.sum() / sum(c["frames"] for c in clips.values())),
        }
    result["speed_fps"] = {"320x240": round(speed(folders[0], 1), 2), "640x480": round(speed(folders[0], 2), 2)}
    if args.only != "synthetic":
        result["real"] = real(args.real)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
