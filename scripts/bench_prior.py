"""Benchmark the motion prior's denoiser on held-out subjects; prints one JSON object.

    .venv/bin/python scripts/bench_prior.py [--data ../shared/data/cmu] [--frames 1200] [--clips-per-subject 2]

Held out: the CMU val subjects (03, 17, 29), which the shipped prior (built from the train
split) never saw; with ``--loso S1,S2`` also train subjects, each against a prior rebuilt
without it (from the per-subject sums: true leave-one-subject-out). Per subject its longest
clips, the first ``--frames`` frames. Noise models (``videomocap.prior.noise``, fixed seeds):
Gaussian angle noise (5 deg, 1 cm root), positional jitter through IK (2 cm), spikes (limb swaps,
90-degree flips), dropped frames, occluded limbs, and their mix. For each: MPJPE (mm, 17 ASF
bone ends, world frame) and acceleration error (mm/frame^2 at 120 fps and, subsampled, at 30
fps) of the noisy input (over the frames and joints it has), of One-Euro and Butterworth on
the dofs (missing samples interpolated; parameters chosen per noise model on train-subject
clips, as the denoiser's were; the best parameters on the test clips themselves, an oracle,
are reported too), and of the denoiser offline and online (lag 8 frames). Timing on one
thread: offline denoising of 10,000 frames and the online per-frame cost.
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")  # one core, as the issue states the timing

import argparse  # noqa: E402
import itertools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.metrics import acceleration_error, metric_positions, mpjpe  # noqa: E402
from videomocap.prior import noise  # noqa: E402
from videomocap.prior.baselines import butterworth, one_euro  # noqa: E402
from videomocap.prior.build import list_clips, sum_all, sum_statistics  # noqa: E402
from videomocap.prior.denoiser import OnlineDenoiser, denoise_dofs  # noqa: E402
from videomocap.prior.model import MotionPrior, load_default  # noqa: E402
from videomocap.skeleton import load_amc, load_asf  # noqa: E402

BUTTERWORTH_CUTOFFS_HZ = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
# Train-subject clips on which the baselines' parameters are chosen (per noise model), the
# way the denoiser's settings were chosen: never the held-out clips.
TUNING_CLIPS = ("16_15", "05_02", "127_07")
ONE_EURO_GRID = tuple(itertools.product((0.5, 1.0, 2.0, 4.0), (0.0, 0.05, 0.3, 1.0)))
LAG = 8


def scores(skeleton, dofs: np.ndarray, truth: np.ndarray) -> dict:
    """MPJPE and acceleration errors in mm (NaN dofs: those joints and frames are left out)."""
    predicted = metric_positions(skeleton, dofs)
    target = np.where(np.isfinite(predicted), truth, np.nan)
    return {
        "mpjpe_mm": 1000 * mpjpe(predicted, target),
        "accel_mm_per_frame2_120fps": 1000 * acceleration_error(predicted, target),
        "accel_mm_per_frame2_30fps": 1000 * acceleration_error(predicted, target, step=4),
    }


def baseline_grid_scores(skeleton, dirty: np.ndarray, fps: float, truth: np.ndarray) -> dict[str, dict]:
    """Scores of every baseline parameter set on one noisy clip, keyed ``family@parameters``."""
    out = {}
    for cutoff in BUTTERWORTH_CUTOFFS_HZ:
        for causal in (False, True):
            key = f"butterworth{'_causal' if causal else ''}@{cutoff:g}Hz"
            out[key] = scores(skeleton, butterworth(dirty, fps, cutoff, causal=causal), truth)
    for min_cutoff, beta in ONE_EURO_GRID:
        out[f"one_euro@{min_cutoff:g}Hz,beta={beta:g}"] = scores(
            skeleton, one_euro(dirty, fps, min_cutoff, beta), truth
        )
    return out


def tune_baselines(data: Path, frames: int, seed: int) -> dict[str, dict[str, str]]:
    """Per noise model and baseline family, the parameters with the lowest MPJPE on ``TUNING_CLIPS``."""
    grid: dict[str, dict[str, list]] = {name: {} for name in noise.NOISE_MODELS}
    clips = [c for c in list_clips(data, "train") if c.name in TUNING_CLIPS]
    for n, clip in enumerate(clips):
        skeleton = load_asf(clip.asf)
        motion = load_amc(clip.amc, skeleton, clip.fps)[:frames]
        truth = metric_positions(skeleton, motion.dofs)
        for m, (name, model) in enumerate(noise.NOISE_MODELS.items()):
            dirty, _ = model(skeleton, motion.dofs, np.random.default_rng([seed, 1000 + n, m]))
            for key, value in baseline_grid_scores(skeleton, dirty, clip.fps, truth).items():
                grid[name].setdefault(key, []).append(value)
    chosen = {}
    for name, options in grid.items():
        chosen[name] = {}
        for family in ("one_euro", "butterworth", "butterworth_causal"):
            means = {k: np.mean([r["mpjpe_mm"] for r in v]) for k, v in options.items() if k.split("@")[0] == family}
            chosen[name][family] = min(means, key=means.get).split("@")[1]
    return chosen


def mean_scores(rows: list[dict]) -> dict:
    return {key: round(float(np.mean([r[key] for r in rows])), 2) for key in rows[0]}


def run_online(bound, skeleton, dofs, confidence, fps) -> tuple[np.ndarray, list[float]]:
    denoiser = OnlineDenoiser(skeleton, fps, bound, lag=LAG)
    out, costs = [], []
    for t in range(len(dofs)):
        start = time.perf_counter()
        frame = denoiser.push(dofs[t], confidence[t])
        costs.append(time.perf_counter() - start)
        if frame is not None:
            out.append(frame)
    out.extend(denoiser.flush())
    return np.asarray(out), costs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("--prior", type=Path, help="prior file (default: the shipped one)")
    parser.add_argument("--frames", type=int, default=1200)
    parser.add_argument("--clips-per-subject", type=int, default=2)
    parser.add_argument("--loso", default="", help="comma-separated train subjects to add, leave-one-subject-out")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-timing", action="store_true")
    args = parser.parse_args()
    started = time.perf_counter()
    shipped = MotionPrior.load(args.prior) if args.prior else load_default()

    # The held-out cases: (subject, clip, prior that never saw the subject).
    cases = []
    by_subject: dict[str, list] = {}
    for clip in list_clips(args.data, "val"):
        by_subject.setdefault(clip.subject, []).append((clip, shipped))
    loso = [s for s in args.loso.split(",") if s]
    if loso:
        train = list_clips(args.data, "train")
        per_subject = sum_statistics(train)
        total = sum_all(per_subject)
        for subject in loso:
            prior = MotionPrior.from_statistics(total - per_subject[subject], var_floor=float(shipped.var.min()))
            by_subject[subject] = [(clip, prior) for clip in train if clip.subject == subject]
    for subject, items in sorted(by_subject.items()):
        frames = {}
        for clip, _ in items:
            frames[clip.name] = load_amc(clip.amc, load_asf(clip.asf), clip.fps).n_frames
        items.sort(key=lambda item: -frames[item[0].name])
        cases.extend((subject, clip, prior) for clip, prior in items[: args.clips_per_subject])

    methods = ("noisy", "one_euro", "butterworth", "butterworth_causal", "denoiser_offline", "denoiser_online")
    results: dict[str, dict[str, list]] = {name: {m: [] for m in methods} for name in noise.NOISE_MODELS}
    baseline_grid: dict[str, dict[str, dict]] = {name: {} for name in noise.NOISE_MODELS}
    online_costs: list[float] = []
    covered = []
    for n, (subject, clip, prior) in enumerate(cases):
        skeleton = load_asf(clip.asf)
        motion = load_amc(clip.amc, skeleton, clip.fps)[: args.frames]
        fps = motion.fps
        truth = metric_positions(skeleton, motion.dofs)
        bound = prior.bind(skeleton)
        covered.append({"subject": subject, "clip": clip.name, "frames": motion.n_frames, "fps": fps})
        for m, (name, model) in enumerate(noise.NOISE_MODELS.items()):
            rng = np.random.default_rng([args.seed, n, m])
            dirty, confidence = model(skeleton, motion.dofs, rng)
            row = results[name]
            row["noisy"].append(scores(skeleton, dirty, truth))
            for key, value in baseline_grid_scores(skeleton, dirty, fps, truth).items():
                baseline_grid[name].setdefault(key, []).append(value)
            row["denoiser_offline"].append(scores(skeleton, denoise_dofs(bound, dirty, fps, confidence), truth))
            online, costs = run_online(bound, skeleton, dirty, confidence, fps)
            online_costs.extend(costs)
            row["denoiser_online"].append(scores(skeleton, online, truth))

    tuned = tune_baselines(args.data, 600, args.seed)
    table, oracle = {}, {}
    for name, row in results.items():
        table[name] = {}
        oracle[name] = {}
        for family in ("one_euro", "butterworth", "butterworth_causal"):
            options = {k: mean_scores(v) for k, v in baseline_grid[name].items() if k.split("@")[0] == family}
            table[name][family] = options[f"{family}@{tuned[name][family]}"]
            best = min(options, key=lambda k: options[k]["mpjpe_mm"])
            oracle[name][family] = {"parameters": best.split("@")[1], **options[best]}
        for method in ("noisy", "denoiser_offline", "denoiser_online"):
            table[name][method] = mean_scores(row[method])
        table[name] = {m: table[name][m] for m in methods}

    checks = {}
    for name, row in table.items():
        offline = row["denoiser_offline"]
        checks[f"{name}: offline beats one_euro and butterworth (MPJPE and accel at 120 and 30 fps)"] = all(
            offline[k] < row[b][k] for b in ("one_euro", "butterworth") for k in offline
        )
        checks[f"{name}: online beats one_euro and causal butterworth (MPJPE)"] = all(
            row["denoiser_online"]["mpjpe_mm"] < row[b]["mpjpe_mm"] for b in ("one_euro", "butterworth_causal")
        )
    mix = table["mix"]
    reduction = {
        "mpjpe_reduction_offline": round(1 - mix["denoiser_offline"]["mpjpe_mm"] / mix["noisy"]["mpjpe_mm"], 3),
        "accel_120fps_factor_offline": round(
            mix["noisy"]["accel_mm_per_frame2_120fps"] / mix["denoiser_offline"]["accel_mm_per_frame2_120fps"], 1
        ),
        "accel_30fps_factor_offline": round(
            mix["noisy"]["accel_mm_per_frame2_30fps"] / mix["denoiser_offline"]["accel_mm_per_frame2_30fps"], 1
        ),
        "mpjpe_reduction_online": round(1 - mix["denoiser_online"]["mpjpe_mm"] / mix["noisy"]["mpjpe_mm"], 3),
        "accel_120fps_factor_online": round(
            mix["noisy"]["accel_mm_per_frame2_120fps"] / mix["denoiser_online"]["accel_mm_per_frame2_120fps"], 1
        ),
    }
    checks["mix: offline cuts MPJPE >= 30 %"] = reduction["mpjpe_reduction_offline"] >= 0.30
    checks["mix: offline cuts acceleration error >= 5x (120 and 30 fps)"] = (
        reduction["accel_120fps_factor_offline"] >= 5 and reduction["accel_30fps_factor_offline"] >= 5
    )

    timing = {}
    if not args.no_timing:
        # 10,000 frames: a long val clip (looped if short), the mix noise.
        clip = max(list_clips(args.data, "val"), key=lambda c: c.amc.stat().st_size)
        skeleton = load_asf(clip.asf)
        motion = load_amc(clip.amc, skeleton, clip.fps)
        dofs = np.concatenate([motion.dofs] * (10_000 // motion.n_frames + 1))[:10_000]
        dirty, confidence = noise.mix(skeleton, dofs, np.random.default_rng(args.seed))
        bound = shipped.bind(skeleton)
        runs = []
        for _ in range(2):
            start = time.perf_counter()
            denoise_dofs(bound, dirty, clip.fps, confidence)
            runs.append(time.perf_counter() - start)
        costs = np.asarray(online_costs)
        poses = dofs[::5][:2000]
        windows = np.stack([dofs[i : i + 5] for i in range(0, 2000, 5)])
        nll_runs, window_runs = [], []
        for _ in range(5):
            start = time.perf_counter()
            bound.pose_nll(poses)
            nll_runs.append(time.perf_counter() - start)
            start = time.perf_counter()
            bound.window_nll(windows, clip.fps)
            window_runs.append(time.perf_counter() - start)
        timing = {
            "pose_nll_and_gradient_2000_poses_ms": round(1000 * min(nll_runs), 2),
            "window_nll_and_gradient_400_windows_of_5_ms": round(1000 * min(window_runs), 2),
            "threads": os.environ.get("OMP_NUM_THREADS"),
            "offline_10000_frames_s": round(min(runs), 2),
            "offline_runs_s": [round(r, 2) for r in runs],
            "online_per_frame_ms_median": round(1000 * float(np.median(costs)), 3),
            "online_per_frame_ms_p99": round(1000 * float(np.percentile(costs, 99)), 3),
            "online_frames_per_second": round(1.0 / float(np.mean(costs)), 1),
            "load_average": [round(x, 2) for x in os.getloadavg()],
        }
        checks["offline 10,000 frames < 10 s (one thread)"] = timing["offline_10000_frames_s"] < 10
        checks["online keeps up with 120 fps (mean cost < 8.33 ms)"] = timing["online_frames_per_second"] > 120

    print(
        json.dumps(
            {
                "benchmark": "videomocap prior denoiser, held-out subjects",
                "covers": covered,
                "noise_seed": args.seed,
                "online_lag_frames": LAG,
                "units": "MPJPE mm over 17 ASF bone ends (world frame); acceleration error mm/frame^2 "
                "(at 30 fps: every 4th frame, per 30-fps frame^2); noisy input scored where it has data",
                "results": table,
                "baseline_parameters_tuned_on_train_clips": {"clips": TUNING_CLIPS, "frames": 600, **tuned},
                "baselines_oracle_tuned_on_the_test_clips": oracle,
                "mix": reduction,
                "timing": timing,
                "checks": checks,
                "all_checks_pass": all(checks.values()),
                "seconds": round(time.perf_counter() - started, 1),
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
