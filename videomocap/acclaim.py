"""Acclaim ASF (skeleton) and AMC (motion): read and write, the file format and nothing else.

Values are kept exactly as the file states them (file length units, the file's angle unit),
so ``read_asf(write_asf(read_asf(p)))`` gives identical values. Conversion to metres and
radians happens in ``videomocap.skeleton``. Both readers take ``.gz`` files transparently and
accept what real files do: Windows line endings, no final newline, ``#`` comments, keys of a
bone block in any order. Writers follow CMU's layout (``limits (-160.0 20.0)``, ``order TX TY
TZ RX RY RZ``, ``axis XYZ``) and are atomic (temporary file, then rename). The AMC writer
streams: frames go to disk as they come.

References: the Acclaim ASF/AMC 1.10 specification (Lander, "Working with motion capture file
formats", Game Developer 1998; Acclaim's "ASF/AMC file format" note) and the files of the CMU
Graphics Lab Motion Capture Database.
"""

from __future__ import annotations

import gzip
import math
import re
import warnings
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from videomocap.atomic import publish, temporary_beside
from videomocap.errors import FormatError

ROTATION_DOFS = ("rx", "ry", "rz")
BONE_DOFS = ("tx", "ty", "tz", "rx", "ry", "rz", "l")
ROOT_CHANNELS = ("TX", "TY", "TZ", "RX", "RY", "RZ")
INCH_M = 0.0254


# --------------------------------------------------------------------------- values


@dataclass(frozen=True)
class AsfRoot:
    """The ``:root`` section: AMC channel order, rotation order, rest position and orientation."""

    order: tuple[str, ...] = ROOT_CHANNELS
    axis: str = "XYZ"
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AsfBone:
    """One ``begin ... end`` block of ``:bonedata``; lengths in file units, angles in the file's unit."""

    name: str
    direction: tuple[float, float, float]
    length: float
    axis: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis_order: str = "XYZ"
    dof: tuple[str, ...] = ()
    limits: tuple[tuple[float, float], ...] = ()
    id: int | None = None
    bodymass: float | None = None
    cofmass: float | None = None


@dataclass(frozen=True)
class Asf:
    """A whole ASF file. ``units`` keeps the file's own strings (``{"length": "0.45", ...}``)."""

    bones: tuple[AsfBone, ...]
    hierarchy: tuple[tuple[str, tuple[str, ...]], ...]
    root: AsfRoot = AsfRoot()
    version: str = "1.10"
    name: str = "VICON"
    units: tuple[tuple[str, str], ...] = (("mass", "1.0"), ("length", "0.45"), ("angle", "deg"))
    documentation: tuple[str, ...] = ()
    comments: tuple[str, ...] = ()

    @property
    def degrees(self) -> bool:
        """Whether angles (axis, limits, root orientation) are in degrees (``angle deg``)."""
        return dict(self.units).get("angle", "deg").lower().startswith("deg")

    @property
    def length_unit_m(self) -> float:
        """Metres per file length unit: ``:units length L`` means 1 unit = (1/L) inch (CMU: L=0.45)."""
        return INCH_M / float(dict(self.units).get("length", "0.45"))

    def bone(self, name: str) -> AsfBone:
        for bone in self.bones:
            if bone.name == name:
                return bone
        raise KeyError(name)


@dataclass(frozen=True, eq=False)
class Amc:
    """A whole AMC file: ``values[bone]`` is ``(T, k)`` float64 in file units, ``frames`` ``(T,)``.

    ``bones`` is the order of the bone lines in each frame (kept for writing).
    """

    bones: tuple[str, ...]
    frames: np.ndarray
    values: Mapping[str, np.ndarray]
    degrees: bool = True
    fully_specified: bool = True
    comments: tuple[str, ...] = ()

    @property
    def n_frames(self) -> int:
        return int(len(self.frames))


# --------------------------------------------------------------------------- reading


