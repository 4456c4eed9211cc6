"""skeleton: FK against the spec on every CMU clip, invariants, IK, retargeting, file round trips."""

from __future__ import annotations

import os

import numpy as np
import pytest
from conftest import data_root
from independent import fk_spec, parse_amc_amcparser_style, parse_asf_amcparser_style

from videomocap import acclaim
from videomocap.rotations import geodesic_angle
from videomocap.skeleton import (
    Motion,
    Skeleton,
    clip_dofs,
    dof_rotations,
    dofs_from_dof_rotations,
    dofs_from_global_rotations,
    dofs_from_local_rotations,
    find_asf,
    fk,
    forward_kinematics,
    global_rotations,
    load_amc,
    load_asf,
    local_rotations,
    retarget,
    root_positions,
    save_amc,
    save_asf,
)

CMU = data_root() / "cmu"
AMC_FILES = sorted(CMU.glob("*/*.amc.gz"))
needs_cmu = pytest.mark.skipif(not CMU.exists() and os.environ.get("CI") != "true", reason=f"no CMU data at {CMU}")
_SKELETONS: dict = {}


def clip(path):
    asf_path = find_asf(path)
    if asf_path not in _SKELETONS:
        _SKELETONS[asf_path] = load_asf(asf_path)
    return load_amc(path, _SKELETONS[asf_path])


def descriptions() -> dict[str, str]:
    manifest = CMU / "manifest.tsv"
    if not manifest.exists():
        return {}
    rows = [line.split("\t") for line in manifest.read_text().splitlines()[1:]]
    return {row[0]: row[7] for row in rows}


@needs_cmu
@pytest.mark.parametrize("path", AMC_FILES, ids=lambda p: p.name)
def test_fk_matches_the_spec_and_bones_keep_their_length(path, tmp_path, cmu_dir):
    motion = clip(path)
    skeleton = motion.skeleton
    positions = forward_kinematics(skeleton, motion.dofs, file_units=True)
    # Independent parse (AMCParser style) + independent per-frame FK, on 8 frames spread over the clip.
    asf = parse_asf_amcparser_style(acclaim_text_copy(find_asf(path), tmp_path))
    frames = parse_amc_amcparser_style(path)
    for t in np.linspace(0, motion.n_frames - 1, 8).round().astype(int):
        expected = fk_spec(asf, frames[t])
        for name, point in expected.items():
            np.testing.assert_allclose(positions[t, skeleton.index(name)], point, atol=1e-9, rtol=0)
    # Bone lengths constant over time (metres).
    metres = positions * skeleton.unit_m
    for j in range(1, skeleton.n_joints):
        lengths = np.linalg.norm(metres[:, j] - metres[:, skeleton.parents[j]], axis=1)
        np.testing.assert_allclose(lengths, np.linalg.norm(skeleton.offsets[j]), atol=1e-12)
        assert abs(np.linalg.norm(skeleton.offsets[j]) - skeleton.lengths[j]) < 1e-5 * max(skeleton.lengths[j], 1e-3)
    # FK o IK is the identity (positions and rotations), from global, local and dof rotations.
    rotations = global_rotations(skeleton, motion.dofs)
    again = dofs_from_global_rotations(skeleton, rotations, root_positions(skeleton, motion.dofs))
    back_positions, back_rotations = fk(skeleton, again)
    np.testing.assert_allclose(back_positions, metres, atol=1e-9)
    np.testing.assert_allclose(back_rotations, rotations, atol=1e-9)
    local = dofs_from_local_rotations(
        skeleton, local_rotations(skeleton, motion.dofs), root_positions(skeleton, motion.dofs)
    )
    np.testing.assert_allclose(forward_kinematics(skeleton, local), metres, atol=1e-9)


def acclaim_text_copy(asf_path, tmp_path):
    """The ASF as written by us (LF, CMU layout): the independent parser reads only that layout."""
    out = tmp_path / "copy.asf"
    acclaim.write_asf(out, acclaim.read_asf(asf_path))
    return out


@needs_cmu
def test_feet_are_near_the_floor_in_walking_clips(cmu_dir):
    flat_walks = [
        path
        for path, text in descriptions().items()
        if "walk" in text.lower()
        and not any(w in text.lower() for w in ("uneven", "stair", "ladder", "climb", "up"))
        and path.endswith(".amc.gz")
    ]
    assert len(flat_walks) >= 30
    for relative in flat_walks:
        motion = clip(CMU / relative)
        skeleton = motion.skeleton
        feet = [skeleton.index(n) for n in ("lfoot", "rfoot", "ltoes", "rtoes")]
        lowest = motion.positions()[:, feet, 1].min(axis=1)
        low, median = np.percentile(lowest, [5, 50])
        assert -0.05 < low < 0.05 and -0.02 < median < 0.08, (relative, low, median)


