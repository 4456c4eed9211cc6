"""Atomic file writing: a temporary file in the target's folder, renamed over the target at the end.

An interrupted or failed write never leaves a half-written file under the final name
(DESIGN.md, "Errors"), and the published file gets the mode a plain ``open`` would give it
(``mkstemp`` creates files with mode 0600).

    with atomic_path("out.amc") as tmp:      # write tmp however you like
        tmp.write_text(...)
    write_bytes_atomic("x.json", data)       # or in one call
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def temporary_beside(path: str | Path, suffix: str = ".part") -> Path:
    """A new empty temporary file next to ``path`` (same folder, so the rename is atomic)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(tmp)


def publish(tmp: str | Path, path: str | Path) -> None:
    """Give ``tmp`` the default file mode and rename it over ``path`` (atomic on POSIX)."""
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, path)


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; publish it on success, delete it on any exception.

    ``suffix`` defaults to the target's own suffix, so writers that choose a format by file
    extension (OpenCV, ffmpeg) see the right one.
    """
    path = Path(path)
    tmp = temporary_beside(path, suffix if suffix is not None else (path.suffix or ".part"))
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    publish(tmp, path)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (``\\n`` line endings)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding=encoding, newline="\n") as handle:
            handle.write(text)
