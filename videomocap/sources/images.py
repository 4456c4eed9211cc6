"""Image sequences: colour frames (png/jpg) and depth frames (16-bit PNG or raw uint16).

A sequence is a folder (its images in natural name order) or a printf pattern such as
``frames/%06d.png`` (the files whose number fits, in number order). A depth sequence reads
its intrinsics and depth encoding from an ``intrinsics.json`` sidecar beside the frames
folder (DESIGN.md "depth sequence sidecar"; the layout of ``../shared/data/real/depth``) and
un-mirrors frames whose sidecar says ``"mirrored": true``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from videomocap.errors import SourceError
from videomocap.sources.base import (
    CameraIntrinsics,
    DepthSidecar,
    Frame,
    FrameSource,
    check_exists,
    depth_from_units,
    read_sidecar,
)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
RAW_EXTENSIONS = (".raw", ".bin", ".u16")
SIDECAR = "intrinsics.json"

_PRINTF = re.compile(r"%(0?)(\d*)d")


def _natural_key(name: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def list_sequence(spec: str | os.PathLike, extensions: tuple[str, ...] = IMAGE_EXTENSIONS
                  ) -> list[Path]:
    """The files of a sequence: a folder (natural order) or a printf pattern (number order).

    Raises ``SourceError`` when the folder is missing or holds no file with one of
    ``extensions``, or when nothing matches the pattern.
    """
    text = os.fspath(spec)
    match = _PRINTF.search(Path(text).name)
    if match:
        folder = Path(text).parent
        check_exists(folder, "the folder of an image-sequence pattern")
        name = Path(text).name
        regex = re.compile(re.escape(name[:match.start()]) + r"(\d+)" + re.escape(name[match.end():]))
        width = int(match.group(2) or 0)
        numbered = []
        for entry in folder.iterdir():
            m = regex.fullmatch(entry.name)
            if m and (not match.group(1) or len(m.group(1)) >= width):
                numbered.append((int(m.group(1)), entry))
        if not numbered:
            raise SourceError(f"{text}: no file matches the pattern")
        return [p for _, p in sorted(numbered)]
    folder = Path(text)
    check_exists(folder, "an image-sequence folder")
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in extensions and p.is_file()),
                   key=lambda p: _natural_key(p.name))
    if not files:
        raise SourceError(f"{folder}: no {'/'.join(e[1:] for e in extensions)} files in the folder")
    return files


def _read_image(path: Path, flags: int) -> np.ndarray:
    image = cv2.imread(str(path), flags)
    if image is None:
        raise SourceError(f"{path}: cannot read the image (missing, unreadable or corrupt)")
    return image


class ImageSequenceSource(FrameSource):
    """Colour frames from a folder or a printf pattern of png/jpg images.

    ``fps``: the rate to stamp frames with (image files carry none), default 30. Frames are
    ``(H, W, 3) uint8`` RGB (greyscale images are repeated to three channels); every image
    must have the first one's size, else ``SourceError`` names the file.
    """

    has_color = True

    def __init__(self, spec: str | os.PathLike, *, fps: float = 30.0,
                 intrinsics: CameraIntrinsics | None = None):
        super().__init__()
        self.name = os.fspath(spec)
        self.files = list_sequence(spec)
        self.fps = float(fps)
        self.frame_count = len(self.files)
        first = _read_image(self.files[0], cv2.IMREAD_COLOR)
        self.height, self.width = first.shape[:2]
        self.intrinsics = intrinsics
        self._position = 0

    def _read(self) -> Frame | None:
        if self._position >= len(self.files):
            return None
        path = self.files[self._position]
        bgr = _read_image(path, cv2.IMREAD_COLOR)
        if bgr.shape[:2] != (self.height, self.width):
            raise SourceError(f"{path}: image is {bgr.shape[1]}x{bgr.shape[0]}, the sequence "
                              f"is {self.width}x{self.height}")
        index = self._position
        self._position += 1
        return Frame(index, index / self.fps, color=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                     intrinsics=self.intrinsics)


def find_sidecar(frames_folder: Path) -> Path | None:
    """``intrinsics.json`` in the frames folder, else beside it (in its parent), else None."""
    for candidate in (frames_folder / SIDECAR, frames_folder.parent / SIDECAR):
        if candidate.is_file():
            return candidate
    return None


class DepthSequenceSource(FrameSource):
    """Depth frames from 16-bit PNGs or raw little-endian uint16 files, with a sidecar.

    ``spec``: a sequence folder holding ``depth/`` (and optionally ``color/``) with
    ``intrinsics.json``, a frames folder, or a printf pattern. ``sidecar``: the sidecar path
    (default: found beside the frames). ``depth_scale``: metres per stored unit, overriding the
    sidecar's ``depth_scale_m_per_unit`` (default 0.001, i.e. millimetres; UR Fall's PNGs use
    6.0/65535). ``invalid_value``: the stored "no reading" (default the sidecar's, else 0).
    ``color``: a colour sequence (folder or pattern) paired frame by frame, default the
    sequence folder's ``color/`` when it exists. ``size``: ``(W, H)`` of raw files when there
    is no sidecar. Depth is ``(H, W) float32`` metres with NaN for no reading; frames whose
    sidecar says ``mirrored`` are flipped back (with ``cx -> W-1-cx``).
    """

    has_depth = True

    def __init__(self, spec: str | os.PathLike, *, sidecar: str | os.PathLike | None = None,
                 depth_scale: float | None = None, invalid_value: int | None = None,
                 color: str | os.PathLike | None = None, fps: float | None = None,
                 size: tuple[int, int] | None = None):
        super().__init__()
        self.name = os.fspath(spec)
        root = Path(spec)
        frames: str | os.PathLike = spec
        if root.is_dir() and (root / "depth").is_dir():
            frames = root / "depth"
            if color is None and (root / "color").is_dir():
                color = root / "color"
        self.files = list_sequence(frames, IMAGE_EXTENSIONS + RAW_EXTENSIONS)
        folder = self.files[0].parent
        sidecar_path = Path(sidecar) if sidecar is not None else find_sidecar(folder)
        meta: DepthSidecar | None = None
        if sidecar_path is not None:
            check_exists(sidecar_path, "a depth sidecar (intrinsics.json)")
            meta = read_sidecar(sidecar_path)
        self.sidecar = meta
        self.depth_scale = float(depth_scale if depth_scale is not None
                                 else meta.depth_scale_m_per_unit if meta else 0.001)
        self.invalid_value = int(invalid_value if invalid_value is not None
                                 else meta.invalid_value if meta else 0)
        self.mirrored = bool(meta and meta.mirrored)
        self.fps = float(fps if fps is not None else (meta.fps if meta and meta.fps else 30.0))
        self.frame_count = len(self.files)
        if size is not None:
            self.width, self.height = map(int, size)
        elif meta is not None:
            self.width, self.height = meta.intrinsics.width, meta.intrinsics.height
        else:
            first = self._load_units(self.files[0], check=False)
            self.height, self.width = first.shape
        intrinsics = meta.intrinsics if meta else None
        if intrinsics is not None and self.mirrored:
            intrinsics = intrinsics.mirrored()
        self.intrinsics = intrinsics
        self.color_files = None
        if color is not None:
            self.color_files = list_sequence(color)
            self.has_color = True
            if len(self.color_files) != len(self.files):
                raise SourceError(f"{color}: {len(self.color_files)} colour frames for "
                                  f"{len(self.files)} depth frames in {frames}")
        # Read the first frame now, so a bad sequence fails at open.
        self._load_units(self.files[0])
        self._position = 0

    def _load_units(self, path: Path, check: bool = True) -> np.ndarray:
        if path.suffix.lower() in RAW_EXTENSIONS:
            if not self.width:
                raise SourceError(f"{path}: a raw depth file needs its size: give size=(W, H) or "
                                  "an intrinsics.json sidecar")
            raw = np.fromfile(path, dtype="<u2")
            if raw.size != self.width * self.height or path.stat().st_size != raw.size * 2:
                raise SourceError(f"{path}: {path.stat().st_size} bytes is not a "
                                  f"{self.width}x{self.height} uint16 frame")
            return raw.reshape(self.height, self.width).astype(np.uint16)
        units = _read_image(path, cv2.IMREAD_UNCHANGED)
        if units.ndim != 2 or units.dtype != np.uint16:
            raise SourceError(f"{path}: expected a single-channel 16-bit depth image, got "
                              f"{units.dtype} with shape {units.shape}")
        if check and units.shape != (self.height, self.width):
            raise SourceError(f"{path}: depth image is {units.shape[1]}x{units.shape[0]}, "
                              f"expected {self.width}x{self.height}")
        return units

    def _read(self) -> Frame | None:
        if self._position >= len(self.files):
            return None
        index = self._position
        units = self._load_units(self.files[index])
        depth = depth_from_units(units, self.depth_scale, self.invalid_value)
        color = None
        if self.color_files is not None:
            bgr = _read_image(self.color_files[index], cv2.IMREAD_COLOR)
            color = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.mirrored:
            depth = np.ascontiguousarray(depth[:, ::-1])
            if color is not None:
                color = np.ascontiguousarray(color[:, ::-1])
        self._position += 1
        return Frame(index, index / self.fps, color=color, depth=depth,
                     intrinsics=self.intrinsics)


def is_depth_sequence(spec: str | os.PathLike) -> bool:
    """Whether a folder or pattern holds depth: a ``depth/`` subfolder, raw files, or a first
    image that is single-channel 16-bit."""
    path = Path(spec)
    if path.is_dir() and (path / "depth").is_dir():
        return True
    first = list_sequence(spec, IMAGE_EXTENSIONS + RAW_EXTENSIONS)[0]
    if first.suffix.lower() in RAW_EXTENSIONS:
        return True
    image = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
    return image is not None and image.ndim == 2 and image.dtype == np.uint16
