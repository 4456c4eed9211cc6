"""Benchmark the batch engines: clips/min and frames/s of ``videomocap batch`` on the local
engine and on Ray with 1 and 2 workers, the per-stage costs of a capture, and ``prior build``
on the shared CMU clips under both engines. Prints one JSON object.

    .venv/bin/python scripts/bench_batch.py            # about 10-15 minutes on 2 shared cores
    .venv/bin/python scripts/bench_batch.py --quick    # fewer clips and prior clips

Inputs: ``--clips`` H.264 videos (320 x 240, ``--frames`` frames at 30 fps) rendered once by the
project's synth tool from the bundled CMU clip (two renders, copied), each with its renderer's
true keypoints beside it. Each engine runs three batches: capture on the true keypoints (no
keypoint model), capture with the shipped model (when ``models/keypoints.onnx`` exists), and
decode only. Times are wall seconds from the first task to the last line of the manifest;
starting the engine (Ray: the cluster) is reported apart. This machine's 2 cores are shared:
the load average is recorded, and CPU seconds per clip are given beside the wall times.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ASF = REPO / "videomocap" / "data" / "07.asf.gz"
AMC = REPO / "videomocap" / "data" / "07_01.amc.gz"


def make_inputs(root: Path, clips: int, frames: int) -> Path:
    from videomocap.synth.clip import synthesize_clip

    inputs = root / "inputs"
    if inputs.exists() and len(list(inputs.glob("*.mp4"))) == clips:
        return inputs
    shutil.rmtree(inputs, ignore_errors=True)
    inputs.mkdir(parents=True)
    for seed in (0, 1):
        synthesize_clip(ASF, AMC, root / f"render{seed}", every=4, seed=seed, video=True, width=320, height=240,
                        max_frames=frames)
    for k in range(clips):
        shutil.copy(root / f"render{k % 2}" / "rgb.mp4", inputs / f"clip{k:02d}.mp4")
        shutil.copy(root / f"render{k % 2}" / "annotations.json", inputs / f"clip{k:02d}.annotations.json")
    return inputs


def run(inputs: Path, out: Path, task: str, engine, options: dict) -> dict:
    from videomocap.batch import run_batch

    shutil.rmtree(out, ignore_errors=True)
    summary = run_batch([str(inputs)], out, task=task, options=options, engine=engine, progress=False)
    if summary.failed:
        raise RuntimeError(f"{task}: {summary.failures}")
    return {"clips": summary.ok, "frames": summary.frames, "seconds": round(summary.seconds, 2),
            "clips_per_min": round(summary.clips_per_min, 2), "frames_per_s": round(summary.frames_per_s, 2),
            "worker_cpu_s_per_clip": round(summary.cpu_s / max(1, summary.ok), 3)}


def stage_costs(root: Path, frames: int) -> dict:
    """Per-stage CPU costs of one capture in this process with one thread: decode (640 x 480 H.264
    and 320 x 240), keypoint detection (when the model exists), the fit without the prior, and
    what the prior adds; the fit's fixed cost and cost per frame from two clip lengths."""
    from videomocap.capture import capture
    from videomocap.engines.tasks import decode_item
    from videomocap.synth.clip import synthesize_clip

    costs: dict = {}
    big = root / "render640"
    if not (big / "rgb.mp4").exists():
        synthesize_clip(ASF, AMC, big, every=4, seed=2, video=True, width=640, height=480, max_frames=frames)
    for name, video in (("decode_640x480", big / "rgb.mp4"), ("decode_320x240", root / "render0" / "rgb.mp4")):
        best = min(_timed(lambda v=video: decode_item({"input": str(v), "outputs": {"frames": str(root / "d.json")}},
                                                    {})) for _ in range(3))
        n = json.loads((root / "d.json").read_text())["frames"]
        costs[f"{name}_cpu_ms_per_frame"] = round(1000 * best / n, 3)
    model = REPO / "models" / "keypoints.onnx"
    if model.exists():
        import cv2

        from videomocap import detection

        detector = detection.KeypointDetector(threads=1)
        image = cv2.imread(str(sorted((big / "rgb").glob("*.jpg"))[0]))[..., ::-1].copy()
        box = detection.box_from_keypoints(detector.detect(image))
        search = min(_timed(lambda: detector.detect(image)) for _ in range(10))
        tracked = min(_timed(lambda: detector.detect(image, box)) for _ in range(20))
        costs["detection_tracked_cpu_ms_per_frame"] = round(1000 * tracked, 2)
        costs["detection_search_cpu_ms_per_frame_640x480"] = round(1000 * search, 2)
    else:
        costs["detection_tracked_cpu_ms_per_frame"] = None
        costs["detection_note"] = "models/keypoints.onnx absent; STACK.md section 6: SimCC 3.0-3.9 ms per crop in ORT"
    video, truth = root / "render0" / "rgb.mp4", root / "render0" / "annotations.json"
    out = root / "stage"
    out.mkdir(exist_ok=True)
    fit = {}
    for use_prior in (False, True):
        for n in (10, frames):
            fit[(use_prior, n)] = min(_timed(lambda n=n, p=use_prior: capture(
                video, out / "c.amc", joints=out / "c.json", keypoints_in=truth, use_prior=p, progress=False,
                max_frames=n)) for _ in range(2))
    per_frame = (fit[(False, frames)] - fit[(False, 10)]) / (frames - 10)
    costs["fit_fixed_cpu_s_per_clip"] = round(fit[(False, 10)] - 10 * per_frame, 3)
    costs["fit_cpu_ms_per_frame"] = round(1000 * per_frame, 2)
    prior_per_frame = ((fit[(True, frames)] - fit[(False, frames)]) - (fit[(True, 10)] - fit[(False, 10)])) \
        / (frames - 10)
    costs["prior_fixed_cpu_s_per_clip"] = round(fit[(True, 10)] - fit[(False, 10)] - 10 * prior_per_frame, 3)
    costs["prior_cpu_ms_per_frame"] = round(1000 * prior_per_frame, 2)
    costs["capture_cpu_s_per_clip"] = {f"{n}_frames{'_prior' if p else ''}": round(s, 3) for (p, n), s in fit.items()}
    return costs


