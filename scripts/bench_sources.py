"""Benchmark frame sources: decode throughput in frames/s, printed as one JSON object.

    .venv/bin/python scripts/bench_sources.py [--repeat 3] [--frames 300]

Measures, through ``open_source`` (RGB conversion included), best of ``--repeat`` runs:
H.264 mp4 at 640x480 and 1280x720 (testsrc2 clips made with imageio-ffmpeg's bundled ffmpeg,
as in STACK.md section 2), the real H.264 clip in ../shared/data/real/video, the real Kinect
depth sequences in ../shared/data/real/depth (16-bit PNG to float metres, un-mirrored), and
``.oni`` playback through libOpenNI2 of project-written recordings (320x240 and 640x480 depth,
and 640x480 depth + colour). The machine's load average is recorded beside the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from videomocap.sources import open_source  # noqa: E402
from videomocap.sources.oni import OniWriter  # noqa: E402


def data_root() -> Path:
    return Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))


def best_fps(spec, repeat: int, **options) -> tuple[float, int]:
    """Best frames/s over ``repeat`` full passes of ``open_source(spec, **options)``."""
    best, count = 0.0, 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        with open_source(spec, **options) as source:
            count = sum(1 for _ in source)
        best = max(best, count / (time.perf_counter() - t0))
    return best, count


def make_h264(path: Path, width: int, height: int, frames: int) -> Path:
    import imageio_ffmpeg

    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-f", "lavfi", "-i",
                    f"testsrc2=size={width}x{height}:rate=30", "-frames:v", str(frames),
                    "-c:v", "libx264", "-pix_fmt", "yuv420p", str(path)], check=True)
    return path


def make_oni(path: Path, width: int, height: int, frames: int, color: bool) -> Path:
    rng = np.random.default_rng(0)
    depth = rng.integers(500, 4000, (height, width), dtype=np.uint16)
    rgb = rng.integers(0, 256, (height, width, 3), dtype=np.uint8) if color else None
    with OniWriter(path, depth_size=(width, height), color_size=(width, height) if color else None,
                   fps=30) as writer:
        for i in range(frames):
            writer.write(i * 33_333, depth=np.roll(depth, i, axis=1),
                         color=None if rgb is None else np.roll(rgb, i, axis=0))
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    result: dict = {"machine": f"{platform.processor() or platform.machine()}, "
                               f"{os.cpu_count()} cores", "repeat": args.repeat,
                    "load_average_before": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for width, height in ((640, 480), (1280, 720)):
            clip = make_h264(tmp / f"{width}x{height}.mp4", width, height, args.frames)
            fps, count = best_fps(clip, args.repeat)
            result[f"h264_mp4_{width}x{height}_fps"] = round(fps, 1)
            result[f"h264_mp4_{width}x{height}_frames"] = count
        real_video = data_root() / "real" / "video" / "sports2d_demo" / "demo_1280x720_h264.mp4"
        if real_video.exists():
            fps, count = best_fps(real_video, args.repeat)
            result["real_h264_1280x720_fps"] = round(fps, 1)
            result["real_h264_1280x720_frames"] = count
        depth_root = data_root() / "real" / "depth"
        if depth_root.exists():
            sequences = sorted(p for p in depth_root.iterdir() if p.is_dir())
            best = 0.0
            total = 0
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                total = 0
                for folder in sequences:
                    with open_source(folder) as source:
                        total += sum(1 for _ in source)
                best = max(best, total / (time.perf_counter() - t0))
            result["real_depth_320x240_png_fps"] = round(best, 1)
            result["real_depth_frames"] = total
            result["real_depth_sequences"] = len(sequences)
        for width, height, color in ((320, 240, False), (640, 480, False), (640, 480, True)):
            name = f"oni_{width}x{height}_{'depth_color' if color else 'depth'}"
            oni = make_oni(tmp / f"{name}.oni", width, height, args.frames, color)
            fps, count = best_fps(oni, args.repeat)
            result[f"{name}_fps"] = round(fps, 1)
            result[f"{name}_frames"] = count
    result["load_average_after"] = list(os.getloadavg())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
