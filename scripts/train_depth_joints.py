"""Render synthetic Kinect depth, train the depth joint network, export it to ONNX.

    .venv/bin/python scripts/train_depth_joints.py render --split train --shards 0:20 --out build/depthnet/data
    .venv/bin/python scripts/train_depth_joints.py render --split val --shards 0:2 --out build/depthnet/data
    .venv/bin/python scripts/train_depth_joints.py train --minutes 45 --run build/depthnet/run
    .venv/bin/python scripts/train_depth_joints.py export --run build/depthnet/run --out models/depth_joints.onnx
    .venv/bin/python scripts/train_depth_joints.py import-onnx --out build/depthnet/shipped.pt  # then train --init it

Data (``render``): shard ``i`` of a split is drawn from ``seed, split, i`` (reproducible,
resumable: a finished shard's ``.npz`` is written last, atomically). Each sample: a random CMU
clip of the split's subjects (``SPLITS``: test subjects 03, 17, 29 are never used; 14 is the
validation subject), a random frame, a random body (shape, outfit), a Kinect v1-like camera
(320 x 240, 56.5-59 degrees, 0.5-2.1 m high, 1.5-4.5 m away, aimed near the person, moved back
until the body is in view) in a room (floor and walls), the Kinect sensor model
(``videomocap.synth.sensor.kinect_depth``). Stored per shard: ``depth (N, 240, 320) uint16`` mm,
``mask`` (body pixels with a reading, bit-packed), ``joints (N, J, 3)`` camera-frame metres
(``DEPTH_JOINT_NAMES``) and ``intrinsics (N, 4)`` fx fy cx cy. ``--occluders P``: a fraction P
of the samples has a box or a pillar between the camera and the person.

Training (``train``): crops cut as ``videomocap.depth_detection.crop_depth`` does at run time
(jittered box, mask dilated/eroded at random, so the net sees segmenter-like masks), the
``DepthJointNet`` of ``videomocap.keypoint_model.depth_network``, L1 on soft-argmax pixel
coordinates and the depth offsets, AdamW with a cosine schedule for ``--minutes`` of wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.atomic import atomic_path  # noqa: E402
from videomocap.depth_detection import DEPTH_JOINT_NAMES  # noqa: E402

# CMU subjects per split: 03, 17 and 29 are the held-out test subjects (scripts/bench_depth.py)
SPLITS = {
    "train": ("01", "02", "05", "07", "09", "11", "13", "16", "55", "60", "61", "127", "135"),
    "val": ("14",),
}
TEST_SUBJECTS = ("03", "17", "29")
SPLIT_CODE = {"train": 1, "val": 2}
MIN_BODY_PIXELS = 400  # a training sample with fewer visible body pixels (nearly all occluded) is left out


def split_clips(split: str) -> list[tuple[str, str, float]]:
    """``(asf, amc, fps)`` of every CMU clip of ``split``'s subjects."""
    import csv

    from videomocap.body import data_root

    cmu = data_root() / "cmu"
    rows = list(csv.DictReader(open(cmu / "manifest.tsv"), delimiter="\t"))
    asf = {r["subject"]: str(cmu / r["path"]) for r in rows if r["path"].endswith(".asf.gz")}
    subjects = SPLITS[split]
    assert not set(subjects) & set(TEST_SUBJECTS)
    return [
        (asf[r["subject"]], str(cmu / r["path"]), float(r["fps"] or 120))
        for r in rows
        if r["path"].endswith(".amc.gz") and r["subject"] in subjects and r["subject"] in asf
    ]


def random_kinect(rng: np.random.Generator, centre: np.ndarray, points: np.ndarray):
    """A Kinect v1-like camera looking at ``centre`` (world metres), moved back along its ray
    until every point of ``points (N, 3)`` is in view (3 % margin)."""
    from videomocap.synth import cameras

    hfov = math.radians(rng.uniform(56.5, 59.0))
    fx = 160.0 / math.tan(hfov / 2.0)
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    distance = rng.uniform(1.5, 4.5)
    eye = np.array(
        [centre[0] + distance * math.sin(azimuth), rng.uniform(0.5, 2.1), centre[2] + distance * math.cos(azimuth)]
    )
    aim = centre + rng.normal(0.0, [0.15, 0.15, 0.15])
    rotation, translation = cameras.look_at(eye, aim, roll=rng.normal(0.0, math.radians(1.5)))
    camera = cameras.Camera(320, 240, fx, fx, 159.5, 119.5, rotation, translation, kind="kinect")
    for _ in range(40):
        pc = camera.to_camera(points)
        px = camera.project(pc)
        if (
            (pc[:, 2] > 0.5).all()
            and (px[:, 0] > 10).all()
            and (px[:, 0] < 310).all()
            and (px[:, 1] > 7).all()
            and (px[:, 1] < 233).all()
        ):
            break
        position = camera.position - camera.rotation[2] * 0.2
        camera = cameras.Camera(320, 240, fx, fx, 159.5, 119.5, rotation, -rotation @ position, kind="kinect")
    return camera


