"""The skinned body: it follows the ASF forward kinematics, its weights and parts agree, its
landmarks sit where DESIGN.md says, its capsules cover it. Real CMU skeletons and motion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from videomocap.body import FREE_BONES, KEYPOINT_NAMES, PART_NAMES, Body, Shape
from videomocap.skeleton import fk, forward_kinematics, load_amc, load_asf


@pytest.fixture(scope="module")
def clip(cmu_dir, data_dir):
    skeleton = load_asf(cmu_dir / "01" / "01.asf.gz")
    motion = load_amc(cmu_dir / "01" / "01_01.amc.gz", skeleton)
    return skeleton, motion.dofs[::400]


@pytest.fixture(scope="module")
def body(clip):
    return Body.from_skeleton(clip[0], Shape.random(np.random.default_rng(3)))


def _below_free(skeleton, j):
    while j >= 0:
        j = skeleton.parents[j]
        if j >= 0 and skeleton.names[j] in FREE_BONES:
            return True
    return False


def test_rigid_vertices_follow_the_asf_fk(clip, body):
    """A vertex held by one bone k moves as v' = R_k (v - rest_start_k) + start_k (skeleton.fk)."""
    skeleton, dofs = clip
    skinned = body.skin(dofs)
    rest = body.rest_vertices()
    positions, rotations = fk(skeleton, dofs)
    rest_positions = forward_kinematics(skeleton, np.zeros(skeleton.n_dofs))
    checked = 0
    for j, name in enumerate(skeleton.names):
        if j == 0 or _below_free(skeleton, j):
            continue
        held = np.flatnonzero(body.dense_weights[:, j] > 1 - 1e-9)
        parent = skeleton.parents[j]
        moved = np.einsum("tab,vb->tva", rotations[:, j], rest[held] - rest_positions[parent])
        expected = moved + positions[:, None, parent]
        np.testing.assert_allclose(skinned[:, held], expected, atol=1e-9, err_msg=name)
        checked += len(held)
    assert checked > 3000


def test_joint_keypoints_are_asf_bone_ends(clip, body):
    skeleton, dofs = clip
    landmarks = body.landmarks(dofs)
    positions = forward_kinematics(skeleton, dofs)
    ends = {"shoulder": "clavicle", "elbow": "humerus", "wrist": "wrist", "hip": "hipjoint", "knee": "femur",
            "ankle": "tibia"}
    for side in ("left", "right"):
        for point, bone in ends.items():
            got = landmarks[:, KEYPOINT_NAMES.index(f"{side}_{point}")]
            np.testing.assert_allclose(got, positions[:, skeleton.index(side[0] + bone)], atol=1e-6)
    pelvis = 0.5 * (positions[:, skeleton.index("lhipjoint")] + positions[:, skeleton.index("rhipjoint")])
    np.testing.assert_allclose(landmarks[:, KEYPOINT_NAMES.index("pelvis")], pelvis, atol=1e-6)
    # the neck keypoint lies on the upper neck, between the lowerneck and upperneck ends
    a, b = positions[:, skeleton.index("lowerneck")], positions[:, skeleton.index("upperneck")]
    neck = landmarks[:, KEYPOINT_NAMES.index("neck")]
    t = np.einsum("ti,ti->t", neck - a, b - a) / np.einsum("ti,ti->t", b - a, b - a)
    assert np.all((t > 0.2) & (t < 1.2))


def test_any_bone_lengths_drive_the_body(clip):
    skeleton, dofs = clip
    longer = skeleton.with_lengths({"lfemur": skeleton.lengths[skeleton.index("lfemur")] * 1.3,
                                    "rhumerus": skeleton.lengths[skeleton.index("rhumerus")] * 0.8})
    body = Body.from_skeleton(longer)
    positions = forward_kinematics(longer, dofs)
    landmarks = body.landmarks(dofs)
    np.testing.assert_allclose(landmarks[:, KEYPOINT_NAMES.index("left_knee")], positions[:, longer.index("lfemur")],
                               atol=1e-6)
    # the thigh's skin stretches with the bone: the extent of lfemur vertices along the bone grows
    short = Body.from_skeleton(skeleton)
    thigh = PART_NAMES.index("lfemur")
    d = skeleton.directions[skeleton.index("lfemur")]

    def extent(b):
        v = b.rest_vertices()[b.part_labels == thigh] @ d
        return np.percentile(v, 95) - np.percentile(v, 5)

    assert extent(body) / extent(short) == pytest.approx(1.3, rel=0.12)


def test_weights_and_part_labels_agree(body):
    w = body.influence_weights
    assert np.all(w >= 0) and np.allclose(w.sum(axis=1), 1.0)
    dense = body.dense_weights
    names = np.array(body.skeleton.names)
    # part label = the bone of the largest skinning weight
    assert np.array_equal(np.array(PART_NAMES)[body.part_labels], names[np.argmax(dense, axis=1)])
    assert len(np.unique(body.part_labels)) >= 28  # nearly every bone owns skin


