"""OpenNI2 for real: .oni files the project writes, read back through Debian's libOpenNI2
bit-exact (also with the raw ``openni`` bindings, bypassing the project's reader), damaged
.oni files, the Dummy device, and ``videomocap record`` from it (Ctrl-C included).

The Dummy device runs in subprocesses: its driver keeps per-process state between opens.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from videomocap.errors import SourceError
from videomocap.sources import open_source
from videomocap.sources.oni import OniWriter, scan_oni
from videomocap.sources.openni2 import (
    APT_COMMAND,
    OniFileSource,
    list_openni2_devices,
    load_openni2,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def openni2():
    try:
        return load_openni2()
    except SourceError as error:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"libOpenNI2 must be installed under CI: {error}")
        pytest.skip(str(error))


def _depth_frames(n: int, w: int, h: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 10001, (n, h, w), dtype=np.uint16)
    frames[:, :3, :5] = 0  # some "no reading" pixels
    return frames


def _write(path: Path, depth=None, color=None, fps=30, fov=(1.0, 0.8), times=None) -> Path:
    n = len(depth if depth is not None else color)
    times = times if times is not None else [i * 33_333 for i in range(n)]
    size = lambda a: None if a is None else (a.shape[2], a.shape[1])  # noqa: E731
    with OniWriter(path, depth_size=size(depth), color_size=size(color), fps=fps, fov=fov) as w:
        for i in range(n):
            w.write(times[i], depth=None if depth is None else depth[i],
                    color=None if color is None else color[i])
    return path


def _raw_playback(openni2, path: Path, n: int) -> list[np.ndarray]:
    """Read ``n`` depth frames straight through the openni bindings (not the project's reader)."""
    device = openni2.Device.open_file(os.fsencode(path))
    device.playback.set_speed(-1.0)
    device.playback.set_repeat_enabled(False)
    stream = device.create_depth_stream()
    stream.start()
    frames = []
    for _ in range(n):
        frame = stream.read_frame()
        frames.append(np.frombuffer(frame.get_buffer_as_uint16(), np.uint16)
                      .reshape(frame.height, frame.width).copy())
        frame.close()
    stream.stop()
    stream.close()
    device.close()
    return frames


def _expected_metres(units: np.ndarray) -> np.ndarray:
    depth = units.astype(np.float32) * np.float32(0.001)
    depth[units == 0] = np.nan
    return depth


def test_written_file_follows_the_documented_layout(tmp_path):
    depth = _depth_frames(3, 8, 6)
    path = _write(tmp_path / "a.oni", depth)
    data = path.read_bytes()
    magic, major, minor, maintenance, build, max_ts, max_node = struct.unpack_from("<4sBBHIQI", data)
    assert (magic, major, minor, maintenance, build, max_node) == (b"NI10", 1, 0, 1, 0, 1)
    assert max_ts == 2 * 33_333
    rmagic, kind, node, fields, payload, undo = struct.unpack_from("<IIIIIQ", data, 24)
    assert (rmagic, kind, node, payload, undo) == (0x0052494E, 0x0D, 1, 0, 0)
    name_len = struct.unpack_from("<I", data, 24 + 28)[0]
    name = data[24 + 32: 24 + 32 + name_len]
    node_type, codec, frames = struct.unpack_from("<I4sI", data, 24 + 32 + name_len)
    assert (name, node_type, codec, frames) == (b"Depth\0", 2, b"NONE", 3)
    assert data.count(b"xnCropping") == 1 and data.endswith(struct.pack("<IIIIIQ", 0x0052494E,
                                                                         0x0B, 0, 28, 0, 0))
    info = scan_oni(path)
    assert info.damage is None and info.stream(2).frames == 3 and info.stream(2).width == 8


def test_project_written_depth_reads_back_bit_exact_through_libopenni2(openni2, tmp_path):
    depth = _depth_frames(12, 64, 48)
    times = [1_000 + i * 33_367 for i in range(12)]
    path = _write(tmp_path / "depth.oni", depth, fps=30, fov=(1.0, 0.8), times=times)
    for raw, original in zip(_raw_playback(openni2, path, 12), depth, strict=True):
        np.testing.assert_array_equal(raw, original)  # libOpenNI2's own bytes
    with open_source(path) as source:
        assert isinstance(source, OniFileSource)
        assert (source.frame_count, source.fps, source.size) == (12, 30.0, (64, 48))
        assert source.has_depth and not source.has_color
        k = source.intrinsics
        assert k.fx == pytest.approx(32 / math.tan(0.5), rel=1e-6)  # from xnFOV
        assert k.fy == pytest.approx(24 / math.tan(0.4), rel=1e-6)
        got = list(source)
    assert [f.index for f in got] == list(range(12))
    assert [f.timestamp for f in got] == pytest.approx([(t - 1_000) / 1e6 for t in times])
    for frame, original in zip(got, depth, strict=True):
        assert frame.color is None and frame.depth.dtype == np.float32
        np.testing.assert_array_equal(frame.depth, _expected_metres(original))


def test_depth_and_colour_streams_pair_by_nearest_timestamp(openni2, tmp_path):
    depth = _depth_frames(6, 32, 24, seed=3)
    rng = np.random.default_rng(4)
    color = rng.integers(0, 256, (3, 24, 32, 3), dtype=np.uint8)
    path = tmp_path / "both.oni"
    # Colour at half the depth rate: colour k is recorded with depth 2k.
    with OniWriter(path, depth_size=(32, 24), color_size=(32, 24), fps=30) as w:
        for i in range(6):
            w.write(i * 33_333, depth=depth[i], color=color[i // 2] if i % 2 == 0 else None)
    with open_source(path) as source:
        assert source.has_depth and source.has_color and source.frame_count == 6
        got = list(source)
    for i, frame in enumerate(got):
        np.testing.assert_array_equal(frame.depth, _expected_metres(depth[i]))
        # depth i at t = i*33 ms; colour k at 2k*33 ms: the nearest (ties to the earlier)
        np.testing.assert_array_equal(frame.color, color[min(i // 2, 2)])
    with open_source(path, depth=False) as colour_only:
        frames = list(colour_only)
    assert len(frames) == 3 and frames[1].depth is None
    np.testing.assert_array_equal(frames[1].color, color[1])
    assert frames[1].timestamp == pytest.approx(2 * 0.033333)


@pytest.mark.parametrize("fraction", [0.35, 0.8])
def test_truncated_oni_delivers_frames_before_the_damage_then_says_so(openni2, tmp_path,
                                                                      fraction):
    depth = _depth_frames(10, 40, 30, seed=5)
    full = _write(tmp_path / "full.oni", depth)
    cut = tmp_path / "cut.oni"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    info = scan_oni(cut)
    assert info.damage is not None and "truncated" in info.damage
    complete = info.stream(2).frames
    assert 0 < complete < 10
    got = []
    with pytest.raises(SourceError, match="damaged") as caught:
        with open_source(cut) as source:
            assert source.frame_count == complete
            for frame in source:
                got.append(frame)
    assert str(cut) in str(caught.value) and f"the {complete} frames" in str(caught.value)
    assert len(got) == complete
    for frame, original in zip(got, depth, strict=False):
        np.testing.assert_array_equal(frame.depth, _expected_metres(original))
    assert cut.read_bytes() == data[: int(len(data) * fraction)]  # the user's file is untouched


def test_missing_and_foreign_oni_files(openni2, tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        open_source(tmp_path / "none.oni")
    (tmp_path / "fake.oni").write_bytes(b"RIFF" + b"\0" * 100)
    with pytest.raises(SourceError, match="not an OpenNI recording"):
        open_source(tmp_path / "fake.oni")


def _python(code: str, env: dict | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env={**os.environ, **(env or {})})


def test_missing_libopenni2_names_the_apt_get_command(tmp_path):
    path = _write(tmp_path / "a.oni", _depth_frames(2, 8, 6))
    code = ("from videomocap.sources import open_source\n"
            "from videomocap.errors import SourceError\n"
            f"try:\n    open_source({str(path)!r})\n"
            "except SourceError as e:\n    print('SourceError:', e)\n")
    result = _python(code, env={"VIDEOMOCAP_OPENNI2_LIB": str(tmp_path / "no-lib-here")})
    assert result.returncode == 0, result.stderr
    assert "SourceError: OpenNI2: libOpenNI2.so not found" in result.stdout
    assert APT_COMMAND in result.stdout and "apt-get install" in APT_COMMAND


def test_dummy_device_through_libopenni2(openni2):
    code = """
import json, numpy as np
from videomocap.sources import open_source
out = {}
with open_source("openni2:Dummy") as source:
    out["live"] = source.live
    out["size"] = source.size
    out["fps"] = source.fps
    out["name"] = source.name
    frames = []
    for frame in source:
        frames.append(frame)
        if len(frames) == 8:
            break
out["index"] = [f.index for f in frames]
out["t"] = [f.timestamp for f in frames]
d = frames[-1].depth
out["depth"] = [str(d.dtype), list(d.shape), float(np.nanmin(d)), float(np.nanmax(d)),
                float(np.isnan(d).mean())]
c = frames[-1].color
out["color"] = [str(c.dtype), list(c.shape)]
print(json.dumps(out))
"""
    result = _python(code)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout.strip().splitlines()[-1])
    assert out["live"] is True and out["name"] == "openni2:Dummy"
    assert out["size"] == [320, 240] and out["fps"] == 30.0
    assert out["depth"][:2] == ["float32", [240, 320]]
    assert out["depth"][3] == pytest.approx(2.0)  # the Dummy's depth: 2000 mm
    assert out["color"] == ["uint8", [240, 320, 3]]
    assert out["index"] == sorted(out["index"]) and out["t"][0] == 0.0
    steps = np.diff(out["t"])
    assert np.all(steps > 0) and np.all(np.isclose(steps % (1 / 30), 0, atol=2e-3) |
                                       np.isclose(steps % (1 / 30), 1 / 30, atol=2e-3))


def test_record_dummy_device_to_oni_then_play_it_back(openni2, tmp_path):
    out = tmp_path / "dummy.oni"
    result = subprocess.run([sys.executable, "-m", "videomocap", "record", "openni2:Dummy", "-o",
                             str(out), "--frames", "15"], capture_output=True, text=True,
                            timeout=60, cwd=REPO)
    assert result.returncode == 0, result.stderr
    assert "recorded 15 frames" in result.stdout and "dropped" in result.stdout
    with open_source(out) as source:
        assert source.frame_count == 15 and source.has_color and source.has_depth
        frames = list(source)
    assert len(frames) == 15
    finite = frames[0].depth[np.isfinite(frames[0].depth)]
    assert finite.size > 100 and 0.5 < finite.min() and finite.max() == np.float32(2.0)
    assert frames[0].color.shape == (240, 320, 3)


def test_record_stopped_by_ctrl_c_keeps_every_frame(openni2, tmp_path):
    out = tmp_path / "stopped.oni"
    process = subprocess.Popen([sys.executable, "-m", "videomocap", "record", "openni2:Dummy",
                                "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, cwd=REPO)
    deadline = time.monotonic() + 30
    while not list(tmp_path.glob(".stopped.oni.*")) and time.monotonic() < deadline:
        time.sleep(0.05)  # recording has started when its temporary file exists
    time.sleep(1.0)
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 0, stderr
    assert "stopped by Ctrl-C" in stdout
    reported = int(stdout.split("recorded ")[1].split(" frames")[0])
    assert reported > 5
    with open_source(out) as source:
        assert source.frame_count == reported and len(list(source)) == reported


def test_no_openni2_device_is_a_clear_error(openni2, tmp_path):
    with open_source(_write(tmp_path / "played.oni", _depth_frames(2, 8, 6))) as source:
        list(source)  # libOpenNI2 now lists this file as a device: it must not count as one
    if list_openni2_devices():
        pytest.skip("an OpenNI2 camera is connected")
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match="no OpenNI2 device found"):
        open_source("openni2:")
    assert time.perf_counter() - t0 < 2.0
    with pytest.raises(SourceError, match="openni2:nosuch"):
        open_source("openni2:nosuch")


def test_record_real_kinect_depth_to_oni_reads_back_exact(openni2, tmp_path):
    from conftest import require_data

    from videomocap.sources.record import record

    folder = sorted(p for p in require_data("real", "depth").iterdir() if p.is_dir())[0]
    with open_source(folder) as source:
        originals = [f.depth for f in source]
        fx = source.intrinsics.fx
    with open_source(folder) as source:
        result = record(source, tmp_path / "kinect.oni")
    assert result.frames == len(originals) and result.kind == "oni"
    with open_source(tmp_path / "kinect.oni") as played:
        assert played.frame_count == len(originals) and played.fps == 30.0
        assert played.intrinsics.fx == pytest.approx(fx, rel=1e-5)  # via the recorded xnFOV
        got = list(played)
    for frame, depth in zip(got, originals, strict=True):
        np.testing.assert_array_equal(frame.depth, depth)
    assert got[-1].timestamp == pytest.approx((len(originals) - 1) / 30, abs=1e-6)


def test_devices_command_without_libopenni2_says_how_to_install_it(tmp_path):
    result = subprocess.run([sys.executable, "-m", "videomocap", "devices"], capture_output=True,
                            text=True, timeout=60, cwd=REPO,
                            env={**os.environ, "VIDEOMOCAP_OPENNI2_LIB": str(tmp_path)})
    assert result.returncode == 0, result.stderr
    assert "OpenNI2: unavailable" in result.stdout and APT_COMMAND in result.stdout
