"""``videomocap capture`` end to end on the bundled sample (``videomocap/data/sample.mp4``, a
``videomocap synth`` render of the bundled CMU walk, with its keypoints
``sample.keypoints.json``): AMC/ASF/joints/keypoints/overlay written, the AMC read back by the
project's parser and by an independent reader written from the spec, live mode, Ctrl-C, the
routing of depth inputs and the no-webcam message.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import require_data
from independent import fk_spec, parse_amc_amcparser_style, parse_asf_amcparser_style

from videomocap.body import KEYPOINT_NAMES
from videomocap.capture import capture, is_depth_input, read_keypoints, resolve_intrinsics, write_keypoints
from videomocap.cli import main
from videomocap.fitting.monocular import LIVE_SETTINGS
from videomocap.skeleton import forward_kinematics, load_amc, load_asf
from videomocap.viewer.joints_json import read_joints_json

DATA = Path(__file__).resolve().parents[1] / "videomocap" / "data"
SAMPLE = DATA / "sample.mp4"
KEYPOINTS = DATA / "sample.keypoints.json"
FRAMES = 16


@pytest.fixture(scope="module")
def offline(tmp_path_factory):
    require_data("body")
    out = tmp_path_factory.mktemp("capture")
    code = main(
        [
            "capture",
            str(SAMPLE),
            "-o",
            str(out / "walk.amc"),
            "--keypoints-in",
            str(KEYPOINTS),
            "--joints",
            str(out / "walk.joints.json"),
            "--keypoints",
            str(out / "walk.keypoints.json"),
            "--overlay",
            str(out / "walk.overlay.mp4"),
            "--max-frames",
            str(FRAMES),
        ]
    )
    assert code == 0
    return out


def test_capture_writes_amc_asf_joints_keypoints_and_overlay(offline):
    for name in ("walk.amc", "walk.asf", "walk.joints.json", "walk.keypoints.json", "walk.overlay.mp4"):
        assert (offline / name).stat().st_size > 0, name
    skeleton = load_asf(offline / "walk.asf")
    motion = load_amc(offline / "walk.amc", skeleton, fps=30.0)
    assert motion.n_frames == FRAMES
    positions = motion.positions()
    # CMU world: Y up, the floor at y = 0 -- the feet touch it, the head is ~1.6 m up
    feet = [skeleton.index(n) for n in ("lfoot", "rfoot", "ltoes", "rtoes")]
    assert abs(positions[:, feet, 1].min()) < 0.08
    assert 1.3 < positions[:, skeleton.index("head"), 1].mean() < 1.9
    # the overlay: one H.264 frame per input frame, the input's size
    video = cv2.VideoCapture(str(offline / "walk.overlay.mp4"))
    count = 0
    while video.read()[0]:
        count += 1
    assert count == FRAMES
    assert (video.get(cv2.CAP_PROP_FRAME_WIDTH), video.get(cv2.CAP_PROP_FRAME_HEIGHT)) == (640, 480)


def test_the_amc_states_the_inputs_frame_rate_which_export_reads_back(offline, tmp_path):
    """AMC has no rate field: the capture's says 30 fps in a comment (the spec reader skips it),
    so ``load_amc`` and ``export`` do not take the 30 fps take for a 120 fps CMU clip."""
    header = (offline / "walk.amc").read_text().splitlines()[:4]
    assert "# frame rate: 30 fps" in header
    assert load_amc(offline / "walk.amc", load_asf(offline / "walk.asf")).fps == 30.0
    assert main(["export", "--amc", str(offline / "walk.amc"), "-o", str(tmp_path / "walk.bvh")]) == 0
    frame_time = [line for line in (tmp_path / "walk.bvh").read_text().splitlines() if line.startswith("Frame Time")]
    assert frame_time and abs(float(frame_time[0].split(":")[1]) - 1 / 30) < 1e-6


def test_capture_bvh_is_the_export_of_its_amc(tmp_path):
    require_data("body")
    out = tmp_path / "walk.amc"
    assert main(["capture", str(SAMPLE), "-o", str(out), "--keypoints-in", str(KEYPOINTS), "--max-frames", "8",
                 "--bvh", str(tmp_path / "walk.bvh")]) == 0
    assert main(["export", "--amc", str(out), "-o", str(tmp_path / "exported.bvh")]) == 0
    text = (tmp_path / "walk.bvh").read_text()
    assert text == (tmp_path / "exported.bvh").read_text()
    assert "Frames: 8" in text and "Frame Time: 0.0333333" in text
    # a usage error, before anything is captured
    assert main(["capture", str(SAMPLE), "-o", str(tmp_path / "x.amc"), "--bvh", str(tmp_path / "x.txt")]) == 2
    assert not (tmp_path / "x.amc").exists()


def test_amc_reads_back_in_an_independent_spec_reader(offline):
    skeleton = load_asf(offline / "walk.asf")
    motion = load_amc(offline / "walk.amc", skeleton, fps=30.0)
    asf = parse_asf_amcparser_style(offline / "walk.asf")
    frames = parse_amc_amcparser_style(offline / "walk.amc")
    assert len(frames) == FRAMES
    ours = forward_kinematics(skeleton, motion.dofs, file_units=True)
    for t in (0, FRAMES // 2, FRAMES - 1):
        theirs = fk_spec(asf, frames[t])
        for name, point in theirs.items():
            np.testing.assert_allclose(ours[t, skeleton.index(name)], point, atol=1e-6)


def test_joints_json_is_camera_frame_bone_ends_of_the_asf(offline):
    skeleton = load_asf(offline / "walk.asf")
    track = read_joints_json(offline / "walk.joints.json")
    assert track.joint_names == skeleton.names and len(track.positions) == FRAMES
    assert track.parents == tuple(int(p) for p in skeleton.parents)
    # bone end points: each joint is its ASF length away from its parent (metres)
    for j in range(1, skeleton.n_joints):
        distance = np.linalg.norm(track.positions[:, j] - track.positions[:, skeleton.parents[j]], axis=-1)
        np.testing.assert_allclose(distance, skeleton.lengths[j], atol=1e-6)
    # camera frame (OpenCV): in front of the camera, head above (smaller y than) the feet
    assert np.all(track.positions[..., 2] > 1.0)
    assert np.all(track.positions[:, skeleton.index("head"), 1] < track.positions[:, skeleton.index("lfoot"), 1])
    # and its projection lands on the input's keypoints (the fitted skeleton is on the person)
    keypoints = read_keypoints(KEYPOINTS)
    fx, fy, cx, cy = resolve_intrinsics((640, 480))
    wrist = track.positions[:, skeleton.index("lwrist")]
    pixels = np.c_[fx * wrist[:, 0] / wrist[:, 2] + cx, fy * wrist[:, 1] / wrist[:, 2] + cy]
    seen = np.array([keypoints[t][KEYPOINT_NAMES.index("left_wrist")] for t in range(FRAMES)])
    ok = seen[:, 2] > 0
    assert np.median(np.linalg.norm(pixels[ok] - seen[ok, :2], axis=1)) < 15.0


def test_keypoints_json_round_trip(offline, tmp_path):
    first = read_keypoints(offline / "walk.keypoints.json")
    given = read_keypoints(KEYPOINTS)
    assert sorted(first) == list(range(FRAMES))
    np.testing.assert_allclose(first[5], given[5], atol=0.01)
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 600, (3, len(KEYPOINT_NAMES), 3))
    write_keypoints(tmp_path / "k.json", [4, 5, 6], [0.1, 0.2, 0.3], points, 10.0, (640, 480))
    back = read_keypoints(tmp_path / "k.json")
    np.testing.assert_allclose(back[6], points[2], atol=0.01)
    assert json.loads((tmp_path / "k.json").read_text())["joint_names"] == list(KEYPOINT_NAMES)


def test_live_capture_streams_every_frame(tmp_path):
    require_data("body")
    summary = capture(
        SAMPLE,
        tmp_path / "live.amc",
        keypoints_in=KEYPOINTS,
        live=True,
        max_frames=FRAMES,
        joints=tmp_path / "live.json",
        progress=False,
    )
    # live, the heading search is spread over the first frames (one hypothesis a frame): those
    # are reported not fitted and hold the first fitted pose in the AMC; every frame after is fitted
    sweep = -(-LIVE_SETTINGS.search_headings // LIVE_SETTINGS.search_per_frame)
    assert summary.live and summary.frames == FRAMES and summary.fitted == FRAMES - (sweep - 1)
    assert len(summary.frame_seconds) == FRAMES and summary.loop_cpu_seconds > 0
    skeleton = load_asf(tmp_path / "live.asf")
    motion = load_amc(tmp_path / "live.amc", skeleton, fps=30.0)
    assert motion.n_frames == FRAMES
    assert np.all(motion.dofs[: sweep - 1] == motion.dofs[sweep - 1])
    assert np.abs(motion.dofs[sweep:] - motion.dofs[sweep - 1]).max() > 0.01  # and then it moves
    assert len(parse_amc_amcparser_style(tmp_path / "live.amc")) == FRAMES
    assert len(read_joints_json(tmp_path / "live.json").positions) == FRAMES


def test_live_capture_behind_a_camera_drops_its_oldest_frames(tmp_path):
    """A camera does not wait: the sample read as a 30 fps webcam delivers it (a paced
    ``LiveSource``), with a keypoint stage far slower than the camera. The capture takes the
    newest frames, counts the ones the camera's queue dropped, and writes every frame it took."""
    require_data("body")
    from videomocap.sources import LiveSource, open_source

    keypoints = read_keypoints(KEYPOINTS)
    taken = []

    def slow_detector(image):  # 8 frames a second against the camera's 30
        time.sleep(0.125)
        taken.append(image.shape)
        return keypoints[len(taken) - 1]

    inner = open_source(SAMPLE)
    total = inner.frame_count
    source = LiveSource(inner, queue_size=2, pace=30.0)
    summary = capture(source, tmp_path / "cam.amc", detector=slow_detector, live=True, progress=False)
    assert summary.dropped > total // 3 and summary.frames == len(taken)
    assert summary.frames + summary.dropped <= total and summary.frames >= 5
    assert "camera frames dropped" in summary.line()
    motion = load_amc(tmp_path / "cam.amc", load_asf(tmp_path / "cam.asf"), fps=30.0)
    assert motion.n_frames == summary.frames


