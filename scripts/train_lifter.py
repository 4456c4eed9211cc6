"""Train the 2D -> 3D lifting network (``videomocap.fitting.lifting``) and export it to ONNX.

Training data, CMU train split only (never the bench's val clips or the test subjects):

- ``--renders`` (``scripts/render_lift_data.py``): segments rendered on random bodies and
  webcams and run through the shipped keypoint model: the detector's real errors;
- CMU poses (every train clip at 30 fps, ``--bodies`` random bodies per clip, a random webcam
  per 120-frame chunk, cached in ``--mocap-cache``) projected, with the keypoint model's errors
  transplanted from a random render window (its offsets from the truth in units of the person's
  height, and its confidences), or, for a share ``--gaussian``, Gaussian noise correlated in
  time.

Windows of the receptive field (27 frames with ``--blocks 2``, 81 with 3; ``--init`` from a
run with fewer blocks grows it, ``grow_from``), the centre frame's pelvis-relative camera-frame
landmarks as the target (``--future F``: the frame F frames before the window's end; 0 trains
the causal lifter of live capture, exported to ``models/lifter_live.onnx``), mirrored half the
time; loss: the mean per-landmark distance. The network trains in its strided
form (VideoPose3D's trick: the same weights, one output per window) and is exported in its
dilated form (any length). Selection: the PA-MPJPE of the 24 landmarks on the renders of the
bench's val clips through the keypoint model (``build/bench_capture/renders``, made by
``scripts/bench_capture.py --split val --detector``).

    .venv/bin/python scripts/train_lifter.py --renders build/lift/data --minutes 20 -o build/lift/run1
    .venv/bin/python scripts/train_lifter.py --renders build/lift/data,build/lift/data_seed3 --blocks 3 \
        --init build/lift/run1/best.pt --minutes 40 -o build/lift/run2   (81 frames, grown from run1)
    .venv/bin/python scripts/train_lifter.py --export build/lift/run1/best.pt   (-> models/lifter.onnx + .json)
    .venv/bin/python scripts/train_lifter.py --renders build/lift/data --blocks 3 --future 0 \
        --init models/lifter.onnx --minutes 30 -o build/lift/live   (causal; --export -> models/lifter_live.onnx)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

REPO = Path(__file__).resolve().parents[1]

from videomocap.body import KEYPOINT_NAMES  # noqa: E402
from videomocap.fitting.lifting import RECEPTIVE_FIELD as RF  # noqa: E402


def _indices(*names: str) -> list[int]:
    return [KEYPOINT_NAMES.index(n) for n in names]


# keypoint dropout (``--drop``): what an occluded limb, or a frame cut at the knees or the hips, takes away
_LIMB_PARTS = (("elbow", "wrist"), ("wrist",), ("knee", "ankle", "heel", "big_toe"), ("ankle", "heel", "big_toe"))
LIMBS = [_indices(*(f"{side}_{part}" for part in parts)) for side in ("left", "right") for parts in _LIMB_PARTS]
BELOW_KNEES = _indices(*(f"{s}_{p}" for s in ("left", "right") for p in ("ankle", "heel", "big_toe")))
BELOW_HIPS = BELOW_KNEES + _indices("left_knee", "right_knee")


def build_model(channels: int, dropout: float, n_in: int, n_out: int, blocks: int = 2):
    """The lifter with ``blocks`` residual blocks after the first layer: dilations 3, 9, 27, ...
    (receptive field ``3 ** (blocks + 1)``: 27 with 2 blocks, 81 with 3)."""
    from torch import nn

    class TemporalLifter(nn.Module):
        """Dilated temporal convolutions (receptive field ``receptive_field``: dilations 1, 3,
        9, ...); ``strided``: the training form, kernels 3 with stride 3 on exactly
        ``receptive_field`` frames (identical weights)."""

        def __init__(self) -> None:
            super().__init__()
            self.receptive_field = 3 ** (blocks + 1)
            self.expand = nn.Conv1d(n_in, channels, 3, bias=False)
            self.expand_bn = nn.BatchNorm1d(channels, momentum=0.1)
            self.convs = nn.ModuleList([nn.Conv1d(channels, channels, 3, bias=False) for _ in range(blocks)])
            self.bns = nn.ModuleList([nn.BatchNorm1d(channels, momentum=0.1) for _ in range(blocks)])
            self.points = nn.ModuleList([nn.Conv1d(channels, channels, 1, bias=False) for _ in range(blocks)])
            self.point_bns = nn.ModuleList([nn.BatchNorm1d(channels, momentum=0.1) for _ in range(blocks)])
            self.shrink = nn.Conv1d(channels, n_out, 1)
            self.drop = nn.Dropout(dropout)
            self.strided = True

        def _conv(self, conv, x, dilation):
            if self.strided:
                return nn.functional.conv1d(x, conv.weight, None, stride=3)
            return nn.functional.conv1d(x, conv.weight, None, dilation=dilation)

        def forward(self, x):
            relu = nn.functional.relu
            x = self.drop(relu(self.expand_bn(self._conv(self.expand, x, 1))))
            for i in range(len(self.convs)):
                dilation = 3 ** (i + 1)
                residual = x[:, :, 1::3] if self.strided else x[:, :, dilation:-dilation]
                x = self.drop(relu(self.bns[i](self._conv(self.convs[i], x, dilation))))
                x = self.drop(relu(self.point_bns[i](self.points[i](x))))
                x = residual + x
            return self.shrink(x)

    return TemporalLifter()


def grow_from(model, state: dict) -> int:
    """Load ``state`` (a checkpoint's ``model`` of the same width and fewer or as many blocks)
    into ``model``; the blocks it lacks start as the identity (their last batch norm's scale
    and shift zero, so each adds nothing to its residual): the grown network computes what the
    smaller one did, now at the centre of a wider window. Returns the number of new blocks."""
    import torch

    missing, unexpected = model.load_state_dict(state, strict=False)
    if unexpected:
        raise ValueError(f"checkpoint has layers this model lacks: {unexpected[:4]}")
    block_layers = ("convs.", "bns.", "points.", "point_bns.")  # the modules a block has, one entry each
    new = sorted({int(k.split(".")[1]) for k in missing if k.startswith(block_layers)})
    if any(not k.startswith(block_layers) for k in missing):
        raise ValueError(f"checkpoint lacks layers that are not blocks: {missing[:4]}")
    with torch.no_grad():
        for i in new:
            model.point_bns[i].weight.zero_()
            model.point_bns[i].bias.zero_()
    return len(new)


def folded_convolutions(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``(weight, bias)`` of each convolution of a lifter that ``export`` wrote (each batch
    norm folded in), in graph order: expand, then per block its kernel-3 and 1x1 convolutions,
    then shrink."""
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(path)).graph
    arrays = {i.name: np.array(numpy_helper.to_array(i)) for i in graph.initializer}
    return [(arrays[n.input[1]], arrays[n.input[2]]) for n in graph.node if n.op_type == "Conv"]