def render_shard(
    path: Path, split: str, shard: int, size: int, seed: int, renderer, occluders: float = 0.0
) -> dict:
    """Render one shard to ``path`` (``.npz``); deterministic for (split, shard, seed,
    occluders): a fraction ``occluders`` of the samples has a box or a pillar between the
    camera and the person (``sample.occluder_triangles``; the mask is then the visible body)."""
    from videomocap.body import Body, Shape, random_outfit
    from videomocap.skeleton import forward_kinematics, load_amc, load_asf
    from videomocap.synth import sample

    rng = np.random.default_rng([seed, SPLIT_CODE[split], shard])
    clips = split_clips(split)
    chosen = [clips[i] for i in rng.choice(len(clips), size=min(8, len(clips)), replace=False)]
    skeletons, motions, bodies = {}, {}, {}
    depth = np.zeros((size, 240, 320), np.uint16)
    mask = np.zeros((size, 240, 320), bool)
    joints = np.zeros((size, len(DEPTH_JOINT_NAMES), 3), np.float32)
    intrinsics = np.zeros((size, 4), np.float32)
    meta = []
    for i in range(size):
        c = int(rng.integers(len(chosen)))
        asf, amc, fps = chosen[c]
        if asf not in skeletons:
            skeletons[asf] = load_asf(asf)
        if amc not in motions:
            motions[amc] = load_amc(amc, skeletons[asf], fps=fps).grounded()
        motion = motions[amc]
        b = (c, int(rng.integers(3)))
        if b not in bodies:
            shape = Shape.random(rng)
            hair, clothes = random_outfit(rng, shape)
            bodies[b] = Body.from_skeleton(motion.skeleton, shape, hair=hair, clothes=clothes)
        body = bodies[b]
        frame = int(rng.integers(motion.n_frames))
        dofs = motion.dofs[frame]
        landmarks = body.landmarks(dofs)
        camera = random_kinect(rng, landmarks.mean(axis=0), landmarks)
        occluded = bool(occluders) and rng.uniform() < occluders  # no draw without occluders: old shards stay
        reading, clean, parts = sample.render_depth(renderer, body, dofs, camera, rng, occluder=occluded)
        mm = np.where(np.isfinite(reading), np.round(reading * 1000.0), 0).clip(0, 65535).astype(np.uint16)
        depth[i] = mm
        mask[i] = (parts < 254) & (mm > 0)
        index = [motion.skeleton.index(n) for n in DEPTH_JOINT_NAMES]
        joints[i] = camera.to_camera(forward_kinematics(motion.skeleton, dofs)[index])
        intrinsics[i] = (camera.fx, camera.fy, camera.cx, camera.cy)
        meta.append(f"{Path(amc).name}:{frame}")
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(
                f,
                depth=depth,
                mask=np.packbits(mask, axis=-1),
                joints=joints,
                intrinsics=intrinsics,
                meta=np.array(meta),
            )
    return {"split": split, "shard": shard, "images": size}


def cmd_render(args: argparse.Namespace) -> int:
    os.environ.setdefault("LP_NUM_THREADS", "1")
    from videomocap.synth.render import Renderer

    renderer = Renderer()
    a, b = (int(x) for x in args.shards.split(":"))
    out = Path(args.out) / args.split
    out.mkdir(parents=True, exist_ok=True)
    for shard in range(a, b):
        path = out / f"shard_{shard:04d}.npz"
        if path.exists():
            continue
        start = time.perf_counter()
        cpu = time.process_time()
        render_shard(path, args.split, shard, args.shard_size, args.seed, renderer, args.occluders)
        print(
            json.dumps(
                {
                    "shard": str(path),
                    "seconds": round(time.perf_counter() - start, 1),
                    "cpu_s": round(time.process_time() - cpu, 1),
                    "load": os.getloadavg()[0],
                }
            ),
            flush=True,
        )
    return 0


