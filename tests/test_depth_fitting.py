"""Depth segmentation and the capsule-body fitter on synthetic Kinect-like frames rendered here
(moderngl body render + floor and wall, through the Kinect sensor model)."""

from __future__ import annotations

import numpy as np
import pytest

from videomocap.fitting.depth import DepthFitter, Kinematics, fit_plane_open3d, fit_plane_ransac
from videomocap.fitting.segmentation import PersonSegmenter, backproject, depth_edges
from videomocap.metrics import METRIC_JOINTS
from videomocap.skeleton import fk, forward_kinematics, load_amc, load_asf
from videomocap.sources import CameraIntrinsics

DATA = "videomocap/data"


@pytest.fixture(scope="module")
def scene():
    """Ten frames of the bundled 07_01 walk seen by a Kinect-like camera 3 m away."""
    from pathlib import Path

    from videomocap.body import Body
    from videomocap.synth.cameras import Camera, look_at
    from videomocap.synth.render import Renderer
    from videomocap.synth.sample import scene_triangles
    from videomocap.synth.sensor import kinect_depth

    root = Path(__file__).resolve().parents[1] / DATA
    skeleton = load_asf(root / "07.asf.gz")
    motion = load_amc(root / "07_01.amc.gz", skeleton).grounded()
    dofs = motion.dofs[0:80:8]
    body = Body.from_skeleton(skeleton)
    centre = forward_kinematics(skeleton, dofs)[:, 0].mean(axis=0)
    eye = centre + np.array([0.4, 0.3, 3.0])
    rotation, translation = look_at(eye, centre)
    camera = Camera(320, 240, 290.0, 290.0, 159.5, 119.5, rotation, translation, kind="kinect")
    renderer = Renderer()
    renderer.set_body(body)
    rng = np.random.default_rng(7)
    triangles = scene_triangles(rng, camera, centre * [1, 0, 1])
    frames = []
    for d in dofs:
        out = renderer.render(camera, body.bone_transforms(d), None, triangles, colour=False, parts=True)
        frames.append((kinect_depth(out.depth, camera.fx, rng), out.parts))
    intrinsics = CameraIntrinsics(320, 240, 290.0, 290.0, 159.5, 119.5)
    joints = forward_kinematics(skeleton, dofs) @ rotation.T + translation  # camera frame
    return {
        "skeleton": skeleton,
        "body": body,
        "frames": frames,
        "intrinsics": intrinsics,
        "joints": joints,
        "camera": camera,
    }


def test_backproject_inverts_the_pinhole():
    intrinsics = CameraIntrinsics(8, 6, 5.0, 6.0, 3.5, 2.5)
    depth = np.full((6, 8), 2.0, np.float32)
    depth[0, 0] = np.nan
    points, pixels = backproject(depth, intrinsics)
    assert len(points) == 47
    u = intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx
    v = intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy
    np.testing.assert_allclose(np.stack([u, v], 1), pixels, atol=1e-9)


def test_depth_edges_mark_the_far_side_of_a_jump():
    depth = np.full((4, 6), 3.0, np.float32)
    depth[:, :3] = 1.0
    edges = depth_edges(depth)
    assert edges[:, 3].all() and not edges[:, 2].any() and edges.sum() == 4
    assert np.array_equal(depth_edges(depth, neighbours=8), edges)  # a straight jump: the same
    corner = np.full((5, 5), 3.0, np.float32)
    corner[2, 2] = 1.0  # a near point: its 8 neighbours are the far side, 4 of them diagonally
    ring = np.zeros((5, 5), bool)
    ring[1:4, 1:4] = True
    ring[2, 2] = False
    assert np.array_equal(depth_edges(corner, neighbours=8), ring)
    assert depth_edges(corner).sum() == 4 and not depth_edges(corner)[1, 1]


def test_ransac_plane_finds_a_tilted_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-2, 2, (3000, 2))
    normal = np.array([0.1, -0.98, 0.17])
    normal /= np.linalg.norm(normal)
    # points on n.x + 1.3 = 0, plus outliers
    base = np.c_[xy[:, 0], np.zeros(3000), xy[:, 1] + 3.0]
    base[:, 1] = -(1.3 + normal[0] * base[:, 0] + normal[2] * base[:, 2]) / normal[1]
    cloud = np.concatenate([base + rng.normal(0, 0.005, base.shape), rng.uniform(-2, 4, (600, 3))])
    plane = fit_plane_ransac(cloud)
    assert plane is not None
    assert abs(abs(plane.normal @ normal) - 1.0) < 1e-3
    assert abs(plane.offset - 1.3) < 0.02
    again = fit_plane_ransac(cloud)  # seeded: the same points give the same plane
    assert np.array_equal(again.normal, plane.normal) and again.offset == plane.offset
    reference = fit_plane_open3d(cloud)  # open3d's RANSAC finds the same plane
    assert abs(reference.normal @ plane.normal) > 0.999 and abs(reference.offset - plane.offset) < 0.02


