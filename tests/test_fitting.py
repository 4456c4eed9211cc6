"""The monocular fitter: landmark kinematics vs the body, pose recovery from projected
landmarks, left/right swaps, missing keypoints, bone lengths, floor and levelling.

Poses come from the bundled CMU clip (``videomocap/data/07_01.amc.gz``); the skinned body
needs the MakeHuman assets in ``../shared/data/body``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data

from videomocap.body import KEYPOINT_NAMES, Body
from videomocap.fitting import bones, contacts
from videomocap.fitting.kinematics import LandmarkKinematics
from videomocap.fitting.monocular import CAMERA_FROM_WORLD, SWAP, FitSettings, MonocularFitter, person_height_px
from videomocap.metrics import METRIC_JOINTS
from videomocap.prior import load_default
from videomocap.skeleton import forward_kinematics, load_amc, load_asf, retarget

DATA = Path(__file__).resolve().parents[1] / "videomocap" / "data"
INTRINSICS = (500.0, 500.0, 319.5, 239.5)
# exact keypoints: a light pose prior (the default's is set for detector noise and pulls
# noise-free fits a few centimetres towards CMU's mean pose)
LIGHT = FitSettings(pose_weight=0.05)


@pytest.fixture(scope="module")
def setup():
    require_data("body")
    skeleton = bones.template_skeleton(1.70)
    clip = load_amc(DATA / "07_01.amc.gz", load_asf(DATA / "07.asf.gz"))
    motion = retarget(clip, skeleton)
    body = Body.from_skeleton(skeleton)
    return skeleton, motion.dofs[::4], body


def project(world: np.ndarray) -> np.ndarray:
    """Camera-aligned world points (..., 3) -> pixels (..., 2), written here from the pinhole."""
    camera = world @ np.diag([1.0, -1.0, -1.0])
    fx, fy, cx, cy = INTRINSICS
    return np.stack([fx * camera[..., 0] / camera[..., 2] + cx, fy * camera[..., 1] / camera[..., 2] + cy], -1)


def place(skeleton, dofs: np.ndarray, distance: float = 3.5, heading: float = 0.3) -> np.ndarray:
    """The clip turned by ``heading`` and moved ``distance`` metres in front of the camera."""
    out = dofs.copy()
    tx, ty, tz = (skeleton.channels.index((0, c)) for c in ("tx", "ty", "tz"))
    out[:, tx] -= out[:, tx].mean()
    out[:, tz] = out[:, tz] - out[:, tz].mean() - distance
    out[:, ty] -= 0.1
    out[:, skeleton.channels.index((0, "ry"))] += heading
    return out


def metric_error(skeleton, a: np.ndarray, b: np.ndarray) -> float:
    """Mean per-joint distance (metres) over the 17 metric joints after removing the root."""
    idx = [skeleton.index(n) for n in METRIC_JOINTS]
    pa = forward_kinematics(skeleton, a)[..., idx, :]
    pb = forward_kinematics(skeleton, b)[..., idx, :]
    pa = pa - pa[..., :1, :]
    pb = pb - pb[..., :1, :]
    return float(np.linalg.norm(pa - pb, axis=-1).mean())


def track(fitter: MonocularFitter, keypoints: np.ndarray):
    results = [fitter.fit(k) for k in keypoints]
    return np.array([r.dofs for r in results]), results


# ----------------------------------------------------------------------------------- kinematics


def test_landmark_kinematics_equal_the_body_and_its_jacobian_finite_differences(setup):
    skeleton, dofs, body = setup
    kinematics = LandmarkKinematics(body)
    rng = np.random.default_rng(0)
    pose = dofs[7] + rng.normal(0, 0.05, skeleton.n_dofs)
    landmarks, jacobian = kinematics.evaluate(pose)
    assert landmarks.shape == (len(KEYPOINT_NAMES), 3)
    np.testing.assert_allclose(landmarks, body.landmarks(pose), atol=1e-12)
    eps = 1e-6
    numeric = np.zeros_like(jacobian)
    for c in range(skeleton.n_dofs):
        up, down = pose.copy(), pose.copy()
        up[c] += eps
        down[c] -= eps
        numeric[:, :, c] = (kinematics.evaluate(up, False)[0] - kinematics.evaluate(down, False)[0]) / (2 * eps)
    np.testing.assert_allclose(jacobian, numeric, atol=1e-7)


# ----------------------------------------------------------------------------------- the fit


def test_fitter_recovers_a_known_pose_from_its_own_projected_landmarks(setup):
    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:12])
    pixels = project(body.landmarks(truth))
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=load_default().bind(skeleton), settings=LIGHT)
    fitted, results = track(fitter, keypoints)
    assert all(r.fitted for r in results)
    assert results[0].reinitialised and not results[-1].reinitialised
    # every frame: pose within 5 cm per joint (one view leaves limbs' depth ambiguous; the
    # prior settles it), root within 15 cm (depth, at 3.5 m)
    assert max(metric_error(skeleton, fitted[t], truth[t]) for t in range(len(truth))) < 0.05
    root = forward_kinematics(skeleton, fitted[-4:])[:, 0]
    assert np.linalg.norm(root - forward_kinematics(skeleton, truth[-4:])[:, 0], axis=1).max() < 0.15
    reprojected = project(body.landmarks(fitted[-4:]))
    assert np.median(np.linalg.norm(reprojected - pixels[-4:], axis=-1)) < 2.0  # pixels
    # the landmarks it reports are camera-frame metres (OpenCV axes: z forward, y down)
    assert np.all(results[-1].landmarks[:, 2] > 2.0)
    np.testing.assert_allclose(results[-1].landmarks, body.landmarks(fitted[-1]) @ CAMERA_FROM_WORLD.T, atol=1e-9)


def test_left_right_swaps_are_undone_and_missing_points_tolerated(setup):
    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:16])
    pixels = project(body.landmarks(truth))
    clean = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    corrupted = clean.copy()
    rng = np.random.default_rng(1)
    swapped_frames = [6, 9, 12]
    for t in swapped_frames:  # the whole body's labels swapped, as a detector facing the wrong way
        corrupted[t] = corrupted[t][SWAP]
    corrupted[rng.random(corrupted.shape[:2]) < 0.1] = 0.0  # 10 % of the points missing
    prior = load_default().bind(skeleton)
    base, _ = track(MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior, settings=LIGHT), clean)
    fitted, results = track(MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior, settings=LIGHT), corrupted)
    assert all(results[t].swapped >= 4 for t in swapped_frames)
    assert all(r.fitted for r in results)
    for t in swapped_frames:
        assert metric_error(skeleton, fitted[t], truth[t]) < metric_error(skeleton, base[t], truth[t]) + 0.02
    # without the relabelling, the same frames fit far worse (the check can fail)
    unrepaired = MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior, settings=replace(LIGHT, repair_swaps=False))
    worse, _ = track(unrepaired, corrupted)
    assert (
        np.mean([metric_error(skeleton, worse[t], truth[t]) for t in swapped_frames])
        > np.mean([metric_error(skeleton, fitted[t], truth[t]) for t in swapped_frames]) + 0.01
    )


def test_lifted_landmarks_settle_the_depth_that_noisy_keypoints_leave_open(setup):
    """With 2D noise of 3 % of the height, the fit's depth is ambiguous; the lifting term
    (``fit(lifted=...)``: here the true pelvis-relative landmarks) brings the 3D pose closer, and
    lifted landmarks of a different pose pull it away (the term acts, in both directions)."""
    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:20])
    pixels = project(body.landmarks(truth))
    rng = np.random.default_rng(4)
    height = np.array([person_height_px(np.c_[p, np.ones(len(p))], 0.0) for p in pixels])[:, None, None]
    noisy = np.concatenate([pixels + rng.normal(0, 0.03, pixels.shape) * height, np.ones(pixels.shape[:2] + (1,))], -1)
    camera = body.landmarks(truth) @ CAMERA_FROM_WORLD.T
    pelvis = KEYPOINT_NAMES.index("pelvis")
    lifted = camera - camera[:, pelvis : pelvis + 1]
    prior = load_default().bind(skeleton)

    def error(lifts) -> float:
        fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior)
        fitted = np.array([fitter.fit(noisy[t], lifted=None if lifts is None else lifts[t]).dofs for t in range(20)])
        return float(np.mean([metric_error(skeleton, fitted[t], truth[t]) for t in range(20)]))

    plain, with_truth = error(None), error(lifted)
    assert with_truth < 0.75 * plain and with_truth < 0.04, (plain, with_truth)
    other = body.landmarks(place(skeleton, dofs[40:60], heading=1.8)) @ CAMERA_FROM_WORLD.T
    assert error(other - other[:, pelvis : pelvis + 1]) > plain + 0.01
    nan_rows = lifted.copy()
    nan_rows[:, :] = np.nan  # NaN rows are ignored: the plain fit
    assert abs(error(nan_rows) - plain) < 1e-9

    def error_with(settings: FitSettings, lifts) -> float:
        fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior, settings=settings)
        fitted = np.array([fitter.fit(noisy[t], lifted=None if lifts is None else lifts[t]).dofs for t in range(20)])
        return float(np.mean([metric_error(skeleton, fitted[t], truth[t]) for t in range(20)]))

    # lift_pixel_std is the keypoints' weight in frames with lifted landmarks, and only there
    assert abs(error_with(FitSettings(lift_pixel_std=0.5), None) - plain) < 1e-9
    assert abs(error_with(FitSettings(lift_pixel_std=0.5), nan_rows) - plain) < 1e-9
    tight = error_with(FitSettings(lift_pixel_std=0.005), lifted)
    loose = error_with(FitSettings(lift_pixel_std=0.05), lifted)
    assert loose < tight - 0.002, (tight, loose)  # trusting the noisy keypoints less, the lifted truth more


def test_the_offline_refinement_keeps_the_lifted_landmarks_term(setup):
    """``refine`` (the offline pass with the feet anchored) takes the frame's lifted landmarks as
    ``fit`` does: with the true ones it ends closer to the truth than without them, and NaN
    rows are the same as none."""
    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:12])
    world = body.landmarks(truth)
    pixels = project(world)
    rng = np.random.default_rng(5)
    height = np.array([person_height_px(np.c_[p, np.ones(len(p))], 0.0) for p in pixels])[:, None, None]
    noisy = np.concatenate([pixels + rng.normal(0, 0.03, pixels.shape) * height, np.ones(pixels.shape[:2] + (1,))], -1)
    camera = world @ CAMERA_FROM_WORLD.T
    pelvis = KEYPOINT_NAMES.index("pelvis")
    lifted = camera - camera[:, pelvis : pelvis + 1]
    heel = KEYPOINT_NAMES.index("left_heel")
    fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=load_default().bind(skeleton))
    plain, pulled = [], []
    for t in range(12):
        result = fitter.fit(noisy[t])
        anchors = {heel: world[t, heel]}
        without = fitter.refine(result, noisy[t], anchors, iterations=5)
        with_lift = fitter.refine(result, noisy[t], anchors, iterations=5, lifted=lifted[t])
        nan_lift = fitter.refine(result, noisy[t], anchors, iterations=5, lifted=np.full_like(lifted[t], np.nan))
        np.testing.assert_allclose(nan_lift.dofs, without.dofs)
        plain.append(metric_error(skeleton, without.dofs, truth[t]))
        pulled.append(metric_error(skeleton, with_lift.dofs, truth[t]))
    assert np.mean(pulled) < 0.7 * np.mean(plain), (np.mean(plain), np.mean(pulled))  # 106 -> 46 mm here


def test_too_few_keypoints_is_a_failure_and_the_next_frames_recover(setup):
    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:10])
    pixels = project(body.landmarks(truth))
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    keypoints[4, 3:] = 0.0  # only 3 points left in frame 4
    fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=load_default().bind(skeleton), settings=LIGHT)
    fitted, results = track(fitter, keypoints)
    assert not results[4].fitted and np.isinf(results[4].error)
    assert all(r.fitted for t, r in enumerate(results) if t != 4)
    assert metric_error(skeleton, fitted[-1], truth[-1]) < 0.04


def test_person_height_px_spans_the_confident_points():
    kp = np.array([[10.0, 20.0, 1.0], [15.0, 220.0, 0.9], [500.0, 900.0, 0.1]])
    assert person_height_px(kp, 0.2) == 200.0


# ----------------------------------------------------------------------------------- bone lengths


def test_template_is_scaled_to_the_given_height(setup):
    for height in (1.55, 1.90):
        skeleton = bones.template_skeleton(height)
        assert bones.body_height(Body.from_skeleton(skeleton)) == pytest.approx(height, abs=1e-6)


def test_bone_lengths_from_keypoints_find_longer_arms(setup):
    skeleton, dofs, _ = setup
    lengths = skeleton.lengths.copy()
    for name in ("lhumerus", "rhumerus"):
        lengths[skeleton.index(name)] *= 1.10
    performer = skeleton.with_lengths(lengths)
    truth = place(performer, dofs[:60], distance=4.0, heading=0.0)
    body = Body.from_skeleton(performer)
    pixels = project(body.landmarks(truth))
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    depth = -forward_kinematics(performer, truth)[:, 0, 2]
    estimated = bones.estimate_lengths(skeleton, keypoints, depth, INTRINSICS[0], 1.70)
    ratio = np.r_[1.0, estimated.lengths[1:] / skeleton.lengths[1:]]
    arm = ratio[skeleton.index("lhumerus")] / ratio[skeleton.index("lfemur")]
    assert arm == pytest.approx(1.10, abs=0.04)
    assert ratio[skeleton.index("lhumerus")] == pytest.approx(ratio[skeleton.index("rhumerus")])
    assert bones.body_height(Body.from_skeleton(estimated)) == pytest.approx(1.70, abs=1e-6)


# ----------------------------------------------------------------------------------- floor, level


def test_floor_of_a_tilted_walk_and_levelling(setup):
    skeleton, dofs, body = setup
    tilt = np.radians(8.0)
    rotation = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    rng = np.random.default_rng(2)
    ground = np.c_[rng.uniform(-1.5, 1.5, 200), np.zeros(200), rng.uniform(-4.5, -1.5, 200)]
    feet = (ground @ rotation.T + [0, -0.8, 0]).reshape(50, 4, 3)
    normal, offset = contacts.estimate_floor(feet)
    np.testing.assert_allclose(normal, rotation @ [0, 1, 0], atol=1e-6)
    assert offset == pytest.approx(0.8 * np.cos(tilt), abs=0.01)
    Q = contacts.level_rotation(normal)
    np.testing.assert_allclose(Q @ normal, [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(Q @ Q.T, np.eye(3), atol=1e-12)
    # levelling moves the root only: the shape of every pose is kept, the floor goes to y = 0
    posed = place(skeleton, dofs[:5])
    leveled, _ = contacts.level_dofs(skeleton, posed, (normal, offset))
    before, after = forward_kinematics(skeleton, posed), forward_kinematics(skeleton, leveled)
    np.testing.assert_allclose(after, (before @ Q.T) + [0, offset, 0], atol=1e-9)
    heights = before.reshape(-1, 3) @ normal + offset
    np.testing.assert_allclose(after.reshape(-1, 3)[:, 1], heights, atol=1e-9)


def test_contacts_and_anchors():
    T = 20
    points = np.zeros((T, 1, 3))
    points[:, 0, 0] = np.r_[np.zeros(10), np.linspace(0.1, 1.0, 10)]  # still, then moving fast
    points[:, 0, 1] = 0.01
    floor = (np.array([0.0, 1.0, 0.0]), 0.0)
    standing = contacts.detect_contacts(points, floor, fps=30.0)
    assert standing[:9, 0].all() and not standing[12:, 0].any()
    anchors = contacts.contact_anchors(points, standing, floor, (7,))
    np.testing.assert_allclose(anchors[0][7], [0.0, 0.0, 0.0], atol=1e-12)
    assert 7 not in anchors[15]
    positions = np.zeros((T, 2, 3))
    positions[:, 1] = points[:, 0]
    # every frame is on the floor (1 cm up): the mean speed over all 19 steps, 1 m in 19/30 s
    assert contacts.foot_skating(positions, 30.0, (1,)) == pytest.approx(1.0 * 30.0 / 19.0)
    positions[:, 1, 1] = np.r_[np.zeros(10), np.full(10, 0.3)]  # lifted while moving: no skating
    assert contacts.foot_skating(positions, 30.0, (1,)) == pytest.approx(0.0)


def test_foot_lock_holds_a_sliding_standing_foot_still():
    T = 30
    floor = (np.array([0.0, 1.0, 0.0]), 0.0)
    points = np.zeros((T, 2, 3))
    points[:, :, 1] = 0.01
    points[:, 0, 0] = np.linspace(0.0, 0.09, T)  # foot 0 stands and slides 9 cm (3 mm a frame)
    points[:, 1, 2] = 0.3
    standing = np.zeros((T, 2), dtype=bool)
    standing[:20, 0] = True  # foot 0 stands for 20 frames, foot 1 never
    shift = contacts.foot_lock_offsets(points, standing, floor)
    held = points[:, 0] + shift
    np.testing.assert_allclose(held[:20] - held[0], 0.0, atol=1e-12)  # no slide while standing
    assert np.abs(held[:20, 0] - np.median(points[:20, 0, 0])).max() < 1e-12  # at the run's median
    np.testing.assert_allclose(shift[:, 1], 0.0)  # horizontal only: no sinking or lifting
    np.testing.assert_allclose(shift[20:] - shift[19], 0.0)  # held after the last contact (no jump)
    assert np.abs(shift).max() < 0.05  # local: half the slide at most, not the path
    assert not contacts.foot_lock_offsets(points, np.zeros((T, 2), dtype=bool), floor).any()


def test_live_settings_spread_the_search_and_bound_each_frame(setup):
    """Live: the heading search takes one hypothesis a frame (those frames are not fitted), then
    every frame is tracked; no frame costs more than a bounded number of landmark evaluations
    (counted, not timed), while the offline search does all hypotheses in its first frame."""
    from videomocap.fitting.monocular import LIVE_SETTINGS

    skeleton, dofs, body = setup
    truth = place(skeleton, dofs[:14])
    pixels = project(body.landmarks(truth))
    keypoints = np.concatenate([pixels, np.ones(pixels.shape[:2] + (1,))], -1)
    prior = load_default().bind(skeleton)

    def counted(settings, frames=None):
        fitter = MonocularFitter(body, INTRINSICS, fps=30.0, prior=prior, settings=settings)
        evaluate, calls = fitter.kinematics.evaluate, []
        fitter.kinematics.evaluate = lambda *a, **k: calls.append(1) or evaluate(*a, **k)
        per_frame, results = [], []
        for k in keypoints[:frames]:  # (None: all)
            before = len(calls)
            results.append(fitter.fit(k))
            per_frame.append(len(calls) - before)
        return per_frame, results

    sweep = LIVE_SETTINGS.search_headings // LIVE_SETTINGS.search_per_frame
    live, results = counted(replace(LIVE_SETTINGS, pose_weight=LIGHT.pose_weight))
    assert [r.fitted for r in results] == [False] * (sweep - 1) + [True] * (len(keypoints) - sweep + 1)
    assert results[sweep - 1].reinitialised
    assert max(live) <= 40 and np.mean(live[sweep:]) < 12
    offline, _ = counted(LIGHT, frames=1)
    assert offline[0] > 3 * max(live)
    tracked = np.array([r.dofs for r in results[sweep:]])
    assert metric_error(skeleton, tracked, truth[sweep:]) < 0.05
