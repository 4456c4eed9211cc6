"""BVH export (and a small reader) for a ``Motion`` on an ASF skeleton.

Mapping (checked against our FK in the tests and by Blender's importer, STACK.md section 8):
each ASF bone ``k`` becomes a BVH joint of the same name placed at the bone's *start* (its
parent's end), whose global rotation is the ASF ``R_k``; its children's ``OFFSET`` is bone
``k``'s rest vector (``length_k * direction_k``), and leaf bones end in an ``End Site`` carrying
their own vector. So BVH joint ``k``'s children (or End Site) sit exactly at ASF joint ``k``
(the end of bone ``k``). BVH local rotations are ASF ``L_k = R_parent^T R_k``, written as
``Zrotation Xrotation Yrotation`` (the matrix ``Rz Rx Ry``), the channel order Blender, MotionBuilder
and the CMU BVH conversions use. The rest pose is the ASF rest pose; Y is up; lengths in
``scale`` units per metre (default 100: centimetres, what most game engines expect).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from videomocap.acclaim import _AtomicText
from videomocap.errors import FormatError
from videomocap.rotations import euler_to_matrix, matrix_to_euler
from videomocap.skeleton import Motion, local_rotations, root_positions

_ROTATION_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
_ORDER = "YXZ"  # applied first to last: Rz Rx Ry, i.e. the channels read left to right


def write_bvh(path: str | Path, motion: Motion, *, scale: float = 100.0, fps: float | None = None) -> None:
    """Write ``motion`` as BVH, atomically. ``scale``: BVH units per metre (100 = cm).

    ``fps`` overrides ``motion.fps`` for the ``Frame Time`` line only.
    """
    skeleton = motion.skeleton
    fps = fps or motion.fps
    lines: list[str] = ["HIERARCHY"]

    def fmt(values) -> str:
        return " ".join(f"{v:.6f}" for v in values)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        parent = skeleton.parents[j]
        if parent < 0:
            lines.append(f"ROOT {skeleton.names[j]}")
            offset = np.zeros(3)  # the root's place is in its position channels
            channels = "CHANNELS 6 Xposition Yposition Zposition " + " ".join(_ROTATION_CHANNELS)
        else:
            lines.append(f"{pad}JOINT {skeleton.names[j]}")
            offset = skeleton.offsets[parent] * scale
            channels = "CHANNELS 3 " + " ".join(_ROTATION_CHANNELS)
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {fmt(offset)}")
        lines.append(f"{pad}\t{channels}")
        children = skeleton.children(j)
        for child in children:
            emit(child, depth + 1)
        if not children:
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {fmt(skeleton.offsets[j] * scale)}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    order = _depth_first(skeleton.parents)
    local = local_rotations(skeleton, motion.dofs)[:, order]
    zxy = matrix_to_euler(local, _ORDER)[..., ::-1]  # (y, x, z) -> (z, x, y) channel order
    degrees = np.degrees(zxy).reshape(motion.n_frames, -1)
    roots = root_positions(skeleton, motion.dofs) * scale
    table = np.concatenate([roots, degrees], axis=1)
    target = _AtomicText(path)
    try:
        target.file.write("\n".join(lines) + "\n")
        target.file.write(f"MOTION\nFrames: {motion.n_frames}\nFrame Time: {1.0 / fps:.10f}\n")
        for row in table:
            target.file.write(" ".join(f"{v:.6f}" for v in row) + "\n")
    except BaseException:
        target.abort()
        raise
    target.commit()


def _depth_first(parents: np.ndarray) -> list[int]:
    """Joint indices in the depth-first order the hierarchy is written in (the MOTION column order)."""
    children: dict[int, list[int]] = {}
    for j, parent in enumerate(parents):
        children.setdefault(int(parent), []).append(j)
    out: list[int] = []

    def visit(j: int) -> None:
        out.append(j)
        for child in children.get(j, []):
            visit(child)

    for root in children.get(-1, []):
        visit(root)
    return out


@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH: joints in file order, ``values`` ``(T, C)`` in the file's units and degrees."""

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: dict[int, np.ndarray]
    values: np.ndarray
    frame_time: float

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def positions(self) -> np.ndarray:
        """``(T, J, 3)`` joint origins in file units (per-joint channel order respected)."""
        T = self.values.shape[0]
        J = len(self.names)
        rotations = np.empty((J, T, 3, 3))
        positions = np.empty((J, T, 3))
        column = 0
        for j in range(J):
            local = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
            translation = np.broadcast_to(self.offsets[j], (T, 3)).copy()
            for channel in self.channels[j]:
                value = self.values[:, column]
                column += 1
                axis = channel[0].upper()
                if channel.endswith("position"):
                    translation[:, "XYZ".index(axis)] = value
                else:
                    local = local @ euler_to_matrix(np.radians(value)[:, None], axis)
            parent = self.parents[j]
            if parent < 0:
                rotations[j] = local
                positions[j] = translation
            else:
                rotations[j] = rotations[parent] @ local
                positions[j] = positions[parent] + (rotations[parent] @ translation[..., None])[..., 0]
        return np.moveaxis(positions, 0, 1)


