"""Benchmark of the shipped keypoint model; prints one JSON object.

``python scripts/bench_keypoints.py [--model models/keypoints.onnx] [--mp-python /work/mp-venv/bin/python]``

* ``real``: PCK@0.2 (torso: left shoulder -> right hip of the truth; the 12 limb joints; per
  joint and mean, on the joints LSP labels) on crops of every annotated person of
  ``real/images_gt`` (its box enlarged 1.25 x, clipped to the image, upscaled to a 256 px long
  side since LSP people are small), ``KeypointDetector.detect(crop)`` with no hint; beside it
  MediaPipe 0.10.21's pose model (``model_complexity=1``, static images) on the same crops,
  run in its own venv by ``scripts/bench_keypoints_mediapipe.py``; a person MediaPipe does not
  find counts as missed.
* ``synthetic``: PCK@0.2 and mean pixel error on the held-out renders of CMU val subjects
  03/17/29 (``build/kp_synth/val``, made by ``scripts/render_keypoint_shard.py``), person box
  given; error in pixels of those 192 x 256 renders, over the 12 limb joints and over all 24.
* ``latency_ms``: onnxruntime ``session.run`` median at 1 and 2 threads (batch 1).
* ``video``: ``detect_video`` frames/s on the real 1280 x 720 H.264 video, decoding included,
  2 threads; best of ``--repeats`` (the 2 cores are shared).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from videomocap.body import KEYPOINT_NAMES, data_root
from videomocap.detection import MODEL_PATH, KeypointDetector, PersonTracker
from videomocap.keypoint_model.data import LIMBS12, NAME_MAPS, keypoint_box, load_coco_people, load_synth_shard
from videomocap.keypoint_model.pck import mean_pixel_error, pck

REPO = Path(__file__).resolve().parent.parent


def real_crops(annotations: Path | None = None, split: str | None = None, long_side: int = 256
               ) -> tuple[list[np.ndarray], np.ndarray]:
    """Crops of the persons of ``annotations`` (default: real/images_gt) and their truth
    ``(N, 24, 3)`` in crop pixels."""
    annotations = annotations or data_root() / "real" / "images_gt" / "annotations.json"
    people = load_coco_people(annotations, NAME_MAPS["lsp"], split, "lsp")
    crops, truth = [], []
    for person in people:
        image = person.rgb()
        x0, y0, x1, y1 = person.box
        cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * 1.25, (y1 - y0) * 1.25
        a, b = int(max(0, round(cx - w / 2))), int(max(0, round(cy - h / 2)))
        c, d = int(min(image.shape[1], round(cx + w / 2))), int(min(image.shape[0], round(cy + h / 2)))
        crop = image[b:d, a:c]
        s = long_side / max(crop.shape[:2])
        crop = cv2.resize(
            crop, (max(1, round(crop.shape[1] * s)), max(1, round(crop.shape[0] * s))), interpolation=cv2.INTER_CUBIC
        )
        sx, sy = crop.shape[1] / (c - a), crop.shape[0] / (d - b)
        kp = person.keypoints.copy()
        kp[:, 0] = (kp[:, 0] - a + 0.5) * sx - 0.5
        kp[:, 1] = (kp[:, 1] - b + 0.5) * sy - 0.5
        kp[kp[:, 2] == 0, :2] = 0
        crops.append(crop)
        truth.append(kp)
    return crops, np.stack(truth)


def run_mediapipe(python: str, crops: list[np.ndarray]) -> dict:
    if not Path(python).exists():
        return {
            "error": f"{python} not found (STACK.md section 7: python3 -m venv /work/mp-venv && "
            "/work/mp-venv/bin/pip install mediapipe==0.10.21)"
        }
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp, "crops.npz"), Path(tmp, "mp.npz")
        np.savez(src, n=len(crops), **{f"crop_{i}": c for i, c in enumerate(crops)})
        script = REPO / "scripts" / "bench_keypoints_mediapipe.py"
        env = dict(os.environ, GLOG_minloglevel="3", TF_CPP_MIN_LOG_LEVEL="3")
        proc = subprocess.run([python, str(script), str(src), str(dst)], capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            return {"error": proc.stderr[-2000:]}
        out = np.load(dst)
        return {"keypoints": out["keypoints"], "ms_median": float(1000 * np.median(out["seconds"]))}


def latency(model: Path, threads: int, runs: int = 200) -> float:
    det = KeypointDetector(model, threads=threads)
    x = np.random.default_rng(0).uniform(0, 255, (1, 3, *det.input_hw)).astype(np.float32)
    for _ in range(20):
        det.session.run(None, {det.input_name: x})
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        det.session.run(None, {det.input_name: x})
        times.append(time.perf_counter() - t)
    return float(1000 * np.median(times))


def video_fps(model: Path, repeats: int, flip_test: bool = True) -> dict:
    """``detect`` frames/s on the real video (decoding included) and decode-only frames/s."""
    from videomocap.sources import open_source

    video = data_root() / "real" / "video" / "sports2d_demo" / "demo_1280x720_h264.mp4"
    best, decode_best, redetections, frames = 0.0, 0.0, 0, 0
    for _ in range(repeats):
        t = time.perf_counter()
        with open_source(video) as source:
            n = sum(1 for _ in source)
        decode_best = max(decode_best, n / (time.perf_counter() - t))
        det = KeypointDetector(model, threads=2, flip_test=flip_test)
        tracker = PersonTracker(det)
        t = time.perf_counter()
        frames = 0
        with open_source(video) as source:
            for frame in source:
                tracker.update(frame.color)
                frames += 1
        best = max(best, frames / (time.perf_counter() - t))
        redetections = tracker.redetections
    return {"file": str(video.relative_to(data_root())), "frames": frames, "detect_fps_best": round(best, 1),
            "decode_only_fps_best": round(decode_best, 1), "whole_frame_searches": redetections,
            "repeats": repeats, "threads": 2, "flip_test": flip_test, "load_avg_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(MODEL_PATH))
    parser.add_argument("--mp-python", default="/work/mp-venv/bin/python")
    parser.add_argument("--synth-val", default=str(REPO / "build" / "kp_synth" / "val"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--skip", default="", help="comma list of parts to skip: mediapipe,video,latency,synthetic")
    args = parser.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    model = Path(args.model)
    result: dict = {"model": str(model), "load_avg_1min_start": os.getloadavg()[0]}
    det = KeypointDetector(model, threads=2)
    if "val" not in skip:  # the selection set (real_train/lsp val), same protocol: flip test on / off
        crops, truth = real_crops(data_root() / "real_train" / "lsp" / "annotations.json", "val")
        result["val_lsp"] = {"set": "real_train/lsp val (selection set), crop = box x 1.25, 256 px"}
        for flip in (False, True):
            det.flip_test = flip
            pred = np.stack([det.detect(c) for c in crops])
            result["val_lsp"][f"flip_{str(flip).lower()}"] = pck(pred, truth)["mean"]
        det.flip_test = True
    crops, truth = real_crops()
    ours = np.stack([det.detect(c) for c in crops])
    result["real"] = {
        "set": "real/images_gt (LSP test, odd images), 500 persons, crop = box x 1.25, 256 px",
        "ours": pck(ours, truth),
    }
    if "mediapipe" not in skip:
        mp = run_mediapipe(args.mp_python, crops)
        if "error" in mp:
            result["real"]["mediapipe"] = {"error": mp["error"]}
        else:
            found = mp["keypoints"][:, LIMBS12, 2].max(axis=1) > 0
            result["real"]["mediapipe"] = {
                **pck(mp["keypoints"], truth),
                "persons_found": int(found.sum()),
                "ms_median_per_image": round(mp["ms_median"], 1),
                "version": "mediapipe 0.10.21, Pose(static_image_mode=True, model_complexity=1)",
            }
            gap = result["real"]["mediapipe"]["mean"] - result["real"]["ours"]["mean"]
            result["real"]["gap_points"] = round(gap, 2)
    if "synthetic" not in skip and Path(args.synth_val, "labels.npz").exists():
        people = load_synth_shard(args.synth_val)
        pred = np.stack([det.detect(p.rgb(), keypoint_box(p.keypoints)) for p in people])
        gt = np.stack([p.keypoints for p in people])
        result["synthetic"] = {
            "set": "renders of CMU val subjects 03/17/29 (192 x 256 crops), person box given",
            "n": len(people),
            "pck": pck(pred, gt)["mean"],
            "mean_px_error_limbs": round(mean_pixel_error(pred, gt, np.array(LIMBS12)), 2),
            "mean_px_error_all24": round(mean_pixel_error(pred, gt), 2),
        }
    if "latency" not in skip:
        result["latency_ms"] = {
            "input_hw": list(det.input_hw),
            "threads_1": round(latency(model, 1), 2),
            "threads_2": round(latency(model, 2), 2),
        }
    if "video" not in skip:
        result["video"] = video_fps(model, args.repeats)
        result["video_no_flip_test"] = video_fps(model, args.repeats, flip_test=False)
    result["joint_names"] = list(KEYPOINT_NAMES)
    result["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
