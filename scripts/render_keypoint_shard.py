"""Pre-render a shard of synthetic keypoint training crops (JPEG + labels) into ``build/``.

``python scripts/render_keypoint_shard.py --split train --count 6000 --seed 1 -o build/kp_synth/train``
renders ``count`` crops of random CMU frames (subjects of ``split`` in cmu/manifest.tsv), each
with a fresh random body shape every ``--bodies-every`` samples, a random appearance, camera,
background and occluder (videomocap.synth), cropped around the person as a detector would cut
(aspect ``width/height``, 1.15-1.6 x the keypoint box, jittered). Writes ``NNNNNN.jpg`` and
``labels.npz`` (``keypoints (N, 24, 3)`` x, y pixels of the crop + COCO visibility, ``names``,
``files``). Deterministic for a seed. Rendering beats augmenting-only on variety; pre-rendering
beats rendering on the fly on 2 shared cores (the trainer reuses each crop with new
augmentation every epoch).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np

from videomocap.body import KEYPOINT_NAMES, Body, Shape, data_root
from videomocap.skeleton import load_amc, load_asf
from videomocap.synth import appearance as looks
from videomocap.synth import cameras, sample
from videomocap.synth.render import Renderer


def clips_of(split: str, subjects: set[str] | None = None) -> list[tuple[str, str]]:
    """(asf, amc) paths of the CMU clips of ``split`` (manifest.tsv), optionally only ``subjects``."""
    root = data_root() / "cmu"
    out = []
    with open(root / "manifest.tsv", newline="") as handle:
        for row in csv.DictReader(handle, delimiter="\t"):
            if row["split"] != split or not row["trial"]:
                continue
            if subjects and row["subject"] not in subjects:
                continue
            out.append((str(root / row["subject"] / f"{row['subject']}.asf.gz"), str(root / row["path"])))
    return out


def _save_labels(out: Path, keypoints: np.ndarray, files: list[str]) -> None:
    tmp = out / "labels.tmp.npz"
    np.savez(tmp, keypoints=keypoints, names=np.array(KEYPOINT_NAMES), files=np.array(files))
    os.replace(tmp, out / "labels.npz")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--split", default="train")
    parser.add_argument("--subjects", default="", help="comma-separated subject ids (default: all of split)")
    parser.add_argument("--count", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--width", type=int, default=192)
    parser.add_argument("--height", type=int, default=256)
    parser.add_argument("--bodies-every", type=int, default=25, help="samples per body shape and clip")
    parser.add_argument("-o", "--out", required=True)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    clips = clips_of(args.split, set(filter(None, args.subjects.split(","))) or None)
    renderer = Renderer(threads=1)
    keypoints = np.zeros((args.count, len(KEYPOINT_NAMES), 3), np.float32)
    files, skeletons = [], {}
    body = motion = None
    start = time.time()
    i = 0
    while i < args.count:
        if i % args.bodies_every == 0 or body is None:
            asf, amc = clips[int(rng.integers(len(clips)))]
            if asf not in skeletons:
                skeletons[asf] = load_asf(asf)
            motion = load_amc(amc, skeletons[asf]).grounded()
            body = Body.from_skeleton(skeletons[asf], Shape.random(rng))
            look = looks.random_appearance(rng)
        dofs = motion.dofs[int(rng.integers(motion.n_frames))]
        landmarks = body.landmarks(dofs)
        camera = cameras.random_camera(rng, landmarks.mean(axis=0), width=640, height=480)
        pixels = camera.project(camera.to_camera(landmarks))
        if (camera.to_camera(landmarks)[:, 2] < 0.3).any():
            continue
        crop = sample.crop_around(camera, pixels, rng, args.width, args.height, scale=(1.1, 1.6), shift=0.08)
        image, _parts, depth, mask = sample.render_colour(renderer, body, dofs, crop, rng, look)
        frame = sample.truth(body, dofs, crop)
        vis = sample.visibility(frame, crop, depth, mask)
        if (vis > 0).sum() < 8:
            continue
        keypoints[i, :, :2] = frame.pixels
        keypoints[i, :, 2] = vis
        name = f"{i:06d}.jpg"
        cv2.imwrite(str(out / name), image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
        files.append(name)
        i += 1
        if i % 500 == 0:
            print(json.dumps({"rendered": i, "seconds": round(time.time() - start, 1)}), flush=True)
            _save_labels(out, keypoints[:i], files)  # partial shards are usable while rendering goes on
    _save_labels(out, keypoints, files)
    (out / "info.json").write_text(json.dumps({"command": "scripts/render_keypoint_shard.py", "args": vars(args),
                                               "n_clips": len(clips), "seconds": time.time() - start}))
    print(json.dumps({"done": args.count, "seconds": round(time.time() - start, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
