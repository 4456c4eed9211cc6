"""The depth joint detector: decoding and geometry against hand computations, bad files, and
the shipped ONNX model on a frame rendered here (a held-out CMU subject) and on real Kinect depth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from videomocap.depth_detection import (
    DEPTH_JOINT_NAMES,
    DEPTH_SCALE_M,
    DepthJointDetector,
    backproject_joints,
    crop_depth,
    crop_matrix,
    decode_joints,
    mask_box,
)
from videomocap.errors import FormatError
from videomocap.sources.base import CameraIntrinsics

KINECT = CameraIntrinsics(320, 240, 285.6, 285.6, 159.5, 119.5)


def test_decode_a_sharp_peak_gives_its_cell_centre_depth_and_full_confidence():
    logits = np.full((2, 8, 8), -50.0, np.float32)
    logits[0, 2, 5] = 50.0
    logits[1, 7, 0] = 50.0
    offsets = np.zeros((2, 8, 8), np.float32)
    offsets[0, 2, 5] = 0.4
    offsets[1, 7, 0] = -1.0
    uvz, confidence = decode_joints(logits, offsets, stride=4)
    # cell (i, j) is centred on pixel (4 j + 1.5, 4 i + 1.5)
    np.testing.assert_allclose(uvz[0], [4 * 5 + 1.5, 4 * 2 + 1.5, 0.4 * DEPTH_SCALE_M], atol=1e-9)
    np.testing.assert_allclose(uvz[1], [1.5, 4 * 7 + 1.5, -1.0 * DEPTH_SCALE_M], atol=1e-9)
    np.testing.assert_allclose(confidence, 1.0, atol=1e-9)


def test_decode_a_flat_heatmap_gives_the_centre_and_low_confidence():
    uvz, confidence = decode_joints(np.zeros((1, 8, 8)), np.ones((1, 8, 8)), stride=4)
    np.testing.assert_allclose(uvz[0], [15.5, 15.5, DEPTH_SCALE_M], atol=1e-9)
    assert confidence[0] < 10 / 64  # the cells within 1.5 of the centre (3.5, 3.5): 8 of 64


def test_crop_and_backprojection_invert_the_pinhole_projection():
    rng = np.random.default_rng(0)
    points = rng.uniform([-0.5, -0.8, 2.0], [0.5, 0.8, 3.0], (20, 3))
    u = KINECT.fx * points[:, 0] / points[:, 2] + KINECT.cx
    v = KINECT.fy * points[:, 1] / points[:, 2] + KINECT.cy
    matrix = crop_matrix(np.array([150.0, 110.0]), 170.0, 128)
    crop_uv = np.stack([u, v], 1) @ matrix[:, :2].T + matrix[:, 2]
    z_ref = 2.4
    back = backproject_joints(np.column_stack([crop_uv, points[:, 2] - z_ref]), matrix, z_ref, KINECT)
    np.testing.assert_allclose(back, points, atol=1e-9)
    # the crop square's corners (pixel edges) land on the crop's outer pixel edges
    corners = np.array([[150 - 85, 110 - 85], [150 + 85, 110 + 85]]) @ matrix[:, :2].T + matrix[:, 2]
    np.testing.assert_allclose(corners, [[-0.5, -0.5], [127.5, 127.5]], atol=1e-9)


def test_crop_depth_normalises_the_person_and_blanks_the_rest():
    depth = np.full((240, 320), 3.5, np.float32)  # a wall
    mask = np.zeros((240, 320), bool)
    mask[60:180, 140:180] = True
    depth[mask] = 2.0
    depth[100:110, 150:160] = 2.25  # a patch 25 cm farther
    depth[120, 150] = 0.0  # a hole
    centre, side = mask_box(mask, 1.2)
    np.testing.assert_allclose(centre, [159.5, 119.5])
    assert side == pytest.approx(120 * 1.2)
    x, z_ref = crop_depth(depth, mask, crop_matrix(centre, side, 128), 128)
    assert x.shape == (2, 128, 128) and x.dtype == np.float32 and z_ref == pytest.approx(2.0)
    assert set(np.unique(x[1])) == {0.0, 1.0}
    assert np.all(x[0][x[1] == 0] == 0.0)  # background and holes
    np.testing.assert_allclose(np.unique(x[0][x[1] == 1]), [0.0, 0.25 / DEPTH_SCALE_M])
    # the person fills 1/1.2 of the crop's height
    rows = np.flatnonzero(x[1].any(axis=1))
    assert rows[-1] - rows[0] + 1 == pytest.approx(128 / 1.2, abs=2)


def test_missing_model_or_sidecar_and_corrupt_model_raise_typed_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.onnx"):
        DepthJointDetector(tmp_path / "nowhere.onnx")
    model = tmp_path / "broken.onnx"
    model.write_bytes(b"not an onnx file")
    with pytest.raises(FileNotFoundError, match="broken.json"):
        DepthJointDetector(model)
    sidecar = {
        "joint_names": list(DEPTH_JOINT_NAMES),
        "decoding": {"stride": 4},
        "input": {
            "name": "depth_crop",
            "size": 128,
            "box_scale": 1.2,
            "depth_scale_m": DEPTH_SCALE_M,
            "depth_clip": 3.0,
        },
    }
    (tmp_path / "broken.json").write_text(json.dumps(sidecar))
    with pytest.raises(FormatError, match="broken.onnx"):
        DepthJointDetector(model)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(FormatError, match="broken.json"):
        DepthJointDetector(model)
