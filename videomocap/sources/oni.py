"""The OpenNI ``.oni`` recording format: a writer, and a structural scan (no libOpenNI2 needed).

``OniWriter`` writes uncompressed depth (``uint16`` millimetres) and colour (RGB888) streams
in the record layout that Debian's libOpenNI2 2.2 plays back (STACK.md section 3, verified
against OpenNI2's ``Source/Drivers/OniFile``); ``scan_oni`` walks a file's records to count
complete frames and find damage, so a player never waits for frames that are not there.
Playback itself goes through libOpenNI2 (``videomocap.sources.openni2``).

Layout (little-endian, packed): a 24-byte file header (``NI10``, version 1.0.1.0, max
timestamp, max node id), then records, each a 28-byte header (magic ``NIR\\0``, type, node
id, fields size including the header, payload size, undo position) followed by its fields
and payload. Per node: NODE_ADDED, its properties, STATE_READY, DATA_BEGIN; then NEW_DATA
records (timestamp in microseconds, frame id from 1, raw pixels); at the end NODE_REMOVED,
SEEK_TABLE and one END record. NODE_ADDED's frame count, timestamps and seek-table position
are placeholders until ``close`` patches them in place.
"""

from __future__ import annotations

import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from videomocap.errors import SourceError

MAGIC_FILE = b"NI10"
MAGIC_RECORD = 0x0052494E  # "NIR\0"
FILE_HEADER = struct.Struct("<4sBBHIQI")  # magic, version major/minor/maintenance/build, max ts, max node id
RECORD_HEADER = struct.Struct("<IIIIIQ")  # magic, type, node id, fields size, payload size, undo pos
SEEK_ENTRY = struct.Struct("<QIQ")  # timestamp, configuration id, record offset

# Record types (OpenNI2 Source/Drivers/OniFile/DataRecords.h).
INT_PROPERTY = 0x03
REAL_PROPERTY = 0x04
STRING_PROPERTY = 0x05
GENERAL_PROPERTY = 0x06
NODE_REMOVED = 0x07
NODE_DATA_BEGIN = 0x08
NODE_STATE_READY = 0x09
NEW_DATA = 0x0A
END = 0x0B
NODE_ADDED_1_0_0_5 = 0x0C
NODE_ADDED = 0x0D
SEEK_TABLE = 0x0E
NODE_ADDED_1_0_0_4 = 0x02

NODE_TYPE_DEPTH = 2
NODE_TYPE_IMAGE = 3
NODE_TYPE_IR = 5

_U32_MAX = 0xFFFFFFFF
_U64_MAX = 0xFFFFFFFFFFFFFFFF

# OniPixelFormat / XnPixelFormat values and XnSupportedPixelFormats bits.
_ONI_DEPTH_1_MM = 100
_ONI_RGB888 = 200
_XN_PIXEL_RGB24 = 1
_XN_PIXEL_GRAY16 = 4
_XN_SUPPORTS_RGB24 = 1 << 0
_XN_SUPPORTS_GRAY16 = 1 << 3


@dataclass
class _Node:
    node_id: int
    name: str
    node_type: int
    width: int
    height: int
    channels: int
    added_at: int = 0
    last_property_at: dict[str, int] = field(default_factory=dict)
    last_data_at: int = 0
    frames: int = 0
    min_ts: int = 0
    max_ts: int = 0
    seek: list[tuple[int, int]] = field(default_factory=list)  # (timestamp, offset) per frame


