"""The depth joint training data (``scripts/train_depth_joints.py``): a shard rendered here from
real CMU clips, its occluders and its loader, checked against the samples' own geometry."""

from __future__ import annotations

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
