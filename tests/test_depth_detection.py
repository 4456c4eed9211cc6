"""The depth joint detector: decoding and geometry against hand computations, bad files, and
the shipped ONNX model on a frame rendered here (a held-out CMU subject) and on real Kinect depth."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from videomocap.depth_detection import (
    DEPTH_JOINT_NAMES,
    DEPTH_SCALE_M,
    MODEL_PATH,
    DepthJointDetector,
    DepthJoints,
    backproject_joints,
    crop_depth,
    crop_matrix,
    decode_joints,
    mask_box,
    mirror_index,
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


@pytest.fixture(scope="module")
def detector():
    return DepthJointDetector()


def test_shipped_model_matches_its_sidecar_and_loads_in_onnxruntime(detector):
    sidecar = json.loads(MODEL_PATH.with_suffix(".json").read_text())
    assert sidecar["sha256"] == hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()
    assert detector.joint_names == DEPTH_JOINT_NAMES
    inputs = detector.session.get_inputs()
    assert [i.name for i in inputs] == ["depth_crop"] and list(inputs[0].shape) == [1, 2, 128, 128]
    h = 128 // detector.stride
    logits, offsets = detector.session.run(None, {"depth_crop": np.zeros((1, 2, 128, 128), np.float32)})
    assert logits.shape == offsets.shape == (1, len(DEPTH_JOINT_NAMES), h, h)


@pytest.fixture(scope="module")
def rendered_frame(cmu_dir):
    """A Kinect-like frame of held-out subject 03 (never trained on), rendered here."""
    pytest.importorskip("moderngl")
    from videomocap.body import Body, Shape
    from videomocap.skeleton import forward_kinematics, load_amc, load_asf
    from videomocap.synth import cameras, sample
    from videomocap.synth.render import Renderer

    skeleton = load_asf(cmu_dir / "03" / "03.asf.gz")
    motion = load_amc(cmu_dir / "03" / "03_01.amc.gz", skeleton).grounded()
    body = Body.from_skeleton(skeleton, Shape.random(np.random.default_rng(3)), clothes=("shoes03",))
    dofs = motion.dofs[200]
    centre = body.landmarks(dofs).mean(axis=0)
    rotation, translation = cameras.look_at(centre + [1.2, 0.3, 2.4], centre)  # 2.7 m, from the front-left
    camera = cameras.Camera(320, 240, KINECT.fx, KINECT.fy, KINECT.cx, KINECT.cy, rotation, translation)
    depth, _, parts = sample.render_depth(Renderer(), body, dofs, camera, np.random.default_rng(0))
    depth = np.nan_to_num(depth, nan=0.0)
    index = [skeleton.index(n) for n in DEPTH_JOINT_NAMES]
    truth = camera.to_camera(forward_kinematics(skeleton, dofs)[index])
    return depth, (parts < 254) & (depth > 0), truth


def test_detect_on_a_rendered_held_out_frame_is_near_the_truth(detector, rendered_frame):
    depth, mask, truth = rendered_frame
    joints = detector.detect(depth, mask, KINECT)
    assert isinstance(joints, DepthJoints)
    assert joints.positions.shape == (len(DEPTH_JOINT_NAMES), 3) and joints.positions.dtype == np.float64
    assert joints.confidence.shape == (len(DEPTH_JOINT_NAMES),)
    assert np.all((joints.confidence >= 0) & (joints.confidence <= 1))
    errors = np.linalg.norm(joints.positions - truth, axis=1)
    # loose bounds that catch a broken model, crop or back-projection (a constant guess is ~0.4 m off)
    assert errors.mean() < 0.15, errors
    assert np.median(errors) < 0.12, errors
    # the mirrored image's detections are not better: left and right are told apart
    swap = mirror_index(DEPTH_JOINT_NAMES)
    assert errors.mean() < np.linalg.norm(joints.positions[swap] - truth, axis=1).mean()
    # without the flip test (one pass, the default runs the mirrored crop too) on the same body
    flipped = DepthJointDetector(flip_test=False).detect(depth, mask, KINECT)
    assert np.linalg.norm(flipped.positions - truth, axis=1).mean() < 0.15


def test_detect_on_real_kinect_depth_gives_joints_on_the_person(detector, data_dir):
    from videomocap.sources import open_source

    folder = data_dir / "real" / "depth" / "utdmhad_a13_s1_t1_boxing"
    with open_source(folder) as frames:
        frame = next(iter(frames))
    depth = np.nan_to_num(frame.depth, nan=0.0).astype(np.float32)
    joints = detector.detect(depth, depth > 0, frame.intrinsics)
    assert np.isfinite(joints.positions).all()
    k = frame.intrinsics
    u = k.fx * joints.positions[:, 0] / joints.positions[:, 2] + k.cx
    v = k.fy * joints.positions[:, 1] / joints.positions[:, 2] + k.cy
    rows, cols = np.nonzero(depth > 0)
    # near the person: within a tenth of their height of the mask's box (the model, trained on
    # crops partly hidden, carries legs the floor removal shortened a little below the mask)
    pad = 0.1 * (rows.max() - rows.min())
    assert np.all((u > cols.min() - pad) & (u < cols.max() + pad) & (v > rows.min() - pad) & (v < rows.max() + pad))
    person = np.median(depth[depth > 0])
    assert np.all(np.abs(joints.positions[:, 2] - person) < 0.5)
    head, toes = DEPTH_JOINT_NAMES.index("head"), DEPTH_JOINT_NAMES.index("ltoes")
    assert joints.positions[head, 1] < joints.positions[toes, 1] - 1.0  # upright: y is down
    # NaN as "no reading" (as sources deliver it) is the same as 0
    same = detector.detect(np.where(depth > 0, depth, np.nan).astype(np.float32), depth > 0, frame.intrinsics)
    np.testing.assert_array_equal(same.positions, joints.positions)


def test_empty_mask_gives_nan_and_zero_confidence_and_bad_shapes_raise(detector):
    depth = np.full((240, 320), 2.0, np.float32)
    joints = detector.detect(depth, np.zeros((240, 320), bool), KINECT)
    assert np.isnan(joints.positions).all() and np.all(joints.confidence == 0)
    with pytest.raises(ValueError, match=r"\(240, 320\)"):
        detector.detect(depth, np.zeros((240, 300), bool), KINECT)