def load_shards(folder: Path, limit: int | None = None, min_pixels: int = 0) -> dict[str, np.ndarray]:
    """Every finished shard under ``folder`` concatenated: depth, mask (bit-packed), joints,
    intrinsics; samples whose visible body has fewer than ``min_pixels`` pixels (nearly all
    behind an occluder) left out."""
    parts: dict[str, list] = {"depth": [], "mask": [], "joints": [], "intrinsics": []}
    for path in sorted(folder.glob("shard_*.npz"))[:limit]:
        with np.load(path) as d:
            keep = np.unpackbits(d["mask"], axis=-1).reshape(len(d["mask"]), -1).sum(axis=1) >= min_pixels
            parts["depth"].append(d["depth"][keep])
            parts["mask"].append(d["mask"][keep])
            parts["joints"].append(d["joints"][keep])
            parts["intrinsics"].append(d["intrinsics"][keep])
    return {k: np.concatenate(v) for k, v in parts.items()} if parts["depth"] else {}


def real_like(depth: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Augmentations towards the real Kinect frames of ``real/depth`` (smoother, fuller
    silhouettes, few holes inside the body): at random, holes inside the person filled from the
    nearest readings, the silhouette grown by a pixel or two (looser clothes, blockier edges),
    the person's depth smoothed. ``depth (H, W)`` metres (0 none), ``mask (H, W) bool``."""
    import cv2

    person = mask & (depth > 0)
    if not person.any():
        return depth, mask
    near = np.where(person, depth, np.float32(np.inf)).astype(np.float32)
    if rng.uniform() < 0.5:  # fill holes: the nearest (smallest) reading around
        k = int(rng.choice([3, 5]))
        closed = cv2.morphologyEx(person.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)).astype(bool)
        filled = cv2.erode(near, np.ones((k, k), np.uint8))
        new = closed & ~person & np.isfinite(filled)
        depth = np.where(new, filled, depth)
        person = person | new
        near = np.where(person, depth, np.float32(np.inf)).astype(np.float32)
    if rng.uniform() < 0.3:  # grow the silhouette
        k = int(rng.choice([3, 5]))
        grown = cv2.dilate(person.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        filled = cv2.erode(near, np.ones((k, k), np.uint8))
        new = grown & ~person & np.isfinite(filled)
        depth = np.where(new, filled, depth)
        person = person | new
    if rng.uniform() < 0.4:  # smooth the person's depth (normalised, so edges do not bleed)
        sigma = float(rng.uniform(0.7, 1.5))
        weight = cv2.GaussianBlur(person.astype(np.float32), (0, 0), sigma)
        blurred = cv2.GaussianBlur(np.where(person, depth, 0).astype(np.float32), (0, 0), sigma)
        depth = np.where(person, blurred / np.maximum(weight, 1e-6), depth)
    return depth.astype(np.float32), person


def occlude(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Part of the person hidden by something nearer (a wall's edge, a table, a box): the
    segmenter then keeps only the visible rest, so the mask loses a band from one side of the
    person's box or a block inside it; the joints keep their true place (the net learns to put
    hidden joints where the visible body implies). ``mask (H, W) bool``."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not len(rows):
        return mask
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    h, w = r1 - r0, c1 - c0
    out = mask.copy()
    kind = rng.integers(4)
    if kind == 0:  # a vertical edge (wall, door frame) hiding the left or right of the person
        cut = int(rng.uniform(0.15, 0.5) * w)
        if rng.uniform() < 0.5:
            out[:, c0 : c0 + cut] = False
        else:
            out[:, c1 - cut : c1] = False
    elif kind == 1:  # something low in front (a table, a box, a chair back)
        out[r1 - int(rng.uniform(0.15, 0.5) * h) : r1] = False
    else:  # a block inside the box
        bh, bw = int(rng.uniform(0.15, 0.4) * h), int(rng.uniform(0.2, 0.6) * w)
        top, left = r0 + int(rng.uniform(0, h - bh)), c0 + int(rng.uniform(0, w - bw))
        out[top : top + bh, left : left + bw] = False
    # keep most of the person: an occluder that hides nearly everything teaches nothing
    return out if out.sum() >= 0.4 * mask.sum() else mask


def make_batch(
    data: dict, index: np.ndarray, rng: np.random.Generator | None, domain: bool = False, occlusion: float = 0.0
) -> tuple[np.ndarray, ...]:
    """Crops and targets for samples ``index``: ``(x (B, 2, S, S), uv (B, J, 2) crop pixels,
    z (B, J) offset units, matrices (B, 2, 3), z_ref (B,))``. ``rng``: augment (box jitter,
    segmenter-like mask errors; ``domain``: also ``real_like``; ``occlusion``: the fraction of
    samples ``occlude`` hides part of); None: the run-time crop."""
    import cv2

    from videomocap.depth_detection import BOX_SCALE, DEPTH_SCALE_M, INPUT_SIZE, crop_depth, crop_matrix, mask_box

    xs, uvs, zs, mats, refs = [], [], [], [], []
    for i in index:
        depth = data["depth"][i].astype(np.float32) / 1000.0
        mask = np.unpackbits(data["mask"][i], axis=-1)[:, :320].astype(bool)
        if rng is not None:
            r = rng.uniform()
            if r < 0.2:
                mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            elif r < 0.45:  # a segmenter leaking into the floor or walls next to the person
                grown = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
                mask = grown & (depth > 0)
            rows = np.flatnonzero(mask.any(axis=1))
            if len(rows) and rng.uniform() < 0.25:  # the floor removal eating the soles
                cut = int(rng.uniform(0.0, 0.04) * (rows[-1] - rows[0]))
                if cut:
                    mask[rows[-1] - cut + 1 :] = False
            if domain:
                depth, mask = real_like(depth, mask, rng)
            if occlusion and rng.uniform() < occlusion:
                mask = occlude(mask, rng)
        box = mask_box(mask & (depth > 0), BOX_SCALE)
        if box is None:
            box = (np.array([160.0, 120.0]), 200.0)
        centre, side = box
        if rng is not None:
            side *= rng.uniform(0.92, 1.12)
            centre = centre + rng.normal(0.0, 0.03 * side, 2)
        matrix = crop_matrix(centre, side, INPUT_SIZE)
        x, z_ref = crop_depth(depth, mask, matrix, INPUT_SIZE)
        fx, fy, cx, cy = data["intrinsics"][i]
        j = data["joints"][i].astype(np.float64)
        pix = np.stack([fx * j[:, 0] / j[:, 2] + cx, fy * j[:, 1] / j[:, 2] + cy], 1)
        xs.append(x)
        uvs.append(pix @ matrix[:, :2].T + matrix[:, 2])
        zs.append((j[:, 2] - z_ref) / DEPTH_SCALE_M)
        mats.append(matrix)
        refs.append(z_ref)
    return (
        np.stack(xs),
        np.stack(uvs).astype(np.float32),
        np.stack(zs).astype(np.float32),
        np.stack(mats),
        np.array(refs),
    )


def evaluate(net, data: dict, batch: int = 64) -> dict:
    """Mean 3D error (mm) and fraction within 10 cm on ``data`` with the run-time crop and the
    run-time decoding (``decode_joints`` + ``backproject_joints``)."""
    import torch

    from videomocap.depth_detection import backproject_joints, decode_joints
    from videomocap.sources.base import CameraIntrinsics

    net.eval()
    errors = []
    with torch.no_grad():
        for a in range(0, len(data["depth"]), batch):
            index = np.arange(a, min(a + batch, len(data["depth"])))
            x, _, _, mats, refs = make_batch(data, index, None)
            logits, offsets = net(torch.from_numpy(x))
            for k, i in enumerate(index):
                uvz, _ = decode_joints(logits[k].numpy(), offsets[k].numpy(), net.stride)
                fx, fy, cx, cy = data["intrinsics"][i]
                pred = backproject_joints(uvz, mats[k], refs[k], CameraIntrinsics(320, 240, fx, fy, cx, cy))
                errors.append(np.linalg.norm(pred - data["joints"][i], axis=1))
    net.train()
    e = np.array(errors)
    return {
        "mean_mm": float(1e3 * e.mean()),
        "within_10cm": float((e < 0.1).mean()),
        "per_joint_mm": [round(float(1e3 * v), 1) for v in e.mean(axis=0)],
    }


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from videomocap.keypoint_model.depth_network import DepthJointNet, soft_argmax
    from videomocap.keypoint_model.network import heatmap_loss, heatmap_targets

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    run = Path(args.run)
    run.mkdir(parents=True, exist_ok=True)
    config = {k: v for k, v in vars(args).items()}
    (run / "config.json").write_text(json.dumps(config, indent=1))
    val = load_shards(Path(args.data) / "val")
    net = DepthJointNet(n_joints=len(DEPTH_JOINT_NAMES), hidden=args.hidden)
    if args.init:
        net.load_state_dict(torch.load(args.init, map_location="cpu")["model"])
    optimiser = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    log = open(run / "log.jsonl", "a")
    start, cpu0 = time.perf_counter(), time.process_time()
    budget = 60.0 * args.minutes
    train: dict = {}
    loaded = -1
    step, best = 0, float("inf")
    size = 128
    while True:
        elapsed = time.perf_counter() - start
        if elapsed > budget:
            break
        if step % 500 == 0:  # pick up shards the renderer finished meanwhile
            n_files = len(list((Path(args.data) / "train").glob("shard_*.npz")))
            if n_files != loaded:
                train = load_shards(Path(args.data) / "train", min_pixels=MIN_BODY_PIXELS)
                loaded = n_files
        lr = args.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, elapsed / budget)))
        if step < args.warmup:
            lr *= (step + 1) / args.warmup
        for group in optimiser.param_groups:
            group["lr"] = lr
        index = rng.integers(0, len(train["depth"]), args.batch)
        x, uv, z, _, _ = make_batch(train, index, rng, domain=args.domain, occlusion=args.occlusion)
        x, uv, z = torch.from_numpy(x), torch.from_numpy(uv), torch.from_numpy(z)
        logits, offsets = net(x)
        target = heatmap_targets(uv, size, size, net.stride, args.sigma)
        ce = heatmap_loss(logits, target).mean()
        puv, pz = soft_argmax(logits, offsets, net.stride)
        l_uv = (puv - uv).abs().sum(-1).mean() / net.stride
        l_z = (pz - z).abs().mean() * args.z_weight
        loss = ce + l_uv + l_z
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        step += 1
        if step % 50 == 0:
            row = {
                "step": step,
                "wall_s": round(time.perf_counter() - start, 1),
                "cpu_s": round(time.process_time() - cpu0, 1),
                "load": round(os.getloadavg()[0], 2),
                "lr": lr,
                "ce": round(float(ce), 4),
                "uv_cells": round(float(l_uv), 4),
                "z": round(float(l_z), 4),
                "train_images": int(len(train["depth"])),
            }
            if step % args.eval_every == 0:
                row["val"] = {k: v for k, v in evaluate(net, val).items() if k != "per_joint_mm"}
                if row["val"]["mean_mm"] < best:
                    best = row["val"]["mean_mm"]
                    torch.save(
                        {"model": net.state_dict(), "config": config, "step": step, "val": row["val"]}, run / "best.pt"
                    )
            log.write(json.dumps(row) + "\n")
            log.flush()
    torch.save({"model": net.state_dict(), "config": config, "step": step}, run / "last.pt")
    final = evaluate(net, val)
    if final["mean_mm"] < best:
        torch.save({"model": net.state_dict(), "config": config, "step": step, "val": final}, run / "best.pt")
    log.write(json.dumps({"step": step, "final_val": final, "best_mm": min(best, final["mean_mm"])}) + "\n")
    log.close()
    return 0