def test_segmentation_removes_floor_and_background(scene):
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    ious = []
    for depth, parts in scene["frames"]:
        seg = segmenter.segment(depth)
        assert seg.found
        person = (parts < 254) & np.isfinite(depth)
        ious.append((seg.mask & person).sum() / (seg.mask | person).sum())
        room = (parts == 254) & np.isfinite(depth)
        assert (seg.mask & room).sum() < 0.02 * room.sum()  # floor and wall pixels removed
    assert segmenter.floor is not None
    # the floor normal is the world's up seen from the camera: R_wc^T (0, 1, 0)
    up = scene["camera"].rotation @ np.array([0.0, 1.0, 0.0])
    assert segmenter.floor.normal @ up > 0.995
    assert np.mean(ious) > 0.85


def test_kinematics_axes_match_finite_differences():
    skeleton = load_asf(f"{DATA}/07.asf.gz")
    kin = Kinematics(skeleton)
    rng = np.random.default_rng(3)
    dofs = rng.normal(0, 0.4, skeleton.n_dofs)
    lengths = skeleton.lengths * 1.07
    positions, rotations, axes, pivots = kin.pose(dofs, lengths)
    ref_positions, ref_rotations = fk(skeleton.with_lengths(lengths), dofs)
    np.testing.assert_allclose(positions, ref_positions, atol=1e-12)
    np.testing.assert_allclose(rotations, ref_rotations, atol=1e-12)
    for column in kin.rotation_columns:
        bumped = dofs.copy()
        bumped[column] += 1e-6
        numeric = (fk(skeleton.with_lengths(lengths), bumped)[0] - ref_positions) / 1e-6
        moved = kin.ancestors[:, kin.joint_of_column[column]]
        predicted = np.cross(axes[column], ref_positions - pivots[column]) * moved[:, None]
        np.testing.assert_allclose(numeric, predicted, atol=2e-5)


def test_fitter_recovers_a_known_pose(scene):
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    fitter = DepthFitter(scene["skeleton"], body=scene["body"])
    index = [scene["skeleton"].index(name) for name in METRIC_JOINTS]
    errors, fitted = [], []
    for (depth, _), truth in zip(scene["frames"], scene["joints"], strict=True):
        seg = segmenter.segment(depth)
        result = fitter.fit(seg, scene["intrinsics"], depth)
        fitted.append(result.fitted)
        T = seg.world_from_camera
        joints = (forward_kinematics(fitter.skeleton, result.dofs) - T[:, 3]) @ T[:, :3]
        errors.append(np.linalg.norm(joints[index] - truth[index], axis=1))
    errors = np.asarray(errors)
    assert np.mean(fitted) >= 0.5
    # The bound this first fitter meets on a walk seen from 3 m (17 joints, 10 frames; measured
    # about 0.17 m): far from the 50 mm target, but a broken data term or frame gives > 0.4 m.
    assert errors.mean() < 0.25, f"mean joint error {errors.mean():.3f} m"
    assert np.median(errors[:, METRIC_JOINTS.index("root")]) < 0.12


class _Joints:
    """What a depth joint detector returns: ``positions (K, 3)`` camera frame, ``confidence (K,)``."""

    def __init__(self, positions, confidence):
        self.positions, self.confidence = positions, confidence


def _track_with_joints(scene, observe):
    """Fit the scene's frames with observed joints ``observe(t, truth (J, 3)) -> _Joints``; the
    per-frame mean METRIC_JOINTS errors (metres) and the fitter."""
    skeleton = scene["skeleton"]
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    fitter = DepthFitter(skeleton, body=scene["body"], joint_names=skeleton.names)
    index = [skeleton.index(name) for name in METRIC_JOINTS]
    errors = []
    for t, ((depth, _), truth) in enumerate(zip(scene["frames"], scene["joints"], strict=True)):
        seg = segmenter.segment(depth)
        result = fitter.fit(seg, scene["intrinsics"], depth, observe(t, truth))
        assert result.fitted
        T = seg.world_from_camera
        joints = (forward_kinematics(fitter.skeleton, result.dofs) - T[:, 3]) @ T[:, :3]
        errors.append(np.linalg.norm(joints[index] - truth[index], axis=1).mean())
    return np.asarray(errors), fitter


