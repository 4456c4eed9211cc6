"""Metrics over the 17-joint set: checked against hand-made cases and an independent Procrustes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import orthogonal_procrustes
from scipy.spatial.transform import Rotation

from videomocap.metrics import (
    METRIC_JOINTS,
    acceleration_error,
    metric_positions,
    mpjpe,
    pa_mpjpe,
    per_joint_error,
    procrustes_align,
)
from videomocap.skeleton import forward_kinematics, load_amc, load_asf


def test_mpjpe_of_a_known_offset():
    rng = np.random.default_rng(0)
    target = rng.normal(size=(5, 17, 3))
    offset = np.array([0.03, -0.04, 0.0])  # 5 cm
    assert mpjpe(target + offset, target) == pytest.approx(0.05)
    assert mpjpe(target + offset, target, root_relative=True) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(per_joint_error(target + offset, target), 0.05)


def test_mpjpe_skips_unknown_targets_and_fails_on_missing_predictions():
    target = np.zeros((2, 3, 3))
    predicted = np.ones((2, 3, 3))
    target[0, 0] = np.nan
    assert mpjpe(predicted, target) == pytest.approx(np.sqrt(3))
    predicted[1, 1] = np.nan
    assert mpjpe(predicted, target) == np.inf
    with pytest.raises(ValueError):
        mpjpe(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))


def test_pa_mpjpe_removes_a_similarity_but_not_a_reflection():
    rng = np.random.default_rng(1)
    target = rng.normal(size=(4, 17, 3))
    rotation = Rotation.random(4, random_state=2).as_matrix()
    moved = 1.7 * np.einsum("tij,tkj->tki", rotation, target) + rng.normal(size=(4, 1, 3))
    assert pa_mpjpe(moved, target) == pytest.approx(0.0, abs=1e-9)
    assert mpjpe(moved, target) > 0.5
    mirrored = target * np.array([-1.0, 1.0, 1.0])
    assert pa_mpjpe(mirrored, target) > 0.1


def test_procrustes_matches_scipy_on_noisy_points():
    rng = np.random.default_rng(3)
    target = rng.normal(size=(17, 3))
    predicted = target @ Rotation.random(random_state=4).as_matrix().T * 0.8 + 0.05 * rng.normal(size=(17, 3))
    aligned = procrustes_align(predicted[None], target[None])[0]
    # Independent: centre, scipy's orthogonal Procrustes for the rotation, least-squares scale.
    p, t = predicted - predicted.mean(0), target - target.mean(0)
    r, _ = orthogonal_procrustes(p, t)
    scale = np.sum((p @ r) * t) / np.sum(p * p)
    np.testing.assert_allclose(aligned, scale * p @ r + target.mean(0), atol=1e-10)


def test_acceleration_error_of_a_parabola():
    t = np.arange(20.0)
    a = np.array([0.0, 0.002, 0.0])  # per frame^2
    predicted = (0.5 * t[:, None] ** 2 * a)[:, None, :].repeat(17, axis=1)
    linear = (t[:, None] * np.array([0.01, 0.0, 0.02]))[:, None, :].repeat(17, axis=1)
    assert acceleration_error(predicted + linear, linear) == pytest.approx(0.002)
    # Every 4th frame: 4^2 times the acceleration per (coarser) frame^2.
    assert acceleration_error(predicted, np.zeros_like(predicted), step=4) == pytest.approx(0.032)
    assert acceleration_error(linear, np.zeros_like(linear)) == pytest.approx(0.0, abs=1e-15)


def test_metric_positions_are_the_17_bone_ends(cmu_dir):
    skeleton = load_asf(cmu_dir / "03" / "03.asf.gz")
    motion = load_amc(cmu_dir / "03" / "03_01.amc.gz", skeleton)
    positions = metric_positions(skeleton, motion.dofs[:10])
    assert positions.shape == (10, 17, 3)
    assert len(set(METRIC_JOINTS)) == 17
    full = forward_kinematics(skeleton, motion.dofs[:10])
    np.testing.assert_array_equal(positions[:, METRIC_JOINTS.index("head")], full[:, skeleton.index("head")])