def unfold_onnx(model, path: Path, x: np.ndarray) -> dict:
    """Load a lifter that ``export`` wrote (each batch norm folded into its convolution) into
    ``model`` (the same width and blocks), so that a run can go on from the shipped
    ``models/lifter.onnx`` when the checkpoint it came from is gone. A folded layer ``W * x + b``
    becomes the convolution ``W`` and a batch norm whose running mean and variance are those of
    ``W * x`` on ``x`` (a batch of training windows) and whose scale and shift give ``W * x + b``
    back: the network computes what the ONNX model does, exactly in eval mode, and in training
    mode on batches like ``x``. Returns its provenance from its sidecar, as ``started_from``
    reads it back: ``checkpoint``, ``sha256``, ``command``, ``val`` and the chain before it."""
    import torch

    folded = folded_convolutions(path)
    layers = [(model.expand, model.expand_bn)]
    for i in range(len(model.convs)):
        layers += [(model.convs[i], model.bns[i]), (model.points[i], model.point_bns[i])]
    if len(folded) != len(layers) + 1:
        raise ValueError(f"{path}: {len(folded)} convolutions, "
                         f"a lifter of {len(model.convs)} blocks has {len(layers) + 1}")
    for (conv, bn), (weight, bias) in zip(layers, folded[:-1], strict=True):
        if tuple(conv.weight.shape) != weight.shape:
            raise ValueError(f"{path}: a {weight.shape} convolution where this model has {tuple(conv.weight.shape)}")
        with torch.no_grad():  # first the identity with the folded shift: eval mode computes W * x + b
            conv.weight.copy_(torch.from_numpy(weight))
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.from_numpy(bias))
    with torch.no_grad():
        model.shrink.weight.copy_(torch.from_numpy(folded[-1][0]))
        model.shrink.bias.copy_(torch.from_numpy(folded[-1][1]))
    stats = {}

    def keep(bn):
        def hook(_module, inputs):
            stats[bn] = (inputs[0].mean(dim=(0, 2)), inputs[0].var(dim=(0, 2), unbiased=False))
        return hook

    hooks = [bn.register_forward_pre_hook(keep(bn)) for _, bn in layers]
    model.eval()
    with torch.no_grad():
        model(torch.from_numpy(x.astype(np.float32)))
        for _, bn in layers:
            mean, var = stats[bn]
            bn.bias.add_(mean)  # (W x - mean) / sqrt(var + eps) * sqrt(var + eps) + b + mean = W x + b
            bn.weight.copy_(torch.sqrt(var + bn.eps))
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(var)
    for hook in hooks:
        hook.remove()
    model.train()
    sidecar_path = path.with_suffix(".json")
    sidecar = json.loads(sidecar_path.read_text()) if sidecar_path.exists() else {}
    training = sidecar.get("training", {})
    return {"checkpoint": str(path), "sha256": sidecar.get("sha256"), "command": training.get("command"),
            "val": sidecar.get("measured", {}).get("val"), "started_from": training.get("started_from", [])}