def test_observed_joints_start_and_steer_the_fit(scene):
    rng = np.random.default_rng(5)

    def noisy(t, truth):  # 25 mm mean 3D noise, a tenth of the joints missing
        confidence = np.where(rng.random(len(truth)) < 0.1, 0.0, 0.9)
        return _Joints(truth + rng.normal(0, 0.016, truth.shape), confidence)

    errors, fitter = _track_with_joints(scene, noisy)
    # without joints this walk gives ~0.17 m (test above); the joints' own noise is ~25 mm
    assert errors.mean() < 0.06, errors
    assert fitter.state.reinitialised == 0


def test_a_swapped_frame_does_not_flip_the_track(scene):
    skeleton = scene["skeleton"]
    names = skeleton.names
    legs = np.arange(len(names))
    for part in ("hipjoint", "femur", "tibia", "foot", "toes"):
        a, b = names.index("l" + part), names.index("r" + part)
        legs[a], legs[b] = b, a

    def swapped_once(t, truth):  # the detector exchanges the legs on frame 5 only
        return _Joints(truth[legs] if t == 5 else truth, np.full(len(truth), 0.9))

    errors, fitter = _track_with_joints(scene, swapped_once)
    assert errors[5] < 0.08 and errors.max() < 0.08, errors
    assert fitter.state.reinitialised == 0


def test_joints_need_joint_names(scene):
    fitter = DepthFitter(scene["skeleton"], body=scene["body"])
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    depth = scene["frames"][0][0]
    with pytest.raises(ValueError, match="joint_names"):
        fitter.fit(segmenter.segment(depth), scene["intrinsics"], depth, _Joints(np.zeros((3, 3)), np.ones(3)))
    with pytest.raises(ValueError, match="not bones"):
        DepthFitter(scene["skeleton"], body=scene["body"], joint_names=("root", "elbow"))


def test_joint_term_jacobian_matches_finite_differences(scene):
    """The joint term's analytic Jacobian (dofs, bone-length scales, girth) against central
    differences of its residuals (the term alone is smooth, unlike nearest-point matching)."""
    skeleton = scene["skeleton"]
    fitter = DepthFitter(skeleton, body=scene["body"], joint_names=skeleton.names)
    rng = np.random.default_rng(2)
    bones = np.array([skeleton.index(name) for name in METRIC_JOINTS])
    G = len(fitter.group_names)
    x = np.r_[rng.normal(0, 0.3, len(fitter.active)), rng.uniform(0.9, 1.1, G), 1.0]
    ctx = {
        "ik_only": True,
        "calibrate": True,
        "base": np.zeros(skeleton.n_dofs),
        "prediction": None,
        "scale_reference": x[len(fitter.active) :].copy(),
        "girth": 1.0,
        "lengths": fitter.lengths(),
    }
    # targets within the Huber knee (its weight is held fixed in the Gauss-Newton Jacobian)
    model = fitter._model_joints(x, ctx)[bones]
    ctx["joints"] = (bones, model + rng.normal(0, 0.015, model.shape), rng.uniform(0.5, 1.0, len(bones)))
    residuals, jacobian = fitter._residuals(x, ctx)
    numeric = np.empty_like(jacobian)
    for k in range(len(x)):
        step = np.zeros(len(x))
        step[k] = 1e-6
        numeric[:, k] = (fitter._residuals(x + step, ctx, False)[0] - fitter._residuals(x - step, ctx, False)[0]) / 2e-6
    n = 3 * len(bones)  # the joint rows come first
    assert np.abs(numeric[:n]).max() > 1.0  # the term moves with the parameters
    np.testing.assert_allclose(jacobian[:n], numeric[:n], atol=1e-5 * np.abs(numeric[:n]).max())