def _read_lines(path: str | Path) -> list[str]:
    """The file's lines without line endings (``\\r\\n``, ``\\n``, ``\\r``), ``.gz`` transparently."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        if raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
    except (EOFError, zlib.error, gzip.BadGzipFile) as error:
        raise FormatError(path, None, f"corrupt gzip data ({error})") from None
    if b"\x00" in raw:
        raise FormatError(path, None, "binary data (NUL bytes) in a text format")
    # latin-1 maps every byte; non-ASCII then fails as an unexpected token with its line.
    return raw.decode("latin-1").splitlines()


def _float(token: str, path: Path | str, line: int, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise FormatError(path, line, f"expected a number for {what}, got {token!r}") from None
    if math.isnan(value):
        raise FormatError(path, line, f"expected a number for {what}, got {token!r}")
    return value


def _finite(token: str, path: Path | str, line: int, what: str) -> float:
    value = _float(token, path, line, what)
    if math.isinf(value):
        raise FormatError(path, line, f"expected a finite number for {what}, got {token!r}")
    return value


_LIMIT = re.compile(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)")
_AXES = re.compile(r"^[XYZ]{1,3}$")


def read_asf(path: str | Path) -> Asf:
    """Parse an ASF skeleton file. Raises ``FormatError`` naming the file and line on bad input.

    Unknown sections are skipped with a warning; ``bodymass``/``cofmass`` are kept.
    """
    path = Path(path)
    lines = _read_lines(path)
    comments: list[str] = []
    version, name = "1.10", "VICON"
    units: list[tuple[str, str]] = []
    documentation: list[str] = []
    root_fields: dict[str, object] = {}
    bones: list[AsfBone] = []
    hierarchy: list[tuple[str, tuple[str, ...]]] = []
    section: str | None = None
    bone: dict[str, object] | None = None
    bone_start = 0
    last_key: str | None = None
    seen_sections: set[str] = set()

    def finish_bone(lineno: int) -> None:
        nonlocal bone
        assert bone is not None
        if "name" not in bone:
            raise FormatError(path, bone_start, "bone block without a name")
        for key in ("direction", "length"):
            if key not in bone:
                raise FormatError(path, bone_start, f"bone {bone['name']!r} has no {key}")
        dof = tuple(bone.get("dof", ()))  # type: ignore[arg-type]
        limits = tuple(bone.get("limits", ()))  # type: ignore[arg-type]
        if limits and len(limits) != len(dof):
            raise FormatError(path, bone_start, f"bone {bone['name']!r}: {len(dof)} dofs but {len(limits)} limits")
        if any(b.name == bone["name"] for b in bones):
            raise FormatError(path, bone_start, f"bone {bone['name']!r} defined twice")
        bones.append(
            AsfBone(
                name=str(bone["name"]),
                direction=bone["direction"],  # type: ignore[arg-type]
                length=float(bone["length"]),  # type: ignore[arg-type]
                axis=bone.get("axis", (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
                axis_order=str(bone.get("axis_order", "XYZ")),
                dof=dof,
                limits=limits,
                id=bone.get("id"),  # type: ignore[arg-type]
                bodymass=bone.get("bodymass"),  # type: ignore[arg-type]
                cofmass=bone.get("cofmass"),  # type: ignore[arg-type]
            )
        )
        bone = None

    for lineno, text in enumerate(lines, start=1):
        stripped = text.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if section is None:
                comments.append(stripped)
            continue
        tokens = stripped.split()
        head = tokens[0]
        if head.startswith(":"):
            if bone is not None:
                raise FormatError(path, lineno, f"section {head} inside a bone block (missing 'end')")
            section = head.lower()
            if section in seen_sections and section != ":documentation":
                raise FormatError(path, lineno, f"section {head} appears twice")
            seen_sections.add(section)
            rest = tokens[1:]
            if section == ":version":
                if len(rest) != 1:
                    raise FormatError(path, lineno, "expected ':version V'")
                version = rest[0]
            elif section == ":name":
                if not rest:
                    raise FormatError(path, lineno, "expected ':name NAME'")
                name = " ".join(rest)
            elif section == ":units":
                if len(rest) % 2:
                    raise FormatError(path, lineno, "expected ':units' followed by key value pairs")
                units.extend(zip(rest[::2], rest[1::2], strict=True))
            elif section == ":documentation":
                if rest:
                    documentation.append(" ".join(rest))
            elif section in (":root", ":bonedata", ":hierarchy"):
                if rest:
                    raise FormatError(path, lineno, f"unexpected text after {head}")
            else:
                warnings.warn(f"{path}:{lineno}: unknown ASF section {head} skipped", stacklevel=2)
            continue
        if section is None:
            raise FormatError(path, lineno, f"expected a ':' section, got {head!r}")
        if section == ":units":
            if len(tokens) != 2:
                raise FormatError(path, lineno, "expected 'key value' in :units")
            units.append((tokens[0], tokens[1]))
        elif section == ":documentation":
            documentation.append(stripped)
        elif section == ":root":
            key = head.lower()
            if key == "order":
                order = tuple(t.upper() for t in tokens[1:])
                if not order or any(t not in ROOT_CHANNELS for t in order) or len(set(order)) != len(order):
                    raise FormatError(path, lineno, f"root order must use TX TY TZ RX RY RZ, got {tokens[1:]}")
                root_fields["order"] = order
            elif key == "axis":
                if len(tokens) != 2 or not _AXES.match(tokens[1].upper()) or len(set(tokens[1])) != len(tokens[1]):
                    raise FormatError(path, lineno, f"root axis must be like XYZ, got {tokens[1:]}")
                root_fields["axis"] = tokens[1].upper()
            elif key in ("position", "orientation"):
                if len(tokens) != 4:
                    raise FormatError(path, lineno, f"root {key} needs 3 numbers")
                root_fields[key] = tuple(_finite(t, path, lineno, f"root {key}") for t in tokens[1:])
            else:
                raise FormatError(path, lineno, f"unknown root field {head!r}")
        elif section == ":bonedata":
            key = head.lower()
            if key == "begin":
                if bone is not None:
                    raise FormatError(path, lineno, "'begin' inside a bone block (missing 'end')")
                bone, bone_start, last_key = {}, lineno, None
                continue
            if bone is None:
                raise FormatError(path, lineno, f"expected 'begin' of a bone block, got {head!r}")
            if key == "end":
                finish_bone(lineno)
                continue
            if key == "limits" or (head.startswith("(") and last_key == "limits"):
                body = stripped[len("limits") :] if key == "limits" else stripped
                pairs = _LIMIT.findall(body)
                leftover = _LIMIT.sub("", body).strip()
                if not pairs or leftover:
                    raise FormatError(path, lineno, f"expected limits like (-160.0 20.0), got {stripped!r}")
                values = [(_float(a, path, lineno, "a limit"), _float(b, path, lineno, "a limit")) for a, b in pairs]
                existing = bone.setdefault("limits", [])
                existing.extend(values)  # type: ignore[attr-defined]
                last_key = "limits"
                continue
            last_key = key
            if key in bone and key != "limits":
                raise FormatError(path, lineno, f"{key} given twice in one bone block")
            if key == "id":
                if len(tokens) != 2 or not tokens[1].lstrip("-").isdigit():
                    raise FormatError(path, lineno, f"expected 'id N', got {stripped!r}")
                bone["id"] = int(tokens[1])
            elif key == "name":
                if len(tokens) != 2:
                    raise FormatError(path, lineno, f"expected 'name NAME', got {stripped!r}")
                bone["name"] = tokens[1]
            elif key == "direction":
                if len(tokens) != 4:
                    raise FormatError(path, lineno, "direction needs 3 numbers")
                bone["direction"] = tuple(_finite(t, path, lineno, "direction") for t in tokens[1:])
            elif key == "length":
                if len(tokens) != 2:
                    raise FormatError(path, lineno, "expected 'length L'")
                length = _finite(tokens[1], path, lineno, "length")
                if length < 0:
                    raise FormatError(path, lineno, f"negative bone length {length}")
                bone["length"] = length
            elif key == "axis":
                if len(tokens) != 5 or not _AXES.match(tokens[4].upper()) or len(set(tokens[4])) != 3:
                    raise FormatError(path, lineno, f"expected 'axis a b c XYZ', got {stripped!r}")
                bone["axis"] = tuple(_finite(t, path, lineno, "axis") for t in tokens[1:4])
                bone["axis_order"] = tokens[4].upper()
            elif key == "dof":
                dof = tuple(t.lower() for t in tokens[1:])
                if not dof or any(d not in BONE_DOFS for d in dof) or len(set(dof)) != len(dof):
                    raise FormatError(path, lineno, f"dof must use {' '.join(BONE_DOFS)}, got {tokens[1:]}")
                bone["dof"] = dof
            elif key in ("bodymass", "cofmass"):
                if len(tokens) != 2:
                    raise FormatError(path, lineno, f"expected '{key} VALUE'")
                bone[key] = _finite(tokens[1], path, lineno, key)
            else:
                raise FormatError(path, lineno, f"unknown bone field {head!r}")
        elif section == ":hierarchy":
            key = head.lower()
            if key in ("begin", "end") and len(tokens) == 1:
                continue
            if len(tokens) < 2:
                raise FormatError(path, lineno, f"expected 'parent child ...', got {stripped!r}")
            hierarchy.append((tokens[0], tuple(tokens[1:])))
        # Unknown sections: skipped (warned above).
    if bone is not None:
        raise FormatError(path, bone_start, "bone block not closed with 'end'")
    if not bones:
        raise FormatError(path, None, "no :bonedata bones")
    _check_hierarchy(path, bones, hierarchy)
    if "order" not in root_fields:
        root_fields.setdefault("order", ROOT_CHANNELS)
    if not units:
        units = [("mass", "1.0"), ("length", "1.0"), ("angle", "deg")]
    unit_map = dict(units)
    try:
        if float(unit_map.get("length", "1")) <= 0:
            raise ValueError
    except ValueError:
        raise FormatError(path, None, f"bad :units length {unit_map.get('length')!r}") from None
    if unit_map.get("angle", "deg").lower() not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
        raise FormatError(path, None, f":units angle must be deg or rad, got {unit_map['angle']!r}")
    return Asf(
        bones=tuple(bones),
        hierarchy=tuple(hierarchy),
        root=AsfRoot(**root_fields),  # type: ignore[arg-type]
        version=version,
        name=name,
        units=tuple(units),
        documentation=tuple(documentation),
        comments=tuple(comments),
    )


def _check_hierarchy(path: Path, bones: Sequence[AsfBone], hierarchy: Sequence[tuple[str, tuple[str, ...]]]) -> None:
    names = {b.name for b in bones}
    parent_of: dict[str, str] = {}
    for parent, children in hierarchy:
        if parent != "root" and parent not in names:
            raise FormatError(path, None, f":hierarchy names unknown bone {parent!r}")
        for child in children:
            if child not in names:
                raise FormatError(path, None, f":hierarchy names unknown bone {child!r}")
            if child in parent_of:
                raise FormatError(path, None, f":hierarchy gives bone {child!r} two parents")
            parent_of[child] = parent
    missing = names - set(parent_of)
    if missing:
        raise FormatError(path, None, f"bones not in :hierarchy: {' '.join(sorted(missing))}")
    for name in names:  # every chain must reach the root
        seen = set()
        while name != "root":
            if name in seen:
                raise FormatError(path, None, f":hierarchy has a cycle through {name!r}")
            seen.add(name)
            name = parent_of[name]


def read_amc(path: str | Path) -> Amc:
    """Parse an AMC motion file into per-bone value arrays (file units).

    Every frame must list the same bones with the same number of values as the first frame.
    Raises ``FormatError`` naming the file and line on bad input.
    """
    path = Path(path)
    lines = _read_lines(path)
    comments: list[str] = []
    degrees, fully_specified = True, False
    bones: list[str] = []
    counts: dict[str, int] = {}
    frames: list[int] = []
    columns: list[float] = []  # all values of all frames, in bone order, flat
    in_frame: list[str] = []
    width = 0
    frame_line = 0

    def close_frame(lineno: int) -> None:
        if frames and len(in_frame) != len(bones):
            missing = [b for b in bones if b not in in_frame]
            raise FormatError(path, frame_line, f"frame {frames[-1]} lacks bones {' '.join(missing)}")

    for lineno, text in enumerate(lines, start=1):
        stripped = text.strip()
        if not stripped:
            continue
        first = stripped[0]
        if first == "#":
            if not frames:
                comments.append(stripped)
            continue
        if first == ":":
            if frames:
                raise FormatError(path, lineno, f"header keyword {stripped!r} after the first frame")
            keyword = stripped.upper()
            if keyword == ":FULLY-SPECIFIED":
                fully_specified = True
            elif keyword == ":DEGREES":
                degrees = True
            elif keyword == ":RADIANS":
                degrees = False
            else:
                raise FormatError(path, lineno, f"unknown AMC keyword {stripped!r}")
            continue
        tokens = stripped.split()
        if len(tokens) == 1 and tokens[0].isdigit():
            close_frame(lineno)
            number = int(tokens[0])
            if frames and number <= frames[-1]:
                raise FormatError(path, lineno, f"frame number {number} after {frames[-1]}: not increasing")
            frames.append(number)
            in_frame, frame_line = [], lineno
            continue
        if not frames:
            raise FormatError(path, lineno, f"expected a frame number, got {stripped!r}")
        bone = tokens[0]
        if not bone[0].isalpha() and bone[0] != "_":
            raise FormatError(path, lineno, f"expected a bone name, got {bone!r}")
        values = tokens[1:]
        if len(frames) == 1:
            if bone in counts:
                raise FormatError(path, lineno, f"bone {bone!r} twice in frame {frames[-1]}")
            bones.append(bone)
            counts[bone] = len(values)
            width += len(values)
        else:
            position = len(in_frame)
            if position >= len(bones) or bones[position] != bone:
                if bone not in counts:
                    raise FormatError(path, lineno, f"bone {bone!r} not in the first frame")
                raise FormatError(path, lineno, f"bone {bone!r} out of order (first frame's order: {' '.join(bones)})")
            if len(values) != counts[bone]:
                raise FormatError(path, lineno, f"expected {counts[bone]} values for {bone}, got {len(values)}")
        in_frame.append(bone)
        try:
            numbers = [float(v) for v in values]
        except ValueError:
            bad = next(v for v in values if not _is_float(v))
            raise FormatError(path, lineno, f"expected a number for {bone}, got {bad!r}") from None
        if not all(math.isfinite(x) for x in numbers):
            bad = next(v for v, x in zip(values, numbers, strict=True) if not math.isfinite(x))
            raise FormatError(path, lineno, f"expected a finite number for {bone}, got {bad!r}")
        columns.extend(numbers)
    if not frames:
        raise FormatError(path, None, "no frames")
    close_frame(len(lines))
    table = np.asarray(columns, dtype=np.float64).reshape(len(frames), width)
    values_by_bone: dict[str, np.ndarray] = {}
    start = 0
    for bone in bones:
        values_by_bone[bone] = table[:, start : start + counts[bone]].copy()
        start += counts[bone]
    return Amc(
        bones=tuple(bones),
        frames=np.asarray(frames, dtype=np.int64),
        values=values_by_bone,
        degrees=degrees,
        fully_specified=fully_specified,
        comments=tuple(comments),
    )


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------- writing


def _fmt(value: float) -> str:
    """Shortest text that reads back as the same float (``repr``); integers without ``.0`` stay floats."""
    return repr(float(value))


class _AtomicText:
    """A text file written to a temporary name in the target folder, published on ``commit()``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.tmp = temporary_beside(self.path)
        self.file: IO[str] = open(self.tmp, "w", encoding="ascii", newline="\n")
        self.gzip = self.path.suffix == ".gz"

    def commit(self) -> None:
        self.file.close()
        if self.gzip:
            data = self.tmp.read_bytes()
            self.tmp.write_bytes(gzip.compress(data, mtime=0))
        publish(self.tmp, self.path)

    def abort(self) -> None:
        self.file.close()
        self.tmp.unlink(missing_ok=True)


