"""Benchmark the monocular capture: prints one JSON object.

Two splits of CMU clips (``--split``), each clip on a random skinned body seen by a random
webcam (``videomocap.synth``) at 30 fps, its first ``--frames`` frames:

- ``test`` (default, the figures to report): every clip of the held-out subjects 03, 17 and 29
  (neither the prior nor the keypoint model saw them; the shared data's "val" split);
- ``val`` (the set the fitter's settings are chosen on, ``--set NAME=VALUE``): clips of
  subjects the prior was built from (02, 05, 07, 09), walking, jumping, punching, bending,
  dance. Settings are never chosen on ``test``.

Keypoints are the body's projected landmarks with detector-like corruption (``corrupt``:
Gaussian noise scaled to the person's size, dropped and low-confidence points, left/right swaps
of limb pairs, occasional gross outliers); with ``--detector`` also the clip rendered to RGB
(``synthesize_clip``, cached in ``build/bench_capture/renders``) through the keypoint model, as
``capture`` runs it (with the prior and, unless ``--no-baseline``, without), and, for
comparison on the same render, ground truth + ``corrupt()``. Each
clip is fitted offline and live, with and without the prior; metrics over the 17 joints of
``metrics.METRIC_JOINTS`` in the camera frame: MPJPE after root alignment, PA-MPJPE,
acceleration error (mm/frame^2), foot skating (m/s of the feet while on the floor), the
fitter's speed (wall and CPU). Speed at 640x480 on the bundled sample: offline fps, live capture
end to end (decode + keypoint model + fit + online smoother + AMC write): steady fps, CPU ms
per frame over all threads, each frame's time from its read to its fit, the load average;
the file read as fast as the capture takes it (throughput: ``live``) and as a 30 fps webcam
delivers it (``live_camera``: frames dropped, latency); each the median of ``SPEED_RUNS`` runs.

    .venv/bin/python scripts/bench_capture.py [--split test|val] [--frames 120] [--clips 03_01,...]
        [--quick] [--no-baseline] [--no-speed | --speed-only] [--detector [--detector-only]]
        [--set NAME=VALUE ...] [--live-set ...] [--live-only] [--no-lift]
        [--real]  (also: the real video in ../shared/data/real/video, needs the detector)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only cost

import numpy as np  # noqa: E402

from videomocap.atomic import atomic_path  # noqa: E402
from videomocap.body import KEYPOINT_NAMES, Body, Shape, data_root  # noqa: E402
from videomocap.capture import LIVE_FLOOR_FRAMES, LIVE_LAG  # noqa: E402
from videomocap.errors import SourceError  # noqa: E402
from videomocap.fitting import contacts  # noqa: E402
from videomocap.fitting.monocular import (  # noqa: E402
    CAMERA_FROM_WORLD,
    FOOT_POINTS,
    LIVE_SETTINGS,
    SWAP,
    FitSettings,
    MonocularFitter,
    fit_clip,
    live_lift,
    one_blas_thread,
    person_height_px,
)
from videomocap.metrics import METRIC_JOINTS, acceleration_error, mpjpe, pa_mpjpe  # noqa: E402
from videomocap.skeleton import forward_kinematics, load_amc, load_asf  # noqa: E402
from videomocap.synth import cameras  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

# test: every clip of the held-out subjects 03, 17 and 29 (the shared data's "val" split: neither
# the prior nor the keypoint model saw them); the figures to report, never tuned on.
# val: clips of subjects the prior was built from (02, 05, 07, 09), a mix of motions: the set on
# which the fitter's settings are chosen.
SPLITS = {
    "test": (
        "03_01",
        "03_02",
        "03_03",
        "03_04",
        "17_03",
        "17_10",
        "29_01",
        "29_02",
        "29_03",
        "29_04",
        "29_14",
        "29_22",
    ),
    "val": ("02_01", "02_04", "02_05", "02_06", "05_02", "05_12", "07_05", "09_12"),
}
CLIPS = SPLITS["test"]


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
    start, start_cpu = time.perf_counter(), time.process_time()
    fit = fit_clip(keypoints, (cam.fx, cam.fy, cam.cx, cam.cy), case["fps"], use_prior=use_prior, **options)
    seconds = time.perf_counter() - start
    world = forward_kinematics(fit.skeleton, fit.dofs)
    metrics = evaluate(case, fit.camera_positions(), world, case["fps"], fit.skeleton)
    metrics["fitted_fraction"] = float(fit.fitted.mean())
    metrics["fps"] = len(keypoints) / seconds
    metrics["cpu_ms_per_frame"] = 1000 * (time.process_time() - start_cpu) / len(keypoints)
    return metrics, seconds


def run_live(
    case: dict,
    keypoints: np.ndarray,
    use_prior: bool,
    settings: FitSettings = LIVE_SETTINGS,
    floor_contacts: bool = False,
    lift: bool = True,
) -> dict:
    """Causal: one pass on the template skeleton, the causal lifter's landmarks (``lift``, when
    ``models/lifter_live.onnx`` is shipped), the online denoiser (lag 4) when the prior is on.
    Frames before the first fit hold the first fitted pose (as the live capture writes them).
    ``floor_contacts``: the fitter's causal contact rows once a floor is known (capture keeps
    them off: on val they cost accuracy, 02_01/02_04/05_12/07_05 MPJPE 73.6 -> 77.2 mm)."""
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
        settings,
    )
    denoiser = OnlineDenoiser(skeleton, case["fps"], prior, lag=LIVE_LAG) if prior else None
    lifting = live_lift(fitter, (cam.fx, cam.fy, cam.cx, cam.cy)) if lift else None
    out, latencies, cpu, fitted, feet, started = [], [], [], [], [], False
    limits = one_blas_thread()
    for t in range(len(keypoints)):
        start, start_cpu = time.perf_counter(), time.process_time()
        observed, lifted = lifting.step(keypoints[t]) if lifting is not None else (keypoints[t], None)
        r = fitter.fit(observed, lifted=lifted)
        fitted.append(r.fitted)
        if floor_contacts and r.fitted and fitter.floor is None:  # as capture: the floor after LIVE_FLOOR_FRAMES fits
            feet.append((r.landmarks @ CAMERA_FROM_WORLD)[list(FOOT_POINTS)])
            if len(feet) >= LIVE_FLOOR_FRAMES:
                fitter.set_floor(*contacts.estimate_floor(np.asarray(feet)))
        started = started or r.fitted
        if denoiser is not None and started:  # frames before the first fit: no pose (as capture)
            frame = denoiser.push(r.dofs if r.fitted else None, r.joint_confidence)
            if frame is not None:
                out.append(frame)
        else:
            out.append(r.dofs)
        latencies.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    if denoiser is not None:
        out.extend(denoiser.flush())
    limits.restore_original_limits()
    dofs = hold_gaps(np.asarray(out))
    camera_joints = forward_kinematics(skeleton, dofs) @ CAMERA_FROM_WORLD.T
    world = camera_joints @ CAMERA_FROM_WORLD  # roughly level; skating needs Y up only
    metrics = evaluate(case, camera_joints, world, case["fps"], skeleton)
    steady = np.asarray(latencies[10:]) if len(latencies) > 20 else np.asarray(latencies)
    metrics["fit_ms_median"] = 1000 * float(np.median(steady))
    metrics["fit_ms_p95"] = 1000 * float(np.percentile(steady, 95))
    metrics["fit_cpu_ms_mean"] = 1000 * float(np.mean(cpu))
    metrics["fit_cpu_ms_max"] = 1000 * float(np.max(cpu))
    metrics["fitted_fraction"] = float(np.mean(fitted))
    metrics["lag_frames"] = LIVE_LAG if denoiser is not None else 0
    metrics["latency_ms"] = metrics["fit_ms_median"] + 1000 * metrics["lag_frames"] / case["fps"]
    return metrics


def hold_gaps(dofs: np.ndarray) -> np.ndarray:
    """Rows with NaN take the last finite row before them (the first finite row at the start)."""
    dofs = np.array(dofs, dtype=np.float64)
    good = np.flatnonzero(np.isfinite(dofs).all(axis=1))
    if len(good) == 0:
        return np.zeros_like(dofs)
    source = good[np.clip(np.searchsorted(good, np.arange(len(dofs)), side="right") - 1, 0, None)]
    return dofs[source]


def live_speed(video: Path, tmp: Path, keypoints_in: Path | None = None, lift: bool = True,
               camera: bool = False) -> dict:
    """Live capture of ``video`` end to end (decode + keypoints + fit + online smoother + AMC
    write; the keypoint model unless ``keypoints_in``): steady frames/s from the first frame on
    (model loading excluded), the process's CPU time per frame (every thread: decoding, ONNX
    Runtime, the fit), and each frame's wall time from its read to its fit (``step_ms``).

    Unpaced (the file read as fast as the capture takes it) the figures are the throughput; the
    frames then wait for the fit, so ``step_ms`` includes a backlog. ``camera``: the file is
    read as a webcam delivers it, at its frame rate on a ``LiveSource`` thread that drops the
    oldest waiting frame when the capture is behind: ``dropped`` counts those, ``step_ms`` is
    then the latency a webcam user sees (the denoiser's lag aside), and ``fps`` the frames
    captured per second of video."""
    from videomocap.capture import capture
    from videomocap.sources import LiveSource, open_source

    spec = video
    if camera:
        inner = open_source(video)
        spec = LiveSource(inner, queue_size=2, pace=float(inner.fps or 30.0))
    summary = capture(spec, tmp / "live.amc", keypoints_in=keypoints_in, live=True, progress=False, lift=lift)
    steps = 1000 * np.asarray(summary.frame_seconds)
    out = {
        "video": video.name,
        "keypoints": "file" if keypoints_in else "keypoint model",
        "lifting": lift,
        "frames": summary.frames,
        "fitted": summary.fitted,
        "steady_fps": round(summary.frames / max(summary.loop_seconds, 1e-9), 2),
        "cpu_ms_per_frame": round(1000 * summary.loop_cpu_seconds / max(summary.frames, 1), 2),
        "step_ms_median": round(float(np.median(steps)), 2),
        "step_ms_p95": round(float(np.percentile(steps, 95)), 2),
        "step_ms_max": round(float(steps.max()), 2),
        "load_average": round(os.getloadavg()[0], 2),
    }
    if camera:
        out["camera_fps"] = spec.pace
        out["dropped"] = summary.dropped
    return out


def speed_on_sample(tmp: Path, lift: bool = True) -> dict:
    """Whole-pipeline speed at 640x480 on the bundled sample: offline (keypoints from its file),
    live with its keypoints file and live with the keypoint model (``live_speed``); ``lift``:
    with the lifting networks (``--no-lift``: without)."""
    from videomocap.capture import capture

    data = Path(__file__).resolve().parents[1] / "videomocap" / "data"
    start = time.perf_counter()
    summary = capture(
        data / "sample.mp4", tmp / "offline.amc", keypoints_in=data / "sample.keypoints.json", progress=False,
        lift=lift,
    )
    out = {
        "offline": {
            "frames": summary.frames,
            "fps": round(summary.frames / (time.perf_counter() - start), 2),
            "fitted": summary.fitted,
        }
    }
    out["live_keypoints_file"] = live_speed(data / "sample.mp4", tmp, data / "sample.keypoints.json", lift)
    try:
        out["live"] = median_run(lambda: live_speed(data / "sample.mp4", tmp, lift=lift))
        out["live_camera"] = median_run(lambda: live_speed(data / "sample.mp4", tmp, lift=lift, camera=True))
    except SourceError as error:  # no keypoint model (onnxruntime not installed)
        out["live"] = {"skipped": str(error)}
    return out


SPEED_RUNS = 5  # the machine's speed varies by half between runs minutes apart: report the median


def median_run(run, runs: int = SPEED_RUNS) -> dict:
    """``run()`` (a ``live_speed``) ``runs`` times: the run with the median ``steady_fps``, with
    every run's ``steady_fps`` (and ``dropped``, for a camera) beside it."""
    results = sorted((run() for _ in range(runs)), key=lambda r: r["steady_fps"])
    out = dict(results[len(results) // 2])
    out["steady_fps_runs"] = [r["steady_fps"] for r in results]
    if "dropped" in out:
        out["dropped_runs"] = [r["dropped"] for r in results]
    return out


def real_video(tmp: Path) -> dict:
    """The real video (sports2d demo, 1280x720, 30 fps) through the keypoint model: fps, the
    fraction fitted, jitter (mean joint acceleration, mm/frame^2, camera frame) and bone-length
    stability (the skeleton is fixed per clip: the spread of the joints JSON's bone lengths)."""
    from videomocap.capture import capture
    from videomocap.viewer.joints_json import read_joints_json

    video = data_root() / "real" / "video" / "sports2d_demo" / "demo_1280x720_h264.mp4"
    try:
        summary = capture(
            video,
            tmp / "real.amc",
            joints=tmp / "real.json",
            keypoints=tmp / "real_keypoints.json",
            overlay=tmp / "real.mp4",
            progress=False,
        )
    except SourceError as error:
        return {"skipped": str(error)}
    boxes = REPO / "scripts" / "data" / "sports2d_demo_persons.json"
    on_person = tracked_on_person(tmp / "real_keypoints.json", boxes)
    # the user's choice: the keypoint model alone, told to follow the man (his box in frame 0)
    from videomocap.detection import run_detect

    man = json.loads(boxes.read_text())["frames"]["0"][0]
    run_detect(video, tmp / "real_keypoints_man.json", person=tuple(man))
    on_person["given_the_man"] = tracked_on_person(tmp / "real_keypoints_man.json", boxes)["followed"]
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
        "on_person": on_person,
        "overlay": str(tmp / "real.mp4"),
    }


def tracked_on_person(keypoints_json: Path, boxes_json: Path, min_confidence: float = 0.2) -> dict:
    """Which target the tracker followed, on the frames whose persons were boxed by eye
    (``boxes_json``): a frame counts as on a person when the median of its keypoints (those
    with confidence >= ``min_confidence``) lies in one of the boxes, grown by 20 %;
    ``followed`` names that person per frame (the boxes' ``who``), or "off"."""
    frames = {f["index"]: np.asarray(f["keypoints"], float) for f in json.loads(keypoints_json.read_text())["frames"]}
    document = json.loads(boxes_json.read_text())
    labelled, who = document["frames"], document.get("who", {})
    off, followed = [], {}
    for index, boxes in sorted(labelled.items(), key=lambda item: int(item[0])):
        kp = frames.get(int(index))
        good = kp[kp[:, 2] >= min_confidence, :2] if kp is not None else np.zeros((0, 2))
        x, y = np.median(good, axis=0) if len(good) else (np.nan, np.nan)
        names = {i: name for name, i in who.get(index, {}).items()}
        hits = [
            i
            for i, (x0, y0, x1, y1) in enumerate(boxes)
            if abs(x - (x0 + x1) / 2) <= 0.6 * (x1 - x0) and abs(y - (y0 + y1) / 2) <= 0.6 * (y1 - y0)
        ]
        if not hits:
            off.append(int(index))
        followed[index] = names.get(hits[0], f"box {hits[0]}") if hits else "off"
    return {
        "frames_checked": len(labelled),
        "on_a_person": len(labelled) - len(off),
        "frames_off": off,
        "followed": followed,
        "boxes": str(boxes_json.relative_to(REPO)),
    }


RENDERS = Path("build/bench_capture/renders")


def rendered_case(clip: str, seed: int, frames: int) -> dict:
    """``synthetic_case`` for a clip rendered to RGB (``videomocap.synth.synthesize_clip``: a
    random skinned, dressed body in front of a random background, 640x480, 30 fps), cached in
    ``RENDERS``; plus ``video`` (its rgb.mp4) and ``pixels`` from its annotations."""
    from videomocap.synth.clip import synthesize_clip

    subject = clip.split("_")[0]
    cmu = data_root() / "cmu"
    asf, amc = cmu / subject / f"{subject}.asf.gz", cmu / subject / f"{clip}.amc.gz"
    folder = RENDERS / f"{clip}_s{seed}_f{frames}"
    if not (folder / "annotations.json").exists():
        synthesize_clip(asf, amc, folder, every=4, seed=seed, video=True, max_frames=frames)
    document = json.loads((folder / "annotations.json").read_text())
    images = [im for im in document["images"] if im.get("modality", "rgb") == "rgb"]
    by_image = {a["image_id"]: a for a in document["annotations"]}
    skeleton = load_asf(asf)
    motion = load_amc(amc, skeleton).grounded()
    dofs = motion.dofs[[im["frame_index"] for im in images]]
    c = images[0]["camera"]
    camera = cameras.Camera(
        c["width"],
        c["height"],
        c["fx"],
        c["fy"],
        c["cx"],
        c["cy"],
        np.asarray(c["R_world_to_camera"]),
        np.asarray(c["t_world_to_camera"]),
        kind=c["kind"],
    )
    return {
        "skeleton": skeleton,
        "dofs": dofs,
        "camera": camera,
        "pixels": np.array([by_image[im["id"]]["keypoints_2d_all"] for im in images], dtype=np.float64),
        "joints_camera": camera.to_camera(forward_kinematics(skeleton, dofs)),
        "fps": motion.fps / 4,
        "rng": np.random.default_rng(seed),
        "video": folder / "rgb.mp4",
    }


def keypoint_error(detected: np.ndarray, pixels: np.ndarray) -> float:
    """The keypoint model's tracked 2D error on a render: the mean over frames and the 17
    COCO points of the distance to the truth, as a fraction of the person's height in the
    truth (``person_height_px``)."""
    truth = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], axis=-1)
    height = np.array([person_height_px(t, 0.0) for t in truth])
    error = np.linalg.norm(detected[:, :17, :2] - pixels[:, :17], axis=-1)
    return float(np.mean(error.mean(axis=1) / height))


