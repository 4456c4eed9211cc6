"""Video files through OpenCV's FFmpeg backend (mp4, avi, mkv, mov, webm, ...).

``VideoFileSource(path, start=0, step=1)`` decodes colour frames in order, seeking to
``start`` and skipping ``step - 1`` frames between deliveries. A file that stops decoding
before the frame count its container declares is truncated or corrupt: the frames before the
damage are delivered, then ``SourceError`` says where it stopped.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from videomocap.errors import SourceError
from videomocap.sources.base import Frame, FrameSource, check_exists

VIDEO_EXTENSIONS = (".mp4", ".m4v", ".avi", ".mkv", ".mov", ".webm", ".mpg", ".mpeg", ".wmv",
                    ".flv", ".ts", ".mts", ".ogv", ".3gp", ".gif")

# Containers estimate their frame count from the duration; allow this many frames of slack
# before calling a short file truncated.
_COUNT_SLACK = 2

# Writers OpenCV's FFmpeg build has here (STACK.md section 2): no H.264 encoder.
WRITER_FOURCC = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".avi": "MJPG", ".mkv": "FFV1",
                 ".webm": "VP90"}


class VideoFileSource(FrameSource):
    """Colour frames of a video file, decoded by FFmpeg through OpenCV.

    ``start``: index of the first frame to deliver (seeks there); ``step``: deliver every
    ``step``-th frame after it; ``threads``: FFmpeg decoding threads (None: OpenCV's default).
    Each ``Frame`` has ``color (H, W, 3) uint8`` RGB, the frame's index in the file and its
    presentation time in seconds. Raises ``SourceError`` at construction for a missing file
    or one FFmpeg cannot decode, and from iteration when decoding stops before the end.
    """

    has_color = True

    def __init__(self, path: str | os.PathLike, *, start: int = 0, step: int = 1,
                 threads: int | None = None):
        super().__init__()
        path = Path(path)
        self.name = str(path)
        check_exists(path, "a video file")
        if path.is_dir():
            raise SourceError(f"{path}: is a folder, not a video file")
        if start < 0 or step < 1:
            raise ValueError(f"start must be >= 0 and step >= 1, got start={start}, step={step}")
        params = [] if threads is None else [cv2.CAP_PROP_N_THREADS, int(threads)]
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, params)
        if not cap.isOpened():
            raise SourceError(f"{path}: FFmpeg (through OpenCV) cannot open it as a video: not a "
                              "video, or corrupt or truncated (an .mp4 cut short loses its index)")
        self._cap = cap
        self.start, self.step = int(start), int(step)
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and fps > 0 else None
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._file_frames = count if count > 0 else None
        self.width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        self.height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if self._file_frames is not None:
            self.frame_count = max(0, -(-(self._file_frames - self.start) // self.step))
            if self.start >= self._file_frames:
                raise SourceError(f"{path}: start frame {start} is past the end "
                                  f"({self._file_frames} frames)")
        if self.start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, self.start)
        self._next_index = self.start
        # Decode the first frame now: an undecodable file fails at open, not later.
        self._pending = self._decode()
        if self._pending is None:
            raise SourceError(f"{path}: FFmpeg opened it but decoded no frame at index "
                              f"{self.start}: the video is corrupt or truncated")

    def _decode(self) -> Frame | None:
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            return None
        index = self._next_index
        msec = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        timestamp = msec / 1000.0 if msec >= 0 else index / (self.fps or 30.0)
        color = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else \
            np.repeat(bgr[:, :, None], 3, axis=2)
        return Frame(index, timestamp, color=color)

    def _skip(self, n: int) -> bool:
        for _ in range(n):
            if not self._cap.grab():
                return False
            self._next_index += 1
        return True

    def _damage(self) -> SourceError | None:
        expected = self._file_frames
        if expected is not None and self._next_index < expected - _COUNT_SLACK:
            return SourceError(f"{self.name}: decoding stopped at frame {self._next_index} of the "
                               f"{expected} the file declares: it is truncated or corrupt after "
                               "that (the frames before were delivered)")
        return None

    def _read(self) -> Frame | None:
        if self._pending is not None:
            frame, self._pending = self._pending, None
            self._next_index += 1
            return frame
        if not self._skip(self.step - 1):
            error = self._damage()
            if error:
                raise error
            return None
        frame = self._decode()
        if frame is None:
            error = self._damage()
            if error:
                raise error
            return None
        self._next_index += 1
        return frame

    def _release(self) -> None:
        self._cap.release()


def is_video_path(path: Path) -> bool:
    return path.suffix.lower() in VIDEO_EXTENSIONS
