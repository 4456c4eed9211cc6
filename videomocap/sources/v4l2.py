"""V4L2 webcams through OpenCV's V4L2 backend; device listing through linuxpy.

Specs: ``/dev/videoN``, ``v4l2:/dev/videoN``, ``v4l2:N`` or a bare index ``N``. OpenCV says
nothing when a camera is missing (``isOpened()`` is just False, STACK.md section 4), so the
device node is checked first and every failure becomes a ``SourceError`` naming the device.
``open_source`` runs ``V4L2Source`` on a ``LiveSource`` thread.
"""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path

import cv2

from videomocap.errors import SourceError
from videomocap.sources.base import Frame, FrameSource

PIXEL_FORMATS = ("MJPG", "YUYV")
_INDEX = re.compile(r"\d+")


def parse_v4l2_spec(spec: str | int) -> Path | None:
    """The device node a spec names, or None if it is not a V4L2 spec.

    ``0`` / ``"0"`` / ``"v4l2:0"`` -> ``/dev/video0``; ``"/dev/video2"`` and
    ``"v4l2:/dev/video2"`` -> ``/dev/video2``.
    """
    if isinstance(spec, int):
        return Path(f"/dev/video{spec}")
    text = str(spec)
    if text.startswith("v4l2:"):
        rest = text[len("v4l2:"):]
        return Path(f"/dev/video{rest}") if _INDEX.fullmatch(rest) else Path(rest)
    if _INDEX.fullmatch(text):
        return Path(f"/dev/video{text}")
    if text.startswith("/dev/video"):
        return Path(text)
    return None


def video_nodes() -> list[str]:
    """The ``/dev/video*`` nodes present, in number order."""
    return sorted(glob.glob("/dev/video*"), key=lambda p: [int(t) if t.isdigit() else t
                                                          for t in re.split(r"(\d+)", p)])


class V4L2Source(FrameSource):
    """Colour frames from a V4L2 camera (read in the calling thread).

    ``device``: the device node (``/dev/video0``). ``width``, ``height``, ``fps``: the mode to
    ask for (the driver picks the nearest it has; the source reports what it got).
    ``pixel_format``: ``"MJPG"`` (compressed, higher resolutions over USB 2) or ``"YUYV"``.
    Raises ``SourceError`` when the node is missing, cannot be opened (permission, busy),
    or opens but gives no frame.
    """

    live = True
    has_color = True

    def __init__(self, device: str | os.PathLike, *, width: int | None = None,
                 height: int | None = None, fps: float | None = None,
                 pixel_format: str | None = None):
        super().__init__()
        path = Path(device)
        self.name = str(path)
        if pixel_format is not None and pixel_format.upper() not in PIXEL_FORMATS:
            raise ValueError(f"pixel_format must be one of {PIXEL_FORMATS}, got {pixel_format!r}")
        if not path.exists():
            present = video_nodes()
            raise SourceError(f"{path}: no such V4L2 device ("
                              + (f"present: {', '.join(present)}" if present else
                                 "no /dev/video* devices on this machine: is a camera connected?")
                              + ")")
        if not os.access(path, os.R_OK | os.W_OK):
            raise SourceError(f"{path}: no permission to open the camera (add the user to the "
                              "'video' group)")
        cap = cv2.VideoCapture(str(path), cv2.CAP_V4L2)
        if not cap.isOpened():
            raise SourceError(f"{path}: OpenCV's V4L2 backend cannot open the camera (busy in "
                              "another program, or not a capture device)")
        if pixel_format is not None:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*pixel_format.upper()))
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        self._cap = cap
        ok, bgr = cap.read()
        if not ok or bgr is None:
            cap.release()
            raise SourceError(f"{path}: the camera opened but gave no frame (busy in another "
                              "program, or the mode "
                              f"{width or '?'}x{height or '?'}@{fps or '?'} {pixel_format or ''} "
                              "is not supported)")
        self.height, self.width = bgr.shape[:2]
        got = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(got) if got and got > 0 else None
        self._pending = bgr
        self._index = 0
        self._t0: float | None = None

    def _read(self) -> Frame | None:
        if self._pending is not None:
            bgr, self._pending = self._pending, None
        else:
            ok, bgr = self._cap.read()
            if not ok or bgr is None:
                raise SourceError(f"{self.name}: the camera stopped giving frames (unplugged?)")
        msec = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        if self._t0 is None:
            self._t0 = msec
        frame = Frame(self._index, max(0.0, (msec - self._t0) / 1000.0),
                      color=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        self._index += 1
        return frame

    def _release(self) -> None:
        self._cap.release()


def list_v4l2_devices() -> list[dict]:
    """The V4L2 capture devices: ``[{"path", "name", "formats": {FOURCC: ["WxH", ...]}}]``.

    Empty when there is no ``/dev/video*``. A node that cannot be queried is listed with its
    ``error`` instead of formats.
    """
    devices = []
    for node in video_nodes():
        entry: dict = {"path": node, "name": "", "formats": {}}
        try:
            from linuxpy.video.device import Capability, Device

            with Device(node) as device:
                info = device.info
                if Capability.VIDEO_CAPTURE not in info.device_capabilities:
                    continue
                entry["name"] = info.card
                for fmt in info.formats:
                    fourcc = fmt.pixel_format.name if hasattr(fmt.pixel_format, "name") \
                        else str(fmt.pixel_format)
                    sizes = []
                    for size in info.format_frame_sizes(fmt.pixel_format):
                        sizes.append(f"{size.info.width}x{size.info.height}")
                    entry["formats"][fourcc] = sizes
        except Exception as error:  # ImportError, PermissionError, busy: report, keep listing
            entry["error"] = str(error) or type(error).__name__
        devices.append(entry)
    return devices