class OniWriter:
    """Write depth and/or colour frames to an ``.oni`` file that libOpenNI2 plays back.

    ``OniWriter(path, depth_size=(W, H), color_size=(W, H), fps=30, fov=(h, v))`` opens a
    temporary file beside ``path``; ``write(timestamp_us, depth=..., color=...)`` appends one
    frame per stream given (depth ``(H, W) uint16`` millimetres, colour ``(H, W, 3) uint8``
    RGB); ``close()`` writes the trailer and seek tables, patches the headers and renames the
    file into place (so a reader never sees a half-written recording). Also a context manager;
    leaving it on an exception still closes, keeping every frame written.

    ``fov`` is the horizontal and vertical field of view in radians, stored as ``xnFOV`` (the
    player's source of ``get_horizontal_fov``). ``max_depth_mm`` is stored as
    ``xnDeviceMaxDepth``. Frames are stored uncompressed (codec ``NONE``): 2 bytes a depth pixel,
    3 a colour pixel.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        depth_size: tuple[int, int] | None = None,
        color_size: tuple[int, int] | None = None,
        fps: int = 30,
        fov: tuple[float, float] = (1.0145, 0.7898),
        max_depth_mm: int = 10000,
    ):
        if depth_size is None and color_size is None:
            raise ValueError("OniWriter needs a depth_size, a color_size or both")
        self.path = Path(path)
        self.fps = int(fps)
        self.fov = (float(fov[0]), float(fov[1]))
        self.max_depth_mm = int(max_depth_mm)
        self._nodes: dict[str, _Node] = {}
        if depth_size is not None:
            self._nodes["depth"] = _Node(1, "Depth", NODE_TYPE_DEPTH, *map(int, depth_size), 1)
        if color_size is not None:
            node_id = len(self._nodes) + 1
            self._nodes["color"] = _Node(node_id, "Image", NODE_TYPE_IMAGE, *map(int, color_size), 3)
        fd, temp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        self._temp = Path(temp)
        self._file: BinaryIO | None = os.fdopen(fd, "w+b")
        self._file.write(FILE_HEADER.pack(MAGIC_FILE, 1, 0, 1, 0, _U64_MAX, len(self._nodes)))
        for node in self._nodes.values():
            self._write_node_header(node)
        # The player reads records up to the first DATA_BEGIN when the file is opened, and only
        # nodes added before it become sensors (PlayerNode::ProcessUntilFirstData).
        for node in self._nodes.values():
            self._record(NODE_DATA_BEGIN, node.node_id, struct.pack("<IQ", _U32_MAX, _U64_MAX))

    # -- records -------------------------------------------------------------------------

    def _record(self, kind: int, node_id: int, fields: bytes = b"", payload: bytes | memoryview = b"",
                undo: int = 0) -> int:
        assert self._file is not None
        offset = self._file.tell()
        header = RECORD_HEADER.pack(MAGIC_RECORD, kind, node_id, RECORD_HEADER.size + len(fields),
                                    len(payload), undo)
        self._file.write(header + fields)
        if len(payload):
            self._file.write(payload)
        return offset

    @staticmethod
    def _string(text: str) -> bytes:
        raw = text.encode("ascii") + b"\0"
        return struct.pack("<I", len(raw)) + raw

    def _property(self, node: _Node, kind: int, name: str, value: bytes) -> None:
        fields = self._string(name) + struct.pack("<I", len(value)) + value
        undo = node.last_property_at.get(name, 0)
        node.last_property_at[name] = self._record(kind, node.node_id, fields, undo=undo)

    def _int(self, node: _Node, name: str, value: int) -> None:
        self._property(node, INT_PROPERTY, name, struct.pack("<Q", value))

    def _general(self, node: _Node, name: str, value: bytes) -> None:
        self._property(node, GENERAL_PROPERTY, name, value)

    def _node_added_fields(self, node: _Node, frames: int, min_ts: int, max_ts: int,
                           seek_pos: int) -> bytes:
        return (self._string(node.name) + struct.pack("<I4sIQQQ", node.node_type, b"NONE", frames,
                                                      min_ts, max_ts, seek_pos))

    def _write_node_header(self, node: _Node) -> None:
        # Placeholders (frames u32 max, max timestamp u64 max) are patched at close.
        node.added_at = self._record(NODE_ADDED, node.node_id,
                                     self._node_added_fields(node, _U32_MAX, 0, _U64_MAX, 0))
        depth = node.node_type == NODE_TYPE_DEPTH
        mode = struct.pack("<III", node.width, node.height, self.fps)
        self._int(node, "oniRequiredFrameSize", node.width * node.height * (2 if depth else 3))
        self._int(node, "xnIsGenerating", 1)
        if depth:
            self._int(node, "xnDeviceMaxDepth", self.max_depth_mm)  # the 16zT codec needs it
        self._int(node, "xnSupportedMapOutputModesCount", 1)
        self._general(node, "xnSupportedMapOutputModes", mode)
        self._general(node, "xnMapOutputMode", mode)
        supported = _XN_SUPPORTS_GRAY16 if depth else _XN_SUPPORTS_RGB24
        self._general(node, "xnSupportedPixelFormats", struct.pack("<I", supported))
        self._int(node, "xnPixelFormat", _XN_PIXEL_GRAY16 if depth else _XN_PIXEL_RGB24)
        self._int(node, "oniPixelFormat", _ONI_DEPTH_1_MM if depth else _ONI_RGB888)
        self._general(node, "xnFOV", struct.pack("<dd", *self.fov))
        self._int(node, "Cropping", 1)
        # Without an xnCropping record the player drops every frame (PlayerStream.cpp).
        self._general(node, "xnCropping", struct.pack("<iHHHH", 0, 0, 0, 0, 0))
        self._int(node, "Mirror", 1)
        self._int(node, "xnMirror", 0)
        self._record(NODE_STATE_READY, node.node_id)

    # -- frames --------------------------------------------------------------------------

    @property
    def frames_written(self) -> int:
        """Frames written so far (the most over the streams)."""
        return max(node.frames for node in self._nodes.values())

    def write(self, timestamp_us: int, *, depth: np.ndarray | None = None,
              color: np.ndarray | None = None) -> None:
        """Append one frame: ``depth (H, W) uint16`` mm and/or ``color (H, W, 3) uint8`` RGB.

        ``timestamp_us`` is the frame's time in microseconds (non-decreasing; OpenNI devices
        count from their start). Raises ``ValueError`` for a stream the writer was not opened
        with, or an array of the wrong shape or dtype.
        """
        if self._file is None:
            raise ValueError(f"{self.path}: writer is closed")
        if not 0 <= int(timestamp_us) < _U64_MAX:
            raise ValueError(f"{self.path}: timestamp {timestamp_us} us is out of range")
        for key, image in (("depth", depth), ("color", color)):
            if image is None:
                continue
            node = self._nodes.get(key)
            if node is None:
                raise ValueError(f"{self.path}: writer has no {key} stream")
            shape = (node.height, node.width) if node.channels == 1 else (node.height, node.width, 3)
            dtype = np.dtype("<u2") if key == "depth" else np.dtype(np.uint8)
            if image.shape != shape or image.dtype.kind != dtype.kind or image.dtype.itemsize != dtype.itemsize:
                raise ValueError(f"{self.path}: {key} frame must be {shape} {dtype}, got "
                                 f"{image.shape} {image.dtype}")
            data = np.ascontiguousarray(image, dtype=dtype)
            node.frames += 1
            ts = int(timestamp_us)
            if node.frames == 1:
                node.min_ts = ts
            node.max_ts = max(node.max_ts, ts)
            fields = struct.pack("<QI", ts, node.frames)
            offset = self._record(NEW_DATA, node.node_id, fields, memoryview(data).cast("B"),
                                  undo=node.last_data_at)
            node.last_data_at = offset
            node.seek.append((ts, offset))

    # -- closing -------------------------------------------------------------------------

    def close(self) -> Path:
        """Finish the file (trailer, seek tables, patched headers) and move it to ``path``."""
        if self._file is None:
            return self.path
        f = self._file
        try:
            seek_positions = {}
            for key, node in self._nodes.items():
                self._record(NODE_REMOVED, node.node_id, undo=node.added_at)
                table = SEEK_ENTRY.pack(0, 0, 0) + b"".join(
                    SEEK_ENTRY.pack(ts, 0, offset) for ts, offset in node.seek)
                seek_positions[key] = self._record(SEEK_TABLE, node.node_id, payload=table)
            self._record(END, 0)
            max_ts = max(node.max_ts for node in self._nodes.values())
            for key, node in self._nodes.items():
                f.seek(node.added_at + RECORD_HEADER.size)
                f.write(self._node_added_fields(node, node.frames, node.min_ts, node.max_ts,
                                                seek_positions[key]))
            f.seek(0)
            f.write(FILE_HEADER.pack(MAGIC_FILE, 1, 0, 1, 0, max_ts, len(self._nodes)))
            f.flush()
            os.fsync(f.fileno())
        finally:
            f.close()
            self._file = None
        os.replace(self._temp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the recording: close and delete the temporary file, leaving ``path`` untouched."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._temp.unlink(missing_ok=True)

    def __enter__(self) -> OniWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- scanning ------------------------------------------------------------------------------


@dataclass(frozen=True)
class OniStream:
    """One stream of an ``.oni`` file as its records describe it."""

    node_id: int
    name: str
    node_type: int
    codec: str
    declared_frames: int
    frames: int  # complete NEW_DATA records found
    width: int | None
    height: int | None
    fps: int | None


@dataclass(frozen=True)
class OniInfo:
    """What ``scan_oni`` found: the streams, the damage if any (``None`` when intact), and
    for repair and playback planning: ``data`` (node id, timestamp in microseconds) of every
    complete NEW_DATA record in file order, ``node_added_at`` (node id -> NODE_ADDED offset)
    and ``intact_end`` (the byte after the last complete record)."""

    path: Path
    streams: tuple[OniStream, ...]
    damage: str | None
    data: tuple[tuple[int, int], ...] = ()
    node_added_at: dict[int, int] = field(default_factory=dict)
    intact_end: int = FILE_HEADER.size

    def stream(self, node_type: int) -> OniStream | None:
        """The first stream of ``node_type`` (``NODE_TYPE_DEPTH``, ``NODE_TYPE_IMAGE``)."""
        return next((s for s in self.streams if s.node_type == node_type), None)


def scan_oni(path: str | os.PathLike) -> OniInfo:
    """Walk the records of an ``.oni`` file without decoding frames.

    Returns an ``OniInfo``: each stream's node, codec, declared and complete frame counts and
    map output mode, and ``damage`` describing where the records stop making sense (a
    truncated record, a bad magic, a missing END record), or ``None``. Raises ``SourceError``
    if the file is missing or is not an ``.oni`` file at all.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as error:
        raise SourceError(f"{path}: cannot open .oni recording ({error.strerror})") from error
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(FILE_HEADER.size)
        if len(head) < FILE_HEADER.size or head[:4] != MAGIC_FILE:
            raise SourceError(f"{path}: not an OpenNI recording (no NI10 header)")
        nodes: dict[int, dict] = {}
        data: list[tuple[int, int]] = []
        added_at: dict[int, int] = {}
        damage = None
        offset = FILE_HEADER.size
        ended = False
        while offset < size:
            f.seek(offset)
            raw = f.read(RECORD_HEADER.size)
            if len(raw) < RECORD_HEADER.size:
                damage = f"truncated record header at byte {offset}"
                break
            magic, kind, node_id, fields_size, payload_size, _undo = RECORD_HEADER.unpack(raw)
            if magic != MAGIC_RECORD or fields_size < RECORD_HEADER.size:
                damage = f"corrupt record at byte {offset}"
                break
            end = offset + fields_size + payload_size
            if end > size:
                damage = f"truncated record at byte {offset} (needs {end - size} more bytes)"
                break
            fields = f.read(fields_size - RECORD_HEADER.size)
            if kind in (NODE_ADDED, NODE_ADDED_1_0_0_5, NODE_ADDED_1_0_0_4):
                (length,) = struct.unpack_from("<I", fields)
                name = fields[4:4 + length].rstrip(b"\0").decode("ascii", "replace")
                node_type, codec = struct.unpack_from("<I4s", fields, 4 + length)
                declared = None
                if kind != NODE_ADDED_1_0_0_4:
                    (declared,) = struct.unpack_from("<I", fields, 12 + length)
                added_at[node_id] = offset
                nodes[node_id] = {"name": name, "type": node_type,
                                  "codec": codec.decode("ascii", "replace"), "declared": declared,
                                  "frames": 0, "mode": (None, None, None)}
            elif kind == GENERAL_PROPERTY and node_id in nodes:
                (length,) = struct.unpack_from("<I", fields)
                name = fields[4:4 + length].rstrip(b"\0")
                if name == b"xnMapOutputMode":
                    nodes[node_id]["mode"] = struct.unpack_from("<III", fields, 8 + length)
            elif kind == NEW_DATA and node_id in nodes:
                nodes[node_id]["frames"] += 1
                data.append((node_id, struct.unpack_from("<Q", fields)[0]))
            elif kind == END:
                ended = True
                offset = end
                break
            offset = end
        if damage is None and not ended:
            damage = f"no END record (file ends at byte {size})"
    streams = tuple(
        OniStream(node_id, n["name"], n["type"], n["codec"],
                  n["frames"] if n["declared"] in (None, _U32_MAX) else n["declared"],
                  n["frames"], *n["mode"])
        for node_id, n in sorted(nodes.items()))
    for s in streams:
        if damage is None and s.frames < s.declared_frames:
            damage = f"stream {s.name} declares {s.declared_frames} frames, holds {s.frames}"
    return OniInfo(path, streams, damage, tuple(data), added_at, offset)