def train_command(config: dict) -> str:
    """The ``train`` command line that a run's ``config`` records."""
    flags = []
    for key, value in config.items():
        if key in ("command",) or value is None or value is False:
            continue
        flags.append(f"--{key.replace('_', '-')}" + ("" if value is True else f" {value}"))
    return "scripts/train_depth_joints.py train " + " ".join(flags)


def init_chain(config: dict) -> list[dict]:
    """The configs of the runs this one started from (``--init``), oldest first, then its own.
    The chain ends at a checkpoint ``import-onnx`` made (its config says ``imported_from``, and
    the commands before it) or at one no longer on disk."""
    chain = [config]
    while chain[0].get("init") and not chain[0].get("imported_from"):
        parent = Path(chain[0]["init"])
        found = parent.parent / "config.json" if parent.name == "best.pt" else None
        if found is not None and found.exists():
            chain.insert(0, json.loads(found.read_text()))
            continue
        if not parent.exists():
            break
        import torch

        found_config = torch.load(parent, map_location="cpu").get("config")
        if not found_config:
            break
        chain.insert(0, found_config)
    return chain


def chain_commands(chain: list[dict], data_commands: list[str]) -> list[str]:
    """The commands that made a run: those recorded before an imported start and its import,
    the ``render`` commands of its data (``data_commands``), then each ``train``."""
    commands = []
    first = chain[0].get("imported_from")
    if first:
        commands += list(first.get("commands", []))
        commands.append(f"scripts/train_depth_joints.py import-onnx --onnx {first['onnx']} --out {chain[1]['init']}"
                        f"  # sha256 {first['sha256']}")  # fmt: skip
        chain = chain[1:]
    return commands + list(data_commands) + [train_command(c) for c in chain]


