"""The values every source yields (``Frame``, ``CameraIntrinsics``) and the ``FrameSource`` base.

A source is a context manager and an iterator of ``Frame``: ``with open_source(spec) as
source: for frame in source: ...``. Files deliver every frame in order; live sources (cameras)
read on their own thread into a small queue (``LiveSource``) and drop the oldest frame when the
consumer falls behind, counting what they drop, so processing never lags behind the camera.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from videomocap.atomic import write_text_atomic
from videomocap.errors import FormatError, SourceError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, OpenCV convention (pixel (0, 0) is the centre of the
    top-left pixel; x right, y down, z forward).

    ``width``, ``height``: image size in pixels; ``fx``, ``fy``: focal lengths in pixels;
    ``cx``, ``cy``: principal point in pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, hfov: float, vfov: float | None = None
                 ) -> CameraIntrinsics:
        """Intrinsics of a centred pinhole with horizontal (and vertical) field of view in radians.

        ``fx = (W / 2) / tan(hfov / 2)``; ``fy`` likewise from ``vfov``, or ``fx`` (square pixels)
        when ``vfov`` is None; the principal point is the image centre ``((W-1)/2, (H-1)/2)``.
        Raises ``ValueError`` for a field of view outside (0, pi).
        """
        for fov in (hfov, vfov):
            if fov is not None and not 0.0 < fov < math.pi:
                raise ValueError(f"field of view must be in (0, pi) radians, got {fov}")
        fx = (width / 2.0) / math.tan(hfov / 2.0)
        fy = fx if vfov is None else (height / 2.0) / math.tan(vfov / 2.0)
        return cls(int(width), int(height), fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def fov(self) -> tuple[float, float]:
        """Horizontal and vertical field of view in radians (the inverse of ``from_fov``)."""
        return (2.0 * math.atan(self.width / (2.0 * self.fx)),
                2.0 * math.atan(self.height / (2.0 * self.fy)))

    @property
    def matrix(self) -> np.ndarray:
        """The ``(3, 3) float64`` camera matrix ``K``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def mirrored(self) -> CameraIntrinsics:
        """The intrinsics of the left-right flipped image (``u -> W-1-u``, so ``cx -> W-1-cx``)."""
        return replace(self, cx=self.width - 1 - self.cx)

    def to_json(self, path: str | os.PathLike, *, depth_scale_m_per_unit: float | None = None,
                invalid_value: int | None = None, fps: float | None = None,
                mirrored: bool = False, **extra) -> Path:
        """Write a sidecar ``intrinsics.json`` (DESIGN.md "depth sequence sidecar"), atomically.

        Keys: ``width, height, fx, fy, cx, cy``, then ``depth_scale_m_per_unit``,
        ``invalid_value`` and ``fps`` when given, ``mirrored`` when true, and any ``extra``.
        """
        record: dict = {"width": self.width, "height": self.height, "fx": self.fx,
                        "fy": self.fy, "cx": self.cx, "cy": self.cy}
        if depth_scale_m_per_unit is not None:
            record["depth_scale_m_per_unit"] = depth_scale_m_per_unit
        if invalid_value is not None:
            record["invalid_value"] = invalid_value
        if fps is not None:
            record["fps"] = fps
        if mirrored:
            record["mirrored"] = True
        record.update(extra)
        return write_json_atomic(path, record)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> CameraIntrinsics:
        """Read the intrinsics of a sidecar (as stored: ``mirrored`` is not applied here)."""
        return read_sidecar(path).intrinsics


@dataclass(frozen=True)
class DepthSidecar:
    """An ``intrinsics.json`` sidecar: the stored images' intrinsics and depth encoding.

    ``depth_scale_m_per_unit``: metres per stored unit (0.001 for millimetres);
    ``invalid_value``: the stored value meaning "no reading"; ``fps``: frame rate or None;
    ``mirrored``: the stored images are left-right flipped.
    """

    intrinsics: CameraIntrinsics
    depth_scale_m_per_unit: float = 0.001
    invalid_value: int = 0
    fps: float | None = None
    mirrored: bool = False


