"""Benchmark the depth joint detector alone; prints one JSON object.

- test: the held-out synthetic Kinect clips of ``scripts/bench_depth.py`` (CMU subjects 03, 17,
  29; same clips and seeds, cached under ``build/bench_depth``), masks from the run-time
  ``PersonSegmenter`` (floor RANSAC + background model, run over each clip in order): per-joint
  and mean 3D error (mm, camera frame) over the 17 ``METRIC_JOINTS`` and over all detector
  joints, % within 10 cm, and how often a left/right swap of the whole body would have been
  nearer the truth;
- val: the validation renders of ``scripts/train_depth_joints.py render --split val``
  (subject 14, true body masks), the same figures;
- real: the 27 real Kinect v1 sequences of ``real/depth`` (UTD-MHAD; background already removed,
  so the mask is every pixel with a reading): distance to the Kinect SDK skeleton for the joints
  whose definitions roughly agree (``KINECT_PAIRS``; the SDK's joints are its own estimate, not
  ground truth, and sit at other points of the limb than the ASF bone ends, so several cm of
  disagreement is expected), and how often a left/right swap would agree better;
- speed: the ONNX session alone and the whole ``detect`` (crop + run + decode) per frame at 1
  and 2 onnxruntime threads (median wall ms, CPU ms per frame, load average).

    .venv/bin/python scripts/bench_depth_joints.py [--model models/depth_joints.onnx] [--val N]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DATA = Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))
# the held-out clips, seeds and renders of scripts/bench_depth.py (its first five CLIPS, the ones
# this benchmark's recorded figures were measured on)
from bench_depth import CLIPS as BENCH_CLIPS  # noqa: E402 - scripts/ is on sys.path when run as a script
from bench_depth import render  # noqa: E402

CLIPS = BENCH_CLIPS[:5]


# Kinect SDK joint -> detector joint (ASF bone end) at roughly the same anatomical point
KINECT_PAIRS = [
    ("hip_center", "root"),
    ("shoulder_center", "thorax"),
    ("left_shoulder", "lclavicle"),
    ("right_shoulder", "rclavicle"),
    ("left_elbow", "lhumerus"),
    ("right_elbow", "rhumerus"),
    ("left_wrist", "lradius"),
    ("right_wrist", "rradius"),
    ("left_hip", "lhipjoint"),
    ("right_hip", "rhipjoint"),
    ("left_knee", "lfemur"),
    ("right_knee", "rfemur"),
    ("left_ankle", "ltibia"),
    ("right_ankle", "rtibia"),
]


def bench_real(detector) -> dict:
    """Agreement with the Kinect SDK skeleton on ``real/depth`` (see the module docstring)."""
    from videomocap.sources import open_source

    kinect_names = [k for k, _ in KINECT_PAIRS]
    ours = [detector.joint_names.index(n) for _, n in KINECT_PAIRS]
    mirror = [
        kinect_names.index(k.replace("left", "#").replace("right", "left").replace("#", "right")) for k in kinect_names
    ]
    errors, swapped_better, sequences = [], [], 0
    for folder in sorted((DATA / "real" / "depth").iterdir()):
        if not (folder / "skeleton.json").exists():
            continue
        skeleton = json.loads((folder / "skeleton.json").read_text())
        index = [skeleton["joint_names"].index(k) for k in kinect_names]
        sequences += 1
        with open_source(folder) as frames:
            for frame, record in zip(frames, skeleton["frames"], strict=True):
                depth = np.nan_to_num(frame.depth, nan=0.0)
                # SDK skeleton space (X to the sensor's left, Y up) -> the un-mirrored camera frame
                truth = np.asarray(record["joints_3d_m"], float)[index] * [-1.0, -1.0, 1.0]
                predicted = detector.detect(depth, depth > 0, frame.intrinsics).positions[ours]
                e = np.linalg.norm(predicted - truth, axis=1)
                errors.append(e)
                swapped_better.append(np.linalg.norm(predicted[mirror] - truth, axis=1).mean() < e.mean())
    e = np.array(errors)
    return {
        "sequences": sequences,
        "frames": int(len(e)),
        "mean_mm": round(float(1e3 * e.mean()), 1),
        "median_mm": round(float(1e3 * np.median(e)), 1),
        "within_10cm": round(float((e < 0.1).mean()), 4),
        "within_15cm": round(float((e < 0.15).mean()), 4),
        "left_right_swap_nearer": round(float(np.mean(swapped_better)), 4),
        "per_joint_mean_mm": {
            f"{k}~{n}": round(float(1e3 * e[:, j].mean()), 1) for j, (k, n) in enumerate(KINECT_PAIRS)
        },
    }


def summarise(
    predicted: np.ndarray, truth: np.ndarray, names: tuple[str, ...], confidence: np.ndarray | None = None
) -> dict:
    """Figures for ``predicted, truth (T, J, 3)`` metres: means over the frames with a detection,
    ``within_10cm`` over all frames (a frame without a person counts as a miss); with
    ``confidence (T, J)``, the share of joints and their mean error per confidence bin."""
    from videomocap.depth_detection import mirror_index
    from videomocap.metrics import METRIC_JOINTS

    errors = np.linalg.norm(predicted - truth, axis=-1)
    errors = np.where(np.isfinite(errors), errors, np.inf)
    metric = [names.index(n) for n in METRIC_JOINTS]
    swap = mirror_index(names)
    swapped = np.linalg.norm(predicted[:, swap] - truth, axis=-1).mean(axis=1)
    finite = np.isfinite(errors).all(axis=1)
    return {
        "frames": int(len(truth)),
        "detected": int(finite.sum()),
        "metric17_mean_mm": round(float(1e3 * errors[finite][:, metric].mean()), 1),
        "metric17_within_10cm": round(float((errors[:, metric] < 0.1).mean()), 4),
        "all_mean_mm": round(float(1e3 * errors[finite].mean()), 1),
        "all_within_10cm": round(float((errors < 0.1).mean()), 4),
        "metric17_within_10cm_detected_frames": round(float((errors[finite][:, metric] < 0.1).mean()), 4),
        "median_mm": round(float(1e3 * np.median(errors[finite])), 1),
        "left_right_swap_nearer": round(float((swapped[finite] < errors[finite].mean(axis=1)).mean()), 4),
        "per_joint_mm": {n: round(float(1e3 * errors[finite][:, j].mean()), 1) for j, n in enumerate(names)},
    } | ({} if confidence is None else {"by_confidence": by_confidence(errors[finite], confidence[finite])})


def by_confidence(errors: np.ndarray, confidence: np.ndarray) -> dict:
    """Share of joints and mean error (mm) per confidence quarter."""
    out = {}
    for lo, hi in ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01)):
        inside = (confidence >= lo) & (confidence < hi)
        out[f"{lo:.2f}-{min(hi, 1.0):.2f}"] = {
            "share": round(float(inside.mean()), 4),
            "mean_mm": round(float(1e3 * errors[inside].mean()), 1) if inside.any() else None,
        }
    return out


def bench_test(detector) -> tuple[dict, list]:
    from videomocap.fitting.depth import fit_plane_ransac
    from videomocap.fitting.segmentation import PersonSegmenter
    from videomocap.sources import open_source

    names = detector.joint_names
    rows, all_pred, all_truth, all_confidence, timing = {}, [], [], [], []
    for sub, trial, seed in CLIPS:
        folder = render(sub, trial, seed)
        doc = json.loads((folder / "annotations.json").read_text())
        truth = np.array([[a["joints_3d_camera"][n] for n in names] for a in doc["annotations"]])
        predicted, confidence = [], []
        with open_source(folder) as frames:
            segmenter = None
            for frame in frames:
                if segmenter is None:
                    segmenter = PersonSegmenter(frame.intrinsics, floor_finder=fit_plane_ransac)
                seg = segmenter.segment(frame.depth)
                depth = np.nan_to_num(frame.depth, nan=0.0)
                if not seg.found:
                    predicted.append(np.full((len(names), 3), np.nan))
                    confidence.append(np.zeros(len(names)))
                    continue
                joints = detector.detect(depth, seg.mask, frame.intrinsics)
                predicted.append(joints.positions)
                confidence.append(joints.confidence)
                timing.append((depth, seg.mask, frame.intrinsics))
        predicted = np.array(predicted)
        rows[folder.name] = {k: v for k, v in summarise(predicted, truth, names).items() if k != "per_joint_mm"}
        all_pred.append(predicted)
        all_truth.append(truth)
        all_confidence.append(np.array(confidence))
    total = summarise(np.concatenate(all_pred), np.concatenate(all_truth), names, np.concatenate(all_confidence))
    return {"clips": rows, **total}, timing


def bench_val(detector, limit: int) -> dict | None:
    from videomocap.sources.base import CameraIntrinsics

    paths = sorted((REPO / "build" / "depthnet" / "data" / "val").glob("shard_*.npz"))
    if not paths:
        return None
    predicted, truth = [], []
    for path in paths:
        with np.load(path) as d:
            for i in range(len(d["depth"])):
                if len(truth) >= limit:
                    break
                depth = d["depth"][i].astype(np.float32) / 1000.0
                mask = np.unpackbits(d["mask"][i], axis=-1)[:, :320].astype(bool)
                fx, fy, cx, cy = (float(v) for v in d["intrinsics"][i])
                predicted.append(detector.detect(depth, mask, CameraIntrinsics(320, 240, fx, fy, cx, cy)).positions)
                truth.append(d["joints"][i])
    names = detector.joint_names
    return summarise(np.array(predicted), np.array(truth, dtype=np.float64), names)


def bench_speed(model: Path, frames: list, repeats: int, flip_test: bool) -> dict:
    from videomocap.depth_detection import DepthJointDetector, crop_depth, crop_matrix, mask_box

    out = {}
    for threads in (1, 2):
        detector = DepthJointDetector(model, threads=threads, flip_test=flip_test)
        depth, mask, intrinsics = frames[len(frames) // 2]
        centre, side = mask_box(mask & (depth > 0), detector.box_scale)
        x, _ = crop_depth(depth, mask, crop_matrix(centre, side, detector.input_size), detector.input_size)
        feed = {detector.input_name: x[None]}
        for _ in range(10):
            detector.session.run(None, feed)
        walls, cpu0 = [], time.process_time()
        for _ in range(repeats):
            t = time.perf_counter()
            detector.session.run(None, feed)
            walls.append(time.perf_counter() - t)
        session_cpu = (time.process_time() - cpu0) / repeats
        detect_walls, cpu0 = [], time.process_time()
        for k in range(repeats):
            depth, mask, intrinsics = frames[k % len(frames)]
            t = time.perf_counter()
            detector.detect(depth, mask, intrinsics)
            detect_walls.append(time.perf_counter() - t)
        detect_cpu = (time.process_time() - cpu0) / repeats
        out[f"threads_{threads}"] = {
            "session_median_ms": round(1e3 * float(np.median(walls)), 3),
            "session_cpu_ms": round(1e3 * session_cpu, 3),
            "detect_median_ms": round(1e3 * float(np.median(detect_walls)), 3),
            "detect_cpu_ms": round(1e3 * detect_cpu, 3),
        }
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    out["frame_size"] = [int(frames[0][0].shape[1]), int(frames[0][0].shape[0])]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=str(REPO / "models" / "depth_joints.onnx"))
    parser.add_argument("--val", type=int, default=500, help="validation frames (0: skip)")
    parser.add_argument("--repeats", type=int, default=200, help="timed runs per thread count")
    parser.add_argument(
        "--no-flip-test",
        dest="flip_test",
        action="store_false",
        help="one pass (the detector's default flip_test runs the mirrored crop too)",
    )
    args = parser.parse_args(argv)
    from videomocap.depth_detection import DepthJointDetector, file_sha256

    model = Path(args.model)
    detector = DepthJointDetector(model, threads=1, flip_test=args.flip_test)
    start, cpu = time.perf_counter(), time.process_time()
    test, frames = bench_test(detector)
    result = {
        "model": str(model),
        "sha256": file_sha256(model),
        "flip_test": args.flip_test,
        "test_heldout_03_17_29": test,
    }
    if args.val:
        result["val_subject_14"] = bench_val(detector, args.val)
    result["real_utdmhad_vs_kinect_sdk"] = bench_real(detector)
    result["speed"] = bench_speed(model, frames, args.repeats, args.flip_test)
    result["bench_wall_s"] = round(time.perf_counter() - start, 1)
    result["bench_cpu_s"] = round(time.process_time() - cpu, 1)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