def cmd_export(args: argparse.Namespace) -> int:
    """The ``best.pt`` of ``--run`` to ONNX (opset 17) plus its sidecar."""
    import hashlib

    import torch

    from videomocap.atomic import write_text_atomic
    from videomocap.depth_detection import BOX_SCALE, CONFIDENCE_RADIUS, DEPTH_CLIP, DEPTH_SCALE_M, INPUT_SIZE
    from videomocap.keypoint_model.depth_network import DepthJointNet

    checkpoint = torch.load(Path(args.run) / "best.pt", map_location="cpu")
    config = checkpoint["config"]
    net = DepthJointNet(n_joints=len(DEPTH_JOINT_NAMES), hidden=int(config["hidden"]))
    net.load_state_dict(checkpoint["model"])
    net.eval()
    out = Path(args.out)
    dummy = torch.zeros(1, 2, INPUT_SIZE, INPUT_SIZE)
    with atomic_path(out, suffix=".onnx") as tmp:
        torch.onnx.export(
            net,
            (dummy,),
            str(tmp),
            input_names=["depth_crop"],
            output_names=["heatmaps", "depth_offsets"],
            opset_version=17,
            dynamo=False,
        )
    sha = hashlib.sha256(out.read_bytes()).hexdigest()
    figures = json.loads(Path(args.figures).read_text()) if args.figures else None
    h = INPUT_SIZE // net.stride
    sidecar = {
        "what": "videomocap depth joint network: ShuffleNetV2 blocks + FPN head at stride 4 (hand-written, no "
        "pretrained weights); per joint a heatmap and a dense depth-offset map; one person per crop",
        "joint_names": list(DEPTH_JOINT_NAMES),
        "joint_definition": "end point of the ASF bone of that name (root: its position), camera frame metres, "
        "as joints_3d_camera of videomocap.synth",
        "input": {
            "name": "depth_crop",
            "shape": [1, 2, INPUT_SIZE, INPUT_SIZE],
            "size": INPUT_SIZE,
            "dtype": "float32",
            "box_scale": BOX_SCALE,
            "depth_scale_m": DEPTH_SCALE_M,
            "depth_clip": DEPTH_CLIP,
            "crop": "square of box_scale x the larger side of the person mask's box, centred on it, "
            "nearest-neighbour (videomocap.depth_detection.crop_matrix / crop_depth)",
            "normalisation": "channel 0 = clip((depth - median person depth) / depth_scale_m, +-depth_clip) "
            "on person pixels with a reading, 0 elsewhere; channel 1 = 1 there, 0 elsewhere",
        },
        "outputs": {"heatmaps": [1, len(DEPTH_JOINT_NAMES), h, h], "depth_offsets": [1, len(DEPTH_JOINT_NAMES), h, h]},
        "decoding": {
            "method": "soft-argmax",
            "stride": net.stride,
            "cell_centre": "cell (i, j) is crop pixel (stride j + (stride-1)/2, stride i + (stride-1)/2)",
            "depth": "z = median person depth + depth_scale_m x sum(softmax x depth_offsets)",
            "confidence": f"softmax mass within {CONFIDENCE_RADIUS} cells of the soft-argmax",
            "code": "videomocap.depth_detection.decode_joints, backproject_joints",
        },
        "sha256": sha,
        "training": {
            "data": "synthetic Kinect v1-like depth (videomocap.synth: render.Renderer, "
            "sensor.kinect_depth) of CMU mocap clips of subjects "
            + " ".join(SPLITS["train"])
            + " (validation: "
            + " ".join(SPLITS["val"])
            + "; held-out test subjects "
            + " ".join(TEST_SUBJECTS)
            + " never used)",
            "data_licences": "motions: CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu): 'free "
            "for all uses', may be included in commercial products but not resold, acknowledgement "
            "requested (../shared/data/cmu/README.md); body mesh, proxies and clothes: MakeHuman / MPFB2 "
            "assets, CC0 1.0 (../shared/data/body/README.md); all training images are synthetic renders "
            "made here, so the weights carry no research-only restriction",
            "config": config,
            "step": checkpoint.get("step"),
            "val_at_selection": checkpoint.get("val"),
            "note": args.note,
            "shards": {
                split: sorted(p.name for p in (Path(config["data"]) / split).glob("shard_*.npz")) for split in SPLITS
            },
            "commands": [
                *chain_commands(init_chain(config), args.data_commands),
                f"scripts/train_depth_joints.py export --run {args.run} --out {args.out}",
            ],
        },
        "measured": figures,
    }
    write_text_atomic(out.with_suffix(".json"), json.dumps(sidecar, indent=1) + "\n")
    print(json.dumps({"onnx": str(out), "sha256": sha, "bytes": out.stat().st_size}))
    return 0