def test_a_large_frame_is_segmented_subsampled(scene):
    """A 640 x 480 frame (the 320 x 240 one, each pixel doubled) is segmented on every second
    pixel: the same mask, points and floor as the 320 x 240 frame, and a full-size mask back."""
    small = scene["intrinsics"]
    large = CameraIntrinsics(640, 480, 2 * small.fx, 2 * small.fy, 2 * small.cx, 2 * small.cy)
    a = PersonSegmenter(small, floor_finder=fit_plane_ransac)
    b = PersonSegmenter(large, floor_finder=fit_plane_ransac)
    assert b.step == 2 and b.intrinsics == small
    for depth, _ in scene["frames"][:4]:
        seg_small = a.segment(depth)
        seg_large = b.segment(depth.repeat(2, axis=0).repeat(2, axis=1))
        assert seg_small.found and seg_large.found
        assert np.array_equal(seg_small.mask, seg_large.mask)
        np.testing.assert_allclose(seg_small.points, seg_large.points)
        full = seg_large.full_mask((480, 640))
        assert full.shape == (480, 640) and full.sum() == 4 * seg_small.mask.sum()
    np.testing.assert_allclose(a.floor.normal, b.floor.normal)


def test_observed_bone_lengths_anchor_the_length_fit(scene):
    """The observed joints' own bone lengths set the length fit's anchor: joints of a performer
    whose thighs are 1.2x, shins 0.9x and upper arms 1.1x the template's (the rest as the
    template) give those group scales once ``anchor_min`` frames measured them; doubtful joints
    (confidence < 0.5) measure nothing."""
    skeleton = scene["skeleton"]
    fitter = DepthFitter(skeleton, body=scene["body"], joint_names=skeleton.names)
    factors = {"thigh": 1.2, "shin": 0.9, "arm": 1.1}
    lengths = skeleton.lengths.copy()
    for group, factor in factors.items():
        for name in ("l", "r"):
            bone = {"thigh": "femur", "shin": "tibia", "arm": "humerus"}[group]
            lengths[skeleton.index(name + bone)] *= factor
    performer = skeleton.with_lengths(lengths)
    rng = np.random.default_rng(3)
    fitter.state.anchor = np.ones(len(fitter.group_names))
    bones = np.arange(skeleton.n_joints)
    for t in range(fitter.settings.anchor_min):
        dofs = np.zeros(skeleton.n_dofs)
        dofs[3:] = rng.normal(0.0, 0.2, skeleton.n_dofs - 3)  # any pose: lengths do not depend on it
        world = forward_kinematics(performer, dofs)
        confidence = np.full(len(bones), 0.9)
        confidence[skeleton.index("rhumerus")] = 0.2 if t % 2 else 0.9  # a doubtful elbow now and then
        fitter._measure_lengths((bones, world, confidence))
    anchor = dict(zip(fitter.group_names, fitter.state.anchor, strict=True))
    for group, factor in factors.items():
        assert anchor[group] == pytest.approx(factor, abs=1e-6), group
    for group in ("spine", "clavicle"):  # spine: not measured (a bending chain)
        assert anchor[group] == pytest.approx(1.0, abs=1e-6), group
    assert anchor["neck"] == 1.0 and anchor["foot"] == 1.0  # not measured: left as they were


def test_a_limb_hidden_by_something_nearer_is_not_pulled_into_the_silhouette(scene):
    """The silhouette term leaves alone the model points that project onto something nearer
    than themselves (an occluder): at the pose fitted on the clean frame, hiding the legs behind
    a near band (a box 1.5 m from the camera) adds silhouette cost only without that rule."""
    from dataclasses import replace

    errors, fitter = _track_with_joints(scene, lambda t, truth: _Joints(truth, np.full(len(truth), 0.9)))
    assert errors.mean() < 0.05  # the reference pose is right
    depth = scene["frames"][-1][0]
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    clean = segmenter.segment(depth)
    rows = np.flatnonzero(clean.mask.any(axis=1))
    cols = np.flatnonzero(clean.mask.any(axis=0))
    hidden = depth.copy()
    knee_row = rows[0] + int(0.6 * (rows[-1] - rows[0]))
    hidden[knee_row:, max(cols[0] - 10, 0) : cols[-1] + 10] = 1.5  # the box's face
    occluded = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac).segment(hidden)
    assert occluded.found and occluded.mask[knee_row:].sum() == 0

    def cost(seg, image, margin):
        fitter.settings = replace(fitter.settings, occlusion_margin=margin)
        fitter._rng = np.random.default_rng(0)  # the same point subsample each time
        ctx = fitter._context(seg, scene["intrinsics"], image)
        ctx["floor"] = seg.floor is not None
        fitter._prepare(ctx)
        ctx.update(base=fitter.state.dofs.copy(), prediction=None, temporal_scale=1.0)
        x = np.r_[fitter.state.dofs[fitter.active], ctx["extra"]]
        residual, _ = fitter._residuals(x, ctx, with_jacobian=False)
        return float(residual @ residual)

    with_rule, without_rule = cost(occluded, hidden, 0.1), cost(occluded, hidden, 99.0)
    assert without_rule > with_rule + 20.0, (with_rule, without_rule)
    assert cost(clean, depth, 0.1) == pytest.approx(cost(clean, depth, 99.0), rel=0.02)  # nothing nearer: no change


