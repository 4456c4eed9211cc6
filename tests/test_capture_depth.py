"""capture_depth end to end: a .oni written from synthetic depth and a depth PNG sequence in;
AMC (read back on its ASF), joints JSON (read by the viewer's reader) and an H.264 overlay out."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from videomocap.capture_depth import capture_depth
from videomocap.errors import SourceError
from videomocap.skeleton import load_amc, load_asf
from videomocap.sources import CameraIntrinsics, depth_to_units
from videomocap.viewer.joints_json import read_joints_json

REPO = Path(__file__).resolve().parents[1]


def _walk_depths(index: slice, eye_offset, intrinsics: CameraIntrinsics, seed: int):
    """Kinect-like depth frames (metres) of the bundled walk's frames ``index`` seen from its
    mean root position plus ``eye_offset``: ``(skeleton, dofs, depths, rotation, translation)``."""
    from videomocap.body import Body
    from videomocap.skeleton import forward_kinematics
    from videomocap.synth.cameras import Camera, look_at
    from videomocap.synth.render import Renderer
    from videomocap.synth.sample import scene_triangles
    from videomocap.synth.sensor import kinect_depth

    skeleton = load_asf(REPO / "videomocap/data/07.asf.gz")
    motion = load_amc(REPO / "videomocap/data/07_01.amc.gz", skeleton).grounded()
    dofs = motion.dofs[index]
    body = Body.from_skeleton(skeleton)
    centre = forward_kinematics(skeleton, dofs)[:, 0].mean(axis=0)
    rotation, translation = look_at(centre + np.asarray(eye_offset), centre)
    k = intrinsics
    camera = Camera(k.width, k.height, k.fx, k.fy, k.cx, k.cy, rotation, translation)
    renderer = Renderer()
    renderer.set_body(body)
    rng = np.random.default_rng(seed)
    scene = scene_triangles(rng, camera, centre * [1, 0, 1])
    depths = [
        kinect_depth(
            renderer.render(camera, body.bone_transforms(d), None, scene, colour=False, parts=False).depth,
            camera.fx,
            rng,
        )
        for d in dofs
    ]
    return skeleton, dofs, depths, rotation, translation


@pytest.fixture(scope="module")
def frames():
    """Eight 320 x 240 Kinect-like depth frames (metres) of the bundled walk, and intrinsics."""
    from videomocap.skeleton import forward_kinematics

    fov = (2 * np.arctan(160 / 290.0), 2 * np.arctan(120 / 290.0))
    intrinsics = CameraIntrinsics.from_fov(320, 240, *fov)
    skeleton, dofs, depths, rotation, translation = _walk_depths(slice(0, 64, 8), [0.3, 0.4, 3.0], intrinsics, 11)
    joints = forward_kinematics(skeleton, dofs) @ rotation.T + translation  # (T, J, 3) camera frame
    return depths, intrinsics, fov, (skeleton.names, joints)


def _check_outputs(summary, out: Path, n: int):
    assert summary["frames"] == n and summary["fitted"] >= n // 2
    skeleton = load_asf(out / "take.asf")
    motion = load_amc(out / "take.amc", skeleton)
    assert motion.fps == 30  # the rate the AMC states (the sequences' 30 fps), not CMU's 120
    assert motion.n_frames == summary["amc_frames"] > 0
    assert np.all(np.isfinite(motion.dofs))
    # the ASF carries the fitted lengths (metres in the summary)
    for name, length in summary["bone_lengths_m"].items():
        assert abs(skeleton.lengths[skeleton.index(name)] - length) < 1e-3
    track = read_joints_json(out / "take.json")
    assert track.joint_names == skeleton.names and track.positions.shape == (n, skeleton.n_joints, 3)
    seen = np.isfinite(track.positions[:, 0, 0])
    assert seen.sum() >= summary["fitted"]
    # joints in the camera frame: in front of the camera, about 3 m away
    assert np.all(np.abs(np.nanmedian(track.positions[:, 0, 2]) - 3.0) < 0.6)
    video = cv2.VideoCapture(str(out / "take.mp4"))
    count = 0
    while video.read()[0]:
        count += 1
    assert count == n


def test_oni_end_to_end(frames, tmp_path):
    pytest.importorskip("openni")
    from videomocap.sources.oni import OniWriter

    depths, intrinsics, fov, _ = frames
    oni = tmp_path / "take.oni"
    with OniWriter(oni, depth_size=(320, 240), fps=30, fov=fov) as writer:
        for t, depth in enumerate(depths):
            writer.write(int(t * 1e6 / 30), depth=depth_to_units(depth))
    try:
        summary = capture_depth(
            oni, tmp_path / "take.amc", joints=tmp_path / "take.json", overlay=tmp_path / "take.mp4", progress=False
        )
    except SourceError as error:  # no libOpenNI2 on this machine
        pytest.skip(f"libOpenNI2 unavailable: {error}")
    _check_outputs(summary, tmp_path, len(depths))
    assert summary["prior"] is True


def test_depth_sequence_without_prior(frames, tmp_path):
    depths, intrinsics, _, _ = frames
    folder = tmp_path / "seq"
    (folder / "depth").mkdir(parents=True)
    for t, depth in enumerate(depths):
        cv2.imwrite(str(folder / "depth" / f"{t:06d}.png"), depth_to_units(depth))
    intrinsics.to_json(folder / "intrinsics.json", depth_scale_m_per_unit=0.001, invalid_value=0, fps=30.0)
    summary = capture_depth(
        folder,
        tmp_path / "take.amc",
        joints=tmp_path / "take.json",
        overlay=tmp_path / "take.mp4",
        use_prior=False,
        progress=False,
    )
    _check_outputs(summary, tmp_path, len(depths))
    assert summary["prior"] is False
    # repeatable: the same input gives the same AMC (seeded RANSAC and point sampling)
    again = tmp_path / "again"
    again.mkdir()
    capture_depth(folder, again / "take.amc", use_prior=False, progress=False, max_frames=4)
    capture_depth(folder, again / "take2.amc", use_prior=False, progress=False, max_frames=4)
    body = [(again / name).read_text().splitlines()[1:] for name in ("take.amc", "take2.amc")]
    assert body[0] == body[1] and len(body[0]) > 10


def test_colour_source_is_refused(tmp_path):
    folder = tmp_path / "rgb"
    folder.mkdir()
    for t in range(2):
        cv2.imwrite(str(folder / f"{t:06d}.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(SourceError, match="no depth"):
        capture_depth(folder, tmp_path / "x.amc", progress=False)
    assert not (tmp_path / "x.amc").exists()


class _TrueJoints:
    """A joint detector handing over the render's true joints (the interface of
    ``depth_detection.DepthJointDetector``), recording what it was given."""

    def __init__(self, names, joints, depths):
        self.joint_names = names
        self._joints = {d.tobytes(): j for d, j in zip(depths, joints, strict=True)}
        self.calls = []

    def detect(self, depth, mask, intrinsics):
        from types import SimpleNamespace

        self.calls.append((depth, mask, intrinsics))
        key = np.where(depth > 0, depth, np.nan).astype(np.float32).tobytes()
        positions = self._joints[key]
        return SimpleNamespace(positions=positions, confidence=np.full(len(positions), 0.9))


def test_a_joint_detector_steers_the_capture(frames, tmp_path):
    depths, intrinsics, _, (names, joints) = frames
    folder = tmp_path / "seq"
    (folder / "depth").mkdir(parents=True)
    for t, depth in enumerate(depths):
        cv2.imwrite(str(folder / "depth" / f"{t:06d}.png"), depth_to_units(depth))
    intrinsics.to_json(folder / "intrinsics.json", depth_scale_m_per_unit=0.001, invalid_value=0, fps=30.0)
    # the PNGs hold millimetres: the detector is keyed on what the source reads back
    from videomocap.sources import open_source

    with open_source(folder) as source:
        read = [f.depth for f in source]
    detector = _TrueJoints(names, joints, read)
    summary = capture_depth(
        folder, tmp_path / "take.amc", joints=tmp_path / "take.json", use_prior=False, progress=False,
        joint_detector=detector, overlay=tmp_path / "take.mp4",
    )  # fmt: skip
    assert summary["joint_detector"] == "_TrueJoints" and summary["fitted"] == len(depths)
    assert summary.outputs["overlay"] and (tmp_path / "take.mp4").stat().st_size > 0
    depth, mask, seen = detector.calls[0]
    # the agreed interface: 0 = no reading (never NaN), the mask of that image, its intrinsics
    assert np.isfinite(depth).all() and (depth == 0).any() and mask.dtype == bool and mask.shape == depth.shape
    assert (seen.width, seen.height) == depth.shape[::-1]
    track = read_joints_json(tmp_path / "take.json")
    index = [track.joint_names.index(n) for n in ("root", "lfemur", "rfemur", "lhumerus", "rhumerus", "head")]
    truth = joints[:, [names.index(track.joint_names[i]) for i in index]]
    error = np.linalg.norm(track.positions[:, index] - truth, axis=-1)
    assert error.mean() < 0.06, error.mean()


def test_no_depth_model_in_the_cli(frames, tmp_path):
    from videomocap.cli import main

    depths, intrinsics, _, _ = frames
    folder = tmp_path / "seq"
    (folder / "depth").mkdir(parents=True)
    for t, depth in enumerate(depths[:3]):
        cv2.imwrite(str(folder / "depth" / f"{t:06d}.png"), depth_to_units(depth))
    intrinsics.to_json(folder / "intrinsics.json", depth_scale_m_per_unit=0.001, invalid_value=0, fps=30.0)
    assert main(["capture", str(folder), "-o", str(tmp_path / "take.amc"), "--no-depth-model", "--no-prior"]) == 0
    assert load_amc(tmp_path / "take.amc", load_asf(tmp_path / "take.asf"), fps=30).n_frames > 0


@pytest.fixture(scope="module")
def long_take(tmp_path_factory):
    """40 frames (every 4th of the bundled walk) as a depth PNG sequence: long enough for a
    live capture to calibrate (10 frames here), stream and hold its lag."""
    intrinsics = CameraIntrinsics(320, 240, 285.0, 285.0, 159.5, 119.5)
    _, _, depths, _, _ = _walk_depths(slice(0, 160, 4), [0.3, 0.4, 3.2], intrinsics, 5)
    folder = tmp_path_factory.mktemp("long") / "seq"
    (folder / "depth").mkdir(parents=True)
    for t, depth in enumerate(depths):
        cv2.imwrite(str(folder / "depth" / f"{t:06d}.png"), depth_to_units(depth))
    intrinsics.to_json(folder / "intrinsics.json", depth_scale_m_per_unit=0.001, invalid_value=0, fps=30.0)
    return folder, len(depths)


class _Watching:
    """The shipped depth joint model, with a look at the output folder at call ``at`` (what a
    user sees mid-take) and, with ``stop``, a Ctrl-C there."""

    def __init__(self, folder: Path, at: int, stop: bool = False):
        from videomocap.depth_detection import DepthJointDetector

        self.model = DepthJointDetector()
        self.joint_names = self.model.joint_names
        self.folder, self.at, self.stop = folder, at, stop
        self.calls = 0
        self.seen = None

    def detect(self, depth, mask, intrinsics):
        self.calls += 1
        if self.calls == self.at:
            amc = [p for p in self.folder.iterdir() if p.name.startswith(".take.amc") or "take.amc." in p.name]
            frames = [line for p in amc for line in p.read_text().splitlines() if line.strip().isdigit()]
            self.seen = {"asf": (self.folder / "take.asf").exists(), "amc_frames": len(frames)}
            if self.stop:
                raise KeyboardInterrupt
        return self.model.detect(depth, mask, intrinsics)


def test_live_depth_capture_streams_the_amc_through_the_online_prior(long_take, tmp_path):
    """Live: once the lengths are calibrated the ASF is written and the AMC grows frame by frame,
    the prior's OnlineDenoiser LIVE_LAG frames behind; what it writes is the OnlineDenoiser run
    here over the offline capture's own fits."""
    from videomocap.capture_depth import LIVE_LAG
    from videomocap.fitting.depth import DepthFitSettings
    from videomocap.prior import OnlineDenoiser, load_default

    folder, n = long_take
    settings = DepthFitSettings(calibration_frames=10)
    live_dir, offline_dir = tmp_path / "live", tmp_path / "offline"
    live_dir.mkdir()
    offline_dir.mkdir()
    watch = _Watching(live_dir, at=30)
    summary = capture_depth(folder, live_dir / "take.amc", joints=live_dir / "take.json", live=True,
                            progress=False, settings=settings, joint_detector=watch)  # fmt: skip
    assert summary["live"] and summary["prior"] and summary["fitted"] >= n - 2
    # at frame 30: the ASF is there and the AMC holds the frames up to about 30 - LIVE_LAG
    assert watch.seen["asf"], watch.seen
    assert 29 - LIVE_LAG - 12 <= watch.seen["amc_frames"] <= 29 - LIVE_LAG, watch.seen
    offline = capture_depth(folder, offline_dir / "take.amc", joints=offline_dir / "take.json", use_prior=False,
                            progress=False, settings=settings, joint_detector=_Watching(offline_dir, at=0))  # fmt: skip
    assert offline["fitted"] == summary["fitted"]
    skeleton = load_asf(live_dir / "take.asf")
    other = load_asf(offline_dir / "take.asf")
    assert np.allclose(skeleton.lengths, other.lengths, atol=1e-5)  # lengths frozen when calibrated
    live = load_amc(live_dir / "take.amc", skeleton, fps=30).dofs
    raw = load_amc(offline_dir / "take.amc", other, fps=30).dofs
    fitted = np.isfinite(read_joints_json(offline_dir / "take.json").positions[:, 0, 0])
    first = int(np.argmax(fitted))
    assert len(live) == len(raw) == n - first
    denoiser = OnlineDenoiser(skeleton, 30.0, load_default(), lag=LIVE_LAG)
    expected = [denoiser.push(raw[t] if fitted[first + t] else None) for t in range(len(raw))]
    expected = [e for e in expected if e is not None] + list(denoiser.flush())
    assert np.allclose(np.asarray(expected), live, atol=1e-6)
    assert not np.allclose(live, raw, atol=1e-3)  # the prior did change the motion


def test_a_live_depth_capture_stopped_by_ctrl_c_keeps_what_it_fitted(long_take, tmp_path):
    from videomocap.fitting.depth import DepthFitSettings

    folder, _ = long_take
    watch = _Watching(tmp_path, at=25, stop=True)
    summary = capture_depth(folder, tmp_path / "take.amc", live=True, progress=False,
                            settings=DepthFitSettings(calibration_frames=10), joint_detector=watch)  # fmt: skip
    assert summary["interrupted"] and summary["frames"] == 24
    motion = load_amc(tmp_path / "take.amc", load_asf(tmp_path / "take.asf"), fps=30)
    assert motion.n_frames == summary["amc_frames"] > 15 and np.all(np.isfinite(motion.dofs))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.amc", "take.asf"]  # no temporary left