@pytest.mark.parametrize("live", [False, True])
def test_ctrl_c_keeps_what_was_captured(tmp_path, live):
    require_data("body")
    keypoints = read_keypoints(KEYPOINTS)
    calls = []

    def detector(image):  # the keypoint model's place; the user presses Ctrl-C at frame 10
        calls.append(image.shape)
        if len(calls) > 10:
            raise KeyboardInterrupt
        return keypoints[len(calls) - 1]

    summary = capture(SAMPLE, tmp_path / "cut.amc", detector=detector, live=live, progress=False)
    assert summary.interrupted and summary.frames == 10
    assert calls[0] == (480, 640, 3)
    motion = load_amc(tmp_path / "cut.amc", load_asf(tmp_path / "cut.asf"), fps=30.0)
    assert motion.n_frames == 10


def test_depth_inputs_are_routed_to_the_depth_pipeline(tmp_path):
    assert is_depth_input("take.oni") and is_depth_input("openni2:") and is_depth_input("openni2:1d27/0601@2/5")
    assert not is_depth_input(SAMPLE) and not is_depth_input(None)
    depth = require_data("real", "depth")
    folders = sorted(p for p in depth.iterdir() if p.is_dir())
    assert is_depth_input(folders[0])


def test_no_input_and_no_webcam_says_so(tmp_path, capsys):
    code = main(["capture", "-o", str(tmp_path / "x.amc"), "--max-frames", "1"])
    err = capsys.readouterr().err
    if code == 0:  # a machine with a webcam
        return
    assert code == 1
    assert "no webcam" in err
    assert not (tmp_path / "x.amc").exists()