def test_shapes_differ_but_joints_do_not(clip):
    skeleton, dofs = clip
    thin = Body.from_skeleton(skeleton, Shape(gender=0.1, weight=0.15, muscle=0.3))
    heavy = Body.from_skeleton(skeleton, Shape(gender=0.9, weight=0.9, muscle=0.8))
    moved = np.linalg.norm(thin.skin(dofs[0]) - heavy.skin(dofs[0]), axis=-1)
    assert np.median(moved) > 0.005
    for name in ("left_knee", "right_elbow", "pelvis"):
        k = KEYPOINT_NAMES.index(name)
        np.testing.assert_allclose(thin.landmarks(dofs)[:, k], heavy.landmarks(dofs)[:, k], atol=1e-6)


def test_landmarks_sit_where_design_says(clip, body):
    skeleton = clip[0]
    rest = dict(zip(KEYPOINT_NAMES, body.landmarks(np.zeros(skeleton.n_dofs)), strict=True))
    for name, p in rest.items():  # subject's left is +X (CMU and OBJ frames agree)
        if name.startswith("left_"):
            assert p[0] > rest[name.replace("left_", "right_")][0], name
    assert rest["nose"][2] > rest["left_ear"][2] + 0.05  # the face looks along +Z
    assert rest["head_top"][1] == max(p[1] for p in rest.values())
    assert rest["left_big_toe"][2] > rest["left_heel"][2] + 0.12
    assert rest["left_heel"][1] < rest["left_ankle"][1]
    # DESIGN.md's table lists 24 names (its prose says 23): COCO-17, neck, head_top, pelvis, heels, big toes
    assert len(KEYPOINT_NAMES) == 24
    assert KEYPOINT_NAMES[:5] == ("nose", "left_eye", "right_eye", "left_ear", "right_ear")


def _distance_to_capsules(points, capsules, radii):
    a, b = capsules[:, 0], capsules[:, 1]
    ab = b - a
    along = np.einsum("pci,ci->pc", points[:, None] - a, ab)
    t = np.clip(along / np.maximum(np.einsum("ci,ci->c", ab, ab), 1e-12), 0, 1)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - nearest, axis=-1) - radii


def test_capsules_cover_the_posed_body(clip, body):
    skeleton, dofs = clip
    capsules = body.capsules(dofs)
    assert capsules.shape == (len(dofs), len(body.capsule_radii), 2, 3)
    for t in range(len(dofs)):
        d = _distance_to_capsules(body.skin(dofs[t]), capsules[t], body.capsule_radii)
        surface = np.abs(d.min(axis=1))  # distance of each vertex to the capsule-set surface
        assert np.median(surface) < 0.02 and np.percentile(surface, 90) < 0.06


def test_missing_bones_are_refused(clip):
    skeleton = clip[0]
    with pytest.raises(ValueError, match="lacks CMU bones"):
        Body.from_skeleton(dataclasses.replace(skeleton, names=skeleton.names[:-1] + ("x",)))


def test_hair_proxies_ride_on_the_head(clip):
    skeleton, dofs = clip
    from videomocap.body import HAIR, HAIR_STYLES

    bald = Body.from_skeleton(skeleton)
    for style in HAIR_STYLES:
        body = Body.from_skeleton(skeleton, hair=style)
        hair = body.materials == HAIR
        assert hair.sum() > 1000 and len(body.bind_vertices) == len(bald.bind_vertices) + hair.sum()
        assert body.faces.max() < len(body.bind_vertices)
        # the hair is skinned mostly by the head and sits around it, within ~25 cm of head_top
        head = PART_NAMES.index("head")
        assert np.mean(body.part_labels[hair] == head) > 0.6
        posed = body.skin(dofs)
        top = body.landmarks(dofs)[:, KEYPOINT_NAMES.index("head_top")]
        assert np.percentile(np.linalg.norm(posed[:, hair] - top[:, None], axis=-1), 90) < 0.35
    with pytest.raises(ValueError, match="hair style"):
        Body.from_skeleton(skeleton, hair="mohawk")


def test_garment_proxies_replace_the_skin_under_them(clip):
    skeleton, dofs = clip
    from videomocap.body import CLOTH, CLOTHES, SKIN

    bald = Body.from_skeleton(skeleton)
    for garment in CLOTHES:
        body = Body.from_skeleton(skeleton, clothes=(garment,))
        cloth = body.materials == CLOTH
        drawn = np.unique(body.faces)
        assert cloth.sum() > 1000 and np.isin(np.flatnonzero(cloth), drawn).mean() > 0.95
        # fewer skin faces are drawn: the garment's delete_verts are hidden
        skin_faces = (body.materials[body.faces] == SKIN).all(axis=1).sum()
        assert skin_faces < len(bald.faces) - 500
        # the garment lies on the body: its posed vertices are near the capsule surfaces
        capsules = body.capsules(dofs[:1])[0]
        d = _distance_to_capsules(body.skin(dofs[0])[cloth], capsules, body.capsule_radii).min(axis=1)
        assert np.median(np.abs(d)) < 0.04, garment
    with pytest.raises(ValueError, match="garment"):
        Body.from_skeleton(skeleton, clothes=("kilt",))
