"""The joints JSON: 3D joint positions per frame, camera frame, as ``capture --joints`` writes.

The format (one object, UTF-8)::

    {"fps": 30.0,
     "joint_names": ["pelvis", "left_hip", ...],
     "parents": [-1, 0, ...],                      # optional: index of each joint's parent
     "frames": [{"index": 0, "timestamp": 0.0,
                 "joints": {"pelvis": [x, y, z], ...}}, ...]}

Positions are metres in the camera frame (OpenCV's: x right, y down, z forward); a joint not
seen in a frame is left out of that frame's ``joints`` (or given as ``null``). ``timestamp`` is
seconds from the first frame (``Frame.timestamp``). The viewer's page reads the same format in
``web/motion.js``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from videomocap.atomic import write_text_atomic
from videomocap.errors import FormatError


@dataclass(frozen=True, eq=False)
class JointsTrack:
    """Joint positions over time: ``positions`` ``(T, J, 3)`` float64 metres, camera frame.

    ``NaN`` marks a joint not seen in a frame. ``indices`` ``(T,)`` are the source frame
    numbers, ``timestamps`` ``(T,)`` seconds; ``parents`` ``(J,)`` (``-1``: none) or ``None``.
    """

    fps: float
    joint_names: tuple[str, ...]
    indices: np.ndarray
    timestamps: np.ndarray
    positions: np.ndarray
    parents: tuple[int, ...] | None = None


def read_joints_json(path: str | Path) -> JointsTrack:
    """Read a joints JSON file; ``FormatError`` naming the file and what is wrong."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        line = getattr(error, "lineno", None)
        raise FormatError(path, line, f"not a joints JSON file: {error}") from None
    if not isinstance(data, dict):
        raise FormatError(path, None, 'expected an object {"fps", "joint_names", "frames"}')
    for key in ("fps", "joint_names", "frames"):
        if key not in data:
            raise FormatError(path, None, f"missing {key!r}")
    fps = data["fps"]
    if not isinstance(fps, (int, float)) or not fps > 0:
        raise FormatError(path, None, f'"fps" must be a number > 0, got {fps!r}')
    names = data["joint_names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise FormatError(path, None, '"joint_names" must be a non-empty list of strings')
    if len(set(names)) != len(names):
        raise FormatError(path, None, '"joint_names" has duplicates')
    parents = data.get("parents")
    if parents is not None:
        if not isinstance(parents, list) or len(parents) != len(names):
            raise FormatError(path, None, f'"parents" must list {len(names)} indices')
        if not all(isinstance(p, int) and -1 <= p < len(names) for p in parents):
            raise FormatError(path, None, '"parents" entries must be -1 or a joint index')
        parents = tuple(parents)
    frames = data["frames"]
    if not isinstance(frames, list) or not frames:
        raise FormatError(path, None, '"frames" must be a non-empty list')
    index = {name: j for j, name in enumerate(names)}
    T, J = len(frames), len(names)
    positions = np.full((T, J, 3), np.nan)
    indices = np.arange(T, dtype=np.int64)
    timestamps = np.arange(T, dtype=np.float64) / float(fps)
    for t, frame in enumerate(frames):
        where = f"frame {t}"
        if not isinstance(frame, dict) or not isinstance(frame.get("joints", {}), dict):
            raise FormatError(path, None, f'{where}: expected {{"index", "timestamp", "joints"}}')
        if "index" in frame:
            indices[t] = _number(path, frame["index"], f"{where} index")
        if "timestamp" in frame:
            timestamps[t] = _number(path, frame["timestamp"], f"{where} timestamp")
        for name, xyz in frame.get("joints", {}).items():
            if name not in index:
                raise FormatError(path, None, f"{where}: joint {name!r} is not in joint_names")
            if xyz is None:
                continue
            if not isinstance(xyz, list) or len(xyz) != 3:
                raise FormatError(path, None, f"{where}: {name} must be [x, y, z], got {xyz!r}")
            positions[t, index[name]] = [_number(path, v, f"{where} {name}") for v in xyz]
    if np.any(np.diff(timestamps) < 0):
        raise FormatError(path, None, "timestamps must not decrease")
    return JointsTrack(float(fps), tuple(names), indices, timestamps, positions, parents)


def _number(path: Path, value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FormatError(path, None, f"{what}: expected a finite number, got {value!r}")
    return float(value)


def write_joints_json(path: str | Path, track: JointsTrack) -> None:
    """Write ``track`` as a joints JSON file, atomically; NaN joints are left out of a frame."""
    path = Path(path)
    T, J, _ = track.positions.shape
    if J != len(track.joint_names):
        raise ValueError(f"positions has {J} joints, joint_names {len(track.joint_names)}")
    frames = []
    for t in range(T):
        joints = {
            name: [float(v) for v in track.positions[t, j]]
            for j, name in enumerate(track.joint_names)
            if np.all(np.isfinite(track.positions[t, j]))
        }
        frames.append(
            {"index": int(track.indices[t]), "timestamp": float(track.timestamps[t]), "joints": joints}
        )
    data: dict[str, object] = {"fps": float(track.fps), "joint_names": list(track.joint_names)}
    if track.parents is not None:
        data["parents"] = [int(p) for p in track.parents]
    data["frames"] = frames
    write_text_atomic(path, json.dumps(data, separators=(",", ":")))