@needs_cmu
def test_grounded_puts_the_lowest_joint_on_the_floor(cmu_dir):
    motion = clip(CMU / "16" / "16_15.amc.gz")
    lifted = motion.translated((0.0, 0.7, 0.0))
    grounded = lifted.grounded()
    assert abs(grounded.positions()[..., 1].min()) < 1e-12
    np.testing.assert_allclose(grounded.positions(), motion.grounded().positions(), atol=1e-12)


@pytest.fixture(scope="module")
def walk():
    if not CMU.exists():
        pytest.skip("no CMU data") if os.environ.get("CI") != "true" else pytest.fail("no CMU data")
    return clip(CMU / "07" / "07_01.amc.gz")


def test_skeleton_layout(walk):
    skeleton = walk.skeleton
    assert skeleton.names[0] == "root" and skeleton.n_joints == 31 and skeleton.n_dofs == 62
    assert all(skeleton.parents[j] < j for j in range(1, skeleton.n_joints))
    assert skeleton.joint_channels(skeleton.index("lfemur")) == ("rx", "ry", "rz")
    assert skeleton.joint_channels(skeleton.index("ltibia")) == ("rx",)
    assert skeleton.joint_channels(skeleton.index("lhipjoint")) == ()
    assert skeleton.unit_m == pytest.approx(0.0254 / 0.45)
    assert 1.4 < skeleton.height() < 2.0
    np.testing.assert_allclose(skeleton.limits[skeleton.dof_names.index("lfemur.rx")], np.radians([-160, 20]))
    forward_kinematics(skeleton, walk.dofs[0])  # a single frame works too
    with pytest.raises(ValueError, match="62"):
        forward_kinematics(skeleton, np.zeros((3, 61)))


def test_dof_rotations_follow_each_bone_dof_order(walk):
    skeleton = walk.skeleton
    M = dof_rotations(skeleton, walk.dofs[:5])
    j = skeleton.index("lfoot")  # dof rx rz: M = Rz Rx
    rx, rz = walk.dofs[:5, skeleton.dof_slices[j]].T
    for t in range(5):
        cx, sx, cz, sz = np.cos(rx[t]), np.sin(rx[t]), np.cos(rz[t]), np.sin(rz[t])
        expected = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        np.testing.assert_allclose(M[t, j], expected, atol=1e-14)


def test_inverse_projects_onto_the_dof_axes_and_limits(walk):
    skeleton = walk.skeleton
    rng = np.random.default_rng(3)
    from scipy.spatial.transform import Rotation

    random = Rotation.random(10 * skeleton.n_joints, random_state=4).as_matrix().reshape(10, skeleton.n_joints, 3, 3)
    dofs = dofs_from_dof_rotations(skeleton, random)
    again = dofs_from_dof_rotations(skeleton, dof_rotations(skeleton, dofs))
    np.testing.assert_allclose(dof_rotations(skeleton, again), dof_rotations(skeleton, dofs), atol=1e-10)
    # Three-dof bones are reproduced exactly; a knee keeps the closest rotation about its axis.
    femur = skeleton.index("lfemur")
    np.testing.assert_allclose(dof_rotations(skeleton, dofs)[:, femur], random[:, femur], atol=1e-10)
    clipped = dofs_from_dof_rotations(skeleton, random, clip_to_limits=True)
    assert np.all(clipped >= skeleton.limits[:, 0] - 1e-12) and np.all(clipped <= skeleton.limits[:, 1] + 1e-12)
    noisy = walk.dofs + rng.normal(scale=2.0, size=walk.dofs.shape)
    assert np.array_equal(clip_dofs(skeleton, noisy), np.clip(noisy, skeleton.limits[:, 0], skeleton.limits[:, 1]))


def test_rescale_and_retarget(walk, tmp_path):
    skeleton = walk.skeleton
    bigger = skeleton.scaled(1.1)
    moved = retarget(walk, bigger)
    np.testing.assert_allclose(moved.dofs[:, 6:], walk.dofs[:, 6:], atol=1e-9)
    np.testing.assert_allclose(moved.positions(), walk.positions() * 1.1, atol=1e-9)
    femur = skeleton.index("lfemur")
    longer = skeleton.with_lengths({"lfemur": skeleton.lengths[femur] * 1.5})
    positions = forward_kinematics(longer, walk.dofs)
    np.testing.assert_allclose(
        np.linalg.norm(positions[:, femur] - positions[:, skeleton.parents[femur]], axis=1),
        np.linalg.norm(skeleton.offsets[femur]) * 1.5,
    )
    # Onto another subject (other lengths and axis values): world bone rotations are kept.
    other = load_asf(CMU / "01" / "01.asf.gz")
    onto = retarget(walk, other)
    source_rotations = global_rotations(skeleton, walk.dofs)
    target_rotations = global_rotations(other, onto.dofs)
    for name in ("lfemur", "rhumerus", "thorax", "head", "root"):
        assert (
            geodesic_angle(source_rotations[:, skeleton.index(name)], target_rotations[:, other.index(name)]).max()
            < 1e-6
        )
    knee = geodesic_angle(source_rotations[:, skeleton.index("ltibia")], target_rotations[:, other.index("ltibia")])
    assert np.median(knee) < np.radians(3)  # one dof: the closest rotation its axis allows
    leg_ratio = (other.rest_positions()[0, 1] - other.rest_positions()[:, 1].min()) / (
        skeleton.rest_positions()[0, 1] - skeleton.rest_positions()[:, 1].min()
    )
    np.testing.assert_allclose(
        root_positions(other, onto.dofs), root_positions(skeleton, walk.dofs) * leg_ratio, atol=1e-9
    )


