"""Frame sources: one interface for every input (DESIGN.md "sources/").

``open_source(spec, **options)`` returns a ``FrameSource`` (a context manager and iterator of
``Frame``) for any of:

========================================  ==============================================
spec                                      source
========================================  ==============================================
``clip.mp4`` (avi, mkv, mov, webm, ...)   ``VideoFileSource``: ``start``, ``step``, ``threads``
``frames/`` or ``frames/%06d.png``        ``ImageSequenceSource``: ``fps``
``seq/`` with ``depth/`` + intrinsics     ``DepthSequenceSource``: ``depth_scale``,
(or a folder of 16-bit PNG / raw files)   ``invalid_value``, ``color``, ``sidecar``, ``size``
``take.oni``                              ``OniFileSource``: ``depth``, ``color``
``openni2:`` / ``openni2:URI``            ``OpenNI2DeviceSource`` on a ``LiveSource`` thread:
                                          ``depth``, ``color``, ``registration``, ``width``,
                                          ``height``, ``fps``
``/dev/video0``, ``v4l2:/dev/video0``,    ``V4L2Source`` on a ``LiveSource`` thread:
``v4l2:0``, ``0``                         ``width``, ``height``, ``fps``, ``pixel_format``
========================================  ==============================================

Live sources also take ``queue_size`` (default 2 frames). A missing file or device raises
``SourceError`` from ``open_source`` itself.
"""

from __future__ import annotations

import os
from pathlib import Path

from videomocap.errors import SourceError
from videomocap.sources.base import (
    CameraIntrinsics,
    DepthSidecar,
    Frame,
    FrameSource,
    LiveSource,
    depth_from_units,
    depth_to_units,
    read_sidecar,
)

__all__ = [
    "CameraIntrinsics",
    "DepthSidecar",
    "Frame",
    "FrameSource",
    "LiveSource",
    "SourceError",
    "depth_from_units",
    "depth_to_units",
    "list_devices",
    "open_source",
    "read_sidecar",
]


def open_source(spec: str | os.PathLike | int, **options) -> FrameSource:
    """Open a file, sequence or device as a ``FrameSource`` (see the module table for specs
    and options). ``depth=True`` forces a folder or pattern to be read as depth.

    Raises ``SourceError`` (an ``OSError``) naming the file or device when it is missing or
    cannot be opened, and ``TypeError`` for an option the source does not take.
    """
    from videomocap.sources.v4l2 import parse_v4l2_spec

    queue_size = options.pop("queue_size", 2)
    text = os.fspath(spec) if not isinstance(spec, int) else str(spec)
    if text.startswith("openni2:"):
        from videomocap.sources.openni2 import OpenNI2DeviceSource, parse_device_uri

        return LiveSource(OpenNI2DeviceSource(parse_device_uri(text), **options),
                          queue_size=queue_size)
    device = parse_v4l2_spec(spec if isinstance(spec, int) else text)
    if device is not None:
        from videomocap.sources.v4l2 import V4L2Source

        return LiveSource(V4L2Source(device, **options), queue_size=queue_size)
    path = Path(text)
    if "%" in path.name:
        return _open_sequence(text, options)
    if not path.exists():
        raise SourceError(f"{path}: no such file or folder")
    if path.is_dir():
        return _open_sequence(text, options)
    suffix = path.suffix.lower()
    if suffix == ".oni":
        from videomocap.sources.openni2 import OniFileSource

        return OniFileSource(path, **options)
    from videomocap.sources.images import IMAGE_EXTENSIONS, RAW_EXTENSIONS

    if suffix in IMAGE_EXTENSIONS + RAW_EXTENSIONS:
        raise SourceError(f"{path}: a single image; open its folder or a pattern such as "
                          f"{path.parent / ('%06d' + suffix)}")
    from videomocap.sources.video import VideoFileSource

    return VideoFileSource(path, **options)


def _open_sequence(spec: str, options: dict) -> FrameSource:
    from videomocap.sources.images import (
        DepthSequenceSource,
        ImageSequenceSource,
        is_depth_sequence,
    )

    depth = options.pop("depth", None)
    if depth is None:
        depth = is_depth_sequence(spec)
    if depth:
        return DepthSequenceSource(spec, **options)
    return ImageSequenceSource(spec, **options)


def list_devices() -> dict:
    """Cameras on this machine: ``{"v4l2": [...], "openni2": [...], "openni2_error": str|None}``
    (see ``v4l2.list_v4l2_devices`` and ``openni2.list_openni2_devices``)."""
    from videomocap.sources.openni2 import list_openni2_devices
    from videomocap.sources.v4l2 import list_v4l2_devices

    found: dict = {"v4l2": list_v4l2_devices(), "openni2": [], "openni2_error": None}
    try:
        found["openni2"] = list_openni2_devices()
    except SourceError as error:
        found["openni2_error"] = str(error)
    return found
