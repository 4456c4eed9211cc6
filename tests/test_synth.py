"""Synthetic renders: ground truth checked against independent computations.

Projection by the pinhole formula written here; depth and part labels against open3d's
RaycastingScene (an independent renderer) on the numpy-skinned mesh; the Kinect model on
planes; the CLI on a real CMU clip.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from videomocap.body import KEYPOINT_NAMES, PART_NAMES, Body, Shape
from videomocap.cli import main
from videomocap.skeleton import forward_kinematics, load_amc, load_asf
from videomocap.synth import cameras, sample
from videomocap.synth.render import Renderer
from videomocap.synth.sensor import kinect_depth, projector_shadow

pytest.importorskip("moderngl")


@pytest.fixture(scope="module")
def renderer():
    return Renderer()


@pytest.fixture(scope="module")
def clip(cmu_dir, data_dir):
    skeleton = load_asf(cmu_dir / "02" / "02.asf.gz")
    motion = load_amc(cmu_dir / "02" / "02_01.amc.gz", skeleton).grounded()
    body = Body.from_skeleton(skeleton, Shape.random(np.random.default_rng(5)), hair="bob02",
                              clothes=("male_casualsuit02", "shoes03"))
    return body, motion


def _front_camera(body, dofs, width=160, height=120, azimuth=0.0, distance=2.5):
    pelvis = body.landmarks(dofs)[KEYPOINT_NAMES.index("pelvis")]
    rotation, translation = cameras.look_at(pelvis + [distance * math.sin(azimuth), 0.1, distance * math.cos(azimuth)],
                                            pelvis)
    fx = (width / 2) / math.tan(math.radians(30))
    return cameras.Camera(width, height, fx, fx, (width - 1) / 2, (height - 1) / 2, rotation, translation)


def _raycast(body, dofs, camera):
    """open3d oracle: camera z per pixel and the triangle hit, from the numpy-skinned mesh."""
    o3d = pytest.importorskip("open3d")
    vertices = camera.to_camera(body.skin(dofs)).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(vertices, body.faces.astype(np.uint32))
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    direction = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u, float)], -1)
    rays = np.concatenate([np.zeros_like(direction), direction], -1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()  # along an unnormalised direction with z = 1: t is camera z
    return np.where(np.isfinite(t), t, np.nan), hit["primitive_ids"].numpy()


def test_depth_and_parts_match_an_independent_raycaster(renderer, clip):
    body, motion = clip
    for frame in (0, 150, 300):
        dofs = motion.dofs[frame]
        camera = _front_camera(body, dofs, azimuth=frame / 100.0)
        renderer.set_body(body)
        out = renderer.render(camera, body.bone_transforms(dofs), colour=False, parts=True)
        oracle, triangles = _raycast(body, dofs, camera)
        ours, theirs = np.isfinite(out.depth), np.isfinite(oracle)
        assert (ours & theirs).sum() / (ours | theirs).sum() > 0.95  # silhouettes agree
        both = ours & theirs
        error = np.abs(out.depth[both] - oracle[both])
        assert np.median(error) < 0.002 and np.mean(error < 0.01) > 0.97
        # part labels agree with the skinning weights of the triangle hit
        labels = body.part_labels[body.faces[triangles[both]]]
        agree = (labels == out.parts[both][:, None]).any(axis=1)
        assert agree.mean() > 0.97
        assert np.all(out.parts[~ours] == 255)


def test_visible_joint_depth_lies_on_the_body_near_the_joint(renderer, clip):
    body, motion = clip
    checked = good = 0
    for frame in (40, 200):
        dofs = motion.dofs[frame]
        camera = _front_camera(body, dofs, width=240, height=180, azimuth=0.3)
        renderer.set_body(body)
        out = renderer.render(camera, body.bone_transforms(dofs), colour=False, parts=False)
        truth = sample.truth(body, dofs, camera)
        vis = sample.visibility(truth, camera, out.depth)
        oracle, _ = _raycast(body, dofs, camera)
        for k in np.flatnonzero(vis == 2):
            u, v = np.round(truth.pixels[k]).astype(int)
            z = out.depth[v, u]
            if not np.isfinite(z):  # a point on the silhouette edge
                continue
            assert abs(z - oracle[v, u]) < 0.01
            surface = np.array([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z])
            near = np.linalg.norm(surface - truth.keypoints_camera[k]) < 0.2
            # the surface is in front of (or at) the point; thin parts (toes, fingers) may show
            # what lies behind them at their silhouette pixel, so count rather than demand
            in_front = truth.keypoints_camera[k][2] - z > -0.02
            good += near and in_front
            checked += 1
    assert checked >= 20 and good >= 0.9 * checked


def test_self_occlusion_marks_the_face_from_behind(renderer, clip):
    body, motion = clip
    dofs = motion.dofs[0]
    front = motion.dofs[0]
    facing = sample.truth(body, front, _front_camera(body, front))
    nose = KEYPOINT_NAMES.index("nose")
    # the body faces +Z at rest but the clip turns it: find the facing from the hips
    lh = facing.keypoints_world[KEYPOINT_NAMES.index("left_hip")]
    rh = facing.keypoints_world[KEYPOINT_NAMES.index("right_hip")]
    forward = np.cross(lh - rh, [0.0, 1.0, 0.0])
    azimuth = math.atan2(forward[0], forward[2])
    results = {}
    for name, offset in (("front", 0.0), ("back", math.pi)):
        camera = _front_camera(body, dofs, azimuth=azimuth + offset)
        renderer.set_body(body)
        out = renderer.render(camera, body.bone_transforms(dofs), colour=False, parts=False)
        results[name] = sample.visibility(sample.truth(body, dofs, camera), camera, out.depth)
    assert results["front"][nose] == 2 and results["back"][nose] == 1


def test_kinect_model_noise_quantisation_holes_and_shadows():
    rng = np.random.default_rng(0)
    fx = 290.0
    stds = []
    for z in (1.0, 3.0):
        plane = np.full((240, 320), z, np.float32)
        reading = kinect_depth(plane, fx, rng, edge_holes=0.0, grazing_cos=0.0)
        values = reading[np.isfinite(reading)]
        assert abs(np.mean(values) - z) < 0.01 * z
        stds.append(np.std(values))
        steps = np.diff(np.unique(np.round(values, 6)))
        assert steps.min() > 0.5 * (z * z / (580 * 0.075 * 8))  # 1/8-pixel disparity quantisation
    assert stds[1] > 4 * stds[0]  # noise grows with distance (~ z squared)
    assert np.isnan(kinect_depth(np.full((10, 10), 6.0, np.float32), fx, rng)).all()  # out of range
    dark = np.zeros((240, 320), bool)
    dark[:, :160] = True  # IR-dark (hair) on the left half: readings lost there in blobs
    reading = kinect_depth(np.full((240, 320), 2.0, np.float32), fx, rng, dark=dark, edge_holes=0.0, grazing_cos=0.0)
    lost = np.isnan(reading)
    assert lost[:, :160].mean() > 0.3 and lost[:, 160:].mean() < 0.01
    # a box at 1 m in front of a wall at 2.5 m: the projector (to the right) shadows its left side
    scene = np.full((240, 320), 2.5, np.float32)
    scene[80:160, 140:180] = 1.0
    shadow = projector_shadow(scene, fx)
    width = fx * 0.075 * (1 / 1.0 - 1 / 2.5)
    assert shadow[120, 140 - int(width) + 1:140].all() and not shadow[120, 180:].any()
    assert not shadow[120, :140 - int(width) - 1].any()


def test_cli_renders_a_cmu_clip_and_annotations_are_consistent(tmp_path, cmu_dir):
    out = tmp_path / "synth"
    asf, amc = cmu_dir / "02" / "02.asf.gz", cmu_dir / "02" / "02_01.amc.gz"
    code = main(["synth", "--asf", str(asf), "--amc", str(amc), "-o", str(out), "--modality", "rgb,depth,parts",
                 "--every", "50", "--max-frames", "4", "--seed", "7", "--video", "--width", "192", "--height", "144"])
    assert code == 0
    document = json.loads((out / "annotations.json").read_text())
    assert document["categories"][0]["keypoints"] == list(KEYPOINT_NAMES)
    images = {image["id"]: image for image in document["images"]}
    assert len(images) == 8 and {i["modality"] for i in images.values()} == {"rgb", "depth"}
    skeleton = load_asf(asf)
    motion = load_amc(amc, skeleton).grounded()
    for annotation in document["annotations"]:
        image = images[annotation["image_id"]]
        cam = image["camera"]
        K, R, t = np.array(cam["K"]), np.array(cam["R_world_to_camera"]), np.array(cam["t_world_to_camera"])
        keypoints = np.array(annotation["keypoints"]).reshape(-1, 3)
        for k, name in enumerate(KEYPOINT_NAMES):
            world = np.array(annotation["keypoints_3d_world"][name])
            camera_point = np.array(annotation["keypoints_3d_camera"][name])
            np.testing.assert_allclose(R @ world + t, camera_point, atol=1e-4)
            if keypoints[k, 2] > 0:  # projected 3D joints equal the 2D keypoints
                projected = K @ camera_point
                assert np.abs(projected[:2] / projected[2] - keypoints[k, :2]).max() < 0.5
                assert -0.5 < keypoints[k, 0] < image["width"] - 0.5 and -0.5 < keypoints[k, 1] < image["height"] - 0.5
        # 3D joints keyed by ASF bone name are the clip's FK (metres, grounded motion)
        positions = forward_kinematics(skeleton, motion.dofs[image["frame_index"]])
        for j, name in enumerate(skeleton.names):
            np.testing.assert_allclose(annotation["joints_3d_world"][name], positions[j], atol=1e-4)
        path = out / image["file_name"]
        if image["modality"] == "rgb":
            assert cv2.imread(str(path)).shape == (144, 192, 3)
            parts = cv2.imread(str(out / image["parts_file"]), cv2.IMREAD_UNCHANGED)
            assert parts.dtype == np.uint8 and (parts < 31).any()
        else:
            depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and depth.shape == (240, 320)
            valid = depth[depth > 0]
            assert len(valid) > 1000 and 500 <= valid.min() and valid.max() <= 4500
    intrinsics = json.loads((out / "intrinsics.json").read_text())
    for key in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale_m_per_unit", "invalid_value", "fps"):
        assert key in intrinsics
    assert intrinsics["depth_scale_m_per_unit"] == 0.001 and intrinsics["invalid_value"] == 0
    assert (out / "rgb.mp4").stat().st_size > 1000


def test_cli_rejects_bad_modalities(tmp_path, cmu_dir):
    asf, amc = cmu_dir / "02" / "02.asf.gz", cmu_dir / "02" / "02_01.amc.gz"
    assert main(["synth", "--asf", str(asf), "--amc", str(amc), "-o", str(tmp_path), "--modality", "ir"]) == 2
    assert main(["synth", "--asf", str(tmp_path / "none.asf"), "--amc", str(amc), "-o", str(tmp_path)]) == 1


def test_hair_is_flagged_dark_for_the_depth_sensor(renderer, clip):
    body, motion = clip
    from videomocap.synth.appearance import random_appearance

    dofs = motion.dofs[0]
    camera = _front_camera(body, dofs, azimuth=math.pi + 0.3, width=240, height=240)
    renderer.set_body(body)
    out = renderer.render(camera, body.bone_transforms(dofs), random_appearance(np.random.default_rng(0)),
                          colour=False, parts=True, dark=True)
    head = out.parts == PART_NAMES.index("head")
    assert out.dark.any() and np.mean(out.parts[out.dark] == PART_NAMES.index("head")) > 0.8
    near_head = [PART_NAMES.index(name) for name in ("head", "upperneck", "lowerneck", "thorax", "upperback")]
    assert np.isin(out.parts[out.dark], near_head).all()  # the bob reaches the neck, never the legs
    assert out.dark.sum() > 0.3 * head.sum()  # seen from behind, the head is mostly hair


def test_occluder_stands_between_the_camera_and_the_person():
    """``occluder_triangles``: a closed box (4 sides and a top) on the floor, between the camera
    and the person: a low box 0.6-1 m in front of them or a 2.5 m pillar 35-60 % of the way from
    the camera, near the line of sight."""
    rotation, translation = cameras.look_at(np.array([0.3, 1.2, 3.5]), np.array([0.0, 1.0, 0.0]))
    camera = cameras.Camera(320, 240, 285.0, 285.0, 159.5, 119.5, rotation, translation, kind="kinect")
    person = np.array([0.0, 0.0, 0.0])
    eye = camera.position * [1, 0, 1]
    distance = np.linalg.norm(eye - person)
    kinds = set()
    for seed in range(40):
        triangles = sample.occluder_triangles(np.random.default_rng(seed), camera, person)
        assert triangles.shape == (10, 3, 3)
        corners = triangles.reshape(-1, 3)
        assert corners[:, 1].min() == pytest.approx(0.0)
        height = corners[:, 1].max()
        centre = corners.mean(axis=0) * [1, 0, 1]
        ahead = (person - eye) / distance
        along = (centre - eye) @ ahead  # from the camera towards the person
        lateral = np.linalg.norm((centre - eye) - along * ahead)
        if height > 2.0:
            kinds.add("pillar")
            assert height == pytest.approx(2.5)
            assert 0.3 * distance < along < 0.65 * distance and lateral < 0.5
        else:
            kinds.add("box")
            assert 0.6 <= height <= 1.0 and distance - 1.05 < along < distance - 0.55 and lateral < 0.7
    assert kinds == {"box", "pillar"}


def test_an_occluded_clip_hides_part_of_the_person(tmp_path, cmu_dir):
    """``synthesize_clip(occluder=True)`` (``synth --occluder``): the same room and person as without it (the occluder
    is drawn after them), something nearer in front of the person, joints marked occluded."""
    from videomocap.synth.clip import synthesize_clip

    asf, amc = cmu_dir / "02" / "02.asf.gz", cmu_dir / "02" / "02_01.amc.gz"
    docs, depths = [], []
    for occluder in (False, True):
        out = tmp_path / f"o{int(occluder)}"
        if occluder:  # by the CLI
            flags = ["--modality", "depth", "--every", "40", "--max-frames", "2", "--seed", "41", "--occluder"]
            assert main(["synth", "--asf", str(asf), "--amc", str(amc), "-o", str(out), *flags]) == 0
        else:
            synthesize_clip(asf, amc, out, modalities=("depth",), every=40, max_frames=2, seed=41)
        docs.append(json.loads((out / "annotations.json").read_text()))
        images = docs[-1]["images"]
        depths.append(np.stack([cv2.imread(str(out / i["file_name"]), cv2.IMREAD_UNCHANGED) for i in images]))
    assert docs[1]["info"]["occluder"] is True and docs[0]["info"]["occluder"] is False
    assert docs[0]["images"][0]["camera"] == docs[1]["images"][0]["camera"]
    plain, occluded = depths[0].astype(float), depths[1].astype(float)
    both = (plain > 0) & (occluded > 0)
    nearer = both & (occluded < plain - 300)  # mm
    further = both & (occluded > plain + 300)
    assert nearer.sum() > 500 and further.sum() < 0.01 * both.sum()
    hidden = [np.array(a["keypoints"]).reshape(-1, 3)[:, 2] for a in docs[1]["annotations"]]
    seen = [np.array(a["keypoints"]).reshape(-1, 3)[:, 2] for a in docs[0]["annotations"]]
    assert sum((h == 1).sum() for h in hidden) > sum((s == 1).sum() for s in seen)