# ------------------------------------------------------------------ data


def height_px(pixels: np.ndarray) -> np.ndarray:
    """Per frame of ``pixels`` ``(T, 24, 2)``, the person's size as the fitter measures it
    (``person_height_px`` of every point)."""
    from videomocap.fitting.monocular import person_height_px

    ones = np.ones(pixels.shape[1:2] + (1,))
    return np.array([person_height_px(np.concatenate([p, ones], axis=1), 0.0) for p in pixels])


def load_renders(folder: Path) -> list[dict]:
    out = []
    for path in sorted(folder.glob("seg_*.npz")):
        with np.load(path) as d:
            if len(d["pixels"]) < 8:
                continue
            out.append({k: d[k] for k in ("detected", "pixels", "landmarks", "intrinsics")})
    return out


def mocap_chunks(cache: Path, bodies: int, seed: int) -> list[dict]:
    """Every train clip at 30 fps (less the bench's clips) on ``bodies`` random bodies, a random
    webcam per 120-frame chunk: projected landmarks and camera-frame landmarks."""
    if cache.exists():
        with np.load(cache) as d:
            bounds, pixels, landmarks, intrinsics = d["bounds"], d["pixels"], d["landmarks"], d["intrinsics"]
        return [
            {"pixels": pixels[a:b], "landmarks": landmarks[a:b], "intrinsics": intrinsics[i]}
            for i, (a, b) in enumerate(bounds)
        ]
    from render_lift_data import train_clips
    from tqdm import tqdm

    from videomocap.body import Body, Shape
    from videomocap.skeleton import load_amc, load_asf
    from videomocap.synth.clip import clip_camera

    rng = np.random.default_rng(seed)
    chunks = []
    skeletons: dict[str, object] = {}
    for asf, amc, _, fps in tqdm(train_clips(), desc="mocap clips"):
        skeleton = skeletons.setdefault(asf, load_asf(asf))
        motion = load_amc(amc, skeleton).grounded()
        every = max(1, round(fps / 30))
        for _ in range(bodies):
            body = Body.from_skeleton(skeleton, Shape.random(rng))
            phase = int(rng.integers(every))
            frames = np.arange(phase, motion.n_frames, every)
            for a in range(0, len(frames), 120):
                part = frames[a : a + 120]
                if len(part) < 16:
                    continue
                camera = clip_camera(rng, body, motion, part, "webcam", 640, 480)
                landmarks = camera.to_camera(body.landmarks(motion.dofs[part]))
                chunks.append({
                    "pixels": camera.project(landmarks).astype(np.float32),
                    "landmarks": landmarks.astype(np.float32),
                    "intrinsics": np.array([camera.fx, camera.fy, camera.cx, camera.cy]),
                })
    lengths = np.array([len(c["pixels"]) for c in chunks])
    ends = np.cumsum(lengths)
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, pixels=np.concatenate([c["pixels"] for c in chunks]),
             landmarks=np.concatenate([c["landmarks"] for c in chunks]),
             intrinsics=np.array([c["intrinsics"] for c in chunks]), bounds=np.stack([ends - lengths, ends], 1))
    return chunks


def val_cases() -> list[dict]:
    """The bench's val clips, rendered, through the shipped keypoint model (the bench's renders
    and its keypoint cache: ``bench_capture.py --split val --detector`` makes them)."""
    from bench_capture import SPLITS, detected_keypoints

    from videomocap.body import KEYPOINT_NAMES

    out = []
    for folder in sorted(Path(REPO / "build/bench_capture/renders").glob("*_f120")):
        clip = "_".join(folder.name.split("_")[:2])
        if clip not in SPLITS["val"]:
            continue
        document = json.loads((folder / "annotations.json").read_text())
        by_image = {a["image_id"]: a for a in document["annotations"]}
        images = [im for im in document["images"] if im.get("modality", "rgb") == "rgb"]
        c = images[0]["camera"]
        out.append({
            "clip": clip,
            "detected": detected_keypoints(folder / "rgb.mp4"),
            "landmarks": np.array([[by_image[im["id"]]["keypoints_3d_camera"][n] for n in KEYPOINT_NAMES]
                                   for im in images]),
            "intrinsics": np.array([c["fx"], c["fy"], c["cx"], c["cy"]]),
        })
    return out


