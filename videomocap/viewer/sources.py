"""What the viewer shows: a motion file checked in Python, described for the page.

``load_source(path)`` reads an AMC (with its ASF), a BVH or a joints JSON, raising
``FormatError`` (or ``FileNotFoundError``) here rather than leaving a blank page, and returns a
``ViewSource`` whose ``payload`` is what ``web/motion.js`` (``fromSource``) takes: the file's
text, decompressed, plus what the page cannot know (the AMC's frame rate). The page parses and
computes the joint positions itself, the same way for served, exported and dropped files.
"""

from __future__ import annotations

import gzip
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

from videomocap.errors import FormatError

KINDS = {".amc": "acclaim", ".bvh": "bvh", ".json": "joints"}


@dataclass(frozen=True)
class ViewSource:
    """One motion for the page: ``kind`` is ``"acclaim"``, ``"bvh"`` or ``"joints"``."""

    kind: str
    name: str
    path: Path
    frame_count: int
    fps: float
    payload: dict


def motion_kind(path: str | Path) -> str:
    """``"acclaim"``, ``"bvh"`` or ``"joints"`` from the file name (``.gz`` allowed)."""
    name = Path(path).name.lower()
    name = name[:-3] if name.endswith(".gz") else name
    for suffix, kind in KINDS.items():
        if name.endswith(suffix):
            return kind
    raise FormatError(path, None, "expected an .amc, .bvh or joints .json file (optionally .gz)")


def read_text(path: str | Path) -> str:
    """A text file's content, gunzipped when it is gzip data; ``FormatError`` if corrupt."""
    path = Path(path)
    raw = path.read_bytes()
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (EOFError, zlib.error, gzip.BadGzipFile) as error:
            raise FormatError(path, None, f"corrupt gzip data ({error})") from None
    if b"\x00" in raw:
        raise FormatError(path, None, "binary data (NUL bytes) in a text format")
    # latin-1 maps every byte, as acclaim.py reads them; the page gets the same characters.
    return raw.decode("utf-8") if path.name.lower().endswith((".json", ".json.gz")) else raw.decode("latin-1")


def load_source(path: str | Path, asf: str | Path | None = None, fps: float | None = None) -> ViewSource:
    """Check ``path`` and describe it for the page.

    ``asf`` is the skeleton of an AMC (default: ``skeleton.find_asf``, the one beside it);
    ``fps`` overrides an AMC's rate (default: ``skeleton.default_fps``, CMU's). Raises
    ``FormatError`` for a bad file, ``FileNotFoundError`` for a missing one.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    kind = motion_kind(path)
    name = path.name
    if kind == "acclaim":
        from videomocap.skeleton import find_asf, load_amc, load_asf

        asf_path = Path(asf) if asf is not None else find_asf(path)
        if not asf_path.is_file():
            raise FileNotFoundError(f"no such file: {asf_path}")
        skeleton = load_asf(asf_path)
        motion = load_amc(path, skeleton, fps)
        payload = {
            "kind": kind,
            "name": name,
            "asf_name": asf_path.name,
            "asf": read_text(asf_path),
            "amc": read_text(path),
            "fps": motion.fps,
        }
        return ViewSource(kind, name, path, int(motion.dofs.shape[0]), float(motion.fps), payload)
    text = read_text(path)
    if kind == "bvh":
        bvh = _read_bvh(path, text)
        payload = {"kind": kind, "name": name, "text": text}
        return ViewSource(kind, name, path, int(bvh.values.shape[0]), bvh.fps, payload)
    from videomocap.viewer.joints_json import read_joints_json

    track = read_joints_json(path)
    payload = {"kind": kind, "name": name, "text": text}
    return ViewSource(kind, name, path, len(track.timestamps), track.fps, payload)


def _read_bvh(path: Path, text: str):
    """``bvh.read_bvh`` of ``path``, whose (gunzipped) ``text`` is given; errors name ``path``."""
    from videomocap.bvh import read_bvh

    with path.open("rb") as file:
        if file.read(2) != b"\x1f\x8b":
            return read_bvh(path)
    with tempfile.TemporaryDirectory() as folder:  # a .bvh.gz: read_bvh reads plain text
        plain = Path(folder) / path.name[: -len(".gz")]
        plain.write_text(text, encoding="latin-1")
        try:
            return read_bvh(plain)
        except FormatError as error:
            raise FormatError(path, error.line, error.reason) from None
