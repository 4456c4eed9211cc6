"""V4L2 webcams: spec parsing, the real no-camera path (a clear error in under a second), the
``devices`` command, and, only where a /dev/video* exists, a real capture."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from videomocap.cli import main
from videomocap.errors import SourceError
from videomocap.sources import open_source
from videomocap.sources.v4l2 import parse_v4l2_spec, video_nodes

REPO = Path(__file__).resolve().parents[1]
ABSENT = 97  # /dev/video97: absent on any ordinary machine


@pytest.mark.parametrize(
    ("spec", "node"),
    [(0, "/dev/video0"), ("3", "/dev/video3"), ("v4l2:2", "/dev/video2"),
     ("v4l2:/dev/video5", "/dev/video5"), ("/dev/video1", "/dev/video1"),
     ("clip.mp4", None), ("openni2:", None), ("frames/%06d.png", None)],
)
def test_parse_v4l2_spec(spec, node):
    parsed = parse_v4l2_spec(spec)
    assert (None if parsed is None else str(parsed)) == node


@pytest.mark.parametrize("spec", [ABSENT, str(ABSENT), f"v4l2:{ABSENT}", f"/dev/video{ABSENT}",
                                  f"v4l2:/dev/video{ABSENT}"])
def test_no_camera_is_a_clear_error_within_a_second(spec):
    t0 = time.perf_counter()
    with pytest.raises(SourceError) as caught:
        open_source(spec, width=640, height=480, fps=30, pixel_format="MJPG")
    assert time.perf_counter() - t0 < 1.0
    message = str(caught.value)
    assert f"/dev/video{ABSENT}" in message and "no such V4L2 device" in message
    assert isinstance(caught.value, OSError)


def test_bad_pixel_format_is_refused():
    nodes = video_nodes()
    with pytest.raises((ValueError, SourceError)):
        open_source(nodes[0] if nodes else f"/dev/video{ABSENT}", pixel_format="H264")


def test_devices_command_says_what_it_found_and_exits_0(capsys):
    assert main(["devices"]) == 0
    text = capsys.readouterr().out
    assert "V4L2" in text and "OpenNI2" in text
    if not video_nodes():
        assert "V4L2: no devices" in text
    assert main(["devices", "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert set(found) == {"v4l2", "openni2", "openni2_error"}
    assert {d["path"] for d in found["v4l2"]} <= set(video_nodes())
    if not video_nodes():
        assert found["v4l2"] == []


def test_record_from_a_missing_camera_exits_1_with_one_line(tmp_path):
    result = subprocess.run([sys.executable, "-m", "videomocap", "record", f"v4l2:{ABSENT}",
                             "-o", str(tmp_path / "x.mp4")], capture_output=True, text=True,
                            timeout=60, cwd=REPO)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "no such V4L2 device" in lines[0]
    assert not (tmp_path / "x.mp4").exists()


@pytest.mark.skipif(not video_nodes(), reason="no /dev/video* on this machine")
def test_real_camera_delivers_colour_frames():
    with open_source(video_nodes()[0], width=640, height=480) as source:
        assert source.live and source.width > 0 and source.height > 0
        frames = []
        for frame in source:
            frames.append(frame)
            if len(frames) == 5:
                break
    assert all(f.color.shape == (source.height, source.width, 3) for f in frames)
    assert [f.timestamp for f in frames] == sorted(f.timestamp for f in frames)
