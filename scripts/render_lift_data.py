"""Render CMU train clips and run the keypoint model on them: the lifting network's training data.

Each segment is ``--frames`` frames (30 fps: every 4th frame of CMU's 120) of one train-split
clip from a random start, rendered by ``synthesize_clip`` on a random body, outfit, light and
webcam, then run through the shipped keypoint model exactly as ``capture`` runs it (the tracker
on the rendered mp4). A segment is saved as ``seg_NNNN.npz``: ``detected`` ``(T, 24, 3)``
(pixels + confidence), ``pixels`` ``(T, 24, 2)`` and ``landmarks`` ``(T, 24, 3)`` (the body's
true landmarks, the latter in the camera frame, metres), ``intrinsics`` ``(fx, fy, cx, cy)``,
``clip``, ``start``, ``seed``, ``model_sha256``. The render itself is deleted.

Train split only (``cmu/manifest.tsv``), without the clips of ``bench_capture.py``'s val split
(the fitter's settings, and the lifter's, are chosen there) and never the test subjects.

    .venv/bin/python scripts/render_lift_data.py -o build/lift/data --segments 200 --seed 0
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_capture import SPLITS, detected_keypoints  # noqa: E402

from videomocap.atomic import atomic_path  # noqa: E402
from videomocap.body import KEYPOINT_NAMES, data_root  # noqa: E402


def train_clips() -> list[tuple[str, str, int]]:
    """``(asf, amc, frames at 120 fps)`` of the train split, less the bench's val clips."""
    cmu = data_root() / "cmu"
    held = set(SPLITS["val"]) | set(SPLITS["test"])
    out = []
    with open(cmu / "manifest.tsv", newline="") as handle:
        for row in csv.DictReader(handle, delimiter="\t"):
            if row["split"] != "train" or not row["trial"]:
                continue
            clip = f"{row['subject']}_{row['trial']}"
            if clip in held:
                continue
            subject = row["subject"]
            out.append((str(cmu / subject / f"{subject}.asf.gz"), str(cmu / row["path"]), int(row["frames"]),
                        int(row["fps"] or 120)))
    return out


def segment(asf: str, amc: str, start: int, seed: int, frames: int, every: int, work: Path) -> dict:
    import json

    from videomocap.detection import MODEL_PATH
    from videomocap.prior.model import sha256
    from videomocap.synth.clip import synthesize_clip

    folder = work / f"seg{seed}"
    shutil.rmtree(folder, ignore_errors=True)
    synthesize_clip(asf, amc, folder, every=every, seed=seed, video=True, max_frames=frames, start=start)
    document = json.loads((folder / "annotations.json").read_text())
    by_image = {a["image_id"]: a for a in document["annotations"]}
    images = [im for im in document["images"] if im.get("modality", "rgb") == "rgb"]
    pixels = np.array([by_image[im["id"]]["keypoints_2d_all"] for im in images], dtype=np.float32)
    landmarks = np.array(
        [[by_image[im["id"]]["keypoints_3d_camera"][n] for n in KEYPOINT_NAMES] for im in images], dtype=np.float32
    )
    c = images[0]["camera"]
    detected = detected_keypoints(folder / "rgb.mp4").astype(np.float32)
    shutil.rmtree(folder, ignore_errors=True)
    return {
        "detected": detected,
        "pixels": pixels,
        "landmarks": landmarks,
        "intrinsics": np.array([c["fx"], c["fy"], c["cx"], c["cy"]], dtype=np.float64),
        "size": np.array([c["width"], c["height"]]),
        "clip": Path(amc).name.split(".")[0],
        "start": start,
        "seed": seed,
        "model_sha256": sha256(MODEL_PATH),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--segments", type=int, default=200)
    parser.add_argument("--frames", type=int, default=120, help="frames per segment (at 30 fps)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    clips = train_clips()
    order: list[int] = []
    for index in tqdm(range(args.segments), desc="segments", unit="seg"):
        if not order:
            order = list(rng.permutation(len(clips)))
        asf, amc, n_frames, fps = clips[order.pop()]
        every = max(1, round(fps / 30))
        span = args.frames * every
        start = int(rng.integers(0, max(1, n_frames - span)))
        seed = args.seed * 100000 + index
        path = args.output / f"seg_{seed:07d}.npz"
        if path.exists():
            continue
        data = segment(asf, amc, start, seed, args.frames, every, args.output / "work")
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **data)
    shutil.rmtree(args.output / "work", ignore_errors=True)
    print(f"{args.segments} segments in {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
