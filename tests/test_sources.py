"""Frame sources against the real libraries and files: OpenCV/FFmpeg video round trips, image
and depth sequences (the real Kinect depth in ../shared/data/real), the live-source queue and
record(). OpenNI2 and V4L2 are in test_sources_openni2.py and test_sources_v4l2.py."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import require_data

from videomocap.errors import FormatError, SourceError
from videomocap.sources import (
    CameraIntrinsics,
    Frame,
    FrameSource,
    LiveSource,
    depth_from_units,
    depth_to_units,
    open_source,
    read_sidecar,
)
from videomocap.sources.record import record
from videomocap.sources.video import VideoFileSource

W, H, N, FPS = 96, 64, 30, 25.0


def _frames_bgr(n: int = N, w: int = W, h: int = H) -> list[np.ndarray]:
    """Smooth, moving, channel-distinct content (lossy codecs keep it close)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    frames = []
    for i in range(n):
        b = 128 + 100 * np.sin((x + 2 * i) / 11.0)
        g = 128 + 100 * np.cos((y - i) / 9.0)
        r = np.full_like(x, 40 + 6 * i)
        frames.append(np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8))
    return frames


def _write_video(path: Path, fourcc: str, frames: list[np.ndarray], fps: float = FPS) -> Path:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened(), f"OpenCV cannot write {fourcc}"
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("clips")
    frames = _frames_bgr()
    return {
        "frames": frames,
        "mp4v": _write_video(folder / "a.mp4", "mp4v", frames),
        "MJPG": _write_video(folder / "a.avi", "MJPG", frames),
        "FFV1": _write_video(folder / "a.mkv", "FFV1", frames),
    }


# -- values --------------------------------------------------------------------------------


def test_intrinsics_from_fov_puts_the_fov_edge_on_the_image_edge():
    k = CameraIntrinsics.from_fov(640, 480, math.radians(58.5), math.radians(45.6))
    # A ray at half the horizontal FOV projects to the outer edge of the last pixel column,
    # which is at u = W - 0.5 when pixel centres are at integers (DESIGN.md camera frame).
    u = k.cx + k.fx * math.tan(math.radians(58.5) / 2)
    v = k.cy + k.fy * math.tan(math.radians(45.6) / 2)
    assert u == pytest.approx(639.5)
    assert v == pytest.approx(479.5)
    assert k.fov == pytest.approx((math.radians(58.5), math.radians(45.6)))
    assert CameraIntrinsics.from_fov(320, 240, 1.0).fy == CameraIntrinsics.from_fov(320, 240, 1.0).fx
    with pytest.raises(ValueError):
        CameraIntrinsics.from_fov(320, 240, 0.0)


def test_intrinsics_sidecar_round_trip_and_mirroring(tmp_path):
    k = CameraIntrinsics(320, 240, 285.63, 285.0, 160.0, 119.5)
    path = k.to_json(tmp_path / "intrinsics.json", depth_scale_m_per_unit=0.0001,
                     invalid_value=65535, fps=15, mirrored=True, sensor="test")
    record_ = json.loads(path.read_text())
    assert record_["sensor"] == "test" and record_["mirrored"] is True
    meta = read_sidecar(path)
    assert meta.intrinsics == k == CameraIntrinsics.from_json(path)
    assert (meta.depth_scale_m_per_unit, meta.invalid_value, meta.fps, meta.mirrored) == \
        (0.0001, 65535, 15.0, True)
    assert k.mirrored().cx == 319 - 160.0 and k.mirrored().mirrored() == k
    (tmp_path / "bad.json").write_text('{"width": 3}')
    with pytest.raises(FormatError, match="missing key"):
        read_sidecar(tmp_path / "bad.json")


def test_depth_units_round_trip_with_nan_for_no_reading():
    units = np.array([[0, 1, 1000], [65535, 2500, 0]], np.uint16)
    depth = depth_from_units(units, 0.001)
    assert depth.dtype == np.float32
    assert np.isnan(depth[0, 0]) and np.isnan(depth[1, 2])
    assert depth[0, 2] == np.float32(1.0) and depth[1, 1] == np.float32(2.5)
    np.testing.assert_array_equal(depth_to_units(depth, 0.001), units)


