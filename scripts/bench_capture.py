"""Benchmark the monocular capture: prints one JSON object.

Held-out renders: CMU clips of the val subjects (03, 17, 29; neither the prior nor the keypoint
model saw them), each on a random skinned body seen by a random webcam (``videomocap.synth``),
at 30 fps. Keypoints are the body's projected landmarks with detector-like corruption
(``corrupt``: Gaussian noise scaled to the person's size, dropped and low-confidence points,
left/right swaps of limb pairs, occasional gross outliers) -- and, once ``videomocap.detection``
has a model, the real detector on the rendered frames. Each clip is fitted offline and live,
with and without the prior; metrics over the 17 joints of ``metrics.METRIC_JOINTS`` in the
camera frame: MPJPE after root alignment, PA-MPJPE, acceleration error (mm/frame^2), foot
skating (m/s of the feet while on the floor) and the fitter's speed.

    .venv/bin/python scripts/bench_capture.py [--frames 120] [--clips 03_01,17_03,...] [--quick]
        [--real]  (also: the real video in ../shared/data/real/video, needs the detector)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only cost

import numpy as np  # noqa: E402

from videomocap.body import KEYPOINT_NAMES, Body, Shape, data_root  # noqa: E402
from videomocap.capture import LIVE_LAG  # noqa: E402
from videomocap.fitting import contacts  # noqa: E402
from videomocap.fitting.monocular import (  # noqa: E402
    CAMERA_FROM_WORLD,
    LIVE_SETTINGS,
    SWAP,
    MonocularFitter,
    fit_clip,
    person_height_px,
)
from videomocap.metrics import METRIC_JOINTS, acceleration_error, mpjpe, pa_mpjpe  # noqa: E402
from videomocap.skeleton import forward_kinematics, load_amc, load_asf  # noqa: E402
from videomocap.synth import cameras  # noqa: E402

CLIPS = ("03_01", "17_03", "17_10", "29_02", "29_03")


def synthetic_case(clip: str, seed: int, frames: int, fps: float = 30.0) -> dict:
    """A held-out clip at ``fps`` seen by a random webcam: truth and clean keypoints."""
    subject = clip.split("_")[0]
    cmu = data_root() / "cmu"
    skeleton = load_asf(cmu / subject / f"{subject}.asf.gz")
    motion = load_amc(cmu / subject / f"{clip}.amc.gz", skeleton).grounded()
    step = max(1, int(round(motion.fps / fps)))
    dofs = motion.dofs[::step][:frames]
    rng = np.random.default_rng(seed)
    body = Body.from_skeleton(skeleton, Shape.random(rng))
    landmarks = body.landmarks(dofs)
    camera = cameras.webcam(rng, landmarks.reshape(-1, 3).mean(0))
    for _ in range(60):  # back off until the whole clip is in view (as synth.clip_camera)
        pixels = camera.project(camera.to_camera(landmarks))
        if (
            (pixels[..., 0] > 10).all()
            and (pixels[..., 0] < 630).all()
            and (pixels[..., 1] > 10).all()
            and (pixels[..., 1] < 470).all()
        ):
            break
        position = camera.position - camera.rotation[2] * 0.25
        camera = cameras.Camera(
            640,
            480,
            camera.fx,
            camera.fy,
            camera.cx,
            camera.cy,
            camera.rotation,
            -camera.rotation @ position,
            kind="webcam",
        )
    pixels = camera.project(camera.to_camera(landmarks))
    joints = camera.to_camera(forward_kinematics(skeleton, dofs))
    return {
        "skeleton": skeleton,
        "dofs": dofs,
        "camera": camera,
        "pixels": pixels,
        "joints_camera": joints,
        "fps": motion.fps / step,
        "rng": rng,
    }


def corrupt(
    pixels: np.ndarray,
    rng: np.random.Generator,
    *,
    noise: float = 0.015,
    drop: float = 0.05,
    swap: float = 0.03,
    outlier: float = 0.01,
) -> np.ndarray:
    """Detector-like keypoints ``(T, K, 3)`` from clean pixels ``(T, K, 2)``: Gaussian noise of
    ``noise`` x person height (half of it shared by a frame's points), ``drop`` of the points
    missing, confidences 0.4-1 falling with the error, ``swap`` of the frames with one limb pair
    swapped, ``outlier`` of the points thrown 10-30 % of the height away."""
    T, K, _ = pixels.shape
    height = np.array([person_height_px(np.c_[p, np.ones(K)], 0.0) for p in pixels])[:, None, None]
    error = rng.normal(0, noise, (T, K, 2)) * height + 0.5 * rng.normal(0, noise, (T, 1, 2)) * height
    out = np.concatenate([pixels + error, np.ones((T, K, 1))], axis=-1)
    out[..., 2] = np.clip(
        1.0 - np.linalg.norm(error, axis=-1) / height[..., 0] * 10 + rng.normal(0, 0.1, (T, K)), 0.4, 1.0
    )
    wild = rng.random((T, K)) < outlier
    direction = rng.normal(size=(T, K, 2))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    out[..., :2] += wild[..., None] * direction * rng.uniform(0.1, 0.3, (T, K, 1)) * height
    for t in np.flatnonzero(rng.random(T) < swap):
        pairs = [(k, int(SWAP[k])) for k in range(K) if SWAP[k] > k and "_" in KEYPOINT_NAMES[k]]
        a, b = pairs[rng.integers(len(pairs))]
        out[t, [a, b]] = out[t, [b, a]]
    out[rng.random((T, K)) < drop] = 0.0
    return out


def evaluate(case: dict, fitted_camera_joints: np.ndarray, world_positions: np.ndarray, fps: float, skeleton) -> dict:
    idx_fit = [skeleton.index(n) for n in METRIC_JOINTS]
    idx_gt = [case["skeleton"].index(n) for n in METRIC_JOINTS]
    predicted, target = fitted_camera_joints[:, idx_fit], case["joints_camera"][:, idx_gt]
    feet = tuple(skeleton.index(n) for n in ("lfoot", "rfoot", "ltoes", "rtoes"))
    gt_world = forward_kinematics(case["skeleton"], case["dofs"])
    gt_feet = tuple(case["skeleton"].index(n) for n in ("lfoot", "rfoot", "ltoes", "rtoes"))
    return {
        "mpjpe_root_mm": 1000 * mpjpe(predicted, target, root_relative=True),
        "pa_mpjpe_mm": 1000 * pa_mpjpe(predicted, target),
        "accel_error_mm": 1000 * acceleration_error(predicted, target),
        "foot_skating_m_s": contacts.foot_skating(world_positions, fps, feet),
        "foot_skating_truth_m_s": contacts.foot_skating(gt_world, fps, gt_feet),
    }


def run_offline(case: dict, keypoints: np.ndarray, use_prior: bool, **options) -> tuple[dict, float]:
    cam = case["camera"]
    start = time.perf_counter()
    fit = fit_clip(keypoints, (cam.fx, cam.fy, cam.cx, cam.cy), case["fps"], use_prior=use_prior, **options)
    seconds = time.perf_counter() - start
    world = forward_kinematics(fit.skeleton, fit.dofs)
    metrics = evaluate(case, fit.camera_positions(), world, case["fps"], fit.skeleton)
    metrics["fitted_fraction"] = float(fit.fitted.mean())
    metrics["fps"] = len(keypoints) / seconds
    return metrics, seconds


def run_live(case: dict, keypoints: np.ndarray, use_prior: bool) -> dict:
    """Causal: one pass on the template skeleton, the online denoiser (lag 4) when the prior is on."""
    from videomocap.fitting import bones
    from videomocap.prior import OnlineDenoiser, load_default

    cam = case["camera"]
    skeleton = bones.template_skeleton(1.70)
    prior = load_default() if use_prior else None
    fitter = MonocularFitter(
        Body.from_skeleton(skeleton),
        (cam.fx, cam.fy, cam.cx, cam.cy),
        case["fps"],
        prior.bind(skeleton) if prior else None,
        LIVE_SETTINGS,
    )
    denoiser = OnlineDenoiser(skeleton, case["fps"], prior, lag=LIVE_LAG) if prior else None
    out, latencies = [], []
    for t in range(len(keypoints)):
        start = time.perf_counter()
        r = fitter.fit(keypoints[t])
        if denoiser is not None:
            frame = denoiser.push(r.dofs if r.fitted else None, r.joint_confidence)
            if frame is not None:
                out.append(frame)
        else:
            out.append(r.dofs)
        latencies.append(time.perf_counter() - start)
    if denoiser is not None:
        out.extend(denoiser.flush())
    dofs = np.asarray(out)
    dofs = np.where(np.isfinite(dofs), dofs, 0.0)
    camera_joints = forward_kinematics(skeleton, dofs) @ CAMERA_FROM_WORLD.T
    world = camera_joints @ CAMERA_FROM_WORLD  # roughly level; skating needs Y up only
    metrics = evaluate(case, camera_joints, world, case["fps"], skeleton)
    steady = np.asarray(latencies[10:]) if len(latencies) > 20 else np.asarray(latencies)
    metrics["fit_ms_median"] = 1000 * float(np.median(steady))
    metrics["fit_ms_p95"] = 1000 * float(np.percentile(steady, 95))
    metrics["lag_frames"] = LIVE_LAG if denoiser is not None else 0
    metrics["latency_ms"] = metrics["fit_ms_median"] + 1000 * metrics["lag_frames"] / case["fps"]
    return metrics


def speed_on_sample(tmp: Path) -> dict:
    """Whole-pipeline speed at 640x480 on the bundled sample (decode + fit + write; keypoints
    from its file, so the keypoint model's time is not in it): offline and live frames/s."""
    from videomocap.capture import capture

    data = Path(__file__).resolve().parents[1] / "videomocap" / "data"
    out = {}
    for live in (False, True):
        summary = capture(
            data / "sample.mp4",
            tmp / f"speed_{live}.amc",
            keypoints_in=data / "sample.keypoints.json",
            live=live,
            progress=False,
        )
        out["live" if live else "offline"] = {
            "frames": summary.frames,
            "fps": round(summary.fps, 2),
            "fitted": summary.fitted,
        }
        if live:  # frames/s once running (model loading and the body's set-up excluded)
            out["live"]["steady_fps"] = round((summary.frames - 1) / max(summary.loop_seconds, 1e-9), 2)
    return out


def real_video(tmp: Path) -> dict:
    """The real video (sports2d demo, 1280x720, 30 fps) through the keypoint model: fps, the
    fraction fitted, jitter (mean joint acceleration, mm/frame^2, camera frame) and bone-length
    stability (the skeleton is fixed per clip: the spread of the joints JSON's bone lengths)."""
    from videomocap.capture import capture
    from videomocap.errors import SourceError
    from videomocap.viewer.joints_json import read_joints_json

    video = data_root() / "real" / "video" / "sports2d_demo" / "demo_1280x720_h264.mp4"
    try:
        summary = capture(video, tmp / "real.amc", joints=tmp / "real.json", overlay=tmp / "real.mp4", progress=False)
    except SourceError as error:
        return {"skipped": str(error)}
    track = read_joints_json(tmp / "real.json")
    positions = track.positions
    accel = np.linalg.norm(positions[2:] - 2 * positions[1:-1] + positions[:-2], axis=-1)
    parents = np.asarray(track.parents)
    lengths = np.linalg.norm(positions[:, 1:] - positions[:, parents[1:]], axis=-1)
    return {
        "frames": summary.frames,
        "fps": round(summary.fps, 2),
        "fitted_fraction": summary.fitted / summary.frames,
        "jitter_mm": round(1000 * float(np.nanmean(accel)), 2),
        "bone_length_std_mm": round(1000 * float(np.nanmax(np.nanstd(lengths, axis=0))), 3),
        "overlay": str(tmp / "real.mp4"),
    }


def mean_over(rows: list[dict]) -> dict:
    keys = rows[0].keys()
    return {k: round(float(np.mean([r[k] for r in rows])), 3) for k in keys}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--clips", default=",".join(CLIPS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="offline only, no live runs")
    parser.add_argument("--clean", action="store_true", help="also fit uncorrupted keypoints")
    parser.add_argument("--real", action="store_true", help="also the real video (needs the keypoint model)")
    parser.add_argument("--live-only", action="store_true", help="live runs only (latency), no offline")
    args = parser.parse_args(argv)
    report: dict = {
        "clips": args.clips.split(","),
        "frames": args.frames,
        "seed": args.seed,
        "keypoints": "synthetic ground truth + corrupt() noise",
        "per_clip": {},
    }
    rows: dict[str, list[dict]] = {}
    for n, clip in enumerate(args.clips.split(",")):
        case = synthetic_case(clip, args.seed + n, args.frames)
        keypoints = corrupt(case["pixels"], case["rng"])
        entry = {}
        for label, prior in (("prior", True), ("no_prior", False)):
            if not args.live_only:
                entry[f"offline_{label}"], _ = run_offline(case, keypoints, prior)
            if not args.quick:
                entry[f"live_{label}"] = run_live(case, keypoints, prior)
        if args.clean:
            clean = np.concatenate([case["pixels"], np.ones(case["pixels"].shape[:2] + (1,))], -1)
            entry["offline_prior_clean"], _ = run_offline(case, clean, True)
        report["per_clip"][clip] = {k: {m: round(v, 3) for m, v in d.items()} for k, d in entry.items()}
        for k, d in entry.items():
            rows.setdefault(k, []).append(d)
        print(clip, json.dumps(report["per_clip"][clip]), file=sys.stderr)
    report["mean"] = {k: mean_over(v) for k, v in rows.items()}
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        report["speed_640x480_sample"] = speed_on_sample(Path(tmp))
        if args.real:
            keep = Path("build")
            keep.mkdir(exist_ok=True)
            report["real_video"] = real_video(keep)
    report["load_average"] = os.getloadavg()[0]
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
