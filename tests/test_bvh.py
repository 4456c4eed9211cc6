"""BVH export checked by an independent reader (the `bvh` package from PyPI) and FK written here."""

from __future__ import annotations

import os

import numpy as np
import pytest
from bvh import Bvh as PypiBvh
from conftest import data_root

from videomocap.bvh import read_bvh, write_bvh
from videomocap.errors import FormatError
from videomocap.skeleton import find_asf, load_amc, load_asf

CMU = data_root() / "cmu"
AMC_FILES = sorted(CMU.glob("*/*.amc.gz"))
needs_cmu = pytest.mark.skipif(not CMU.exists() and os.environ.get("CI") != "true", reason=f"no CMU data at {CMU}")


def rotation(axis: str, degrees: np.ndarray) -> np.ndarray:
    t = np.radians(degrees)
    c, s = np.cos(t), np.sin(t)
    out = np.zeros(t.shape + (3, 3))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def independent_bvh_positions(text: str) -> dict[str, np.ndarray]:
    """World positions of every joint origin and end site, from the PyPI reader's channels.

    BVH: a joint's local transform is its OFFSET, then its rotation channels multiplied in
    the order listed (``Zrotation Xrotation Yrotation`` = ``Rz Rx Ry``); the root adds its
    position channels.
    """
    mocap = PypiBvh(text)
    names = mocap.get_joints_names()
    world_rotation, world_position = {}, {}
    frames = np.array(mocap.frames, dtype=np.float64)
    column = 0
    out = {}
    for name in names:
        channels = mocap.joint_channels(name)
        values = frames[:, column : column + len(channels)]
        column += len(channels)
        parent = mocap.joint_parent(name)
        local = np.broadcast_to(np.eye(3), (len(frames), 3, 3)).copy()
        translation = np.broadcast_to(np.array(mocap.joint_offset(name), dtype=np.float64), (len(frames), 3)).copy()
        for n, channel in enumerate(channels):
            if channel.endswith("position"):
                translation[:, "XYZ".index(channel[0])] = values[:, n]
            else:
                local = local @ rotation(channel[0], values[:, n])
        if parent is None:
            world_rotation[name], world_position[name] = local, translation
        else:
            p = parent.name
            world_rotation[name] = world_rotation[p] @ local
            world_position[name] = world_position[p] + np.einsum("tij,tj->ti", world_rotation[p], translation)
        out[name] = world_position[name]
        end = [child for child in mocap.get_joint(name).children if child.value and child.value[0] == "End"]
        if end:
            offset = np.array([float(v) for v in end[0]["OFFSET"]])
            out[name + "/end"] = world_position[name] + world_rotation[name] @ offset
    return out


@needs_cmu
@pytest.mark.parametrize("path", AMC_FILES[::3], ids=lambda p: p.name)
def test_bvh_joint_positions_equal_our_fk(path, tmp_path, cmu_dir):
    motion = load_amc(path, load_asf(find_asf(path)))[:600]
    skeleton = motion.skeleton
    out = tmp_path / "x.bvh"
    write_bvh(out, motion, scale=100.0)
    positions = motion.positions()
    independent = independent_bvh_positions(out.read_text())
    for name, points in independent.items():
        if name.endswith("/end"):
            expected = positions[:, skeleton.index(name[:-4])]
        else:
            j = skeleton.index(name)
            expected = positions[:, max(skeleton.parents[j], 0)]  # a BVH joint sits at its bone's start
        assert np.abs(points / 100.0 - expected).max() < 1e-4, name  # metres: < 0.1 mm
    # Every ASF joint is reached: each bone end is a child's origin or an End Site.
    ours = read_bvh(out)
    assert ours.names[0] == "root"
    assert set(ours.names) == set(skeleton.names)
    np.testing.assert_allclose(ours.fps, motion.fps, rtol=1e-7)
    assert ours.values.shape == (motion.n_frames, 6 + 3 * (skeleton.n_joints - 1))


@needs_cmu
def test_bvh_rest_pose_is_the_asf_rest_pose_and_units(tmp_path, cmu_dir):
    motion = load_amc(CMU / "07" / "07_01.amc.gz", load_asf(CMU / "07" / "07.asf.gz"))
    write_bvh(tmp_path / "m.bvh", motion, scale=1.0)
    bvh = read_bvh(tmp_path / "m.bvh")
    skeleton = motion.skeleton
    for j, name in enumerate(bvh.names):
        k = skeleton.index(name)
        expected = skeleton.offsets[skeleton.parents[k]] if skeleton.parents[k] >= 0 else np.zeros(3)
        np.testing.assert_allclose(bvh.offsets[j], expected, atol=1e-6)
    text = (tmp_path / "m.bvh").read_text()
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" in text
    leaves = {name for j, name in enumerate(skeleton.names) if not skeleton.children(j)}
    assert leaves == {"head", "ltoes", "rtoes", "lfingers", "lthumb", "rfingers", "rthumb"}
    assert text.count("End Site") == len(leaves)
    positions = bvh.positions()
    np.testing.assert_allclose(positions[:, 0], motion.positions()[:, 0], atol=1e-6)


def test_bad_bvh_is_a_format_error(tmp_path):
    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT hips\n{\nOFFSET 0 0\n")
    with pytest.raises(FormatError, match="bad.bvh"):
        read_bvh(tmp_path / "bad.bvh")
    (tmp_path / "short.bvh").write_text(
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Xposition\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1\n"
    )
    with pytest.raises(FormatError, match="2 frames x 1 values"):
        read_bvh(tmp_path / "short.bvh")