# -- video files ---------------------------------------------------------------------------


@pytest.mark.parametrize("codec", ["mp4v", "MJPG", "FFV1"])
def test_video_round_trip(clips, codec):
    frames = clips["frames"]
    with open_source(clips[codec]) as source:
        assert isinstance(source, VideoFileSource) and not source.live
        assert (source.frame_count, source.fps, source.size) == (N, FPS, (W, H))
        got = list(source)
    assert [f.index for f in got] == list(range(N))
    assert [f.timestamp for f in got] == pytest.approx([i / FPS for i in range(N)])
    for frame, bgr in zip(got, frames, strict=True):
        assert frame.color.shape == (H, W, 3) and frame.color.dtype == np.uint8
        rgb = bgr[:, :, ::-1]
        if codec == "FFV1":
            np.testing.assert_array_equal(frame.color, rgb)  # lossless
        else:
            error = np.abs(frame.color.astype(int) - rgb).mean()
            swapped = np.abs(frame.color.astype(int) - bgr).mean()
            assert error < 4.0 < swapped  # close, and RGB (not OpenCV's BGR) order


def test_video_start_and_step_match_sequential_decoding(clips):
    frames = clips["frames"]
    with open_source(clips["FFV1"], start=7, step=4) as source:
        assert source.frame_count == len(range(7, N, 4))
        got = list(source)
    assert [f.index for f in got] == list(range(7, N, 4))
    for frame in got:
        np.testing.assert_array_equal(frame.color, frames[frame.index][:, :, ::-1])
        assert frame.timestamp == pytest.approx(frame.index / FPS)
    with pytest.raises(SourceError, match="past the end"):
        open_source(clips["FFV1"], start=N + 5)


@pytest.mark.parametrize("codec", ["FFV1", "MJPG"])
def test_truncated_video_delivers_frames_before_the_damage_then_says_so(clips, codec, tmp_path):
    data = clips[codec].read_bytes()
    cut = tmp_path / f"cut{clips[codec].suffix}"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    got = []
    with open_source(cut) as source:
        with pytest.raises(SourceError, match="truncated or corrupt") as caught:
            for frame in source:
                got.append(frame)
    assert str(cut) in str(caught.value)
    assert 0 < len(got) < N
    if codec == "FFV1":
        for frame in got:
            np.testing.assert_array_equal(frame.color, clips["frames"][frame.index][:, :, ::-1])


def test_truncated_mp4_without_its_index_fails_at_open(clips, tmp_path):
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(clips["mp4v"].read_bytes()[:5000])  # OpenCV writes the moov index last
    with pytest.raises(SourceError, match="cannot open it as a video"):
        open_source(cut)


def test_missing_and_unreadable_files_raise_at_open(tmp_path):
    missing = tmp_path / "nothing.mp4"
    t0 = time.perf_counter()
    with pytest.raises(SourceError) as caught:
        open_source(missing)
    assert isinstance(caught.value, OSError) and str(missing) in str(caught.value)
    assert time.perf_counter() - t0 < 1.0
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"\x00not a video" * 100)
    with pytest.raises(SourceError, match="garbage.mp4"):
        open_source(garbage)
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no .*files"):
        open_source(tmp_path / "empty")


def test_real_video_h264_and_vp9():
    folder = require_data("real", "video", "sports2d_demo")
    with open_source(folder / "demo_1280x720_h264.mp4") as source:
        assert (source.size, source.fps, source.frame_count) == ((1280, 720), 30.0, 230)
        h264 = [f.color for f in source]
    assert len(h264) == 230 and h264[0].shape == (720, 1280, 3)
    with open_source(folder / "demo_original_vp9.mp4", step=23) as source:
        assert (source.size, source.fps) == ((1768, 994), 30.0)
        assert [f.index for f in source] == list(range(0, 230, 23))


