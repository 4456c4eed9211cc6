"""OpenNI2 cameras and ``.oni`` recordings through Debian's libOpenNI2 and the ``openni`` bindings.

The only module that imports ``openni``. ``OniFileSource`` plays a recording sequentially at
full speed (playback speed -1: one frame per read; OpenNI2's seek hangs, STACK.md section
3), pairing each depth frame with the colour frame nearest in time. ``OpenNI2DeviceSource``
reads a camera (``openni2:`` for the first, ``openni2:URI`` for one, ``openni2:Dummy`` for
libOpenNI2's fake camera); ``open_source`` runs it on a ``LiveSource`` thread.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from videomocap.errors import SourceError
from videomocap.sources.base import CameraIntrinsics, Frame, FrameSource, depth_from_units
from videomocap.sources.oni import NODE_TYPE_DEPTH, NODE_TYPE_IMAGE, repair_oni, scan_oni

APT_COMMAND = "sudo apt-get install -y libopenni2-0 libopenni2-dev"
LIBRARY_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib",
                "/usr/local/lib", "/lib")
FRAME_TIMEOUT_S = 3.0

# OniPixelFormat values (OniCEnums.h).
_DEPTH_SCALE = {100: 0.001, 101: 0.0001}  # DEPTH_1_MM, DEPTH_100_UM: metres per unit
_RGB888, _YUV422, _GRAY8, _GRAY16, _JPEG, _YUYV = 200, 201, 202, 203, 204, 205
_BYTES_PER_PIXEL = {100: 2, 101: 2, _GRAY16: 2, _RGB888: 3, _YUV422: 2, _YUYV: 2, _GRAY8: 1}


def load_openni2():
    """The initialised ``openni.openni2`` module; ``SourceError`` saying how to install what
    is missing (the ``openni`` package, or libOpenNI2 with the apt-get command).

    Looks for ``libOpenNI2.so`` in ``$VIDEOMOCAP_OPENNI2_LIB`` (colon-separated folders) when
    set, else in the usual system library folders.
    """
    try:
        from openni import openni2
    except ImportError as error:
        raise SourceError("OpenNI2: the Python bindings are missing: pip install "
                          "'videomocap[openni2]' (openni==2.3.0)") from error
    if openni2.is_initialized():
        return openni2
    override = os.environ.get("VIDEOMOCAP_OPENNI2_LIB")
    dirs = override.split(os.pathsep) if override else list(LIBRARY_DIRS)
    try:
        openni2.initialize(dirs)
    except Exception as error:  # InitializationError, or OSError from a broken library
        raise SourceError(f"OpenNI2: libOpenNI2.so not found or not loadable in "
                          f"{', '.join(dirs)}: install it with `{APT_COMMAND}`") from error
    return openni2


def list_openni2_devices() -> list[dict]:
    """Connected OpenNI2 devices: ``[{"uri", "name", "vendor", "usb_vendor_id",
    "usb_product_id"}]`` (libOpenNI2's Dummy device is never listed). ``SourceError`` when
    libOpenNI2 is missing."""
    openni2 = load_openni2()
    from openni import _openni2 as c_api

    devices = ctypes.POINTER(c_api.OniDeviceInfo)()
    count = ctypes.c_int()
    c_api.oniGetDeviceList(ctypes.byref(devices), ctypes.byref(count))
    try:
        found = [{"uri": devices[i].uri.decode(errors="replace"),
                  "name": devices[i].name.decode(errors="replace"),
                  "vendor": devices[i].vendor.decode(errors="replace"),
                  "usb_vendor_id": int(devices[i].usbVendorId),
                  "usb_product_id": int(devices[i].usbProductId)} for i in range(count.value)]
        return [d for d in found if not _is_recording(d["uri"])]
    finally:
        c_api.oniReleaseDeviceList(devices)
        del openni2


def _is_recording(uri: str | bytes) -> bool:
    # libOpenNI2 keeps every .oni it has played in its device list, as a device.
    text = os.fsdecode(uri)
    return text.lower().endswith(".oni") or os.path.isfile(text)


def _fov_intrinsics(stream, width: int, height: int) -> CameraIntrinsics | None:
    try:
        hfov, vfov = stream.get_horizontal_fov(), stream.get_vertical_fov()
    except Exception:  # OpenNIError: the driver has no field of view (e.g. the Dummy device)
        return None
    if not (0 < hfov < np.pi and 0 < vfov < np.pi):
        return None
    return CameraIntrinsics.from_fov(width, height, hfov, vfov)


def _mirroring(stream) -> bool:
    try:
        return bool(stream.get_mirroring_enabled())
    except Exception:  # not supported by this driver
        return False


def _format_value(pixel_format) -> int:
    return int(getattr(pixel_format, "value", pixel_format))


class _Stream:
    """One libOpenNI2 stream: reads a frame as a numpy array (copied, the frame released)."""

    def __init__(self, openni2, device, sensor, what: str, name: str):
        self.openni2 = openni2
        self.what = what
        self.name = name
        self.stream = device.create_stream(sensor)
        mode = self.stream.get_video_mode()
        self.width, self.height = int(mode.resolutionX), int(mode.resolutionY)
        self.fps = float(mode.fps) or None
        self.pixel_format = _format_value(mode.pixelFormat)
        self.unmirror = False
        self.started = False

    def start(self) -> None:
        self.stream.start()
        self.started = True

    def read(self, timeout: float = FRAME_TIMEOUT_S) -> tuple[np.ndarray, int]:
        """The next frame: ``(array, timestamp in microseconds)``; ``SourceError`` on timeout."""
        if self.openni2.wait_for_any_stream([self.stream], timeout) is None:
            raise SourceError(f"{self.name}: libOpenNI2 gave no {self.what} frame within "
                              f"{timeout:g} s")
        frame = self.stream.read_frame()
        try:
            # The stream's format and the buffer's size, not the frame's own fields: the Dummy
            # driver stamps the frames of a device opened a second time with the other
            # stream's video mode and stride.
            fmt = self.pixel_format
            h, w = int(frame.height), int(frame.width)
            raw = np.ctypeslib.as_array(frame.get_buffer_as_uint8())
            if fmt == _JPEG:
                image = cv2.imdecode(raw.copy(), cv2.IMREAD_COLOR)
                if image is None:
                    raise SourceError(f"{self.name}: corrupt JPEG {self.what} frame")
                image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            else:
                bpp = _BYTES_PER_PIXEL.get(fmt)
                if bpp is None:
                    raise SourceError(f"{self.name}: unsupported OpenNI2 pixel format {fmt} in "
                                      f"the {self.what} stream")
                if h * w * bpp > raw.size or raw.size % h:
                    h, w = self.height, self.width
                if h * w * bpp > raw.size or raw.size % h:
                    raise SourceError(f"{self.name}: {self.what} frame of {raw.size} bytes is "
                                      f"not {w}x{h} at {bpp} bytes a pixel")
                rows = raw.reshape(h, raw.size // h)[:, :w * bpp]
                if fmt in _DEPTH_SCALE or fmt == _GRAY16:
                    image = rows.copy().view("<u2").astype(np.uint16)
                elif fmt == _RGB888:
                    image = rows.reshape(h, w, 3).copy()
                elif fmt == _GRAY8:
                    image = np.repeat(rows[:, :, None], 3, axis=2)
                else:
                    code = cv2.COLOR_YUV2RGB_UYVY if fmt == _YUV422 else cv2.COLOR_YUV2RGB_YUYV
                    image = cv2.cvtColor(np.ascontiguousarray(rows).reshape(h, w, 2), code)
            timestamp = int(frame.timestamp)
        finally:
            frame.close()
        if self.unmirror:
            image = np.ascontiguousarray(image[:, ::-1])
        return image, timestamp

    def stop(self) -> None:
        if self.started:
            self.stream.stop()
            self.started = False

    def close(self) -> None:
        self.stop()
        self.stream.close()


class _OpenNI2Source(FrameSource):
    """What device and file sources share: opening streams, converting frames, closing."""

    def _open_streams(self, openni2, device, depth: bool, color: bool) -> None:
        self.device = device
        self._depth = self._color = None
        if depth and device.has_sensor(openni2.SENSOR_DEPTH):
            self._depth = _Stream(openni2, device, openni2.SENSOR_DEPTH, "depth", self.name)
            scale = _DEPTH_SCALE.get(self._depth.pixel_format)
            if scale is None:
                raise SourceError(f"{self.name}: depth pixel format {self._depth.pixel_format} "
                                  "is not millimetres or 100 micrometres")
            self.depth_scale = scale
        if color and device.has_sensor(openni2.SENSOR_COLOR):
            self._color = _Stream(openni2, device, openni2.SENSOR_COLOR, "colour", self.name)
        if self._depth is None and self._color is None:
            raise SourceError(f"{self.name}: no depth or colour stream "
                              f"(asked for depth={depth}, colour={color})")
        self.has_depth = self._depth is not None
        self.has_color = self._color is not None
        primary = self._color if self._color is not None else self._depth
        self.width, self.height = primary.width, primary.height
        self.fps = (self._depth or self._color).fps

    def _depth_metres(self, units: np.ndarray) -> np.ndarray:
        return depth_from_units(units, self.depth_scale, 0)

    _settle_s = 0.0

    def _release(self) -> None:
        streams = [s for s in (getattr(self, "_depth", None), getattr(self, "_color", None))
                   if s is not None]
        for stream in streams:
            stream.stop()
        if streams and self._settle_s:
            # Stop every stream, let the driver's threads see it, then destroy: the Dummy
            # driver crashes the process when one stream is destroyed while another runs, and
            # the file player may still be handing over the frame after the last one read.
            time.sleep(self._settle_s)
        for stream in streams:
            stream.close()
        device = getattr(self, "device", None)
        if device is not None:
            device.close()
        temp = getattr(self, "_temp_dir", None)
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)


class OniFileSource(_OpenNI2Source):
    """Play an ``.oni`` recording through libOpenNI2, every frame, in order, at full speed.

    ``depth``/``color``: which streams to read when present. Frames follow the depth stream
    (colour alone when there is no depth), each with the colour frame nearest in time.
    Intrinsics come from the recorded field of view; a stream recorded mirrored is flipped
    back. A damaged file (cut short, bad records) plays up to the damage, from a repaired copy
    in a temporary folder, and then raises ``SourceError`` saying what was wrong.
    """

    _settle_s = 0.02

    def __init__(self, path: str | os.PathLike, *, depth: bool = True, color: bool = True):
        super().__init__()
        path = Path(path)
        self.name = str(path)
        if path.is_dir():
            raise SourceError(f"{path}: is a folder, not an .oni recording")
        info = scan_oni(path)  # SourceError for a missing or non-.oni file
        self.damage = info.damage
        openni2 = load_openni2()
        play = path
        self._temp_dir = None
        if info.damage is not None:
            self._temp_dir = tempfile.mkdtemp(prefix="videomocap-oni-")
            play = repair_oni(info, Path(self._temp_dir) / "repaired.oni")
        # libOpenNI2 refused an intact file once in ~40 test runs (ONI_STATUS_ERROR, no
        # message; not reproduced in 750 direct opens): try twice more before giving up.
        for attempt in range(3):
            try:
                device = openni2.Device.open_file(os.fsencode(play))
                break
            except Exception as error:
                if attempt < 2:
                    time.sleep(0.05)
                    continue
                if self._temp_dir:
                    shutil.rmtree(self._temp_dir, ignore_errors=True)
                raise SourceError(f"{path}: libOpenNI2 cannot open the recording "
                                  f"({info.damage or error})") from error
        try:
            device.playback.set_speed(-1.0)  # one frame per read: sequential, no drops
            # Repeat on, although frames are read only once (the plan above counts them):
            # at the end of a non-repeating file the player thread spins over its stream list
            # without a lock, and destroying a stream then crashes it (1 close in ~500, seen
            # with gdb in PlayerDevice::MainLoop). Repeating, it waits for the next read.
            device.playback.set_repeat_enabled(True)
            self._open_streams(openni2, device, depth, color)
            used = {}
            if self._depth is not None:
                used[NODE_TYPE_DEPTH] = self._depth
            if self._color is not None:
                used[NODE_TYPE_IMAGE] = self._color
            node_of = {s.node_id: s.node_type for s in info.streams if s.node_type in used}
            for stream in used.values():
                stream.unmirror = _mirroring(stream.stream)
            self._plan = [(node_of[n], ts) for n, ts in info.data if n in node_of]
            primary = NODE_TYPE_DEPTH if self._depth is not None else NODE_TYPE_IMAGE
            self._primary = primary
            primary_ts = np.array([ts for t, ts in self._plan if t == primary], np.int64)
            color_ts = np.array([ts for t, ts in self._plan if t == NODE_TYPE_IMAGE], np.int64)
            self.frame_count = len(primary_ts)
            self._partner = None
            if primary == NODE_TYPE_DEPTH and self._color is not None and len(color_ts):
                # The colour frame nearest in time to each depth frame.
                right = np.clip(np.searchsorted(color_ts, primary_ts), 0, len(color_ts) - 1)
                left = np.clip(right - 1, 0, len(color_ts) - 1)
                nearer_left = np.abs(color_ts[left] - primary_ts) <= np.abs(color_ts[right] -
                                                                             primary_ts)
                self._partner = np.where(nearer_left, left, right)
            self._t0 = int(primary_ts[0]) if len(primary_ts) else 0
            ref = self._color if self._color is not None else self._depth
            # Centred intrinsics from the field of view: un-mirroring leaves them unchanged.
            self.intrinsics = _fov_intrinsics(ref.stream, ref.width, ref.height)
            for stream in used.values():
                stream.start()
        except BaseException:
            self.close()
            raise
        self._frames = self._play()

    def _play(self):
        colors: dict[int, np.ndarray] = {}
        pending: list[tuple[int, np.ndarray | None, int]] = []  # (ordinal, depth units, ts)
        counts = {NODE_TYPE_DEPTH: 0, NODE_TYPE_IMAGE: 0}
        emitted = 0
        for node_type, _ts in self._plan:
            stream = self._depth if node_type == NODE_TYPE_DEPTH else self._color
            image, ts = stream.read()
            ordinal = counts[node_type]
            counts[node_type] += 1
            if node_type == NODE_TYPE_IMAGE and self._primary == NODE_TYPE_DEPTH:
                colors[ordinal] = image
            else:
                pending.append((ordinal, image, ts))
            while pending:
                k, image_k, ts_k = pending[0]
                if self._primary == NODE_TYPE_IMAGE:
                    frame = Frame(emitted, (ts_k - self._t0) / 1e6, color=image_k,
                                  intrinsics=self.intrinsics)
                else:
                    partner = None if self._partner is None else int(self._partner[k])
                    if partner is not None and partner >= counts[NODE_TYPE_IMAGE]:
                        break  # its colour frame is still ahead in the file
                    color = None if partner is None else colors.get(partner)
                    frame = Frame(emitted, (ts_k - self._t0) / 1e6, color=color,
                                  depth=self._depth_metres(image_k), intrinsics=self.intrinsics)
                    if partner is not None:
                        for old in [c for c in colors if c < partner]:
                            del colors[old]
                pending.pop(0)
                emitted += 1
                yield frame
        if self.damage is not None:
            raise SourceError(f"{self.name}: the recording is damaged ({self.damage}); "
                              f"the {emitted} frames before the damage were delivered")

    def _read(self) -> Frame | None:
        return next(self._frames, None)


def parse_device_uri(spec: str) -> str | None:
    """``openni2:`` -> None (the first device); ``openni2:URI`` -> ``URI``."""
    uri = spec.split(":", 1)[1] if ":" in spec else ""
    return uri or None


class OpenNI2DeviceSource(_OpenNI2Source):
    """Frames from an OpenNI2 camera (read in the calling thread; ``open_source`` puts it on a
    ``LiveSource`` thread).

    ``uri``: the device URI, None for the first one found. ``depth``/``color``: streams to
    open when the device has them. ``registration``: register depth to colour when the device
    supports it (then the frame's intrinsics are the colour camera's). ``width``, ``height``,
    ``fps``: a video mode to ask for on both streams (the device's default when None).
    Mirroring is switched off where the driver allows, so frames follow the camera frame.
    """

    live = True
    _settle_s = 0.2

    def __init__(self, uri: str | None = None, *, depth: bool = True, color: bool = True,
                 registration: bool = True, width: int | None = None,
                 height: int | None = None, fps: int | None = None):
        super().__init__()
        openni2 = load_openni2()
        if uri is None:
            uris = [u for u in openni2.Device.enumerate_uris() if not _is_recording(u)]
            if not uris:
                raise SourceError("openni2: no OpenNI2 device found (libOpenNI2 enumerated "
                                  "none: is the camera plugged in, powered, and readable by "
                                  "this user?)")
            uri = uris[0].decode() if isinstance(uris[0], bytes) else uris[0]
        self.name = f"openni2:{uri}"
        try:
            device = openni2.Device(uri.encode() if isinstance(uri, str) else uri)
        except Exception as error:
            raise SourceError(f"{self.name}: libOpenNI2 cannot open the device ({error}): not "
                              "connected, busy in another program, or no permission") from error
        try:
            self._open_streams(openni2, device, depth, color)
            for stream in (self._depth, self._color):
                if stream is None:
                    continue
                if width or height or fps:
                    mode = stream.stream.get_video_mode()
                    mode.resolutionX = width or mode.resolutionX
                    mode.resolutionY = height or mode.resolutionY
                    mode.fps = fps or mode.fps
                    try:
                        stream.stream.set_video_mode(mode)
                    except Exception as error:
                        raise SourceError(f"{self.name}: the {stream.what} stream refuses mode "
                                          f"{mode.resolutionX}x{mode.resolutionY} at "
                                          f"{mode.fps} fps ({error})") from error
                    stream.width, stream.height = int(mode.resolutionX), int(mode.resolutionY)
                    stream.fps = float(mode.fps)
                    stream.pixel_format = _format_value(mode.pixelFormat)
                try:
                    stream.stream.set_mirroring_enabled(False)
                except Exception:  # the driver has no mirroring switch: frames are as they come
                    stream.unmirror = _mirroring(stream.stream)
            self.registered = False
            if registration and self._depth is not None and self._color is not None:
                mode = openni2.IMAGE_REGISTRATION_DEPTH_TO_COLOR
                if device.is_image_registration_mode_supported(mode):
                    device.set_image_registration_mode(mode)
                    self.registered = True
                try:
                    device.set_depth_color_sync_enabled(True)
                except Exception:  # not every driver can sync the two streams
                    pass
            primary = self._color if self._color is not None else self._depth
            self.width, self.height = primary.width, primary.height
            self.fps = (self._depth or self._color).fps
            ref = self._color if (self.registered or self._depth is None) else self._depth
            self.intrinsics = _fov_intrinsics(ref.stream, ref.width, ref.height)
            for stream in (self._depth, self._color):
                if stream is not None:
                    stream.start()
        except BaseException:
            self.close()
            raise
        self._t0: int | None = None
        self._index = 0

    def _read(self) -> Frame | None:
        depth = color = None
        ts = None
        if self._depth is not None:
            units, ts = self._depth.read()
            depth = self._depth_metres(units)
        if self._color is not None:
            color, color_ts = self._color.read()
            ts = color_ts if ts is None else ts
        if self._t0 is None:
            self._t0 = ts
        frame = Frame(self._index, (ts - self._t0) / 1e6, color=color, depth=depth,
                      intrinsics=self.intrinsics)
        self._index += 1
        return frame