def test_lengths_frozen_before_calibration_ends_are_the_mean_not_the_last_frame(scene):
    """A clip shorter than the calibration window (or a person soon hidden): the frozen lengths
    are the mean of the per-frame fitted lengths after the window's first third, not the last
    frame's (which may have seen only part of the person)."""
    from dataclasses import replace

    from videomocap.fitting.depth import DepthFitSettings

    skeleton = scene["skeleton"]
    segmenter = PersonSegmenter(scene["intrinsics"], floor_finder=fit_plane_ransac)
    settings = replace(DepthFitSettings(), calibration_frames=12)  # more than the scene's 10 frames
    fitter = DepthFitter(skeleton, body=scene["body"], joint_names=skeleton.names, settings=settings)
    per_frame = []
    for (depth, _), truth in zip(scene["frames"], scene["joints"], strict=True):
        joints = _Joints(truth, np.full(len(truth), 0.9))
        result = fitter.fit(segmenter.segment(depth), scene["intrinsics"], depth, joints)
        assert result.fitted
        per_frame.append(fitter.lengths().copy())  # the lengths this frame was fitted with
    assert fitter.calibrating
    fitter.state.scales = fitter.state.scales * 0.8  # as if the last frame had shrunk them
    frozen = fitter.freeze_lengths()
    expected = np.mean(per_frame[12 // 3 :], axis=0)
    np.testing.assert_allclose(frozen, expected, rtol=1e-9)
    assert not fitter.calibrating
    np.testing.assert_allclose(fitter.skeleton.lengths, expected, rtol=1e-9)


def test_the_wall_seen_between_the_legs_is_background_from_the_second_frame():
    """A person 0.6 m in front of a wall (inside the person's cylinder): on the first frame the
    wall seen between their legs is a separate component that nothing yet says is not theirs;
    from the second frame the wall plane found around them marks it background, the person kept."""
    k = CameraIntrinsics(320, 240, 285.0, 285.0, 159.5, 119.5)
    depth = np.full((240, 320), 3.6, np.float32)  # the wall
    person = np.zeros((240, 320), bool)
    person[40:120, 140:181] = True  # torso
    person[120:240, 140:156] = True  # legs, to the bottom of the image (no floor here)
    person[120:240, 165:181] = True
    depth[person] = 3.0
    gap = np.zeros_like(person)
    gap[128:238, 158:163] = True  # the wall between the legs, away from the depth edges
    segmenter = PersonSegmenter(k, floor_finder=fit_plane_ransac)
    first = segmenter.segment(depth)
    assert first.found and first.mask[gap].mean() > 0.9  # the case: taken for the person at first
    second = segmenter.segment(depth)
    assert second.found
    assert second.mask[gap].mean() < 0.05
    assert (second.mask & person).sum() / (second.mask | person).sum() > 0.9


def test_a_detector_facing_the_wrong_way_is_read_mirrored(scene):
    """A detector that labels the person's left as right in every frame (front and back
    confused, the typical failure on real depth): the start by IK tries the labels and their
    mirror and keeps the mirror (the knees and elbows bend the right way), so the track is right
    and stays so; with correct labels it keeps them."""
    skeleton = scene["skeleton"]
    names = skeleton.names
    other = {n: {"l": "r", "r": "l"}.get(n[0], "") + n[1:] for n in names}
    mirror = [names.index(other[n]) if other[n] in names else i for i, n in enumerate(names)]

    def mirrored(t, truth):
        return _Joints(truth[mirror], np.full(len(truth), 0.9))

    errors, fitter = _track_with_joints(scene, mirrored)
    assert fitter.state.mirrored
    assert errors.max() < 0.08, errors
    errors, fitter = _track_with_joints(scene, lambda t, truth: _Joints(truth, np.full(len(truth), 0.9)))
    assert not fitter.state.mirrored and errors.max() < 0.08


@pytest.mark.parametrize("extent", [1.0, 0.0])
def test_a_person_alone_in_the_view_keeps_their_legs(data_dir, extent):
    """Real Kinect v1 depth whose background was cut away before it reached us (UTD-MHAD): the
    lower half of the points is the person's legs, and a plane through their soles and shins
    must not be taken for the floor (it removed everything below the knees from frame 11 of
    this sequence on). With ``min_floor_extent=0`` (no such check) the legs go, which shows the
    case is real."""
    from videomocap.sources import open_source

    with open_source(data_dir / "real" / "depth" / "utdmhad_a7_s1_t1_basketball_shoot") as source:
        frames = [frame.depth for _, frame in zip(range(20), source, strict=False)]
        intrinsics = source.intrinsics
    segmenter = PersonSegmenter(intrinsics, floor_finder=fit_plane_ransac, min_floor_extent=extent)
    kept = []
    for depth in frames:
        seg = segmenter.segment(depth)
        kept.append(seg.mask.sum() / np.isfinite(depth).sum())  # every reading is the person's
    if extent:
        assert segmenter.floor is None and min(kept) > 0.95, kept
    else:
        assert segmenter.floor is not None and min(kept) < 0.6, kept


def test_a_box_the_detector_finds_no_person_in_is_refused(scene):
    """Before a track starts, a region in which the shipped depth joint model finds no person
    (a box on the floor: mean joint confidence far under ``MIN_PERSON_CONFIDENCE``) is refused:
    the frame counts as no person, the segmenter does not start on the box again, and a person
    who then walks in beside it is found."""
    from videomocap.capture_depth import detect_person
    from videomocap.depth_detection import DepthJointDetector

    k = CameraIntrinsics(320, 240, 285.0, 285.0, 159.5, 119.5)
    room = np.full((240, 320), 3.6, np.float32)  # a wall
    box = room.copy()
    box[150:240, 40:140] = 2.8  # 0.9 m high, 1 m wide, 0.8 m in front of the wall
    segmenter = PersonSegmenter(k, floor_finder=fit_plane_ransac)
    segmenter.segment(room)  # the empty room first: the wall is background
    fitter = DepthFitter(scene["skeleton"], body=scene["body"], joint_names=DepthJointDetector().joint_names)
    seg = segmenter.segment(box)
    assert seg.found and seg.mask[150:240, 40:140].mean() > 0.8  # the box, taken for a person
    seg, joints = detect_person(segmenter, DepthJointDetector(), fitter, seg)
    assert not seg.found and joints is None
    assert not segmenter.segment(box).found  # not started on again
    # a person (the scene's rendered walker, moved beside the box) comes into view
    depth, parts = scene["frames"][0]
    person = (parts < 254) & np.isfinite(depth)
    frame = box.copy()
    frame[person] = depth[person]
    seg = segmenter.segment(frame)
    assert seg.found and (seg.mask & person).sum() > 0.8 * person.sum()
    assert seg.mask[150:240, 40:140].mean() < 0.05


def test_a_thin_limb_cut_off_the_body_is_attached_and_nothing_else():
    """A forearm seen edge-on: a diagonal line of single pixels (no two 4-connected, each too
    small to be a component) two missing readings away from the body, 15 cm nearer. It belongs
    to the person; a blob 3 px away but a metre nearer, and one at the body's depth 12 px away,
    do not."""
    k = CameraIntrinsics(320, 240, 285.0, 285.0, 159.5, 119.5)
    depth = np.full((240, 320), 6.0, np.float32)  # a far wall, outside the person's cylinder
    person = np.zeros((240, 320), bool)
    person[40:120, 140:181] = True  # torso
    person[120:230, 140:156] = True
    person[120:230, 165:181] = True
    depth[person] = 3.0
    depth[60:62, 181:183] = np.nan  # the missing readings between the upper arm and the forearm
    forearm = np.zeros_like(person)
    for i in range(14):
        forearm[62 + i, 183 + i] = True
    depth[forearm] = 2.85
    near_blob = np.zeros_like(person)
    near_blob[100:103, 184:187] = True  # 3 px off the torso's edge, 1 m nearer
    depth[near_blob] = 2.0
    far_blob = np.zeros_like(person)
    far_blob[140:143, 193:196] = True  # the body's depth, 12 px off the leg
    depth[far_blob] = 3.0
    without = PersonSegmenter(k, floor_finder=None, attach_reach=0).segment(depth)
    assert without.found and not without.mask[forearm].any()  # the case: the forearm is lost
    seg = PersonSegmenter(k, floor_finder=None).segment(depth)
    assert seg.found
    assert seg.mask[forearm].all()
    assert not seg.mask[near_blob].any() and not seg.mask[far_blob].any()
    assert (seg.mask & person).sum() / person.sum() > 0.95