def read_sidecar(path: str | os.PathLike) -> DepthSidecar:
    """Parse an ``intrinsics.json`` sidecar; raises ``FormatError`` naming the bad key."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except json.JSONDecodeError as error:
        raise FormatError(path, error.lineno, f"not JSON: {error.msg}") from error
    if not isinstance(record, dict):
        raise FormatError(path, None, "expected a JSON object")
    try:
        intrinsics = CameraIntrinsics(int(record["width"]), int(record["height"]),
                                      float(record["fx"]), float(record["fy"]),
                                      float(record["cx"]), float(record["cy"]))
    except KeyError as error:
        raise FormatError(path, None, f"missing key {error.args[0]!r}") from error
    except (TypeError, ValueError) as error:
        raise FormatError(path, None, f"bad intrinsics value: {error}") from error
    fps = record.get("fps")
    return DepthSidecar(intrinsics,
                        float(record.get("depth_scale_m_per_unit", 0.001)),
                        int(record.get("invalid_value", 0)),
                        None if fps is None else float(fps),
                        bool(record.get("mirrored", False)))


def write_json_atomic(path: str | os.PathLike, record: dict) -> Path:
    """Write ``record`` as indented JSON to ``path`` through a temporary file and a rename."""
    path = Path(path)
    write_text_atomic(path, json.dumps(record, indent=1) + "\n")
    return path


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame from a source.

    ``index``: the frame's number in its source (for a video with ``start``/``step``, its
    index in the file); ``timestamp``: seconds from the source's first frame; ``color``:
    ``(H, W, 3) uint8`` RGB or None; ``depth``: ``(H, W) float32`` metres, NaN where the sensor
    gave no reading, or None; ``intrinsics``: the camera's ``CameraIntrinsics`` for these
    pixels (depth-registered to colour where the source registered them), or None.
    """

    index: int
    timestamp: float
    color: np.ndarray | None = None
    depth: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of the colour image, else of the depth image."""
        image = self.color if self.color is not None else self.depth
        if image is None:
            return (0, 0)
        return (int(image.shape[1]), int(image.shape[0]))


class FrameSource:
    """Base of every source: an iterator of ``Frame`` and a context manager.

    Attributes every source sets: ``name`` (the file or device, for messages), ``fps``
    (frames per second, or None when unknown), ``frame_count`` (frames it will deliver, or
    None when unknown, e.g. a camera), ``width``/``height`` (pixels; of colour, else depth),
    ``intrinsics`` (or None), ``live`` (a camera: may drop frames) and ``dropped`` (frames
    dropped so far; always 0 for files). Subclasses implement ``_read() -> Frame | None``
    (None at the end) and ``_release()``.
    """

    name: str = "<source>"
    fps: float | None = None
    frame_count: int | None = None
    width: int = 0
    height: int = 0
    intrinsics: CameraIntrinsics | None = None
    live: bool = False
    has_color: bool = False
    has_depth: bool = False

    def __init__(self) -> None:
        self._closed = False

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @property
    def dropped(self) -> int:
        return 0

    def _read(self) -> Frame | None:
        raise NotImplementedError

    def _release(self) -> None:
        pass

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        if self._closed:
            raise StopIteration
        frame = self._read()
        if frame is None:
            raise StopIteration
        return frame

    def close(self) -> None:
        """Release the file or device; safe to call twice."""
        if not self._closed:
            self._closed = True
            self._release()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, {self.width}x{self.height}, "
                f"fps={self.fps}, frame_count={self.frame_count})")


_END = object()


class LiveSource(FrameSource):
    """Read ``inner`` on a background thread into a bounded queue, dropping frames when full.

    ``LiveSource(inner, queue_size=2)`` starts a daemon thread that iterates ``inner``; when
    the consumer has not taken the ``queue_size`` frames waiting, the oldest is discarded (a
    live pipeline wants the newest frame, not a growing lag) and counted in ``dropped``.
    ``pace`` (frames per second) makes the thread wait between frames as a camera would, so
    the same loop runs on a file in tests. An error in the thread is raised by ``__next__``
    once the frames before it are consumed. ``close()`` stops the thread and closes ``inner``.
    """

    live = True

    def __init__(self, inner: FrameSource, *, queue_size: int = 2, pace: float | None = None):
        super().__init__()
        if queue_size < 1:
            raise ValueError(f"queue_size must be at least 1, got {queue_size}")
        self.inner = inner
        for key in ("name", "fps", "frame_count", "width", "height", "intrinsics", "has_color",
                    "has_depth"):
            setattr(self, key, getattr(inner, key))
        self.pace = pace
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._dropped = 0
        self._produced = 0
        self._thread = threading.Thread(target=self._run, name=f"source {inner.name}", daemon=True)
        self._thread.start()

    @property
    def dropped(self) -> int:
        """Frames the reader thread discarded because the consumer was behind."""
        with self._lock:
            return self._dropped

    @property
    def produced(self) -> int:
        """Frames the reader thread took from the device so far."""
        with self._lock:
            return self._produced

    def _offer(self, item) -> None:
        # Drop the oldest waiting frame rather than the new one: the consumer wants the latest.
        while not self._stop.is_set():
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()  # only frames are queued before the end marker
                except queue.Empty:
                    continue
                with self._lock:
                    self._dropped += 1

    def _put_final(self, item) -> None:
        # The end marker or an error must arrive: wait for room instead of dropping frames.
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.05)
                return
            except queue.Full:
                continue

    def _run(self) -> None:
        start = time.perf_counter()
        try:
            for n, frame in enumerate(self.inner):
                if self._stop.is_set():
                    return
                if self.pace:
                    delay = start + n / self.pace - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                with self._lock:
                    self._produced += 1
                self._offer(frame)
        except BaseException as error:  # forwarded to the consumer, raised there
            self._put_final(error)
            return
        self._put_final(_END)

    def _read(self) -> Frame | None:
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                if not self._thread.is_alive() and self._queue.empty():
                    return None
                continue
            if item is _END:
                return None
            if isinstance(item, BaseException):
                raise item
            return item

    def _release(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.inner.close()


def depth_from_units(units: np.ndarray, scale_m_per_unit: float, invalid_value: int = 0
                     ) -> np.ndarray:
    """Stored depth units to metres: ``(H, W)`` integers -> ``(H, W) float32``, NaN for
    ``invalid_value`` (the sensor's "no reading")."""
    depth = units.astype(np.float32) * np.float32(scale_m_per_unit)
    depth[units == invalid_value] = np.nan
    return depth


def depth_to_units(depth: np.ndarray, scale_m_per_unit: float = 0.001, invalid_value: int = 0
                   ) -> np.ndarray:
    """Metres to stored units: ``(H, W) float32`` -> ``(H, W) uint16``, NaN and values that do
    not fit becoming ``invalid_value``; rounds to the nearest unit."""
    units = np.rint(np.nan_to_num(depth, nan=-1.0) / scale_m_per_unit)
    bad = ~np.isfinite(depth) | (units < 0) | (units > 65535)
    out = np.clip(units, 0, 65535).astype(np.uint16)
    out[bad] = invalid_value
    return out


def check_exists(path: Path, what: str) -> None:
    """Raise ``SourceError`` at open time when ``path`` is missing (naming it and ``what``)."""
    if not path.exists():
        raise SourceError(f"{path}: no such file or folder (tried to open it as {what})")
