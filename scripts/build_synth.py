"""Build a synthetic keypoint / depth data set: CMU clips x random bodies x user-like cameras.

    .venv/bin/python scripts/build_synth.py --modality rgb --images 50000 --out build/synth
    .venv/bin/python scripts/build_synth.py --modality depth --images 50000 --out build/synth

Output ``OUT/MODALITY/SPLIT/shard_NNNNN/`` with ``images/`` (colour: 256 x 256 JPEG crops around
the person, as a detector would cut them; depth: 320 x 240 Kinect-like 16-bit PNGs in mm,
0 = none, of the whole room), ``parts/`` (``PART_NAMES`` labels, 255 none) and
``annotations.json`` (COCO keypoints + 3D, camera, clip and frame fields), plus
``OUT/manifest.tsv`` (one row per finished shard: modality, split, shard, images, subjects).

* Split by CMU subject: ``../shared/data/cmu/manifest.tsv``'s ``split`` column; a val shard
  draws only val subjects' clips, a train shard only train subjects' (never mixed).
* Seeded: shard ``i`` of (modality, split) draws everything from ``seed, i``: rerunning
  reproduces it. Resumable: a shard whose ``annotations.json`` exists is skipped (it is
  written last, atomically). Sharded: ``--shards a:b`` builds a slice; ``--workers`` processes.
* ``--val-fraction`` of the shards go to val (default 0.1).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.body import KEYPOINT_NAMES, PART_NAMES, Body, Shape, data_root, random_outfit  # noqa: E402
from videomocap.skeleton import load_amc, load_asf  # noqa: E402
from videomocap.synth import cameras, sample  # noqa: E402
from videomocap.synth.clip import write_image, write_json  # noqa: E402
from videomocap.synth.sensor import depth_to_png16  # noqa: E402

MODALITY_CODE = {"rgb": 1, "depth": 2}
SPLIT_CODE = {"train": 1, "val": 2}


def cmu_clips(split: str) -> list[tuple[str, str, float]]:
    """``(asf path, amc path, fps)`` of every clip of ``split`` in the CMU manifest."""
    cmu = data_root() / "cmu"
    rows = list(csv.DictReader(open(cmu / "manifest.tsv"), delimiter="\t"))
    asf = {r["subject"]: str(cmu / r["path"]) for r in rows if r["path"].endswith(".asf.gz")}
    return [(asf[r["subject"]], str(cmu / r["path"]), float(r["fps"] or 120)) for r in rows
            if r["path"].endswith(".amc.gz") and r["split"] == split and r["subject"] in asf]


@lru_cache(maxsize=8)
def _skeleton(path: str):
    return load_asf(path)


@lru_cache(maxsize=6)
def _motion(asf: str, amc: str, fps: float):
    return load_amc(amc, _skeleton(asf), fps=fps).grounded()


def build_shard(out: Path, modality: str, split: str, shard: int, size: int, seed: int, renderer,
                width: int = 256, height: int = 256, clips_per_shard: int = 3, bodies_per_shard: int = 6) -> dict:
    """Render one shard into ``out`` (created); returns its manifest row. Deterministic for
    (modality, split, shard, seed)."""
    rng = np.random.default_rng([seed, MODALITY_CODE[modality], SPLIT_CODE[split], shard])
    clips = cmu_clips(split)
    chosen = [clips[i] for i in rng.choice(len(clips), size=min(clips_per_shard, len(clips)), replace=False)]
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "parts").mkdir(exist_ok=True)
    bodies: dict[tuple[int, int], Body] = {}
    images, annotations = [], []
    for index in range(size):
        c = int(rng.integers(len(chosen)))
        asf, amc, fps = chosen[c]
        motion = _motion(asf, amc, fps)
        b = int(rng.integers(bodies_per_shard))
        if (c, b) not in bodies:
            shape = Shape.random(rng)
            hair, clothes = random_outfit(rng, shape)
            bodies[(c, b)] = Body.from_skeleton(motion.skeleton, shape, hair=hair, clothes=clothes)
            if len(bodies) > 12:
                bodies.pop(next(iter(bodies)))
        body = bodies[(c, b)]
        frame = int(rng.integers(motion.n_frames))
        dofs = motion.dofs[frame]
        centre = body.landmarks(dofs).mean(axis=0)
        name = f"{index:06d}"
        if modality == "rgb":
            full = cameras.random_camera(rng, centre, width=640, height=480)
            truth = sample.truth(body, dofs, full)
            if (truth.keypoints_camera[:, 2] < 0.3).any():
                full = cameras.webcam(rng, centre)
                truth = sample.truth(body, dofs, full)
            if full.kind == "handheld" and rng.uniform() < 0.5:  # partial bodies: crop to a part
                keep = rng.choice(len(KEYPOINT_NAMES), size=int(rng.integers(5, 14)), replace=False)
                camera = sample.crop_around(full, truth.pixels[keep], rng, width, height, scale=(1.0, 1.6))
            else:
                camera = sample.crop_around(full, truth.pixels, rng, width, height)
            image, parts, depth, occluder = sample.render_colour(renderer, body, dofs, camera, rng, jpeg=False)
            # the stored JPEG is the compression artefact: quality drawn over webcam/internet range
            write_image(out / "images" / f"{name}.jpg", image, quality=int(rng.integers(40, 95)))
        else:
            camera = cameras.kinect(rng, centre)
            image, depth, parts = sample.render_depth(renderer, body, dofs, camera, rng)
            occluder = None
            write_image(out / "images" / f"{name}.png", depth_to_png16(image))
        write_image(out / "parts" / f"{name}.png", parts)
        truth = sample.truth(body, dofs, camera)
        vis = sample.visibility(truth, camera, depth, occluder)
        entry = {"id": index + 1, "file_name": f"images/{name}.{'jpg' if modality == 'rgb' else 'png'}",
                 "parts_file": f"parts/{name}.png", "width": camera.width, "height": camera.height,
                 "modality": modality, "camera": camera.to_json(), "asf": Path(asf).name, "amc": Path(amc).name,
                 "subject": Path(asf).name.split(".")[0], "frame_index": frame, "shape": body.shape.__dict__,
                 "hair": body.hair, "clothes": list(body.clothes)}
        images.append(entry)
        person = np.where(parts < 254, depth, np.nan)  # the body alone, for the box
        annotations.append(sample.coco_annotation(index + 1, index + 1, truth, vis, body, person))
    subjects = sorted({Path(a).name.split(".")[0] for a, _, _ in chosen})
    document = {
        "info": {"modality": modality, "split": split, "shard": shard, "seed": seed, "subjects": subjects,
                 "part_names": list(PART_NAMES), "depth_scale_m_per_unit": 0.001, "invalid_value": 0},
        "images": images, "annotations": annotations, "categories": [sample.COCO_CATEGORY],
        "keypoint_names": list(KEYPOINT_NAMES),
    }
    write_json(out / "annotations.json", document)  # last: marks the shard done
    return {"modality": modality, "split": split, "shard": shard, "images": size, "subjects": ",".join(subjects),
            "path": str(out)}


def _work(job: tuple) -> dict:
    from videomocap.synth.render import Renderer

    global _RENDERER
    if "_RENDERER" not in globals():
        _RENDERER = Renderer()
    out, modality, split, shard, size, seed, width, height = job
    return build_shard(Path(out), modality, split, shard, size, seed, _RENDERER, width, height)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(REPO / "build" / "synth"))
    parser.add_argument("--modality", choices=("rgb", "depth"))
    parser.add_argument("--contact-sheet", metavar="JPG", help="only write a contact sheet of random samples")
    parser.add_argument("--images", type=int, default=50000, help="total images (train + val)")
    parser.add_argument("--shard-size", type=int, default=500)
    parser.add_argument("--val-fraction", type=float, default=0.1)
    parser.add_argument("--shards", help="build only shards a:b of the plan")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--height", type=int, default=256)
    args = parser.parse_args(argv)
    if args.contact_sheet:
        contact_sheet(Path(args.contact_sheet), seed=args.seed)
        return 0
    if not args.modality:
        parser.error("--modality is required (or --contact-sheet)")

    root = Path(args.out)
    n_shards = max(1, -(-args.images // args.shard_size))
    n_val = max(1, round(n_shards * args.val_fraction)) if n_shards > 1 else 0
    plan = [("val" if i < n_val else "train", i if i < n_val else i - n_val) for i in range(n_shards)]
    if args.shards:
        a, b = (int(x) if x else None for x in args.shards.split(":"))
        plan = plan[a:b]
    jobs = []
    for split, shard in plan:
        out = root / args.modality / split / f"shard_{shard:05d}"
        if (out / "annotations.json").exists():
            continue
        jobs.append((str(out), args.modality, split, shard, args.shard_size, args.seed, args.width, args.height))
    print(f"{len(plan) - len(jobs)} shards done, {len(jobs)} to build", file=sys.stderr)
    start = time.perf_counter()
    if args.workers > 1:
        import multiprocessing as mp

        os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread per worker process
        with mp.get_context("spawn").Pool(args.workers) as pool:
            rows = list(pool.imap_unordered(_work, jobs))
    else:
        rows = [_work(job) for job in jobs]
    for row in rows:
        print(f"{row['split']} shard {row['shard']}: {row['images']} images", file=sys.stderr)
    _write_manifest(root)
    elapsed = time.perf_counter() - start
    total = sum(r["images"] for r in rows)
    print(json.dumps({"built_images": total, "seconds": round(elapsed, 1),
                      "images_per_s": round(total / elapsed, 2) if elapsed > 0 and total else None}))
    return 0


def contact_sheet(path: Path, seed: int = 0, columns: int = 8, tile: int = 128) -> None:
    """A JPEG of random samples (``docs/synth_samples.jpg``): two rows of colour crops with
    their keypoints (green visible, red occluded), one of part labels, two of depth frames
    (near = bright, holes black), one of depth part labels; val shards' subjects."""
    import cv2

    from videomocap.synth.render import Renderer

    renderer = Renderer()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for modality, n_rows in (("rgb", 2), ("depth", 2)):
            shard = build_shard(Path(tmp) / modality, modality, "val", 0, columns * n_rows, seed, renderer)
            document = json.loads((Path(shard["path"]) / "annotations.json").read_text())
            tiles, part_tiles = [], []
            for image, annotation in zip(document["images"], document["annotations"], strict=True):
                raw = cv2.imread(str(Path(shard["path"]) / image["file_name"]), cv2.IMREAD_UNCHANGED)
                parts = cv2.imread(str(Path(shard["path"]) / image["parts_file"]), cv2.IMREAD_UNCHANGED)
                if modality == "rgb":
                    picture = raw.copy()
                    points = np.array(annotation["keypoints"]).reshape(-1, 3)
                    for x, y, v in points:
                        if v > 0:
                            colour = (0, 220, 0) if v == 2 else (0, 0, 255)
                            cv2.circle(picture, (int(round(x)), int(round(y))), 2, colour, -1)
                else:
                    metres = raw.astype(np.float32) / 1000.0
                    grey = np.where(raw > 0, np.clip(255 * (5.0 - metres) / 4.5, 0, 255), 0).astype(np.uint8)
                    picture = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
                hue = ((parts.astype(np.int32) * 47) % 180).astype(np.uint8)
                coloured = cv2.cvtColor(np.stack([hue, np.full_like(hue, 200), np.full_like(hue, 230)], -1),
                                        cv2.COLOR_HSV2BGR)
                coloured[parts >= 254] = 0
                h, w = picture.shape[:2]
                s = tile / max(h, w)
                size = (int(w * s), int(h * s))

                def fit(img, size=size):
                    canvas = np.zeros((tile, tile, 3), np.uint8)
                    small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
                    canvas[:small.shape[0], :small.shape[1]] = small
                    return canvas

                tiles.append(fit(picture))
                part_tiles.append(fit(coloured))
            for r in range(n_rows):
                rows.append(np.concatenate(tiles[r * columns:(r + 1) * columns], axis=1))
            rows.append(np.concatenate(part_tiles[:columns], axis=1))
    sheet = np.concatenate(rows, axis=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".jpg", sheet, [cv2.IMWRITE_JPEG_QUALITY, 80])
    tmp_path = path.with_name(f".{path.name}.tmp")
    tmp_path.write_bytes(data.tobytes())
    os.replace(tmp_path, path)


def _write_manifest(root: Path) -> None:
    """``manifest.tsv`` of every finished shard under ``root`` (rebuilt from the shards)."""
    rows = []
    for path in sorted(root.glob("*/*/shard_*/annotations.json")):
        info = json.loads(path.read_text())["info"]
        count = len(json.loads(path.read_text())["images"])
        rows.append([info["modality"], info["split"], str(info["shard"]), str(count), ",".join(info["subjects"]),
                     str(path.parent.relative_to(root))])
    tmp = root / ".manifest.tsv.tmp"
    root.mkdir(parents=True, exist_ok=True)
    with open(tmp, "w") as handle:
        handle.write("modality\tsplit\tshard\timages\tsubjects\tpath\n")
        for row in rows:
            handle.write("\t".join(row) + "\n")
    os.replace(tmp, root / "manifest.tsv")


if __name__ == "__main__":
    sys.exit(main())