def format_asf(asf: Asf) -> str:
    """The ASF text in CMU's layout (what ``write_asf`` writes)."""
    out: list[str] = list(asf.comments)
    out.append(f":version {asf.version}")
    out.append(f":name {asf.name}")
    out.append(":units")
    out.extend(f"  {key} {value}" for key, value in asf.units)
    if asf.documentation:
        out.append(":documentation")
        out.extend(f"   {line}" for line in asf.documentation)
    root = asf.root
    out.append(":root")
    out.append("   order " + " ".join(root.order))
    out.append(f"   axis {root.axis}")
    out.append("   position " + " ".join(_fmt(v) for v in root.position))
    out.append("   orientation " + " ".join(_fmt(v) for v in root.orientation))
    out.append(":bonedata")
    for bone in asf.bones:
        out.append("  begin")
        if bone.id is not None:
            out.append(f"     id {bone.id}")
        out.append(f"     name {bone.name}")
        out.append("     direction " + " ".join(_fmt(v) for v in bone.direction))
        out.append(f"     length {_fmt(bone.length)}")
        out.append("     axis " + " ".join(_fmt(v) for v in bone.axis) + f"  {bone.axis_order}")
        if bone.dof:
            out.append("    dof " + " ".join(bone.dof))
        for n, (low, high) in enumerate(bone.limits):
            prefix = "    limits " if n == 0 else "           "
            out.append(f"{prefix}({_fmt(low)} {_fmt(high)})")
        if bone.bodymass is not None:
            out.append(f"    bodymass {_fmt(bone.bodymass)}")
        if bone.cofmass is not None:
            out.append(f"    cofmass {_fmt(bone.cofmass)}")
        out.append("  end")
    out.append(":hierarchy")
    out.append("  begin")
    out.extend(f"    {parent} {' '.join(children)}" for parent, children in asf.hierarchy)
    out.append("  end")
    return "\n".join(out) + "\n"