def _scope_module(node_name: str) -> str:
    """The module path of a TorchScript-exported node: ``/s8/s8.0/branch1/branch1.0/branch1.0.0/Conv``
    -> ``s8.0.branch1.0.0`` (each scope repeats its parent's local name before its own suffix)."""
    path, previous = "", ""
    for part in node_name.strip("/").split("/")[:-1]:
        if previous and part.startswith(previous + "."):
            path += part[len(previous) :]
        else:
            path = f"{path}.{part}" if path else part
        previous = part
    return path


def cmd_import(args: argparse.Namespace) -> int:
    """A training checkpoint from a shipped ONNX (``--onnx``, its sidecar beside it), so a
    model can be fine-tuned when its ``best.pt`` is gone. The exporter folds each BatchNorm into
    the convolution before it; the weights go back into the ``DepthJointNet`` module named by
    each Conv node's scope, and each BatchNorm is split out again with the statistics of its
    convolution's output over ``--samples`` training crops (running mean and variance, scale =
    std, shift = folded bias + mean), so the network computes the ONNX function in eval mode and
    trains from batch statistics close to those it was trained with. Checked against
    onnxruntime on the validation crops."""
    import onnx
    import onnxruntime as ort
    import torch
    from onnx import numpy_helper

    from videomocap.keypoint_model.depth_network import DepthJointNet

    model = onnx.load(args.onnx)
    sidecar = json.loads(Path(args.onnx).with_suffix(".json").read_text())
    config = dict(sidecar["training"]["config"])
    weights = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    net = DepthJointNet(n_joints=len(DEPTH_JOINT_NAMES), hidden=int(config["hidden"]))
    modules = dict(net.named_modules())
    folded = []  # (conv module, its BatchNorm, folded bias)
    for node in model.graph.node:
        if node.op_type != "Conv":
            continue
        name = _scope_module(node.name)
        conv = modules.get(name)
        if not isinstance(conv, torch.nn.Conv2d):
            raise ValueError(f"{args.onnx}: {node.name} has no convolution {name!r} in DepthJointNet")
        w = torch.from_numpy(weights[node.input[1]].copy())
        if tuple(conv.weight.shape) != tuple(w.shape):
            raise ValueError(
                f"{args.onnx}: {node.name} has weights {tuple(w.shape)}, the network {tuple(conv.weight.shape)}"
            )
        b = torch.from_numpy(weights[node.input[2]].copy())
        with torch.no_grad():
            conv.weight.copy_(w)
            if conv.bias is not None:
                conv.bias.copy_(b)
                continue
        parent, index = name.rsplit(".", 1)
        bn = modules[f"{parent}.{int(index) + 1}"]
        if not isinstance(bn, torch.nn.BatchNorm2d):
            raise ValueError(f"{args.onnx}: {node.name} has a folded bias but no BatchNorm after it")
        with torch.no_grad():  # identity normalisation for now: bn(y) = y + b
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn.weight.fill_(1.0)
            bn.bias.copy_(b)
        folded.append((conv, bn, b))
    net.eval()
    train = load_shards(Path(args.data) / "train", limit=args.shards, min_pixels=MIN_BODY_PIXELS)
    rng = np.random.default_rng(0)
    index = rng.choice(len(train["depth"]), min(args.samples, len(train["depth"])), replace=False)
    x, *_ = make_batch(train, index, rng, domain=bool(config.get("domain")))
    sums = {id(conv): [0.0, 0.0, 0] for conv, _, _ in folded}

    def hook(module, _inputs, output):
        y = output.double()
        s = sums[id(module)]
        s[0] = s[0] + y.sum((0, 2, 3))
        s[1] = s[1] + (y * y).sum((0, 2, 3))
        s[2] += y.shape[0] * y.shape[2] * y.shape[3]

    handles = [conv.register_forward_hook(hook) for conv, _, _ in folded]
    with torch.no_grad():
        for a in range(0, len(x), 64):
            net(torch.from_numpy(x[a : a + 64]))
    for h in handles:
        h.remove()
    with torch.no_grad():
        for conv, bn, b in folded:
            total, squares, n = sums[id(conv)]
            mean = total / n
            var = (squares / n - mean * mean).clamp_min(1e-8)
            bn.running_mean.copy_(mean.float())
            bn.running_var.copy_(var.float())
            bn.weight.copy_(torch.sqrt(var + bn.eps).float())
            bn.bias.copy_(b + mean.float())
    val = load_shards(Path(args.data) / "val")
    vx, *_ = make_batch(val, np.arange(min(64, len(val["depth"]))), None)
    session = ort.InferenceSession(str(args.onnx), providers=["CPUExecutionProvider"])
    feed = session.get_inputs()[0].name
    runs = [session.run(None, {feed: vx[i : i + 1]}) for i in range(len(vx))]  # the export's batch is 1
    ref = [np.concatenate([r[k] for r in runs]) for k in range(len(runs[0]))]
    with torch.no_grad():
        got = net(torch.from_numpy(vx))
    diff = max(float(np.abs(r - g.numpy()).max()) for r, g in zip(ref, got, strict=True))
    if diff > 1e-3:
        raise ValueError(f"{args.onnx}: the imported network differs from onnxruntime by {diff:.2g}")
    config["imported_from"] = {
        "onnx": str(args.onnx),
        "sha256": sidecar["sha256"],
        "commands": sidecar["training"].get("commands", []),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out, suffix=".pt") as tmp:
        torch.save(
            {"model": net.state_dict(), "config": config, "step": sidecar["training"].get("step"),
             "val": sidecar["training"].get("val_at_selection")},
            tmp,
        )
    print(json.dumps({"checkpoint": str(out), "max_abs_diff_vs_onnxruntime": diff, "bn_split": len(folded)}))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render")
    r.add_argument("--split", choices=tuple(SPLITS), required=True)
    r.add_argument("--shards", required=True, help="a:b")
    r.add_argument("--shard-size", type=int, default=250)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--occluders", type=float, default=0.0, help="fraction of samples behind a box or a pillar")
    r.add_argument("--out", default=str(REPO / "build" / "depthnet" / "data"))
    t = sub.add_parser("train")
    t.add_argument("--data", default=str(REPO / "build" / "depthnet" / "data"))
    t.add_argument("--run", default=str(REPO / "build" / "depthnet" / "run"))
    t.add_argument("--minutes", type=float, default=45.0)
    t.add_argument("--batch", type=int, default=32)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--sigma", type=float, default=1.0, help="heatmap target sigma, cells")
    t.add_argument("--z-weight", type=float, default=6.0)
    t.add_argument("--hidden", type=int, default=64)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--eval-every", type=int, default=500)
    t.add_argument("--init", help="start from this checkpoint's weights")
    t.add_argument("--domain", action="store_true", help="real_like augmentations")
    t.add_argument("--occlusion", type=float, default=0.0, help="fraction of crops partly hidden (occlude)")
    t.add_argument("--warmup", type=int, default=200, help="linear learning-rate warm-up steps")
    t.add_argument("--seed", type=int, default=0)
    e = sub.add_parser("export")
    e.add_argument("--run", default=str(REPO / "build" / "depthnet" / "run"))
    e.add_argument("--out", default=str(REPO / "models" / "depth_joints.onnx"))
    e.add_argument("--figures", help="a bench_depth_joints.py JSON to record in the sidecar")
    e.add_argument("--note", help="how the run went (stopped early, ...), recorded in the sidecar")
    e.add_argument(
        "--data-command",
        dest="data_commands",
        action="append",
        help="a render command that made the run's shards (repeatable; default: val 0:2, train 0:40 and 40:80)",
    )
    i = sub.add_parser("import-onnx")
    i.add_argument("--onnx", default=str(REPO / "models" / "depth_joints.onnx"))
    i.add_argument("--data", default=str(REPO / "build" / "depthnet" / "data"))
    i.add_argument("--shards", type=int, default=4, help="training shards to draw the statistics from")
    i.add_argument("--samples", type=int, default=512)
    i.add_argument("--out", required=True, help="the checkpoint (.pt) to write")
    args = parser.parse_args(argv)
    if args.command == "export" and not args.data_commands:
        args.data_commands = [
            "scripts/train_depth_joints.py render --split val --shards 0:2",
            "scripts/train_depth_joints.py render --split train --shards 0:40 and --shards 40:80 alongside "
            "(stopped when the shards listed here were done)",
        ]
    commands = {"render": cmd_render, "train": cmd_train, "export": cmd_export, "import-onnx": cmd_import}
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