def test_real_h264_cut_in_half_delivers_the_first_frames_then_says_so(tmp_path):
    real = require_data("real", "video", "sports2d_demo", "demo_1280x720_h264.mp4")
    cut = tmp_path / "half.mp4"
    cut.write_bytes(real.read_bytes()[: real.stat().st_size // 2])  # faststart: index is kept
    got = []
    with pytest.raises(SourceError, match="decoding stopped at frame"):
        with open_source(cut) as source:
            assert source.frame_count == 230
            for frame in source:
                got.append(frame.color)
    assert 50 < len(got) < 200
    cap = cv2.VideoCapture(str(real), cv2.CAP_FFMPEG)  # the intact file, decoded directly
    for i in range(len(got)):
        ok, bgr = cap.read()
        assert ok
        if i % 25 == 0:
            np.testing.assert_array_equal(got[i], bgr[:, :, ::-1])
    cap.release()


# -- image and depth sequences -------------------------------------------------------------


def test_image_sequence_folder_and_printf_pattern(tmp_path):
    frames = _frames_bgr(12)
    for i, bgr in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"{i + 1:06d}.png"), bgr)  # numbered from 1, as ffmpeg writes
    (tmp_path / "notes.txt").write_text("not a frame")
    for spec in (tmp_path, tmp_path / "%06d.png"):
        with open_source(spec, fps=10) as source:
            assert (source.frame_count, source.fps, source.size) == (12, 10.0, (W, H))
            got = list(source)
        assert [f.index for f in got] == list(range(12))
        assert got[3].timestamp == pytest.approx(0.3)
        for frame, bgr in zip(got, frames, strict=True):
            np.testing.assert_array_equal(frame.color, bgr[:, :, ::-1])
    with pytest.raises(SourceError, match="no file matches"):
        open_source(tmp_path / "%04d.jpg")


def test_image_sequence_natural_order_and_size_mismatch(tmp_path):
    for i in (1, 2, 10):
        cv2.imwrite(str(tmp_path / f"f{i}.jpg"), np.full((8, 8, 3), i * 20, np.uint8))
    with open_source(tmp_path) as source:
        means = [float(f.color.mean()) for f in source]
    assert means == pytest.approx([20, 40, 200], abs=2)  # f1, f2, f10: not f1, f10, f2
    cv2.imwrite(str(tmp_path / "f11.jpg"), np.zeros((9, 8, 3), np.uint8))
    with pytest.raises(SourceError, match="f11.jpg"):
        with open_source(tmp_path) as source:
            list(source)


def _real_depth_sequences() -> list[Path]:
    return sorted(p for p in require_data("real", "depth").iterdir() if p.is_dir())