def test_usage_errors_exit_2(tmp_path):
    assert main(["capture", str(SAMPLE), "-o", str(tmp_path / "x.bvh")]) == 2
    assert main(["capture", str(SAMPLE), "-o", str(tmp_path / "x.amc"), "--height-m", "7"]) == 2
    assert main(["capture", str(SAMPLE), "-o", str(tmp_path / "x.amc"), "--fov-deg", "0"]) == 2


def test_person_box_picks_whom_the_keypoint_model_follows(tmp_path):
    require_data("body")
    truth = read_keypoints(KEYPOINTS)[0]
    seen = truth[truth[:, 2] > 0, :2]
    (x0, y0), (x1, y1) = seen.min(axis=0) - 15, seen.max(axis=0) + 15
    box = f"{x0:.0f},{y0:.0f},{x1:.0f},{y1:.0f}"
    out = tmp_path / "walk.amc"
    code = main(["capture", str(SAMPLE), "-o", str(out), "--person", box, "--max-frames", "4", "--keypoints",
                 str(tmp_path / "kp.json")])
    assert code == 0 and out.stat().st_size > 0
    first = read_keypoints(tmp_path / "kp.json")[0]
    limbs = first[5:17]
    inside = (limbs[:, 0] >= x0) & (limbs[:, 0] <= x1) & (limbs[:, 1] >= y0) & (limbs[:, 1] <= y1)
    assert inside.mean() >= 0.75
    assert main(["capture", str(SAMPLE), "-o", str(out), "--person", "3,4,1,9"]) == 2
    assert main(["capture", str(SAMPLE), "-o", str(out), "--person", box, "--keypoints-in", str(KEYPOINTS)]) == 2
    assert main(["capture", "take.oni", "-o", str(out), "--person", box]) == 2  # depth: no keypoint model to steer


def test_intrinsics_from_fov_and_file(tmp_path):
    fx, fy, cx, cy = resolve_intrinsics((640, 480), fov_deg=90.0)
    assert fx == pytest.approx(320.0) and (cx, cy) == (319.5, 239.5)
    (tmp_path / "cam.json").write_text(
        json.dumps({"width": 320, "height": 240, "fx": 300.0, "fy": 301.0, "cx": 159.5, "cy": 119.5})
    )
    fx, fy, cx, cy = resolve_intrinsics((640, 480), intrinsics=tmp_path / "cam.json")
    assert (fx, fy, cx, cy) == pytest.approx((600.0, 602.0, 319.5, 239.5))
