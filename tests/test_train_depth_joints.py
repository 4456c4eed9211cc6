"""The depth joint training data (``scripts/train_depth_joints.py``): a shard rendered here from
real CMU clips, its occluders and its loader, checked against the samples' own geometry."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("moderngl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


def test_occluded_shard_hides_joints_and_the_loader_drops_hidden_people(tmp_path, cmu_dir):
    import train_depth_joints as train

    from videomocap.synth.render import Renderer

    path = tmp_path / "shard_0000.npz"
    train.render_shard(path, "val", 0, 4, 3, Renderer(), occluders=1.0)
    with np.load(path) as d:
        depth = d["depth"].astype(float) / 1000.0
        mask = np.unpackbits(d["mask"], axis=-1)[:, :, :320].astype(bool)
        joints, intrinsics = d["joints"], d["intrinsics"]
    hidden = []
    for k in range(len(depth)):
        fx, fy, cx, cy = intrinsics[k]
        z = joints[k, :, 2]
        u = np.clip(np.rint(fx * joints[k, :, 0] / z + cx).astype(int), 0, 319)
        v = np.clip(np.rint(fy * joints[k, :, 1] / z + cy).astype(int), 0, 239)
        seen = depth[k, v, u]
        # a joint behind something nearer that is not the person (the occluder)
        hidden.append(int(((seen > 0) & (seen < z - 0.3) & ~mask[k, v, u]).sum()))
        assert not (mask[k] & (depth[k] == 0)).any()  # the mask is body pixels with a reading
    assert sum(h > 0 for h in hidden) >= 2, hidden
    pixels = mask.reshape(len(mask), -1).sum(axis=1)
    threshold = int(np.median(pixels))
    loaded = train.load_shards(tmp_path, min_pixels=threshold)
    assert len(loaded["depth"]) == int((pixels >= threshold).sum()) < len(pixels)
    assert len(train.load_shards(tmp_path)["depth"]) == len(pixels)


def test_occlusion_augmentation_hides_part_of_the_person_and_keeps_most():
    import train_depth_joints as train

    mask = np.zeros((240, 320), bool)
    mask[40:220, 130:190] = True  # a standing person's box
    rng = np.random.default_rng(0)
    kept = []
    for _ in range(200):
        out = train.occlude(mask, rng)
        assert not (out & ~mask).any()  # only ever removes
        kept.append(out.sum() / mask.sum())
    kept = np.array(kept)
    assert kept.min() >= 0.4 and (kept < 0.95).mean() > 0.8  # most draws hide a real part


def test_a_shipped_onnx_imports_back_into_a_checkpoint_that_computes_it(tmp_path, cmu_dir):
    """export folds each BatchNorm into its convolution; import-onnx must split them out again
    so that the network computes what onnxruntime computes, with BatchNorm statistics that are
    those of the convolutions' outputs on training crops (so fine-tuning starts where it was)."""
    import onnxruntime as ort
    import torch
    import train_depth_joints as train

    from videomocap.depth_detection import DEPTH_JOINT_NAMES
    from videomocap.keypoint_model.depth_network import DepthJointNet
    from videomocap.synth.render import Renderer

    data = tmp_path / "data"
    renderer = Renderer()
    for split in ("train", "val"):
        (data / split).mkdir(parents=True)
        train.render_shard(data / split / "shard_0000.npz", split, 0, 6, 0, renderer)
    torch.manual_seed(0)
    net = DepthJointNet(n_joints=len(DEPTH_JOINT_NAMES), hidden=16)
    with torch.no_grad():  # BatchNorms that are far from the identity, as after training
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.2, 0.2)
    run = tmp_path / "run"
    run.mkdir()
    config = {"data": str(data), "hidden": 16, "domain": True}
    torch.save({"model": net.state_dict(), "config": config, "step": 7}, run / "best.pt")
    onnx_path = tmp_path / "dj.onnx"
    assert train.main(["export", "--run", str(run), "--out", str(onnx_path)]) == 0
    out = tmp_path / "imported.pt"
    assert train.main(["import-onnx", "--onnx", str(onnx_path), "--data", str(data), "--samples", "6",
                       "--out", str(out)]) == 0  # fmt: skip
    checkpoint = torch.load(out, map_location="cpu")
    assert checkpoint["config"]["hidden"] == 16 and checkpoint["step"] == 7
    imported = DepthJointNet(n_joints=len(DEPTH_JOINT_NAMES), hidden=16)
    imported.load_state_dict(checkpoint["model"])
    imported.eval()
    net.eval()
    rng = np.random.default_rng(1)
    x = np.zeros((3, 2, 128, 128), np.float32)
    x[:, 1, 20:110, 40:90] = 1.0
    x[:, 0] = x[:, 1] * rng.normal(0.0, 0.3, (3, 128, 128)).astype(np.float32)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        original = net(torch.from_numpy(x))
        got = imported(torch.from_numpy(x))
    for i in range(3):
        ref = session.run(None, {"depth_crop": x[i : i + 1]})
        for r, g, o in zip(ref, got, original, strict=True):
            assert np.abs(r[0] - g[i].numpy()).max() < 1e-3
            assert np.abs(o[i].numpy() - g[i].numpy()).max() < 1e-3
    # the first BatchNorm's statistics: those of the stem convolution's output on the training
    # crops import-onnx draws (seed 0: a random order of the samples, then the augmentation)
    shard = train.load_shards(data / "train", min_pixels=train.MIN_BODY_PIXELS)
    draw = np.random.default_rng(0)
    index = draw.choice(len(shard["depth"]), len(shard["depth"]), replace=False)
    crops, *_ = train.make_batch(shard, index, draw, domain=True)
    with torch.no_grad():
        y = imported.stem[0][0](torch.from_numpy(crops)).double()
    bn = imported.stem[0][1]
    assert np.allclose(bn.running_mean.numpy(), y.mean((0, 2, 3)).numpy(), atol=1e-3)
    assert np.allclose(bn.running_var.numpy(), y.var((0, 2, 3), unbiased=False).numpy(), rtol=1e-2, atol=1e-5)
    # a run started from the imported checkpoint records the history before the import
    shipped_commands = json.loads(onnx_path.with_suffix(".json").read_text())["training"]["commands"]
    run_config = {"data": str(data), "init": str(out), "minutes": 1.0}
    commands = train.chain_commands(train.init_chain(run_config), ["render the new shards"])
    assert commands[: len(shipped_commands)] == shipped_commands
    assert commands[len(shipped_commands)].startswith("scripts/train_depth_joints.py import-onnx")
    assert commands[-2:] == ["render the new shards", train.train_command(run_config)]
