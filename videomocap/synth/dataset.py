"""A synthetic keypoint / depth data set, one shard at a time: CMU clips x random bodies x cameras.

``build_shard`` renders shard ``i`` of (modality, split) deterministically from ``seed, i``;
``shard_item`` is the same as a per-item function for the batch engines
(``videomocap.batch.map_items("videomocap.synth.dataset:shard_item", ...)``, local or Ray), one
renderer per worker process; ``write_manifest`` indexes the finished shards. The command line is
``scripts/build_synth.py`` (its docstring describes the layout on disk).

* Split by CMU subject (``manifest.tsv``'s ``split`` column): a val shard draws only val
  subjects' clips, a train shard only train subjects'.
* Resumable: ``annotations.json`` is written last, atomically; a shard that has it is done.
"""

from __future__ import annotations

import csv
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from videomocap.atomic import write_text_atomic
from videomocap.body import KEYPOINT_NAMES, PART_NAMES, Body, Shape, data_root, random_outfit
from videomocap.skeleton import load_amc, load_asf
from videomocap.synth import cameras, sample
from videomocap.synth.clip import write_image, write_json
from videomocap.synth.sensor import depth_to_png16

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

_RENDERER = None


def shard_item(item: dict, options: dict) -> dict:
    """``build_shard`` as a batch-engine item: ``item`` has ``out``, ``modality``, ``split``,
    ``shard``; ``options`` has ``size``, ``seed``, ``width``, ``height``. One renderer per worker
    process (one llvmpipe thread each, so workers do not fight over the cores)."""
    from videomocap.synth.render import Renderer

    global _RENDERER
    if _RENDERER is None:
        os.environ.setdefault("LP_NUM_THREADS", "1")
        _RENDERER = Renderer()
    row = build_shard(Path(item["out"]), item["modality"], item["split"], int(item["shard"]), int(options["size"]),
                      int(options["seed"]), _RENDERER, int(options["width"]), int(options["height"]))
    return {**row, "frames": row["images"]}


def write_manifest(root: Path) -> None:
    """``manifest.tsv`` of every finished shard under ``root`` (rebuilt from the shards)."""
    rows = []
    for path in sorted(root.glob("*/*/shard_*/annotations.json")):
        info = json.loads(path.read_text())["info"]
        count = len(json.loads(path.read_text())["images"])
        rows.append([info["modality"], info["split"], str(info["shard"]), str(count), ",".join(info["subjects"]),
                     str(path.parent.relative_to(root))])
    lines = ["modality\tsplit\tshard\timages\tsubjects\tpath"] + ["\t".join(row) for row in rows]
    write_text_atomic(root / "manifest.tsv", "\n".join(lines) + "\n")