def detected_keypoints(video: Path) -> np.ndarray:
    """The keypoint model on every frame of ``video`` (as ``capture`` runs it): ``(T, 24, 3)``;
    cached beside the video under the sha256 of the model and of ``videomocap/detection.py``
    (a new model or new tracking code is run again)."""
    from videomocap import detection
    from videomocap.capture import make_detector
    from videomocap.prior.model import sha256
    from videomocap.sources import open_source

    cache = video.parent / f"keypoints_{sha256(detection.MODEL_PATH)[:16]}_{sha256(detection.__file__)[:8]}.npy"
    if cache.exists():
        return np.load(cache)
    detector = make_detector()
    with open_source(video) as source:
        keypoints = np.array([detector(frame.color) for frame in source])
    with atomic_path(cache, suffix=".npy") as tmp:
        np.save(tmp, keypoints)
    return keypoints


def mean_over(rows: list[dict]) -> dict:
    keys = rows[0].keys()
    return {k: round(float(np.mean([r[k] for r in rows])), 3) for k in keys}


def parse_settings(pairs: list[str], base: FitSettings) -> FitSettings:
    """``["pose_weight=0.5", ...]`` applied to ``base`` (types from the field's default)."""
    changes = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        if not hasattr(base, name):
            raise SystemExit(f"--set: FitSettings has no {name!r}")
        kind = type(getattr(base, name))
        changes[name] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
    return replace(base, **changes)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--split",
        choices=sorted(SPLITS),
        default="test",
        help="test: the held-out subjects (report these); val: train subjects (tune on these)",
    )
    parser.add_argument("--clips", default=None, help="comma-separated clips instead of the split's")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="offline only, no live runs")
    parser.add_argument("--no-baseline", action="store_true", help="no --no-prior runs (tuning)")
    parser.add_argument("--no-speed", action="store_true", help="skip the speed runs on the sample")
    parser.add_argument("--clean", action="store_true", help="also fit uncorrupted keypoints")
    parser.add_argument(
        "--detector",
        action="store_true",
        help="also the clips rendered to RGB through the keypoint model (and, on the same renders, "
        "ground truth + corrupt())",
    )
    parser.add_argument(
        "--detector-only", action="store_true", help="with --detector: only the rendered clips through the model"
    )
    parser.add_argument("--real", action="store_true", help="also the real video (needs the keypoint model)")
    parser.add_argument("--no-lift", action="store_true", help="fits (offline and live) without the lifting networks")
    parser.add_argument("--live-only", action="store_true", help="live runs only (latency), no offline fits")
    parser.add_argument("--speed-only", action="store_true", help="only the speed runs on the sample (no clips)")
    parser.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="offline FitSettings override (repeatable)"
    )
    parser.add_argument(
        "--live-set", action="append", default=[], metavar="NAME=VALUE", help="live FitSettings override (repeatable)"
    )
    args = parser.parse_args(argv)
    lift = not args.no_lift
    if args.detector_only and not args.detector:
        parser.error("--detector-only needs --detector")
    clips = args.clips.split(",") if args.clips else list(SPLITS[args.split])
    if args.speed_only:
        if args.no_speed:
            parser.error("--speed-only and --no-speed exclude each other")
        clips = []
    offline_settings = parse_settings(args.set, FitSettings())
    live_settings = parse_settings(args.live_set, LIVE_SETTINGS)
    report: dict = {
        "split": "custom" if args.clips else args.split,
        "clips": clips,
        "frames": args.frames,
        "seed": args.seed,
        "settings_changed": {"offline": args.set, "live": args.live_set},
        "lifting": lift,
        "keypoints": "the keypoint model on the rendered clips"
        if args.detector_only
        else "synthetic ground truth + corrupt() noise (rgb_detector rows: the keypoint model on the renders)",
        "per_clip": {},
    }
    if args.detector:
        from videomocap.detection import MODEL_PATH
        from videomocap.prior.model import sha256

        report["keypoint_model_sha256"] = sha256(MODEL_PATH)
    rows: dict[str, list[dict]] = {}
    keypoint_errors: dict[str, float] = {}
    for clip in clips:
        seed = args.seed + int(clip.replace("_", ""))  # a clip's body and camera do not depend on the list
        entry = {}
        if not args.detector_only:  # the ground-truth rows (the renders draw their own body and camera)
            case = synthetic_case(clip, seed, args.frames)
            keypoints = corrupt(case["pixels"], case["rng"])
            for label, prior in (("prior", True), ("no_prior", False)):
                if not prior and args.no_baseline:
                    continue
                if not args.live_only:
                    entry[f"offline_{label}"], _ = run_offline(
                        case, keypoints, prior, settings=offline_settings, lift=lift
                    )
                if not args.quick:
                    entry[f"live_{label}"] = run_live(case, keypoints, prior, live_settings, lift=lift)
            if args.clean:
                clean = np.concatenate([case["pixels"], np.ones(case["pixels"].shape[:2] + (1,))], -1)
                entry["offline_prior_clean"], _ = run_offline(case, clean, True, settings=offline_settings, lift=lift)
        if args.detector:
            rendered = rendered_case(clip, seed, args.frames)
            detected = detected_keypoints(rendered["video"])
            keypoint_errors[clip] = round(keypoint_error(detected, rendered["pixels"]), 4)
            if not args.live_only:
                entry["rgb_detector_offline_prior"], _ = run_offline(
                    rendered, detected, True, settings=offline_settings, lift=lift
                )
            if not args.no_baseline and not args.live_only:
                entry["rgb_detector_offline_no_prior"], _ = run_offline(
                    rendered, detected, False, settings=offline_settings, lift=lift
                )
            if not args.detector_only and not args.live_only:
                entry["rgb_truth_corrupt_offline_prior"], _ = run_offline(
                    rendered, corrupt(rendered["pixels"], rendered["rng"]), True, settings=offline_settings, lift=lift
                )
            if not args.quick:
                entry["rgb_detector_live_prior"] = run_live(rendered, detected, True, live_settings, lift=lift)
                if not args.no_baseline:
                    entry["rgb_detector_live_no_prior"] = run_live(rendered, detected, False, live_settings, lift=lift)
        report["per_clip"][clip] = {k: {m: round(v, 3) for m, v in d.items()} for k, d in entry.items()}
        for k, d in entry.items():
            rows.setdefault(k, []).append(d)
        print(clip, json.dumps(report["per_clip"][clip]), file=sys.stderr, flush=True)
    report["mean"] = {k: mean_over(v) for k, v in rows.items()}
    if keypoint_errors:
        report["keypoint_error_2d_of_height"] = {
            "per_clip": keypoint_errors,
            "mean": round(float(np.mean(list(keypoint_errors.values()))), 4),
        }
    report["worst_clip_pa_mpjpe_mm"] = {k: round(max(r["pa_mpjpe_mm"] for r in v), 3) for k, v in rows.items()}
    report["clips_over_60mm"] = {k: sum(r["pa_mpjpe_mm"] > 60 for r in v) for k, v in rows.items()}
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_speed:
            report["speed_640x480_sample"] = speed_on_sample(Path(tmp), lift)
        if args.real:
            keep = Path("build")
            keep.mkdir(exist_ok=True)
            report["real_video"] = real_video(keep)
    report["load_average"] = os.getloadavg()[0]
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