def read_bvh(path: str | Path) -> Bvh:
    """Parse a BVH file; ``FormatError`` naming the file and line on bad input."""
    path = Path(path)
    try:
        text = path.read_text(encoding="latin-1")
    except IsADirectoryError:
        raise FormatError(path, None, "is a directory, not a BVH file") from None
    tokens: list[tuple[str, int]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens.extend((token, lineno) for token in line.split())
    position = 0

    def take(expected: str | None = None) -> tuple[str, int]:
        nonlocal position
        if position >= len(tokens):
            raise FormatError(path, None, f"unexpected end of file (expected {expected or 'more'})")
        token, lineno = tokens[position]
        position += 1
        if expected is not None and token.upper() != expected.upper():
            raise FormatError(path, lineno, f"expected {expected!r}, got {token!r}")
        return token, lineno

    def number() -> float:
        token, lineno = take()
        try:
            return float(token)
        except ValueError:
            raise FormatError(path, lineno, f"expected a number, got {token!r}") from None

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    take("HIERARCHY")

    def joint(parent: int) -> None:
        keyword, lineno = take()
        if keyword.upper() == "END":
            take("Site")
            take("{")
            take("OFFSET")
            end_sites[parent] = np.array([number(), number(), number()])
            take("}")
            return
        if keyword.upper() not in ("ROOT", "JOINT"):
            raise FormatError(path, lineno, f"expected ROOT, JOINT or End Site, got {keyword!r}")
        name, _ = take()
        index = len(names)
        names.append(name)
        parents.append(parent)
        take("{")
        take("OFFSET")
        offsets.append([number(), number(), number()])
        take("CHANNELS")
        count_token, lineno = take()
        if not count_token.isdigit():
            raise FormatError(path, lineno, f"expected a channel count, got {count_token!r}")
        names_ = tuple(take()[0] for _ in range(int(count_token)))
        for channel in names_:
            if channel.lower() not in {f"{a}{k}" for a in "xyz" for k in ("position", "rotation")}:
                raise FormatError(path, lineno, f"unknown channel {channel!r}")
        channels.append(names_)
        while True:
            token, _ = tokens[position] if position < len(tokens) else ("", 0)
            if token == "}":
                take("}")
                return
            joint(index)

    joint(-1)
    take("MOTION")
    take("Frames:")
    frames = int(number())
    take("Frame")
    take("Time:")
    frame_time = number()
    width = sum(len(c) for c in channels)
    rest = tokens[position:]
    if len(rest) != frames * width:
        raise FormatError(path, None, f"expected {frames} frames x {width} values, got {len(rest)} values")
    try:
        values = np.array([float(t) for t, _ in rest], dtype=np.float64).reshape(frames, width)
    except ValueError as error:
        raise FormatError(path, None, f"bad number in MOTION: {error}") from None
    return Bvh(
        names=tuple(names),
        parents=np.array(parents),
        offsets=np.array(offsets, dtype=np.float64),
        channels=tuple(channels),
        end_sites=end_sites,
        values=values,
        frame_time=frame_time,
    )