def repair_oni(info: OniInfo, dest: str | os.PathLike) -> Path:
    """Write to ``dest`` the intact part of a damaged recording that ``scan_oni`` described:
    its records up to the last complete one, each stream's NODE_ADDED patched to the frames
    that remain (and no seek table, whose offsets the damage may have cut), and an END record.
    libOpenNI2 refuses to open a truncated file at all, but plays this copy.
    """
    dest = Path(dest)
    counts: dict[int, int] = {}
    max_ts: dict[int, int] = {}
    for node_id, ts in info.data:
        counts[node_id] = counts.get(node_id, 0) + 1
        max_ts[node_id] = max(max_ts.get(node_id, 0), ts)
    with open(info.path, "rb") as src, open(dest, "wb") as out:
        body = bytearray(src.read(info.intact_end))
        for node_id, offset in info.node_added_at.items():
            kind = RECORD_HEADER.unpack_from(body, offset)[1]
            if kind == NODE_ADDED_1_0_0_4:
                continue
            (length,) = struct.unpack_from("<I", body, offset + RECORD_HEADER.size)
            at = offset + RECORD_HEADER.size + 4 + length + 8  # after name, type and codec
            struct.pack_into("<I", body, at, counts.get(node_id, 0))
            if kind == NODE_ADDED:
                struct.pack_into("<Q", body, at + 4 + 8, max_ts.get(node_id, 0))
                struct.pack_into("<Q", body, at + 4 + 16, 0)
        out.write(body)
        out.write(RECORD_HEADER.pack(MAGIC_RECORD, END, 0, RECORD_HEADER.size, 0, 0))
    return dest