def test_skeleton_and_motion_file_round_trips(walk, tmp_path):
    skeleton = walk.skeleton
    save_asf(tmp_path / "s.asf", skeleton)
    save_amc(tmp_path / "m.amc", walk)
    again = load_asf(tmp_path / "s.asf")
    motion = load_amc(tmp_path / "m.amc", again, fps=walk.fps)
    assert again.names == skeleton.names and again.channels == skeleton.channels
    np.testing.assert_allclose(again.lengths, skeleton.lengths, rtol=1e-12)
    np.testing.assert_allclose(again.limits, skeleton.limits, atol=1e-12)
    np.testing.assert_allclose(motion.dofs, walk.dofs, atol=1e-12)
    np.testing.assert_allclose(motion.positions(), walk.positions(), atol=1e-9)
    # Our AMC lists bones in CMU's order, like the original.
    original = acclaim.read_amc(CMU / "07" / "07_01.amc.gz")
    assert acclaim.read_amc(tmp_path / "m.amc").bones == original.bones
    # A rescaled skeleton writes and reads back with its new lengths.
    save_asf(tmp_path / "big.asf", skeleton.scaled(1.2))
    np.testing.assert_allclose(load_asf(tmp_path / "big.asf").lengths, skeleton.lengths * 1.2, rtol=1e-12)


def test_motion_checks_and_errors(walk, tmp_path):
    with pytest.raises(ValueError, match="shape"):
        Motion(walk.skeleton, np.zeros((4, 5)))
    with pytest.raises(ValueError, match="fps"):
        Motion(walk.skeleton, walk.dofs, fps=0)
    assert walk[10:20].n_frames == 10 and walk.duration == pytest.approx(316 / 120)
    (tmp_path / "x.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nlfemur 1 2\n")
    from videomocap.errors import FormatError

    with pytest.raises(FormatError, match="lfemur: ASF has 3 dofs"):
        load_amc(tmp_path / "x.amc", walk.skeleton)
    (tmp_path / "y.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\nghost 1\n")
    with pytest.raises(FormatError, match="ghost"):
        load_amc(tmp_path / "y.amc", walk.skeleton)
    with pytest.raises(FileNotFoundError, match="pass --asf"):
        find_asf(tmp_path / "y.amc")


def test_fps_defaults_follow_cmu(cmu_dir):
    skeleton = load_asf(CMU / "60" / "60.asf.gz")
    assert load_amc(CMU / "60" / "60_01.amc.gz", skeleton).fps == 60.0
    assert load_amc(CMU / "60" / "60_01.amc.gz", skeleton, fps=30).fps == 30.0
    assert Skeleton.from_asf(acclaim.read_asf(CMU / "60" / "60.asf.gz")).n_dofs == skeleton.n_dofs


@needs_cmu
def test_a_written_amc_states_its_rate_and_reads_back_at_it(tmp_path):
    from videomocap.skeleton import rate_comment, stated_fps

    skeleton = load_asf(CMU / "01" / "01.asf.gz")
    dofs = np.zeros((5, skeleton.n_dofs))
    for fps in (30.0, 29.97, 120.0):
        path = tmp_path / "take.amc"
        save_amc(path, Motion(skeleton, dofs, fps))
        assert rate_comment(fps) in path.read_text().splitlines()[:3]
        assert load_amc(path, skeleton).fps == pytest.approx(fps)
        assert load_amc(path, skeleton, fps=24.0).fps == 24.0  # the caller's rate wins
    assert stated_fps(["#!OML:ASF x", "# Frame rate: 25 fps"]) == 25.0
    assert stated_fps(["# frame rate: 0 fps", "# 30 fps", "# frame rate: fast"]) is None
    for bad in (0.0, -30.0, float("nan")):
        with pytest.raises(ValueError):
            rate_comment(bad)
