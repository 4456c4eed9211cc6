"""The keypoint trainer's crops with nobody in them (``scripts/train_keypoints.py``
``--negative-ratio``): how they are drawn and what they cost, checked against the cross entropy
written out here from its definition."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


def _backgrounds(data_dir):
    from videomocap.keypoint_model import data

    return data.load_backgrounds(data_dir / "backgrounds", count=4, seed=0)


def test_negative_crops_are_person_free_photographs_flagged_minus_one(data_dir):
    import train_keypoints as train

    from videomocap.keypoint_model import data

    backgrounds = _backgrounds(data_dir)
    assert len(backgrounds) == 4
    held_out = data.load_backgrounds(data_dir / "backgrounds", count=4, seed=0, skip=4)
    assert not any(np.array_equal(a, b) for a in backgrounds for b in held_out if a.shape == b.shape)
    everyone = train.Mixture([], [], backgrounds, (160, 128), seed=3, real_ratio=1.0, negative_ratio=1.0)
    for i in range(5):
        crop, kp, symmetric = everyone[i]
        assert crop.shape == (3, 160, 128) and crop.dtype == torch.float32
        assert float(crop.std()) > 1.0  # a photograph, not a blank
        assert (kp[:, 2] == -1).all() and not bool(symmetric)
    again, _, _ = everyone[2]
    assert torch.equal(again, everyone[2][0])  # drawn from (seed, index): reproducible


def _cross_entropy(logits: np.ndarray, target: np.ndarray) -> float:
    """-sum target * log softmax(logits) over the cells of one heatmap."""
    flat = logits.reshape(-1).astype(np.float64)
    log_softmax = flat - (flat.max() + np.log(np.exp(flat - flat.max()).sum()))
    return float(-(target.reshape(-1) * log_softmax).sum())


def test_a_negative_crop_is_scored_against_a_uniform_heatmap():
    import train_keypoints as train

    from videomocap.keypoint_model.network import HeatmapNet, heatmap_targets

    torch.manual_seed(0)
    model = HeatmapNet(height=64, width=64).eval()
    images = torch.rand(2, 3, 64, 64) * 255
    keypoints = torch.zeros(2, 24, 3)
    keypoints[0, :, 0] = torch.linspace(5, 40, 24)
    keypoints[0, :, 1] = torch.linspace(5, 58, 24)
    keypoints[0, :, 2] = 2.0
    keypoints[0, 3, 2] = 0.0  # one point not labelled: not scored
    keypoints[1, :, 2] = -1.0  # nobody here
    with torch.no_grad():
        got = float(train.batch_loss(model, images, keypoints, torch.tensor([False, False]), (1.5, 1.5)))
        logits = model(images).numpy()
        target = heatmap_targets(keypoints[..., :2], 64, 64, 8, 1.5).numpy()
    uniform = np.full(logits.shape[2:], 1.0 / logits[0, 0].size)
    terms = [_cross_entropy(logits[0, k], target[0, k]) for k in range(24) if k != 3]
    terms += [_cross_entropy(logits[1, k], uniform) for k in range(24)]
    assert got == pytest.approx(np.mean(terms), rel=1e-5)


def _to_stride_4(values: np.ndarray, axis: int) -> np.ndarray:
    """Stride-8 cells along ``axis`` -> twice as many stride-4 cells: stride-4 cell i is centred
    on input pixel 4 i + 1.5, which is stride-8 cell (4 i + 1.5 - 3.5) / 8 = i / 2 - 0.25, so a
    linear interpolation between the two nearest stride-8 cells (clamped at the edges)."""
    n = values.shape[axis]
    pos = np.clip(np.arange(2 * n) / 2 - 0.25, 0, n - 1)
    lo = np.floor(pos).astype(int)
    t = (pos - lo).reshape([-1 if d == axis else 1 for d in range(values.ndim)])
    return np.take(values, lo, axis) * (1 - t) + np.take(values, np.minimum(lo + 1, n - 1), axis) * t


def test_a_stride_4_network_starts_as_the_stride_8_network_it_was_loaded_from():
    from videomocap.keypoint_model.network import HeatmapNet, build_model

    torch.manual_seed(1)
    config = {"head": "heatmap", "height": 96, "width": 64, "widths": "24,48,96,192", "hidden": 32}
    coarse = build_model(config)
    for module in coarse.modules():  # non-trivial batch-norm statistics, as a trained network has
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    fine = build_model({**config, "stride": 4})
    assert isinstance(fine, HeatmapNet) and (coarse.stride, fine.stride) == (8, 4)
    new = fine.load_stride8(coarse.state_dict())
    assert new and all(name.split(".")[0] in ("reduce8", "lat4", "mix4", "out4") for name in new)
    images = torch.rand(2, 3, 96, 64) * 255
    with torch.no_grad():
        a, b = coarse.eval()(images), fine.eval()(images)
    assert a.shape == (2, 24, 12, 8) and b.shape == (2, 24, 24, 16)
    expected = _to_stride_4(_to_stride_4(a.numpy(), axis=2), axis=3)
    np.testing.assert_allclose(b.numpy(), expected, atol=1e-4)
    with pytest.raises(ValueError, match="stride-8"):
        fine.load_stride8({k: v for k, v in coarse.state_dict().items() if not k.startswith("out.")})


def test_a_grown_network_starts_as_the_network_it_was_grown_from_and_then_learns():
    """``--grow``: GrowBlocks appended to the stages start as the identity, so a grown network
    loaded with the smaller one's weights predicts what it did; one optimiser step moves the new
    blocks off the identity; a state from a different network is refused."""
    from train_keypoints import batch_loss

    from videomocap.keypoint_model.network import GrowBlock, build_model

    torch.manual_seed(2)
    config = {"head": "heatmap", "height": 96, "width": 64, "widths": "24,48,96,192", "hidden": 32, "stride": 4}
    small = build_model(config)
    for module in small.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.5, 0.5)
            module.running_var.uniform_(0.5, 2.0)
    grown = build_model({**config, "grow": "1,3,2"})
    blocks = [m for m in grown.modules() if isinstance(m, GrowBlock)]
    assert len(blocks) == 6 and [len(grown.s8), len(grown.s16), len(grown.s32)] == [len(small.s8) + 1,
                                                                                  len(small.s16) + 3,
                                                                                  len(small.s32) + 2]
    new = grown.load_grown(small.state_dict())
    # every new weight and batch-norm statistic (a missing batch counter is not reported)
    assert len(new) == sum(not k.endswith("num_batches_tracked") for b in blocks for k in b.state_dict())
    images = torch.rand(2, 3, 96, 64) * 255
    with torch.no_grad():
        np.testing.assert_array_equal(grown.eval()(images).numpy(), small.eval()(images).numpy())
    grown.train()
    keypoints = torch.cat([torch.rand(2, 24, 2) * torch.tensor([64.0, 96.0]), torch.ones(2, 24, 1)], -1)
    opt = torch.optim.SGD(grown.parameters(), lr=0.1)
    loss = batch_loss(grown, images, keypoints, torch.zeros(2, dtype=torch.bool), (2.0, 2.0))
    loss.backward()
    opt.step()
    assert float(blocks[0].body[-1][1].weight.abs().max()) > 0
    with pytest.raises(ValueError, match="smaller version"):
        grown.load_grown(build_model({**config, "widths": "24,48,96,128"}).state_dict())
