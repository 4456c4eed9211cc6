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
  written last, atomically). Sharded: ``--shards a:b`` builds a slice; ``--engine local|ray``
  (``--workers``, ``--address``) runs one task per shard on the batch engines
  (``videomocap.synth.dataset.shard_item``).
* ``--val-fraction`` of the shards go to val (default 0.1).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.atomic import write_bytes_atomic  # noqa: E402
from videomocap.synth.dataset import build_shard, write_manifest  # noqa: E402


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
    parser.add_argument("--engine", choices=("serial", "local", "ray"), default="serial",
                        help="serial (this process, default), local (process pool) or ray: one task per shard")
    parser.add_argument("--workers", type=int, default=1, help="local/ray workers (with --engine serial, "
                        "more than 1 means --engine local)")
    parser.add_argument("--address", help="ray: a cluster to join ('auto', HOST:PORT); none starts a local one")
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
        jobs.append({"out": str(out), "modality": args.modality, "split": split, "shard": shard})
    print(f"{len(plan) - len(jobs)} shards done, {len(jobs)} to build", file=sys.stderr)
    options = {"size": args.shard_size, "seed": args.seed, "width": args.width, "height": args.height}
    engine = "local" if args.engine == "serial" and args.workers > 1 else args.engine
    start = time.perf_counter()
    if engine == "serial":
        from videomocap.synth.dataset import shard_item

        rows = [shard_item(job, options) for job in jobs]
    else:
        from videomocap.batch import map_items

        rows = []
        for outcome in map_items("videomocap.synth.dataset:shard_item", jobs, options, engine=engine,
                                 workers=args.workers, address=args.address):
            if not outcome.ok:
                raise SystemExit(f"shard {jobs[outcome.index]['out']} failed: {outcome.error}")
            rows.append(outcome.result)
    for row in rows:
        print(f"{row['split']} shard {row['shard']}: {row['images']} images", file=sys.stderr)
    write_manifest(root)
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
    write_bytes_atomic(path, data.tobytes())


if __name__ == "__main__":
    sys.exit(main())
