"""Save what a source gives: colour to a video file, depth to a 16-bit PNG sequence with its
``intrinsics.json`` sidecar, or depth and colour to an ``.oni`` recording.

``record(source, out)`` picks the writer from ``out``: ``.oni`` -> ``OniWriter``; a video
extension (mp4, avi, mkv, webm, mov) -> OpenCV's writer (mp4v, MJPG, FFV1, VP9); anything
else -> a folder holding ``depth/000000.png ...`` (millimetres, 0 = no reading),
``color/000000.png ...`` and ``intrinsics.json``, the layout ``DepthSequenceSource`` reads.
Ctrl-C stops the recording cleanly: every frame written so far is kept, the file finished
(the first Ctrl-C is taken between frames, never in the middle of one's write; a second one
stops at once).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2

from videomocap.atomic import publish, write_bytes_atomic
from videomocap.errors import SourceError
from videomocap.sources.base import Frame, FrameSource, depth_to_units
from videomocap.sources.oni import OniWriter
from videomocap.sources.video import WRITER_FOURCC

DEPTH_SCALE = 0.001  # recorded depth PNGs and .oni frames are millimetres


@dataclass(frozen=True)
class RecordResult:
    """``path`` written, ``frames`` saved, ``dropped`` by the live source, ``interrupted``
    (stopped by Ctrl-C), ``kind`` (``"oni"``, ``"video"`` or ``"sequence"``)."""

    path: Path
    frames: int
    dropped: int
    interrupted: bool
    kind: str


class _VideoOut:
    def __init__(self, out: Path, fps: float, first: Frame):
        if first.color is None:
            raise SourceError(f"{out}: the source gives no colour to put in a video; record "
                              "depth to a folder or an .oni file")
        fourcc = WRITER_FOURCC[out.suffix.lower()]
        self.out = out
        self.temp = out.with_name(f".{out.stem}.part{out.suffix}")  # OpenCV picks by extension
        h, w = first.color.shape[:2]
        self.writer = cv2.VideoWriter(str(self.temp), cv2.CAP_FFMPEG,
                                      cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
        if not self.writer.isOpened():
            raise SourceError(f"{out}: OpenCV cannot write {fourcc} video here")

    def write(self, frame: Frame) -> None:
        self.writer.write(cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self.writer.release()
        publish(self.temp, self.out)


class _OniOut:
    def __init__(self, out: Path, fps: float, first: Frame):
        size = lambda a: None if a is None else (a.shape[1], a.shape[0])  # noqa: E731
        intrinsics = first.intrinsics
        fov = intrinsics.fov if intrinsics is not None else (1.0145, 0.7898)  # Kinect v1's
        self.writer = OniWriter(out, depth_size=size(first.depth), color_size=size(first.color),
                                fps=int(round(fps)), fov=fov)
        self.last_us = 0

    def write(self, frame: Frame) -> None:
        depth = None if frame.depth is None else depth_to_units(frame.depth, DEPTH_SCALE)
        # OpenNI timestamps are microseconds, non-decreasing (a device clock may jump back).
        self.last_us = max(self.last_us, int(round(frame.timestamp * 1e6)))
        self.writer.write(self.last_us, depth=depth, color=frame.color)

    def close(self) -> None:
        self.writer.close()


class _SequenceOut:
    def __init__(self, out: Path, fps: float, first: Frame, source: FrameSource):
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        self.fps = fps
        self.count = 0
        self.has_depth = first.depth is not None
        self.has_color = first.color is not None
        for sub, present in (("depth", self.has_depth), ("color", self.has_color)):
            if present:
                (out / sub).mkdir(exist_ok=True)
        self.intrinsics = first.intrinsics or source.intrinsics
        self._sidecar()

    def _sidecar(self) -> None:
        if self.intrinsics is None:
            return
        self.intrinsics.to_json(self.out / "intrinsics.json", depth_scale_m_per_unit=DEPTH_SCALE,
                                invalid_value=0, fps=self.fps, num_frames=self.count)

    def write(self, frame: Frame) -> None:
        name = f"{self.count:06d}.png"
        if self.has_depth:
            _, png = cv2.imencode(".png", depth_to_units(frame.depth, DEPTH_SCALE))
            write_bytes_atomic(self.out / "depth" / name, png.tobytes())
        if self.has_color:
            _, png = cv2.imencode(".png", cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
            write_bytes_atomic(self.out / "color" / name, png.tobytes())
        self.count += 1

    def close(self) -> None:
        self._sidecar()


def record(source: FrameSource, out: str | os.PathLike, *, max_frames: int | None = None,
           seconds: float | None = None,
           progress: Callable[[int], None] | None = None) -> RecordResult:
    """Save the frames of ``source`` to ``out`` until it ends, ``max_frames`` frames are saved,
    ``seconds`` have passed, or Ctrl-C (``KeyboardInterrupt``) stops it.

    Returns a ``RecordResult``. The output is finished and kept in every case, also when the
    source raises part way (the error is raised again after the file is closed). Raises
    ``SourceError`` when the source gives nothing or ``out`` cannot hold what it gives.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    kind = "oni" if suffix == ".oni" else "video" if suffix in WRITER_FOURCC else "sequence"
    if kind != "sequence" and not out.parent.is_dir():
        raise SourceError(f"{out}: the folder {out.parent} does not exist")
    fps = source.fps or 30.0
    writer = None
    frames = 0
    interrupted = False
    start = time.monotonic()
    stop = threading.Event()  # Ctrl-C asked for: honoured after the frame being written

    def on_interrupt(signum, stack):
        if stop.is_set():  # a second Ctrl-C: stop now (a source that gives nothing more)
            raise KeyboardInterrupt
        stop.set()

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, on_interrupt)
    try:
        for frame in source:
            if writer is None:
                if kind == "oni":
                    writer = _OniOut(out, fps, frame)
                elif kind == "video":
                    writer = _VideoOut(out, fps, frame)
                else:
                    writer = _SequenceOut(out, fps, frame, source)
            writer.write(frame)
            frames += 1
            if progress is not None:
                progress(frames)
            if max_frames is not None and frames >= max_frames:
                break
            if seconds is not None and time.monotonic() - start >= seconds:
                break
            if stop.is_set():
                interrupted = True
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if writer is not None:
            writer.close()
    if writer is None:
        raise SourceError(f"{source.name}: gave no frame, nothing recorded to {out}")
    return RecordResult(out, frames, source.dropped, interrupted, kind)
