"""What the viewer shows: a motion file checked in Python, described for the page.

``load_source(path)`` reads an AMC (with its ASF), a BVH or a joints JSON, raising
``FormatError`` (or ``FileNotFoundError``) here rather than leaving a blank page, and returns a
``ViewSource`` whose ``payload`` is what ``web/motion.js`` (``fromSource``) takes: the file's
text, decompressed, plus what the page cannot know (the AMC's frame rate). The page parses and
computes the joint positions itself, the same way for served, exported and dropped files.
"""

from __future__ import annotations

import gzip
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
        frames, frame_time = check_bvh(text, path)
        payload = {"kind": kind, "name": name, "text": text}
        return ViewSource(kind, name, path, frames, 1.0 / frame_time, payload)
    from videomocap.viewer.joints_json import read_joints_json

    track = read_joints_json(path)
    payload = {"kind": kind, "name": name, "text": text}
    return ViewSource(kind, name, path, len(track.timestamps), track.fps, payload)


def check_bvh(text: str, path: str | Path) -> tuple[int, float]:
    """``(frames, frame_time_s)`` of a BVH text after checking its structure and value count.

    A minimal reader (the page does the kinematics): hierarchy braces, ``CHANNELS`` counts,
    ``Frames:``, ``Frame Time:`` and one row of numbers per frame. ``FormatError`` otherwise.
    """
    lines = text.splitlines()
    channels, depth, motion_line = 0, 0, None
    if not lines or lines[0].strip().upper() != "HIERARCHY":
        raise FormatError(path, 1, "expected HIERARCHY on the first line")
    for number, line in enumerate(lines[1:], start=2):
        tokens = line.split()
        if not tokens:
            continue
        word = tokens[0].upper()
        if word == "MOTION":
            motion_line = number
            break
        if word == "{":
            depth += 1
        elif word == "}":
            depth -= 1
        elif word == "CHANNELS":
            try:
                count = int(tokens[1])
            except (IndexError, ValueError):
                raise FormatError(path, number, "CHANNELS needs a count") from None
            if len(tokens) != count + 2:
                raise FormatError(path, number, f"CHANNELS {count} lists {len(tokens) - 2} names")
            channels += count
        elif word not in ("ROOT", "JOINT", "END", "OFFSET"):
            raise FormatError(path, number, f"unexpected {tokens[0]!r} in the hierarchy")
    if motion_line is None or depth != 0:
        raise FormatError(path, None, "unbalanced braces or no MOTION section")
    header = [(n, lines[n - 1].split()) for n in (motion_line + 1, motion_line + 2) if n <= len(lines)]
    if len(header) != 2 or header[0][1][:1] != ["Frames:"] or header[1][1][:2] != ["Frame", "Time:"]:
        raise FormatError(path, motion_line + 1, "expected 'Frames: N' and 'Frame Time: T'")
    try:
        frames = int(header[0][1][1])
        frame_time = float(header[1][1][2])
    except (IndexError, ValueError):
        raise FormatError(path, motion_line + 1, "bad 'Frames:' or 'Frame Time:' value") from None
    if frames < 1 or not frame_time > 0:
        raise FormatError(path, motion_line + 1, f"need Frames >= 1 and Frame Time > 0, got {frames}, {frame_time}")
    rows = [(n, line.split()) for n, line in enumerate(lines[motion_line + 2 :], start=motion_line + 3)]
    rows = [(n, tokens) for n, tokens in rows if tokens]
    if len(rows) != frames:
        raise FormatError(path, None, f"Frames: {frames} but {len(rows)} rows of values")
    for n, tokens in rows:
        if len(tokens) != channels:
            raise FormatError(path, n, f"expected {channels} values, got {len(tokens)}")
        try:
            [float(t) for t in tokens]
        except ValueError:
            raise FormatError(path, n, "expected numbers") from None
    return frames, frame_time