def test_real_depth_sequences_counts_sizes_metres_and_nan():
    sequences = _real_depth_sequences()
    assert len(sequences) == 27
    for folder in sequences:
        sidecar = json.loads((folder / "intrinsics.json").read_text())
        skeleton = json.loads((folder / "skeleton.json").read_text())
        with open_source(folder) as source:
            assert source.frame_count == sidecar["num_frames"] == len(skeleton["frames"])
            assert source.size == (320, 240) and source.fps == 30.0
            # Stored mirrored (the sidecar says so): the source un-mirrors cx as well.
            assert source.intrinsics.cx == 319 - sidecar["cx"]
            first = next(source)
        raw = cv2.imread(str(folder / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
        assert first.depth.shape == raw.shape == (240, 320) and first.depth.dtype == np.float32
        assert first.color is None
        expected = raw[:, ::-1].astype(np.float32) * np.float32(0.001)
        expected[raw[:, ::-1] == 0] = np.nan
        np.testing.assert_array_equal(first.depth, expected)
        on_person = first.depth[np.isfinite(first.depth)]
        assert 1.5 < np.median(on_person) < 4.5


def test_real_depth_un_mirrored_frames_put_kinect_joints_on_the_person():
    # README: in the un-mirrored camera frame a Kinect SDK joint (X, Y, Z) is (-X, -Y, Z).
    # Project each joint with the source's intrinsics and check it lands on the silhouette a
    # few centimetres behind the surface; the stored (mirrored) geometry would miss it.
    folder = _real_depth_sequences()[-1]
    skeleton = json.loads((folder / "skeleton.json").read_text())
    hits = total = 0
    offsets = []
    with open_source(folder) as source:
        k = source.intrinsics
        for frame, joints in zip(source, skeleton["frames"], strict=True):
            xyz = np.asarray(joints["joints_3d_m"])
            u = np.rint(k.cx + k.fx * -xyz[:, 0] / xyz[:, 2]).astype(int)
            v = np.rint(k.cy + k.fy * -xyz[:, 1] / xyz[:, 2]).astype(int)
            inside = (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
            z = frame.depth[v[inside], u[inside]]
            total += int(inside.sum())
            hits += int(np.isfinite(z).sum())
            offsets.extend((z - xyz[inside, 2])[np.isfinite(z)])
    assert hits / total > 0.85
    assert -0.2 < np.median(offsets) < 0.0  # the surface is in front of the joint centres


def test_raw_depth_with_sidecar_scale_invalid_value_and_paired_colour(tmp_path):
    rng = np.random.default_rng(1)
    units = rng.integers(1, 65535, (4, 12, 16), dtype=np.uint16)
    units[:, 0, :] = 65535  # this sensor's "no reading"
    (tmp_path / "depth").mkdir()
    (tmp_path / "color").mkdir()
    for i, frame in enumerate(units):
        frame.astype("<u2").tofile(tmp_path / "depth" / f"{i:04d}.raw")
        cv2.imwrite(str(tmp_path / "color" / f"{i:04d}.png"), np.full((12, 16, 3), i, np.uint8))
    scale = 6.0 / 65535  # UR Fall's 16-bit PNG scale, in metres per unit
    CameraIntrinsics(16, 12, 20.0, 20.0, 7.5, 5.5).to_json(
        tmp_path / "intrinsics.json", depth_scale_m_per_unit=scale, invalid_value=65535, fps=15)
    with open_source(tmp_path) as source:
        assert source.has_color and source.frame_count == 4 and source.fps == 15.0
        got = list(source)
    for i, frame in enumerate(got):
        expected = units[i].astype(np.float32) * np.float32(scale)
        expected[units[i] == 65535] = np.nan
        np.testing.assert_array_equal(frame.depth, expected)
        assert np.isnan(frame.depth[0]).all()
        assert frame.color.shape == (12, 16, 3) and int(frame.color[0, 0, 0]) == i
        assert frame.intrinsics.fx == 20.0 and frame.timestamp == pytest.approx(i / 15)
    (tmp_path / "depth" / "0002.raw").write_bytes(b"\x00" * 10)
    with pytest.raises(SourceError, match="0002.raw"):
        with open_source(tmp_path, depth_scale=0.001) as source:
            list(source)


def test_16bit_png_folder_without_sidecar_is_read_as_millimetres(tmp_path):
    units = np.arange(24, dtype=np.uint16).reshape(4, 6) * 100
    cv2.imwrite(str(tmp_path / "0.png"), units)
    with open_source(tmp_path) as source:
        assert source.intrinsics is None and source.has_depth
        (frame,) = list(source)
    assert np.isnan(frame.depth[0, 0]) and frame.depth[3, 5] == pytest.approx(2.3, abs=1e-6)


# -- the live queue ------------------------------------------------------------------------


def test_live_queue_on_a_file_drops_and_counts_when_the_consumer_is_slow(clips):
    frames = clips["frames"]
    source = LiveSource(VideoFileSource(clips["FFV1"]), queue_size=2, pace=300.0)
    got = []
    with source:
        assert source.live
        for frame in source:
            got.append(frame)
            time.sleep(0.02)  # 50 frames/s of processing against a 300 frames/s "camera"
    indices = [f.index for f in got]
    assert indices == sorted(set(indices)) and indices[-1] == N - 1
    assert source.dropped > 0 and len(got) + source.dropped == N
    for frame in got:  # what is delivered is intact and in order
        np.testing.assert_array_equal(frame.color, frames[frame.index][:, :, ::-1])


def test_live_queue_big_enough_drops_nothing_and_forwards_errors(clips, tmp_path):
    with LiveSource(VideoFileSource(clips["FFV1"]), queue_size=N + 1) as source:
        time.sleep(0.3)
        assert [f.index for f in source] == list(range(N)) and source.dropped == 0
    cut = tmp_path / "cut.mkv"
    data = clips["FFV1"].read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    got = []
    with pytest.raises(SourceError, match="truncated"):
        with LiveSource(VideoFileSource(cut), queue_size=64) as source:
            for frame in source:
                got.append(frame)
    assert len(got) > 0


def test_files_never_drop_frames_with_a_slow_consumer(clips):
    with open_source(clips["MJPG"]) as source:
        got = []
        for frame in source:
            got.append(frame.index)
            time.sleep(0.005)
    assert got == list(range(N)) and source.dropped == 0 and not source.live


def test_close_stops_the_reader_thread(clips):
    source = LiveSource(VideoFileSource(clips["FFV1"]), queue_size=1, pace=30.0)
    next(source)
    source.close()
    assert not source._thread.is_alive()
    assert list(source) == []


# -- record --------------------------------------------------------------------------------


def test_record_video_file_to_lossless_mkv_and_to_mp4(clips, tmp_path):
    with open_source(clips["FFV1"]) as source:
        result = record(source, tmp_path / "copy.mkv")
    assert (result.frames, result.dropped, result.interrupted, result.kind) == (N, 0, False, "video")
    with open_source(tmp_path / "copy.mkv") as copy:
        for frame, bgr in zip(copy, clips["frames"], strict=True):
            np.testing.assert_array_equal(frame.color, bgr[:, :, ::-1])
    with open_source(clips["FFV1"]) as source:
        assert record(source, tmp_path / "copy.mp4", max_frames=10).frames == 10
    with open_source(tmp_path / "copy.mp4") as copy:
        assert copy.frame_count == 10 and copy.size == (W, H)
    assert not list(tmp_path.glob(".*part*"))  # no temporary file left behind


def test_record_depth_sequence_to_folder_round_trips(tmp_path):
    real = _real_depth_sequences()[0]
    with open_source(real) as source:
        originals = [f.depth for f in source]
    with open_source(real) as source:
        result = record(source, tmp_path / "take", max_frames=20)
    assert result.frames == 20 and result.kind == "sequence"
    meta = read_sidecar(tmp_path / "take" / "intrinsics.json")
    assert meta.depth_scale_m_per_unit == 0.001 and not meta.mirrored
    with open_source(tmp_path / "take") as copy:
        assert copy.frame_count == 20 and copy.intrinsics == source.intrinsics
        for frame, depth in zip(copy, originals, strict=False):
            np.testing.assert_array_equal(frame.depth, depth)  # mm in, mm out: exact


class _InterruptedSource(FrameSource):
    """Three frames from a video, then Ctrl-C (as a user stopping a camera recording)."""

    def __init__(self, inner: FrameSource):
        super().__init__()
        self.inner, self.fps, self.name = inner, inner.fps, "interrupted"
        self.count = 0

    def _read(self) -> Frame | None:
        if self.count == 3:
            raise KeyboardInterrupt
        self.count += 1
        return next(self.inner)


def test_record_keeps_every_frame_when_interrupted(clips, tmp_path):
    with open_source(clips["FFV1"]) as inner:
        result = record(_InterruptedSource(inner), tmp_path / "stopped.mkv")
    assert result.interrupted and result.frames == 3
    with open_source(tmp_path / "stopped.mkv") as copy:
        got = [f.color for f in copy]
    assert len(got) == 3
    np.testing.assert_array_equal(got[2], clips["frames"][2][:, :, ::-1])


def test_record_refuses_colour_video_from_depth_only(tmp_path):
    real = _real_depth_sequences()[0]
    with open_source(real) as source, pytest.raises(SourceError, match="no colour"):
        record(source, tmp_path / "depth.mp4")