class Sampler:
    """Training windows: every sequence concatenated into flat arrays, windows gathered by index
    (a window never crosses a sequence's end: its ends repeat, as at run time)."""

    def __init__(self, renders: list[dict], mocap: list[dict], gaussian: float, rng: np.random.Generator,
                 receptive_field: int = RF, drop: float = 0.0, future: int | None = None):
        from videomocap.fitting.lifting import PELVIS, features

        self.rng, self.gaussian, self.rf, self.drop = rng, gaussian, int(receptive_field), float(drop)
        self.future = self.rf // 2 if future is None else int(future)  # frames of a window after its target
        self.render = self._flat(renders)
        d = self.render
        h = height_px(d["pixels"])[:, None, None]
        d["offset"] = np.where(d["detected"][..., 2:] > 0, (d["detected"][..., :2] - d["pixels"]) / h, 0.0)
        d["confidence"] = d["detected"][..., 2]
        d["features"] = np.concatenate([features(r["detected"], r["intrinsics"])[0] for r in renders])
        self.mocap = self._flat(mocap) if mocap else None
        if self.mocap is not None:
            self.mocap["height"] = height_px(self.mocap["pixels"])
        for flat in (self.render, self.mocap):
            if flat is not None:
                flat["target"] = flat["landmarks"] - flat["landmarks"][:, PELVIS : PELVIS + 1]

    @staticmethod
    def _flat(seqs: list[dict]) -> dict:
        lengths = np.array([len(q["pixels"]) for q in seqs])
        out = {k: np.concatenate([q[k] for q in seqs]).astype(np.float64) for k in seqs[0] if k != "intrinsics"}
        out["intrinsics"] = np.repeat(np.array([q["intrinsics"] for q in seqs]), lengths, axis=0)
        out["starts"] = np.cumsum(lengths) - lengths
        out["lengths"] = lengths
        return out

    def _pick(self, flat: dict, n: int):
        """``(n, rf)`` flat frame indices of random windows and ``(n,)`` their targets (``future``
        frames before each window's end)."""
        which = self.rng.integers(len(flat["lengths"]), size=n)
        lengths = flat["lengths"][which]
        t = (self.rng.random(n) * lengths).astype(int)
        local = np.clip(t[:, None] + np.arange(self.rf)[None] - (self.rf - 1 - self.future), 0, lengths[:, None] - 1)
        base = flat["starts"][which][:, None]
        return base + local, base[:, 0] + t

    @staticmethod
    def _features(kp: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
        """``lifting.features`` of windows ``(n, rf, 24, 3)`` seen by per-frame cameras
        ``(n, rf, 4)``: normalised per frame first, then through ``features`` with the identity."""
        from videomocap.fitting.lifting import features

        kp = np.array(kp, dtype=np.float64, copy=True)
        fx, fy, cx, cy = (intrinsics[..., i][..., None] for i in range(4))
        kp[..., 0] = (kp[..., 0] - cx) / fx
        kp[..., 1] = (kp[..., 1] - cy) / fy
        n, rf = kp.shape[:2]
        return features(kp.reshape(n * rf, 24, 3), (1.0, 1.0, 0.0, 0.0))[0].reshape(n, rf, -1)

    def keep_mask(self, n: int) -> np.ndarray:
        """``(n, rf, 24)`` 0/1: which keypoints a window keeps, one of three ways of losing them
        (``--drop``): a limb occluded for a stretch of the window, the legs below the knees (or
        the hips) out of the frame throughout, or each keypoint missing at random (5-30 %)."""
        keep = np.ones((n, self.rf, 24))
        kind = self.rng.integers(3, size=n)
        span = self.rng.integers(1, self.rf + 1, size=n)
        start = (self.rng.random(n) * (self.rf - span + 1)).astype(int)
        frames = np.arange(self.rf)[None]
        in_span = (frames >= start[:, None]) & (frames < (start + span)[:, None])  # (n, rf)
        for i in np.flatnonzero(kind == 0):
            keep[i][np.ix_(in_span[i], LIMBS[self.rng.integers(len(LIMBS))])] = 0.0
        for i in np.flatnonzero(kind == 1):
            keep[i][:, BELOW_KNEES if self.rng.random() < 0.7 else BELOW_HIPS] = 0.0
        rate = self.rng.uniform(0.05, 0.3, size=(n, 1, 1))
        random = kind == 2
        keep[random] = (self.rng.random((int(random.sum()), self.rf, 24)) >= rate[random]).astype(float)
        return keep

    def batch(self, n: int, render_share: float):
        from videomocap.fitting.lifting import SWAP, mirrored, mirrored_output

        n_render = int(round(n * render_share)) if self.mocap is not None else n
        w, c = self._pick(self.render, n_render)
        xs, ys = [self.render["features"][w]], [self.render["target"][c]]
        dropped = self.rng.random(n_render) < self.drop
        if dropped.any():  # those windows' features again, with keypoints taken away
            kp = self.render["detected"][w[dropped]].copy()  # (d, rf, 24, 3)
            kp[..., 2] *= self.keep_mask(kp.shape[0])
            xs[0] = xs[0].copy()
            xs[0][dropped] = self._features(kp, self.render["intrinsics"][w[dropped]])
        m = n - n_render
        if m:
            mo, donor = self.mocap, self.render
            w, c = self._pick(mo, m)
            dw, _ = self._pick(donor, m)
            h = mo["height"][w][..., None, None]  # (m, rf, 1, 1)
            offset, conf = donor["offset"][dw], donor["confidence"][dw]  # (m, rf, 24, 2), (m, rf, 24)
            flip = self.rng.random(m) < 0.5  # the donor's errors mirrored (labels exchanged)
            offset[flip] = offset[flip][:, :, SWAP] * np.array([-1.0, 1.0])
            conf[flip] = conf[flip][:, :, SWAP]
            gauss = self.rng.random(m) < self.gaussian  # or Gaussian, half of it shared over the window
            g = int(gauss.sum())
            if g:
                scale = self.rng.uniform(0.003, 0.05, (g, 1, 1, 1))
                noise = scale * (self.rng.normal(0, 1, (g, self.rf, 24, 2)) + self.rng.normal(0, 1, (g, 1, 24, 2)))
                offset[gauss] = noise
                conf[gauss] = np.clip(1.0 - np.linalg.norm(noise, axis=-1) * 8, 0.3, 1.0)
                conf[gauss] *= self.rng.random((g, self.rf, 24)) >= 0.04
            dropped = self.rng.random(m) < self.drop
            conf[dropped] *= self.keep_mask(int(dropped.sum()))
            kp = np.concatenate([mo["pixels"][w] + offset * h, conf[..., None]], -1)
            xs.append(self._features(kp, mo["intrinsics"][w]))
            ys.append(mo["target"][c])
        x = np.concatenate(xs)  # (n, rf, F)
        y = np.concatenate(ys)  # (n, 24, 3)
        flip = self.rng.random(n) < 0.5
        x[flip] = mirrored(x[flip])
        y[flip] = mirrored_output(y[flip])
        return x.transpose(0, 2, 1).astype(np.float32), y.astype(np.float32)


def evaluate(model, cases: list[dict], future: int | None = None) -> dict:
    import torch

    from videomocap.fitting.lifting import PELVIS, features, mirrored, mirrored_output, windows_padded
    from videomocap.metrics import pa_mpjpe

    model.eval()
    model.strided = False
    pas, mpjpes = [], []
    with torch.no_grad():
        for case in cases:
            rows, ok = features(case["detected"], case["intrinsics"])

            def run(r):
                x = torch.from_numpy(windows_padded(r, model.receptive_field, future).T[None].astype(np.float32))
                return model(x)[0].numpy().T.reshape(len(r), 24, 3)

            out = 0.5 * (run(rows) + mirrored_output(run(mirrored(rows))))
            target = case["landmarks"] - case["landmarks"][:, PELVIS : PELVIS + 1]
            pas.append(pa_mpjpe(out[ok], target[ok]))
            mpjpes.append(float(np.linalg.norm(out[ok] - target[ok], axis=-1).mean()))
    model.strided = True
    model.train()
    return {"pa_mm": round(1000 * float(np.mean(pas)), 2), "mpjpe_mm": round(1000 * float(np.mean(mpjpes)), 2),
            "per_clip_pa_mm": {c["clip"]: round(1000 * p, 1) for c, p in zip(cases, pas, strict=True)}}


def train(args) -> int:
    import torch

    from videomocap.fitting.lifting import N_FEATURES, N_KEYPOINTS

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    renders = [r for folder in args.renders.split(",") for r in load_renders(Path(folder))]
    mocap = mocap_chunks(args.mocap_cache, args.bodies, args.seed) if args.mocap_share > 0 else []
    cases = val_cases()
    print(f"{len(renders)} render segments ({sum(len(r['pixels']) for r in renders)} frames), "
          f"{len(mocap)} mocap chunks ({sum(len(m['pixels']) for m in mocap)} frames), {len(cases)} val clips",
          file=sys.stderr, flush=True)
    model = build_model(args.channels, args.dropout, N_FEATURES, 3 * N_KEYPOINTS, args.blocks)
    if args.future is not None and not 0 <= args.future <= model.receptive_field // 2:
        raise SystemExit(f"--future must be in [0, {model.receptive_field // 2}] "
                         f"for a window of {model.receptive_field}")
    sampler = Sampler(renders, mocap, args.gaussian, rng, model.receptive_field, args.drop, args.future)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    if args.init is not None and args.init.suffix == ".onnx":  # an exported lifter, its checkpoint gone
        config["init_from"] = unfold_onnx(model, args.init, sampler.batch(2048, 1.0 - args.mocap_share)[0])
        print(f"from {args.init} (batch norms unfolded), receptive field {model.receptive_field}",
              file=sys.stderr, flush=True)
    elif args.init is not None:  # go on from an earlier run (same width, as many blocks or fewer), a new cosine cycle
        grown = grow_from(model, torch.load(args.init, map_location="cpu", weights_only=False)["model"])
        print(f"from {args.init}: {grown} new block(s), receptive field {model.receptive_field}",
              file=sys.stderr, flush=True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    args.output.mkdir(parents=True, exist_ok=True)
    log = []

    def checkpoint(result: dict, best: float | None) -> float:
        """Log ``result``, save ``last.pt`` and, when it is the best so far, ``best.pt``."""
        log.append(result)
        state = {"model": model.state_dict(), "config": config, "val": result}
        torch.save(state, args.output / "last.pt")
        if best is None or result["pa_mm"] < best:
            torch.save(state, args.output / "best.pt")
            return result["pa_mm"]
        return best

    best = None
    start = time.time()
    step = 0
    next_eval = args.eval_minutes
    total = args.minutes * 60
    while True:
        elapsed = time.time() - start
        if elapsed > total:
            break
        lr = args.lr * 0.5 * (1 + np.cos(np.pi * min(elapsed / total, 1.0)))
        for group in optimizer.param_groups:
            group["lr"] = lr
        x, y = sampler.batch(args.batch, 1.0 - args.mocap_share)
        out = model(torch.from_numpy(x))[:, :, 0].reshape(-1, N_KEYPOINTS, 3)
        loss = torch.linalg.norm(out - torch.from_numpy(y), dim=-1).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        step += 1
        if step % 50 == 0:
            print(f"step {step} {elapsed / 60:.1f} min loss {1000 * loss.item():.1f} mm lr {lr:.2e}",
                  file=sys.stderr, flush=True)
        if elapsed / 60 >= next_eval or time.time() - start > total:
            next_eval += args.eval_minutes
            result = evaluate(model, cases, args.future)
            result.update(step=step, minutes=round(elapsed / 60, 1), loss_mm=round(1000 * loss.item(), 1))
            print(json.dumps(result), file=sys.stderr, flush=True)
            best = checkpoint(result, best)
    result = evaluate(model, cases, args.future)
    result.update(step=step, minutes=round((time.time() - start) / 60, 1))
    checkpoint(result, best)
    (args.output / "log.json").write_text(json.dumps(log, indent=1))
    print(json.dumps({"best_val_pa_mm": min(r["pa_mm"] for r in log), "evals": len(log)}))
    return 0


def command_of(config: dict) -> str:
    """The training command line that ``config`` (a checkpoint's) stands for."""
    return (
        f"python scripts/train_lifter.py --renders {config['renders']} --minutes {config['minutes']} "
        f"--channels {config['channels']} --dropout {config['dropout']} --lr {config['lr']} "
        f"--batch {config['batch']} --mocap-share {config['mocap_share']} --gaussian {config['gaussian']} "
        f"--bodies {config['bodies']} --seed {config['seed']} -o {config['output']}"
        + (f" --blocks {config['blocks']}" if config.get("blocks", 2) != 2 else "")
        + (f" --drop {config['drop']}" if config.get("drop", 0.0) else "")
        + (f" --future {config['future']}" if config.get("future") is not None else "")
        + (f" --init {config['init']}" if config.get("init") else "")
    )


def started_from(config: dict) -> list[dict]:
    """The chain of runs that ``config`` went on from (``--init``), each with its command and
    its checkpoint's val figures, earliest first; empty for a run from scratch."""
    import torch

    chain = []
    while config.get("init"):
        if config.get("init_from"):  # an exported lifter: its sidecar's chain, recorded when training began
            origin = config["init_from"]
            chain.append({k: origin[k] for k in ("checkpoint", "sha256", "command", "val")})
            chain.extend(origin["started_from"][::-1])
            break
        path = Path(config["init"])
        if not path.exists():
            chain.append({"checkpoint": str(path), "note": "not on this machine"})
            break
        state = torch.load(path, map_location="cpu", weights_only=False)
        config = {k: str(v) if isinstance(v, Path) else v for k, v in state["config"].items()}
        chain.append({"checkpoint": str(path), "command": command_of(config), "val": state.get("val")})
    return chain[::-1]


def future_of(config: dict, receptive_field: int) -> int:
    """The frames after its target that a run's windows read (``--future``; centred without it)."""
    future = config.get("future")
    return receptive_field // 2 if future is None else int(future)


def export(checkpoint: Path, output: Path | None = None) -> int:
    """``checkpoint`` to ONNX with its sidecar at ``output`` (default ``models/lifter.onnx`` for a
    centred run, ``models/lifter_live.onnx`` for a causal one; any other needs ``output``)."""
    import torch

    from videomocap.atomic import atomic_path
    from videomocap.fitting.lifting import N_FEATURES, N_KEYPOINTS
    from videomocap.prior.model import sha256

    state = torch.load(checkpoint, map_location="cpu", weights_only=False)
    config = state["config"]
    blocks = int(config.get("blocks", 2))
    model = build_model(config["channels"], config["dropout"], N_FEATURES, 3 * N_KEYPOINTS, blocks)
    model.load_state_dict(state["model"])
    model.eval()
    model.strided = False
    rf = model.receptive_field
    future = future_of(config, rf)
    if output is None:
        if future not in (0, rf // 2):
            raise SystemExit(f"{checkpoint}: a lifter reading {future} frames ahead is neither the offline "
                             "(centred) nor the live (causal) one: give --onnx PATH")
        output = REPO / "models" / ("lifter_live.onnx" if future == 0 else "lifter.onnx")
    x = torch.randn(1, N_FEATURES, 60 + rf - 1)
    with atomic_path(output, suffix=".onnx") as tmp:
        torch.onnx.export(model, (x,), str(tmp), opset_version=17, dynamo=False, input_names=["features"],
                          output_names=["landmarks"], dynamic_axes={"features": {2: "time"}, "landmarks": {2: "time"}})
    import onnxruntime as ort

    session = ort.InferenceSession(str(output), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        reference = model(x).numpy()
    got = session.run(None, {"features": x.numpy()})[0]
    assert np.abs(got - reference).max() < 1e-4, np.abs(got - reference).max()
    sidecar = output.with_suffix(".json")
    document = {
        "what": "videomocap 2D->3D lifting network: dilated temporal convolutions after VideoPose3D "
        f"(Pavllo et al. 2019), receptive field {rf} frames (dilations "
        f"{', '.join(str(3 ** i) for i in range(blocks + 1))}), "
        f"{config['channels']} channels, {sum(p.numel() for p in model.parameters())} parameters",
        "receptive_field": rf,
        "future_frames": future,
        "input": {"name": "features", "shape": ["1", N_FEATURES, f"T + {rf - 1}"],
                  "layout": "per frame (videomocap.fitting.lifting.features): 24 keypoints in normalised camera "
                  "coordinates ((u-cx)/fx, (v-cy)/fy) minus the confident keypoints' mean over their RMS radius "
                  "(x, y interleaved, 48), the 24 confidences (under 0.2: 0, and the point zeroed), the mean (2), "
                  f"log of the radius (1); the clip's start repeated {rf - 1 - future} frames and its end "
                  f"{future} (each output frame reads the {rf - 1 - future} frames before it and {future} after)"},
        "output": {"name": "landmarks", "shape": ["1", 72, "T"],
                   "layout": "per frame the 24 landmarks (KEYPOINT_NAMES order, x y z) in the camera frame "
                   "(OpenCV axes), metres, relative to the pelvis landmark"},
        "sha256": sha256(output),
        "training": {
            "command": command_of(config),
            "started_from": started_from(config),
            "data": "CMU Graphics Lab Motion Capture Database (mocap.cs.cmu.edu; free for research and in "
            "products, not for resale as data): the train split of ../shared/data/cmu/manifest.tsv less "
            "bench_capture.py's val clips; never the test subjects 03, 17, 29. Rendered segments by "
            "scripts/render_lift_data.py through the shipped keypoint model (models/keypoints.onnx, "
            "which saw research-only real photographs: see its sidecar) and projected CMU poses on "
            "MakeHuman bodies (CC0 assets, ../shared/data/body).",
            "selection": "PA-MPJPE of the 24 landmarks on the renders of bench_capture.py's val clips "
            "through the keypoint model (evaluated during training; the best kept)",
        },
        "measured": {"val": state["val"]},
    }
    sidecar.write_text(json.dumps(document, indent=1) + "\n")
    print(json.dumps({"onnx": str(output), "sha256": document["sha256"], "val": state["val"]}))
    if future == 0:  # live capture runs it one window at a time
        window_form(output)
    return 0


def window_form(source: Path, output: Path | None = None) -> Path:
    """The causal lifter ``source`` (``export``'s dilated ONNX) in its strided form for exactly
    one window (VideoPose3D's training trick: the same folded weights, kernels 3 at stride 3
    instead of dilation 3 ** k, each residual every third frame from the second): input ``(B,
    75, receptive field)``, output ``(B, 72, 1)``, the dilated model's answer for the window's
    last frame at about a tenth of the arithmetic (it computes no output but that one). Live
    capture (``lifting.OnlineLifter``) runs it, the flip test as a batch of two, when its sidecar
    names ``source``'s sha256. Written beside ``source`` as ``<stem>_window.onnx`` + ``.json``
    unless ``output``; checked against ``source`` on random windows."""
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    from videomocap.atomic import atomic_path
    from videomocap.fitting.lifting import N_FEATURES, N_KEYPOINTS, receptive_field_of, window_model_path
    from videomocap.prior.model import sha256

    source = Path(source)
    output = Path(output) if output is not None else window_model_path(source)
    rf = receptive_field_of(source)
    convs = folded_convolutions(source)
    blocks = (len(convs) - 2) // 2
    if len(convs) != 2 * blocks + 2 or blocks < 1 or 3 ** (blocks + 1) != rf:
        raise SystemExit(f"{source}: {len(convs)} convolutions and a {rf}-frame window: not an export() lifter")
    weights, nodes = [], []

    def conv(x: str, k: int, out: str, stride: int) -> str:
        w, b = convs[k]
        weights.extend([numpy_helper.from_array(w, f"w{k}"), numpy_helper.from_array(b, f"b{k}")])
        nodes.append(helper.make_node("Conv", [x, f"w{k}", f"b{k}"], [out], strides=[stride]))
        return out

    def relu(x: str) -> str:
        nodes.append(helper.make_node("Relu", [x], [x + "_relu"]))
        return x + "_relu"

    for name, value in (("from", 1), ("to", 2**62), ("axis", 2), ("step", 3)):
        weights.append(numpy_helper.from_array(np.array([value], np.int64), name))
    x = relu(conv("features", 0, "expand", 3))
    for i in range(blocks):
        nodes.append(helper.make_node("Slice", [x, "from", "to", "axis", "step"], [f"residual{i}"]))
        y = relu(conv(relu(conv(x, 1 + 2 * i, f"conv{i}", 3)), 2 + 2 * i, f"point{i}", 1))
        nodes.append(helper.make_node("Add", [f"residual{i}", y], [f"block{i}"]))
        x = f"block{i}"
    conv(x, len(convs) - 1, "landmarks", 1)
    inputs = [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["batch", N_FEATURES, rf])]
    outputs = [helper.make_tensor_value_info("landmarks", TensorProto.FLOAT, ["batch", 3 * N_KEYPOINTS, 1])]
    model = helper.make_model(helper.make_graph(nodes, "lifter_window", inputs, outputs, weights),
                              opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="videomocap scripts/train_lifter.py")
    onnx.checker.check_model(model)
    with atomic_path(output, suffix=".onnx") as tmp:
        onnx.save(model, str(tmp))
    windows = np.random.default_rng(0).standard_normal((3, N_FEATURES, rf)).astype(np.float32)
    dilated = ort.InferenceSession(str(source), providers=["CPUExecutionProvider"])
    strided = ort.InferenceSession(str(output), providers=["CPUExecutionProvider"])
    reference = np.concatenate([dilated.run(None, {"features": w[None]})[0] for w in windows])
    got = strided.run(None, {"features": windows})[0]
    error = float(np.abs(got - reference).max())
    if error > 1e-4:
        output.unlink()
        raise SystemExit(f"{output}: differs from {source} by {error} on random windows")
    shown = source.resolve().relative_to(REPO) if source.resolve().is_relative_to(REPO) else source
    document = {
        "what": f"{source.name} in its strided form for one {rf}-frame window (videomocap.fitting.lifting."
        "OnlineLifter): the same weights, the answer for the window's last frame only",
        "source": source.name,
        "source_sha256": sha256(source),
        "training": f"none of its own: {source.name}'s weights (its sidecar says what they were trained on)",
        "receptive_field": rf,
        "input": {"name": "features", "shape": ["B", N_FEATURES, rf]},
        "output": {"name": "landmarks", "shape": ["B", 3 * N_KEYPOINTS, 1]},
        "max_abs_difference_to_source": error,
        "command": f"python scripts/train_lifter.py --window {shown}",
        "sha256": sha256(output),
    }
    output.with_suffix(".json").write_text(json.dumps(document, indent=1) + "\n")
    print(json.dumps({"window_onnx": str(output), "sha256": document["sha256"], "max_abs_difference": error}))
    return output


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renders", default="build/lift/data", help="folders of render_lift_data.py, comma-separated")
    parser.add_argument("--mocap-cache", type=Path, default=Path("build/lift/mocap.npz"))
    parser.add_argument("--bodies", type=int, default=4)
    parser.add_argument("--mocap-share", type=float, default=0.5)
    parser.add_argument("--gaussian", type=float, default=0.3, help="share of mocap windows with Gaussian noise")
    parser.add_argument("--drop", type=float, default=0.0,
                        help="share of windows with keypoints taken away (a limb, the lower legs, or at random)")
    parser.add_argument("--channels", type=int, default=256)
    parser.add_argument("--blocks", type=int, default=2, help="residual blocks: receptive field 3 ** (blocks + 1)")
    parser.add_argument("--dropout", type=float, default=0.25)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--minutes", type=float, default=20.0)
    parser.add_argument("--eval-minutes", type=float, default=2.0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--future", type=int, default=None,
                        help="frames after the target in each window (default: centred; 0: causal, for live capture)")
    parser.add_argument("--init", type=Path, default=None, metavar="CHECKPOINT",
                        help="start from this checkpoint, or from an exported .onnx (models/lifter.onnx)")
    parser.add_argument("-o", "--output", type=Path, default=Path("build/lift/run"))
    parser.add_argument("--export", type=Path, default=None, metavar="CHECKPOINT",
                        help="export CHECKPOINT to models/lifter.onnx, or a causal one to models/lifter_live.onnx "
                        "(+ sidecar), instead of training")
    parser.add_argument("--onnx", type=Path, default=None, help="with --export: write here instead")
    parser.add_argument("--window", type=Path, default=None, metavar="ONNX",
                        help="write a causal lifter's one-window form beside it (ONNX_window.onnx; export does it "
                        "for causal runs), instead of training")
    args = parser.parse_args(argv)
    if args.window is not None:
        window_form(args.window)
        return 0
    if args.export is not None:
        return export(args.export, args.onnx)
    return train(args)


if __name__ == "__main__":
    sys.exit(main())