def write_asf(path: str | Path, asf: Asf) -> None:
    """Write ``asf`` atomically (``.gz`` compresses)."""
    target = _AtomicText(path)
    try:
        target.file.write(format_asf(asf))
    except BaseException:
        target.abort()
        raise
    target.commit()


class AmcWriter:
    """Streaming, atomic AMC writer: frames go to a temporary file, renamed on ``close()``.

    ``with AmcWriter(path, bones) as w: w.write_frame(number, {bone: values})``. Leaving the
    ``with`` block normally or by ``KeyboardInterrupt`` keeps the frames written so far (each
    frame is written whole); any other exception discards the file. Values are in file units
    (the unit the header states: degrees unless ``degrees=False``).
    """

    def __init__(
        self,
        path: str | Path,
        bones: Sequence[str],
        *,
        degrees: bool = True,
        comments: Iterable[str] = ("#!OML:ASF videomocap",),
    ):
        self.bones = tuple(bones)
        self._target = _AtomicText(path)
        self._last: int | None = None
        self.n_frames = 0
        header = [c if c.startswith("#") else f"# {c}" for c in comments]
        header += [":FULLY-SPECIFIED", ":DEGREES" if degrees else ":RADIANS"]
        self._target.file.write("\n".join(header) + "\n")

    @property
    def path(self) -> Path:
        return self._target.path

    def write_frame(self, number: int, values: Mapping[str, Sequence[float] | np.ndarray]) -> None:
        """Append frame ``number`` (increasing), ``values[bone]`` for every bone of the writer."""
        if self._last is not None and number <= self._last:
            raise ValueError(f"AMC frame numbers must increase: {number} after {self._last}")
        lines = [str(int(number))]
        for bone in self.bones:
            row = values[bone]
            lines.append(bone + "".join(" " + repr(float(v)) for v in row) if len(row) else bone)
        self._target.file.write("\n".join(lines) + "\n")
        self._last = int(number)
        self.n_frames += 1

    def flush(self) -> None:
        """Push the frames written so far to the temporary file (a live capture's, for watchers)."""
        self._target.file.flush()

    def close(self) -> None:
        self._target.commit()

    def abort(self) -> None:
        self._target.abort()

    def __enter__(self) -> AmcWriter:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None or issubclass(kind, KeyboardInterrupt):
            self.close()
        else:
            self.abort()


def write_amc(path: str | Path, amc: Amc) -> None:
    """Write a whole ``Amc`` (atomic, streamed frame by frame)."""
    with AmcWriter(path, amc.bones, degrees=amc.degrees, comments=amc.comments) as writer:
        tables = [amc.values[bone] for bone in amc.bones]
        for t, number in enumerate(amc.frames):
            writer.write_frame(int(number), {bone: table[t] for bone, table in zip(amc.bones, tables, strict=True)})


__all__ = [
    "Amc",
    "AmcWriter",
    "Asf",
    "AsfBone",
    "AsfRoot",
    "FormatError",
    "format_asf",
    "read_amc",
    "read_asf",
    "write_amc",
    "write_asf",
]
