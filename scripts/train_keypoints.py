"""Train the keypoint network (ShuffleNetV2 + SimCC or heatmap head, ``videomocap.keypoint_model``) on CPU.

``python scripts/train_keypoints.py --out build/kp_train --minutes 70`` trains on the real
annotated photographs of ``real_train`` (train splits; mapped by name, Buffy with a left/right
symmetric loss) mixed with pre-rendered synthetic crops (``scripts/render_keypoint_shard.py``
shards under ``build/kp_synth/train``, or several folders comma-separated, re-read as they
grow), with strong augmentation (``keypoint_model.data.augment``). The learning rate follows a
warm-up then a cosine over the training-time budget ``--minutes`` (2 shared cores run at very
different speeds from hour to hour, so the budget is wall time, not steps; the log records the
steps reached). Every ``--eval-minutes`` it evaluates PCK@0.2 (torso, 12 limb joints) on the LSP
``val`` split and on the synthetic ``val`` shard (CMU val subjects), writes ``last.pt`` and
keeps ``best.pt`` by LSP val PCK (never ``real/``). ``--resume`` (default on) continues from
``OUT/last.pt``. Samples are drawn deterministically from ``--seed`` and the sample index; log:
``OUT/log.jsonl``.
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
import torch

from videomocap.body import data_root
from videomocap.detection import decode_heatmaps, decode_simcc, person_score
from videomocap.keypoint_model import data
from videomocap.keypoint_model.network import (
    GrowBlock,
    HeatmapNet,
    build_model,
    heatmap_loss,
    heatmap_targets,
    simcc_loss,
    simcc_targets,
)
from videomocap.keypoint_model.pck import pck


class Mixture(torch.utils.data.Dataset):
    """Sample ``i`` -> one augmented crop, drawn from real (p = ``real_ratio``) or synthetic
    persons by a generator seeded with ``(seed, i)``: deterministic, resumable. With
    ``negative_ratio`` > 0 that share of the samples are crops with nobody in them
    (``data.negative_crop``), their keypoints flagged -1: "uniform target"."""

    def __init__(self, real, synth, backgrounds, size, seed, real_ratio, negative_ratio=0.0, length=10**9):
        self.real, self.synth, self.backgrounds = real, synth, backgrounds
        self.size, self.seed, self.real_ratio, self.length = size, seed, real_ratio, length
        self.negative_ratio = negative_ratio

    def __len__(self):
        return self.length

    def __getitem__(self, i):
        rng = np.random.default_rng([self.seed, i])
        if self.negative_ratio > 0 and rng.uniform() < self.negative_ratio:
            crop = data.negative_crop(rng, self.size, self.backgrounds)
            kp = np.zeros((data.K, 3), np.float32)
            kp[:, 2] = -1.0
            return torch.from_numpy(crop).permute(2, 0, 1).float(), torch.from_numpy(kp), torch.tensor(False)
        pool = self.real if (not self.synth or rng.uniform() < self.real_ratio) else self.synth
        person = pool[int(rng.integers(len(pool)))]
        crop, kp = data.augment(person, rng, self.size, self.backgrounds)
        return (torch.from_numpy(np.ascontiguousarray(crop)).permute(2, 0, 1).float(), torch.from_numpy(kp),
                torch.tensor(person.symmetric))


class Window(torch.utils.data.Sampler):
    def __init__(self, start, stop):
        self.start, self.stop = start, stop

    def __iter__(self):
        return iter(range(self.start, self.stop))

    def __len__(self):
        return self.stop - self.start


def batch_loss(model, images, keypoints, symmetric, sigma):
    """Mean per labelled keypoint of the soft-label cross entropy; keypoints flagged -1
    (crops with nobody in them) are scored against a uniform target (heatmap head only)."""
    mask = (keypoints[..., 2] > 0).float()
    negative = (keypoints[..., 2] < 0).float()
    flip = torch.from_numpy(data.FLIP)
    if isinstance(model, HeatmapNet):
        logits = model(images)
        target = heatmap_targets(keypoints[..., :2], model.height, model.width, model.stride, sigma[0])
        loss = (heatmap_loss(logits, target) * mask).sum(1)
        if symmetric.any():  # image-side left/right: the better of the two assignments
            swapped = (heatmap_loss(logits, target[:, flip]) * mask[:, flip]).sum(1)
            loss = torch.where(symmetric, torch.minimum(loss, swapped), loss)
        if negative.any():
            uniform = torch.full_like(target, 1.0 / (target.shape[-1] * target.shape[-2]))
            loss = loss + (heatmap_loss(logits, uniform) * negative).sum(1)
        return loss.sum() / (mask.sum() + negative.sum()).clamp_min(1.0)
    if negative.any():
        raise ValueError("crops with nobody in them (--negative-ratio) need the heatmap head")
    logits_x, logits_y = model(images)
    tx, ty = simcc_targets(keypoints[..., :2], model.width, model.height, model.split, sigma)
    loss = (simcc_loss(logits_x, logits_y, tx, ty) * mask).sum(1)
    if symmetric.any():  # image-side left/right: the better of the two assignments
        swapped = (simcc_loss(logits_x, logits_y, tx[:, flip], ty[:, flip]) * mask[:, flip]).sum(1)
        loss = torch.where(symmetric, torch.minimum(loss, swapped), loss)
    return loss.sum() / mask.sum().clamp_min(1.0)


@torch.no_grad()
def predict(model, crops: np.ndarray, batch: int = 64) -> np.ndarray:
    """``(N, H, W, 3) uint8`` crops -> ``(N, 24, 3)`` input pixels + confidence."""
    model.eval()
    out = []
    for i in range(0, len(crops), batch):
        x = torch.from_numpy(crops[i:i + batch]).permute(0, 3, 1, 2).float()
        if isinstance(model, HeatmapNet):
            out += [decode_heatmaps(h.numpy(), model.stride) for h in model(x)]
            continue
        lx, ly = model(x)
        out += [decode_simcc(a.numpy(), b.numpy(), model.split) for a, b in zip(lx, ly, strict=True)]
    model.train()
    return np.stack(out)


def mean_person_score(predicted: np.ndarray) -> float:
    """The tracker's person score (``detection.person_score``), averaged over ``predict``'s
    keypoints ``(N, 24, 3)``."""
    return float(np.mean([person_score(kp) for kp in predicted]))


def eval_set(people, size):
    crops, kps = zip(*[data.augment(p, None, size, [], train=False) for p in people], strict=True)
    return np.stack(crops), np.stack(kps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="build/kp_train")
    parser.add_argument("--synth", default="build/kp_synth/train", help="shard folder(s), comma-separated")
    parser.add_argument("--synth-val", default="build/kp_synth/val")
    parser.add_argument("--minutes", type=float, default=70.0, help="training-time budget (lr schedule)")
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--weight-decay", type=float, default=0.05)
    parser.add_argument("--real-ratio", type=float, default=0.6)
    parser.add_argument("--negative-ratio", type=float, default=0.0,
                        help="share of crops with nobody in them (person-free photographs), uniform target")
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=144)
    parser.add_argument("--widths", default="24,48,96,192")
    parser.add_argument("--hidden", type=int, default=192)
    parser.add_argument("--head", choices=("simcc", "heatmap"), default="simcc")
    parser.add_argument("--stride", type=int, choices=(4, 8), default=8,
                        help="heatmap stride; 4 adds a stride-4 refinement (--init may be a stride-8 checkpoint)")
    parser.add_argument("--grow", default="0,0,0",
                        help="GrowBlocks after the stride-8, 16 and 32 stages (start as the identity: --init may be "
                             "a checkpoint with fewer)")
    parser.add_argument("--grown-lr-scale", type=float, default=1.0,
                        help="the GrowBlocks' learning rate as a multiple of --lr (the trained weights move slower)")
    parser.add_argument("--sigma", type=float, default=4.0, help="label sigma in SimCC bins or heatmap cells")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--eval-minutes", type=float, default=5.0)
    parser.add_argument("--no-resume", action="store_true")
    parser.add_argument("--init", help="start from this checkpoint's weights (a new schedule and optimiser)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "log.jsonl", "a")

    def emit(record):
        record["time"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        log.write(json.dumps(record) + "\n")
        log.flush()
        print(json.dumps(record), flush=True)

    root = data_root()
    size = (args.height, args.width)
    real = data.load_real_train(root / "real_train", "train")
    backgrounds = data.load_backgrounds(root / "backgrounds", seed=args.seed)
    lsp_val = eval_set(data.load_coco_people(root / "real_train/lsp/annotations.json", data.NAME_MAPS["lsp"], "val",
                                             "lsp"), size)
    negatives_val = None
    if args.negative_ratio > 0:  # photographs the training draw never uses
        held_out = data.load_backgrounds(root / "backgrounds", count=60, seed=args.seed, skip=80)
        negatives_val = np.stack([data.negative_crop(np.random.default_rng([args.seed, 7, i]), size, held_out)
                                  for i in range(200)])
    synth_val = None
    if Path(args.synth_val, "labels.npz").exists():
        synth_val = eval_set(data.load_synth_shard(args.synth_val)[:300], size)
    model = build_model(vars(args))
    grown = {id(p) for m in model.modules() if isinstance(m, GrowBlock) for p in m.parameters()}
    groups = [{"params": [p for p in model.parameters() if id(p) not in grown], "scale": 1.0},
              {"params": [p for p in model.parameters() if id(p) in grown], "scale": args.grown_lr_scale}]
    opt = torch.optim.AdamW([g for g in groups if g["params"]], lr=args.lr, weight_decay=args.weight_decay)
    step, elapsed, best = 0, 0.0, -1.0
    if args.init and not (out / "last.pt").exists():
        init = torch.load(args.init, weights_only=True)
        if isinstance(model, HeatmapNet) and model.stride == 4 and int(init["config"].get("stride") or 8) == 8:
            fresh = model.load_stride8(init["model"])  # starts as the upsampled stride-8 heatmaps
            emit({"event": "init", "from": args.init, "stride8_to_4": True, "new_parameters": fresh})
        elif isinstance(model, HeatmapNet) and str(init["config"].get("grow") or "0,0,0") != args.grow:
            fresh = model.load_grown(init["model"])  # starts as the checkpoint's network
            emit({"event": "init", "from": args.init, "grown": args.grow, "new_parameters": len(fresh)})
        else:
            model.load_state_dict(init["model"])
            emit({"event": "init", "from": args.init})
    if not args.no_resume and (out / "last.pt").exists():
        state = torch.load(out / "last.pt", weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, elapsed, best = int(state["step"]), float(state["elapsed"]), float(state["best"])
        emit({"event": "resume", "step": step, "elapsed_s": elapsed, "best": best})
    config = {k: v for k, v in vars(args).items()}
    emit({"event": "start", "args": config, "n_real": len(real), "argv": sys.argv, "pid": os.getpid()})
    budget = args.minutes * 60.0
    sigma = (args.sigma, args.sigma)
    while elapsed < budget:
        synth = [p for folder in args.synth.split(",") if Path(folder, "labels.npz").exists()
                 for p in data.load_synth_shard(folder)]
        dataset = Mixture(real, synth, backgrounds, size, args.seed, args.real_ratio, args.negative_ratio)
        segment_end = elapsed + args.eval_minutes * 60.0
        window = Window(step * args.batch, (step + 100000) * args.batch)
        loader = torch.utils.data.DataLoader(dataset, batch_size=args.batch, sampler=window,
                                             num_workers=args.workers, persistent_workers=False, prefetch_factor=4)
        losses, seen, t_segment = [], 0, time.time()
        for images, keypoints, symmetric in loader:
            t0 = time.time()
            progress = min(elapsed / budget, 1.0)
            warm = min(1.0, (step + 1) / 100)
            lr = args.lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress)))
            for g in opt.param_groups:
                g["lr"] = lr * g["scale"]
            loss = batch_loss(model, images, keypoints, symmetric, sigma)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            losses.append(float(loss.detach()))
            seen += len(images)
            elapsed += time.time() - t0
            if step % 50 == 0:
                emit({"step": step, "loss": float(np.mean(losses[-50:])), "lr": lr, "elapsed_s": round(elapsed),
                      "img_per_s": round(seen / (time.time() - t_segment), 1), "n_synth": len(synth)})
            if elapsed >= segment_end or elapsed >= budget:
                break
        del loader
        record = {"event": "eval", "step": step, "elapsed_s": round(elapsed)}
        lsp_predicted = predict(model, lsp_val[0])
        lsp = pck(lsp_predicted, lsp_val[1])
        record["lsp_val_pck"] = lsp["mean"]
        if negatives_val is not None:
            record["lsp_val_person_score"] = mean_person_score(lsp_predicted)
            record["negatives_val_person_score"] = mean_person_score(predict(model, negatives_val))
        if synth_val is not None:
            record["synth_val_pck"] = pck(predict(model, synth_val[0]), synth_val[1])["mean"]
        state = {"model": model.state_dict(), "opt": opt.state_dict(), "step": step, "elapsed": elapsed,
                 "best": max(best, lsp["mean"]), "config": config, "lsp_val": lsp, "record": record}
        torch.save(state, out / "last.tmp.pt")
        os.replace(out / "last.tmp.pt", out / "last.pt")
        if lsp["mean"] > best:
            best = lsp["mean"]
            torch.save({"model": model.state_dict(), "step": step, "config": config, "record": record},
                       out / "best.tmp.pt")
            os.replace(out / "best.tmp.pt", out / "best.pt")
            record["best"] = True
        emit(record)
    emit({"event": "done", "step": step, "elapsed_s": round(elapsed), "best_lsp_val_pck": best})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