def _timed(call) -> float:
    """CPU seconds of this process (all threads) in ``call()``: what a dedicated core would
    take, whatever else shares the machine."""
    start = time.process_time()
    call()
    return time.process_time() - start


def prior_build(engines: dict, quick: bool) -> dict:
    """``prior build``'s two halves on the shared CMU train clips: the per-clip statistics (the
    builder's own sequential loop, then each engine) and the fit with its variance-floor
    selection (``build_and_save`` minus its sums), which runs on the driver."""
    from videomocap.batch import sum_statistics
    from videomocap.prior.build import VAR_FLOORS, leave_one_subject_out_nll, list_clips, sum_all
    from videomocap.prior.build import sum_statistics as sequential
    from videomocap.prior.model import MotionPrior

    root = Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data")) / "cmu"
    clips = list_clips(root, "train")
    if quick:
        clips = clips[:24]
    frames = 0
    result: dict = {"clips": len(clips)}
    start, cpu = time.perf_counter(), time.process_time()
    reference = sequential(clips)
    result["statistics_sequential_s"] = round(time.perf_counter() - start, 2)
    result["statistics_sequential_cpu_s"] = round(time.process_time() - cpu, 2)
    frames = sum(s.n for s in reference.values())
    result["frames"] = frames
    for name, engine in engines.items():
        start = time.perf_counter()
        per_subject, failures = sum_statistics(clips, engine=engine, progress=False)
        result[f"statistics_{name}_s"] = round(time.perf_counter() - start, 2)
        assert not failures and list(per_subject) == list(reference)
    start, cpu = time.perf_counter(), time.process_time()
    for floor in VAR_FLOORS:
        leave_one_subject_out_nll(reference, var_floor=floor)
    MotionPrior.from_statistics(sum_all(reference), var_floor=VAR_FLOORS[2])
    result["fit_and_selection_s"] = round(time.perf_counter() - start, 2)
    result["fit_and_selection_cpu_s"] = round(time.process_time() - cpu, 2)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clips", type=int, default=8)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--quick", action="store_true", help="4 clips of 30 frames, 24 prior clips")
    parser.add_argument("--work", default=str(REPO / "build" / "bench_batch"))
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.clips, args.frames = 4, 30
    sys.path.insert(0, str(REPO))
    from videomocap.engines import limit_threads
    from videomocap.engines.local import LocalEngine

    limit_threads()  # the stage costs: one thread, as in a worker
    root = Path(args.work)
    root.mkdir(parents=True, exist_ok=True)
    inputs = make_inputs(root, args.clips, args.frames)
    report: dict = {"machine": {"cores": os.cpu_count(), "load_avg_start": os.getloadavg()},
                    "inputs": {"clips": args.clips, "frames_per_clip": args.frames, "size": "320x240"}}
    options = {"keypoints_in": "{stem}.annotations.json"}
    engines: dict = {}
    for workers in (1, 2):
        start = time.perf_counter()
        engines[f"local_{workers}"] = LocalEngine(workers)
        report.setdefault("engine_start_s", {})[f"local_{workers}"] = round(time.perf_counter() - start, 2)
    if not args.no_ray:
        from videomocap.engines.ray_engine import RayEngine

        start = time.perf_counter()
        owner = RayEngine(2)
        report.setdefault("engine_start_s", {})["ray_cluster"] = round(time.perf_counter() - start, 2)
        engines["ray_2"] = owner
        engines["ray_1"] = RayEngine(1)
    batches: dict = {}
    for name in sorted(engines):
        engine = engines[name]
        run(inputs, root / "warm", "decode", engine, {})  # start the workers before timing
        batches[name] = {"capture_true_keypoints": run(inputs, root / f"out_{name}", "capture", engine, options),
                         "decode": run(inputs, root / f"dec_{name}", "decode", engine, {})}
        if (REPO / "models" / "keypoints.onnx").exists():
            batches[name]["capture_model"] = run(inputs, root / f"model_{name}", "capture", engine, {})
    report["batch"] = batches
    report["stages"] = stage_costs(root, args.frames)
    report["prior_build"] = prior_build(engines, args.quick)
    for engine in engines.values():
        engine.close()
    if not args.no_ray:
        owner.close()
    report["machine"]["load_avg_end"] = os.getloadavg()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
