"""Export a trained keypoint checkpoint to ONNX with its sidecar (``models/keypoints.onnx`` +
``models/keypoints.json``; optionally the weights as ``models/keypoints.pt``).

``python scripts/export_keypoints.py build/kp_train/best.pt --bench build/kp_bench.json``
exports with opset 17 (``dynamo=False``), checks onnxruntime against torch on random input,
and writes the sidecar: joint names, input layout and normalisation, decoding, sha256, the
training data with their licences, the training command, seeds and log summary, and the
measured accuracy (``--bench``: the JSON that ``scripts/bench_keypoints.py`` printed).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from videomocap.body import KEYPOINT_NAMES
from videomocap.keypoint_model.network import MEAN, STD, HeatmapNet, KeypointNet, build_model

REPO = Path(__file__).resolve().parent.parent

TRAINING_DATA = [
    {"name": "synthetic renders (videomocap.synth, scripts/render_keypoint_shard.py)",
     "detail": "MakeHuman body on CMU mocap, train subjects of cmu/manifest.tsv only; backgrounds/ photos",
     "licence": "CMU mocap: free for any use; MakeHuman assets CC0 / AGPL-exception (see shared data READMEs); "
                "background photos: see backgrounds/README.md"},
    {"name": "LSP (Leeds Sports Pose), real_train/lsp train split", "licence": "research only (no licence; "
     "Flickr photos, uploaders' copyright); cite Johnson & Everingham BMVC 2010"},
    {"name": "LSP Extended, first 400 (real_train/lspet)", "licence": "research only (no licence; Flickr photos); "
     "cite Johnson & Everingham CVPR 2011"},
    {"name": "Buffy Stickmen v3.0, episodes 3-4 (real_train/buffy train); image-side left/right, symmetric loss",
     "licence": "research only (copyrighted TV frames); cite Ferrari et al. CVPR 2008"},
    {"name": "mmpose test samples (COCO, MPII, AIC, CrowdPose, OCHuman, MHP, PoseTrack18)",
     "licence": "each dataset's terms (COCO annotations CC BY 4.0, images Flickr; MPII BSD annotations; "
                "AIC, MHP, PoseTrack research only)"},
]


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class Exported(torch.nn.Module):
    def __init__(self, net: KeypointNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, image):
        return self.net(image)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("-o", "--out", default=str(REPO / "models" / "keypoints.onnx"))
    parser.add_argument("--bench", help="bench_keypoints.py JSON to record as measured accuracy")
    parser.add_argument("--log", help="training log.jsonl to summarise (default: beside the checkpoint)")
    parser.add_argument("--save-weights", action="store_true", help="also write the state dict as NAME.pt")
    parser.add_argument("--attempts", help="JSON list of the earlier attempts and what each measured")
    parser.add_argument("--before", action="append", default=[], help="checkpoint whose training run came first "
                        "(--init chains): its command and evals are recorded too")
    parser.add_argument("--data-command", dest="data_commands", action="append",
                        help="a render_keypoint_shard.py command that made the synthetic shards (repeatable; "
                             "default: the val shard seed 2 and the train shards seed 1)")
    parser.add_argument("--history", help="the sidecar of the model this one was fine-tuned from: its runs go "
                        "into earlier_runs")
    args = parser.parse_args(argv)
    if not args.data_commands:
        args.data_commands = [
            "python scripts/render_keypoint_shard.py --split val --subjects 03,17,29 --count 600 --seed 2 "
            "-o build/kp_synth/val",
            "python scripts/render_keypoint_shard.py --split train --count 8000 --seed 1 -o build/kp_synth/train",
        ]
    state = torch.load(args.checkpoint, weights_only=True)
    config = state["config"]
    net = build_model(config)
    net.load_state_dict(state["model"])
    net.eval()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    x = torch.rand(1, 3, net.height, net.width) * 255
    wrapper = Exported(net).eval()  # export restores the wrapper's mode afterwards: keep it eval
    heatmap = isinstance(net, HeatmapNet)
    output_names = ["heatmaps"] if heatmap else ["simcc_x", "simcc_y"]
    torch.onnx.export(wrapper, (x,), str(tmp), opset_version=17, dynamo=False, input_names=["image"],
                      output_names=output_names)
    import onnxruntime as ort

    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    net.eval()
    with torch.no_grad():
        ref = net(x)
        ref = [ref.numpy()] if heatmap else [t.numpy() for t in ref]
    got = session.run(None, {"image": x.numpy()})
    diff = max(float(np.abs(a - b).max()) for a, b in zip(ref, got, strict=True))
    if diff > 1e-3:
        raise SystemExit(f"onnxruntime differs from torch by {diff}")
    os.replace(tmp, out)
    log_path = Path(args.log) if args.log else Path(args.checkpoint).with_name("log.jsonl")
    evals = []
    if log_path.exists():
        evals = [json.loads(line) for line in log_path.read_text().splitlines() if '"eval"' in line]
    earlier = []
    for before in args.before:
        b = torch.load(before, weights_only=True)
        b_log = Path(before).with_name("log.jsonl")
        b_evals = [json.loads(x) for x in b_log.read_text().splitlines() if '"eval"' in x] if b_log.exists() else []
        earlier.append({"checkpoint": before, "command": "OMP_WAIT_POLICY=PASSIVE python " + " ".join(
            config_argv(b["config"])), "step": b.get("step"), "selected_eval": b.get("record"), "evals": b_evals})
    if args.history:  # the runs before: the earlier model's own history, then its final run
        past = json.loads(Path(args.history).read_text())
        training = past["training"]
        earlier = [*training.get("earlier_runs", []), {
            "checkpoint": f"{args.history} (sha256 {past.get('sha256')})", "command": training.get("command"),
            "step": training.get("step"), "selected_eval": training.get("selected_eval"),
            "evals": training.get("evals", [])}, *earlier]
    sidecar = {
        "what": "videomocap 2D keypoint network: ShuffleNetV2 (0.5x widths, hand-written, no pretrained weights) "
                + (f"with {' + '.join(f'{n} at stride {s}' for n, s in zip(net.grow, (8, 16, 32), strict=True) if n)}"
                   " GrowBlocks (identity-initialised inverted residuals added to a trained network) "
                   if heatmap and any(net.grow) else "")
                + f"+ {f'heatmap (stride {net.stride})' if heatmap else 'SimCC'} head; one person per crop",
        "joint_names": list(KEYPOINT_NAMES),
        "input": {"name": "image", "shape": [1, 3, net.height, net.width], "height": net.height, "width": net.width,
                  "dtype": "float32", "layout": "NCHW RGB, 0..255 (not normalised: the model subtracts the mean "
                  "and divides by the std inside)", "normalisation_inside_model": {"mean": MEAN, "std": STD},
                  "crop": "the person box (x0, y0, x1, y1) grown to the input aspect, then 1.25x, mapped by "
                          "videomocap.detection.roi_affine (edges onto pixel edges), bilinear, black border"},
        "outputs": outputs_layout(net),
        "decoding": decoding_layout(net, config),
        "opset": 17,
        "sha256": sha256(out),
        "bytes": out.stat().st_size,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "onnxruntime_vs_torch_max_abs": diff,
        "training": {
            "command": " && ".join([*args.data_commands, "OMP_WAIT_POLICY=PASSIVE python "
                                    + " ".join(config_argv(config))]),
            "earlier_runs": earlier,
            "config": config, "step": state.get("step"), "selected_by": "LSP val PCK@0.2 (real_train/lsp val)",
            "selected_eval": state.get("record"), "evals": evals,
            "data": TRAINING_DATA,
            "research_only": "trained partly on research-only photographs (LSP, LSPet, Buffy, mmpose samples): "
                             "the weights inherit those terms; not for commercial use",
            "never_used": "shared/data/real (measurement only) was never used for training or selection",
        },
    }
    if args.attempts:
        sidecar["attempts"] = json.loads(Path(args.attempts).read_text())
    if args.bench:
        sidecar["measured"] = json.loads(Path(args.bench).read_text())
    side = out.with_suffix(".json")
    tmp_side = side.with_name(f".{side.name}.tmp")
    tmp_side.write_text(json.dumps(sidecar, indent=1) + "\n")
    os.replace(tmp_side, side)
    if args.save_weights:
        torch.save({"model": net.state_dict(), "config": config, "step": state.get("step")}, out.with_suffix(".pt"))
    print(json.dumps({"onnx": str(out), "sha256": sidecar["sha256"], "bytes": sidecar["bytes"], "diff": diff}))
    return 0


def outputs_layout(net) -> dict:
    k = len(KEYPOINT_NAMES)
    if isinstance(net, HeatmapNet):
        return {"heatmaps": [1, k, net.height // net.stride, net.width // net.stride]}
    return {"simcc_x": [1, k, int(net.width * net.split)], "simcc_y": [1, k, int(net.height * net.split)]}


def decoding_layout(net, config: dict) -> dict:
    if isinstance(net, HeatmapNet):
        return {"method": "heatmap", "stride": net.stride, "cell_centre": "cell (i, j) is centred on input pixel "
                "(stride*j + (stride-1)/2, stride*i + (stride-1)/2)", "peak": "argmax of the spatial softmax, "
                "parabola through the log-probabilities along its row and column", "confidence": "softmax mass "
                f"within {max(1, round(16 / net.stride))} cells (16 input pixels) either side of the peak",
                "label_sigma_cells": config.get("sigma"),
                "flip_test": "videomocap.detection averages the mirrored crop's probabilities (left/right swapped)"}
    return {"method": "simcc", "split_ratio": net.split, "peak": "argmax of softmax, sub-bin parabola "
            "through the log-probabilities at the peak and its neighbours; coordinate = bin / split_ratio "
            "input pixels", "confidence": "sqrt(mass_x * mass_y), the softmax mass within 8 bins of each "
            "peak", "label_sigma_bins": config.get("sigma")}


def config_argv(config: dict) -> list[str]:
    argv = ["scripts/train_keypoints.py"]
    for key in ("out", "init", "synth", "synth_val", "head", "stride", "widths", "grow", "sigma", "hidden", "minutes",
                "eval_minutes", "batch", "lr", "grown_lr_scale", "weight_decay", "real_ratio", "negative_ratio",
                "threads", "workers", "height", "width", "seed"):
        if config.get(key) is not None:
            argv += [f"--{key.replace('_', '-')}", str(config[key])]
    return argv


if __name__ == "__main__":
    raise SystemExit(main())
