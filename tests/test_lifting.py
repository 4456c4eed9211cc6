"""The 2D -> 3D lifting network (``videomocap.fitting.lifting``): its input features, checked
from their definition and from the mirror image; the shipped ONNX model on a held-out CMU clip
projected by a camera written here; the fitter's lifting term."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import require_data

from videomocap.body import KEYPOINT_NAMES
from videomocap.fitting import lifting
from videomocap.metrics import pa_mpjpe

INTRINSICS = (520.0, 515.0, 321.0, 238.0)
K = len(KEYPOINT_NAMES)


def random_keypoints(rng: np.random.Generator, frames: int = 5) -> np.ndarray:
    kp = np.zeros((frames, K, 3))
    kp[..., 0] = rng.uniform(200, 440, (frames, K))
    kp[..., 1] = rng.uniform(80, 400, (frames, K))
    kp[..., 2] = rng.uniform(0.3, 1.0, (frames, K))
    return kp


def test_features_keep_the_shape_and_carry_position_and_size_apart():
    rng = np.random.default_rng(0)
    kp = random_keypoints(rng)
    base, ok = lifting.features(kp, INTRINSICS)
    assert base.shape == (5, lifting.N_FEATURES) and base.dtype == np.float32 and ok.all()
    fx, fy, cx, cy = INTRINSICS
    # the person moved by (dx, dy) in normalised camera coordinates and made 1.7 times larger
    moved = kp.copy()
    centre = np.stack([(kp[..., 0] - cx) / fx, (kp[..., 1] - cy) / fy], -1).mean(axis=1, keepdims=True)
    xy = np.stack([(kp[..., 0] - cx) / fx, (kp[..., 1] - cy) / fy], -1)
    xy = centre + 1.7 * (xy - centre) + np.array([0.05, -0.03])
    moved[..., 0], moved[..., 1] = xy[..., 0] * fx + cx, xy[..., 1] * fy + cy
    after, _ = lifting.features(moved, INTRINSICS)
    shape = slice(0, 3 * K)  # local coordinates and confidences
    np.testing.assert_allclose(after[:, shape], base[:, shape], atol=1e-5)
    np.testing.assert_allclose(after[:, 3 * K : 3 * K + 2], base[:, 3 * K : 3 * K + 2] + [0.05, -0.03], atol=1e-6)
    np.testing.assert_allclose(after[:, -1], base[:, -1] + np.log(1.7), atol=1e-5)
    # the local coordinates: zero mean, unit RMS radius (from the definition)
    local = base[:, : 2 * K].reshape(5, K, 2)
    np.testing.assert_allclose(local.mean(axis=1), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.sqrt((local**2).sum(-1).mean(1)), 1.0, atol=1e-5)


def test_missing_points_are_zero_and_frames_with_too_few_are_not_liftable():
    rng = np.random.default_rng(1)
    kp = random_keypoints(rng, 3)
    kp[0, :4, 2] = 0.1  # under MIN_CONFIDENCE
    kp[1, :, 2] = 0.0
    kp[1, : lifting.MIN_POINTS - 1, 2] = 0.9  # one keypoint short
    kp[2, 3] = np.nan
    rows, ok = lifting.features(kp, INTRINSICS)
    assert ok.tolist() == [True, False, True]
    local = rows[:, : 2 * K].reshape(3, K, 2)
    assert (local[0, :4] == 0).all() and (rows[0, 2 * K : 2 * K + 4] == 0).all()
    assert (rows[1] == 0).all()
    assert (local[2, 3] == 0).all() and np.isfinite(rows).all()


def test_mirrored_features_are_the_features_of_the_mirror_image():
    rng = np.random.default_rng(2)
    kp = random_keypoints(rng)
    fx, fy, cx, cy = INTRINSICS
    mirror = kp[:, lifting.SWAP].copy()  # the image flipped about the principal point: labels exchanged
    mirror[..., 0] = 2 * cx - mirror[..., 0]
    np.testing.assert_allclose(
        lifting.mirrored(lifting.features(kp, INTRINSICS)[0]), lifting.features(mirror, INTRINSICS)[0], atol=1e-5
    )
    points = rng.normal(size=(4, K, 3))
    np.testing.assert_allclose(lifting.mirrored_output(lifting.mirrored_output(points)), points)
    assert lifting.SWAP[KEYPOINT_NAMES.index("left_wrist")] == KEYPOINT_NAMES.index("right_wrist")


def test_windows_repeat_the_clip_ends():
    rows = np.arange(10, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    padded = lifting.windows_padded(rows)
    assert padded.shape == (10 + lifting.RECEPTIVE_FIELD - 1, 3)
    half = lifting.RECEPTIVE_FIELD // 2
    assert (padded[:half] == 0).all() and (padded[-half:] == 9).all()
    np.testing.assert_array_equal(padded[half:-half], rows)


def test_a_causal_window_repeats_the_clip_start_only():
    rows = np.arange(10, dtype=np.float32)[:, None] * np.ones((1, 2), np.float32)
    padded = lifting.windows_padded(rows, 9, future=0)
    assert padded.shape == (18, 2) and (padded[:8] == 0).all()
    np.testing.assert_array_equal(padded[8:], rows)  # frame t's window: frames t-8 .. t
    lagged = lifting.windows_padded(rows, 9, future=2)
    assert (lagged[:6] == 0).all() and (lagged[-2:] == 9).all()
    np.testing.assert_array_equal(lagged[6:-2], rows)


def held_out_case(frames: int = 90):
    """CMU 03_01 (a test subject: neither the lifter nor the prior saw it) on the default body,
    seen by a camera 3.2 m in front of it: (pixels (T, 24, 2), landmarks (T, 24, 3) camera frame)."""
    from videomocap.body import Body
    from videomocap.skeleton import load_amc, load_asf

    cmu = require_data("cmu")
    require_data("body")
    skeleton = load_asf(cmu / "03" / "03.asf.gz")
    dofs = load_amc(cmu / "03" / "03_01.amc.gz", skeleton).grounded().dofs[::4][:frames]
    world = Body.from_skeleton(skeleton).landmarks(dofs)
    centre = world.reshape(-1, 3).mean(0)
    # camera at the centre's height, 3.2 m along world +z, looking back along -z (OpenCV axes)
    camera = (world - centre) * np.array([1.0, -1.0, -1.0]) + np.array([0.0, 0.0, 3.2])
    fx, fy, cx, cy = INTRINSICS
    pixels = np.stack([fx * camera[..., 0] / camera[..., 2] + cx, fy * camera[..., 1] / camera[..., 2] + cy], -1)
    return pixels, camera


@pytest.fixture(scope="module")
def lifter():
    if not lifting.MODEL_PATH.exists():
        pytest.fail(f"{lifting.MODEL_PATH}: the shipped lifting model is missing")
    return lifting.Lifter()


def test_shipped_lifter_recovers_a_held_out_clip_from_clean_keypoints(lifter):
    pixels, truth = held_out_case()
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    out, ok = lifter.lift(kp, INTRINSICS)
    assert out.shape == truth.shape and ok.all()
    pelvis = lifting.PELVIS
    assert np.abs(out[:, pelvis]).max() < 0.05  # pelvis-relative
    target = truth - truth[:, pelvis : pelvis + 1]
    error = 1000 * pa_mpjpe(out, target)
    assert error < 70.0, error  # mm, after Procrustes alignment per frame
    # the depth of the limbs is the lifter's job: wrists and ankles on the right side of the pelvis
    far = [KEYPOINT_NAMES.index(n) for n in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")]
    agree = np.sign(out[:, far, 2]) == np.sign(target[:, far, 2])
    big = np.abs(target[:, far, 2]) > 0.15
    assert agree[big].mean() > 0.8, agree[big].mean()


def test_lifting_is_mirror_symmetric_and_skips_frames_without_keypoints(lifter):
    pixels, _ = held_out_case(40)
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    kp[10, :, 2] = 0.0
    out, ok = lifter.lift(kp, INTRINSICS)
    assert not ok[10] and ok.sum() == 39 and np.isnan(out[10]).all() and np.isfinite(out[ok]).all()
    cx = INTRINSICS[2]
    mirror = kp[:, lifting.SWAP].copy()
    mirror[..., 0] = 2 * cx - mirror[..., 0]
    mirrored_out, _ = lifter.lift(mirror, INTRINSICS)
    np.testing.assert_allclose(lifting.mirrored_output(mirrored_out[ok]), out[ok], atol=1e-4)


def test_no_keypoints_at_all_lift_to_nothing(lifter):
    out, ok = lifter.lift(np.zeros((5, K, 3)), INTRINSICS)
    assert not ok.any() and np.isnan(out).all()


def test_a_missing_model_is_a_clear_error(tmp_path):
    from videomocap.errors import SourceError

    with pytest.raises(SourceError, match="no lifting model"):
        lifting.Lifter(tmp_path / "none.onnx")


def test_the_shipped_model_loads_once_per_process():
    if not lifting.MODEL_PATH.exists():
        pytest.fail(f"{lifting.MODEL_PATH}: the shipped lifting model is missing")
    assert lifting.shipped() is lifting.shipped()


def test_the_window_length_comes_from_the_sidecar(tmp_path):
    import json

    from videomocap.errors import SourceError

    model = tmp_path / "lifter.onnx"
    assert lifting.receptive_field_of(model) == lifting.RECEPTIVE_FIELD  # no sidecar: the first models' 27
    model.with_suffix(".json").write_text(json.dumps({"receptive_field": 81}))
    assert lifting.receptive_field_of(model) == 81
    for bad in (80, "81", 1):
        model.with_suffix(".json").write_text(json.dumps({"receptive_field": bad}))
        with pytest.raises(SourceError, match="receptive_field"):
            lifting.receptive_field_of(model)
    model.with_suffix(".json").write_text("{")
    with pytest.raises(SourceError, match="lifter.json"):
        lifting.receptive_field_of(model)


def test_how_far_a_model_looks_ahead_comes_from_the_sidecar(tmp_path):
    import json

    from videomocap.errors import SourceError

    model = tmp_path / "lifter.onnx"
    assert lifting.future_frames_of(model, 81) == 40  # no sidecar: centred
    model.with_suffix(".json").write_text(json.dumps({"receptive_field": 81, "future_frames": 0}))
    assert lifting.future_frames_of(model, 81) == 0
    for bad in (-1, 81, "0"):
        model.with_suffix(".json").write_text(json.dumps({"future_frames": bad}))
        with pytest.raises(SourceError, match="future_frames"):
            lifting.future_frames_of(model, 81)


def test_live_lifting_needs_a_causal_model(lifter):
    from videomocap.errors import SourceError

    assert lifter.future == lifter.receptive_field // 2  # the offline model is centred
    with pytest.raises(SourceError, match="causal"):
        lifting.OnlineLifter(lifter)


def test_the_shipped_live_lifter_is_causal_and_lifts_a_held_out_clip_frame_by_frame():
    if not lifting.LIVE_MODEL_PATH.exists():
        pytest.fail(f"{lifting.LIVE_MODEL_PATH}: the shipped live lifting model is missing")
    live = lifting.Lifter(lifting.LIVE_MODEL_PATH)
    assert live.future == 0
    pixels, truth = held_out_case(60)
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    clip, ok = live.lift(kp, INTRINSICS)
    online = lifting.OnlineLifter(live)
    frames = np.array([online.push(k, INTRINSICS) for k in kp])
    np.testing.assert_allclose(frames, clip, atol=1e-4)  # one frame at a time = the clip at once
    # causal: a frame's answer does not change when later frames do
    changed = kp.copy()
    changed[30:, :, :2] += 40.0
    np.testing.assert_allclose(live.lift(changed, INTRINSICS)[0][:30], clip[:30], atol=1e-5)
    # a regression guard, well short of the offline model (which sees 40 frames ahead): session 14
    # measured 88.6 mm PA-MPJPE (the offline model 62.7) and 78 % of the far wrists and ankles on
    # the right side of the pelvis in depth (93 %)
    target = truth - truth[:, lifting.PELVIS : lifting.PELVIS + 1]
    assert 1000 * pa_mpjpe(clip, target) < 100.0
    far = [KEYPOINT_NAMES.index(n) for n in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")]
    agree = np.sign(clip[:, far, 2]) == np.sign(target[:, far, 2])
    assert agree[np.abs(target[:, far, 2]) > 0.15].mean() > 0.7
    assert np.isnan(online.push(np.zeros((K, 3)), INTRINSICS)).all()  # a frame it cannot lift


def test_the_shipped_live_lifter_runs_in_its_one_window_form_with_the_same_answers():
    """``models/lifter_live_window.onnx`` (``scripts/train_lifter.py --window``) names the shipped
    live model and gives, frame by frame on the held-out clip, what the model itself gives."""
    import json

    from videomocap.prior.model import sha256

    window = lifting.window_model_path(lifting.LIVE_MODEL_PATH)
    if not window.exists():
        pytest.fail(f"{window}: missing; make it with scripts/train_lifter.py --window {lifting.LIVE_MODEL_PATH}")
    sidecar = json.loads(window.with_suffix(".json").read_text())
    assert sidecar["source_sha256"] == sha256(lifting.LIVE_MODEL_PATH), "made from another live model"
    assert sidecar["sha256"] == sha256(window)
    live = lifting.Lifter(lifting.LIVE_MODEL_PATH)
    strided, dilated = lifting.OnlineLifter(live), lifting.OnlineLifter(live, strided=False)
    assert strided.strided is not None and dilated.strided is None
    pixels, _ = held_out_case(40)
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    kp[10:14, :20, 2] = 0.0  # a few frames it cannot lift (4 keypoints left)
    got = np.array([strided.push(k, INTRINSICS) for k in kp])
    expected = np.array([dilated.push(k, INTRINSICS) for k in kp])
    assert np.isnan(got).any() and (np.isnan(got) == np.isnan(expected)).all()
    np.testing.assert_allclose(got, expected, atol=1e-5)


def test_live_lifting_scales_each_frame_as_the_clip_so_far_and_gates_as_offline():
    """``monocular.LiveLift``: frame t's landmarks are the causal lifter's, scaled to the body by
    the median torso of frames 0..t, so the last frame matches the offline scaling of the whole
    clip (``scaled_to_body``) and its keypoints the offline gate (``gated``)."""
    from videomocap.body import Body
    from videomocap.fitting.monocular import LIVE_SETTINGS, LiveLift, MonocularFitter, gated, scaled_to_body
    from videomocap.skeleton import load_asf

    if not lifting.LIVE_MODEL_PATH.exists():
        pytest.fail(f"{lifting.LIVE_MODEL_PATH}: the shipped live lifting model is missing")
    pixels, _ = held_out_case(30)
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    kp[5, 4, :2] += 60.0  # a keypoint far from the lifted pose, for the gate
    body = Body.from_skeleton(load_asf(require_data("cmu") / "03" / "03.asf.gz"))
    fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=None, settings=LIVE_SETTINGS)
    live = LiveLift(fitter, INTRINSICS)
    steps = [live.step(k) for k in kp]
    model = lifting.Lifter(lifting.LIVE_MODEL_PATH)
    whole = scaled_to_body(fitter, model.lift(kp, INTRINSICS))
    np.testing.assert_allclose(steps[-1][1], whole[-1], atol=1e-4)
    np.testing.assert_allclose(steps[-1][0], gated(fitter, kp[-1:], whole[-1:], INTRINSICS)[0])
    early = scaled_to_body(fitter, model.lift(kp[:6], INTRINSICS))
    np.testing.assert_allclose(steps[5][0], gated(fitter, kp[5:6], early[5:6], INTRINSICS)[0])
    assert steps[5][0][4, 2] == 0 and (steps[5][0][:4, 2] == 1).all()  # the far keypoint gated out
    observed, lifted = live.step(np.zeros((K, 3)))
    assert lifted is None and (observed == 0).all()


def test_the_lifted_pose_is_placed_where_its_projection_meets_the_keypoints():
    """``placed_projection`` finds each frame's translation: the true pelvis-relative pose,
    projected from where it was, lands on the keypoints, also with three of them far off."""
    from videomocap.fitting.monocular import placed_projection

    pixels, camera = held_out_case(30)
    relative = camera - camera[:, lifting.PELVIS : lifting.PELVIS + 1]
    kp = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    kp[:, [9, 15, 16], :2] += np.array([60.0, -45.0])  # a wrist and both ankles far off
    kp[5, :, 2] = 0.0  # a frame with no keypoints: nothing to place
    projected = placed_projection(relative, kp, INTRINSICS)
    assert np.isnan(projected[5]).all()
    good = np.setdiff1d(np.arange(K), [9, 15, 16])
    frames = np.setdiff1d(np.arange(30), [5])
    error = np.linalg.norm(projected[frames][:, good] - pixels[frames][:, good], axis=-1)
    assert error.max() < 1.0, error.max()  # pixels, at a person ~250 px tall
    # the three displaced keypoints are where the pose says, not where they were moved
    np.testing.assert_allclose(projected[frames][:, [9, 15, 16]], pixels[frames][:, [9, 15, 16]], atol=1.0)


def test_the_gate_drops_keypoints_the_lifted_pose_puts_elsewhere():
    """``gated_keypoints``: a keypoint moved by a fifth of the height loses its confidence where
    the lifted pose disagrees; the others and the positions are untouched."""
    from videomocap.fitting.monocular import gated_keypoints

    pixels, camera = held_out_case(20)
    relative = camera - camera[:, lifting.PELVIS : lifting.PELVIS + 1]
    kp = np.concatenate([pixels, np.full(pixels.shape[:2] + (1,), 0.8)], -1)
    height = pixels[..., 1].max(1) - pixels[..., 1].min(1)
    ankle = KEYPOINT_NAMES.index("left_ankle")
    kp[::2, ankle, 0] += 0.2 * height[::2]  # both ankles on one limb's side, every other frame
    gated = gated_keypoints(kp, relative, INTRINSICS, gate=0.08)
    np.testing.assert_array_equal(gated[..., :2], kp[..., :2])
    assert (gated[::2, ankle, 2] == 0).all() and (gated[1::2, ankle, 2] == 0.8).all()
    others = np.setdiff1d(np.arange(K), [ankle])
    assert (gated[:, others, 2] == 0.8).all()
    # a frame without lifted landmarks gates nothing, not even its displaced ankle
    relative[4] = np.nan
    assert (gated_keypoints(kp, relative, INTRINSICS, gate=0.08)[4, :, 2] == 0.8).all()


def test_unliftable_frames_borrow_the_nearest_liftable_frame():
    ok = np.array([0, 0, 1, 0, 0, 0, 1, 0, 0, 1, 0], bool)
    # written out: before the first the first, after the last the last, between two the nearer
    # (the earlier on a tie: frame 4 is 2 from both 2 and 6)
    np.testing.assert_array_equal(lifting.nearest_true(ok), [2, 2, 2, 2, 2, 6, 6, 6, 9, 9, 9])
    np.testing.assert_array_equal(lifting.nearest_true(np.ones(4, bool)), np.arange(4))
