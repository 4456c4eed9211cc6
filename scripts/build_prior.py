"""Build the shipped motion prior from the CMU clips' train split, measure it on the val subjects.

    .venv/bin/python scripts/build_prior.py [--data ../shared/data/cmu] [-o models/prior_cmu.npz]

Train split only (``manifest.tsv``'s ``split`` column); the val subjects (03, 17, 29) are
never read for building, only to measure: the NLL per frame of their real poses against the
same poses with 5-degree noise and against random poses within the ASF limits, and the
denoiser's MPJPE on their clips (scripts/bench_prior.py has the full benchmark). The per-clip
work is ``videomocap.prior.build.file_statistics`` (map it with Ray or Dask for 2,500 clips).
Writes the ``.npz`` and its JSON sidecar (clip list, frames, command, sha256, measurements).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.prior.build import build_and_save, list_clips, write_sidecar  # noqa: E402
from videomocap.skeleton import load_amc, load_asf  # noqa: E402


def measure(prior, data: Path, seed: int) -> dict:
    """NLL of val poses (real, noisy, random) and a quick denoising figure on val clips."""
    from videomocap.metrics import acceleration_error, metric_positions, mpjpe
    from videomocap.prior import noise
    from videomocap.prior.denoiser import denoise_dofs

    rng = np.random.default_rng(seed)
    clips = list_clips(data, "val")
    real, noisy, random = [], [], []
    denoised = {
        "clips": [],
        "mix_mpjpe_mm": [],
        "mix_noisy_mpjpe_mm": [],
        "mix_accel_err_noisy": [],
        "mix_accel_err": [],
    }
    for n, clip in enumerate(clips):
        skeleton = load_asf(clip.asf)
        motion = load_amc(clip.amc, skeleton, clip.fps)
        bound = prior.bind(skeleton)
        frames = motion.dofs[:: max(1, motion.n_frames // 200)]
        real.append(bound.pose_nll(frames, gradient=False)[0])
        shaken, _ = noise.gaussian(skeleton, frames, rng, std_deg=5.0)
        noisy.append(bound.pose_nll(shaken, gradient=False)[0])
        low, high = (
            np.nan_to_num(skeleton.limits[:, 0], neginf=-np.pi),
            np.nan_to_num(skeleton.limits[:, 1], posinf=np.pi),
        )
        uniform = rng.uniform(low, high, frames.shape)
        uniform[:, :3] = frames[:, :3]
        random.append(bound.pose_nll(uniform, gradient=False)[0])
        if n % 3 == 0:
            part = motion.dofs[:1200]
            dirty, confidence = noise.mix(skeleton, part, np.random.default_rng(seed + n))
            clean = denoise_dofs(bound, dirty, motion.fps, confidence)
            truth = metric_positions(skeleton, part)
            filled = np.where(np.isfinite(dirty), dirty, np.nan)
            denoised["clips"].append(clip.name)
            denoised["mix_mpjpe_mm"].append(1000 * mpjpe(metric_positions(skeleton, clean), truth))
            seen = metric_positions(skeleton, np.nan_to_num(filled))
            ok = np.all(np.isfinite(filled), axis=1)
            denoised["mix_noisy_mpjpe_mm"].append(1000 * mpjpe(seen[ok], truth[ok]))
            denoised["mix_accel_err"].append(1000 * acceleration_error(metric_positions(skeleton, clean), truth))
            denoised["mix_accel_err_noisy"].append(
                1000 * acceleration_error(seen, np.where(ok[:, None, None], truth, np.nan))
            )
    real, noisy, random = (np.concatenate(x) for x in (real, noisy, random))
    return {
        "val_clips": len(clips),
        "val_pose_nll_per_frame": {
            "real": round(float(np.mean(real)), 2),
            "noisy_5deg": round(float(np.mean(noisy)), 2),
            "random_within_limits": round(float(np.mean(random)), 2),
            "real_below_noisy_fraction": round(float(np.mean(real < noisy)), 4),
        },
        "val_denoise_mix": {
            "clips": denoised["clips"],
            "frames_per_clip": "first 1200",
            "mpjpe_mm_noisy_seen_frames": round(float(np.mean(denoised["mix_noisy_mpjpe_mm"])), 1),
            "mpjpe_mm_denoised": round(float(np.mean(denoised["mix_mpjpe_mm"])), 1),
            "accel_err_mm_per_frame2_noisy": round(float(np.mean(denoised["mix_accel_err_noisy"])), 2),
            "accel_err_mm_per_frame2_denoised": round(float(np.mean(denoised["mix_accel_err"])), 2),
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "cmu")
    parser.add_argument("-o", "--output", type=Path, default=REPO / "models" / "prior_cmu.npz")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    command = "python scripts/build_prior.py " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    started = time.perf_counter()
    args.output.parent.mkdir(parents=True, exist_ok=True)
    prior, stats, selection = build_and_save(args.data, args.output, split="train", command=command)
    seconds = time.perf_counter() - started
    measured = measure(prior, args.data, args.seed)
    measured["build_seconds"] = round(seconds, 1)
    extra = {
        "selection": selection,
        "measured": measured,
        "seed": args.seed,
        "benchmark": "python scripts/bench_prior.py: held-out val subjects, six noise models, baselines, timing",
    }
    write_sidecar(args.output, stats, command, extra)
    print(
        json.dumps(
            {"output": str(args.output), "frames": stats.n, "clips": len(stats.clips), **selection, **measured},
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
