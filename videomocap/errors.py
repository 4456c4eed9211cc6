"""The project's typed errors: bad files and bad sources (DESIGN.md, "Errors")."""

from __future__ import annotations

from pathlib import Path


class FormatError(ValueError):
    """A file does not follow its format. The message names the file, the line and what was
    expected: ``FormatError("x.amc", 12, "expected 3 values for lfemur, got 2")``."""

    def __init__(self, path: str | Path | None, line: int | None, message: str):
        self.path = None if path is None else str(path)
        self.line = line
        self.reason = message
        where = self.path or "<input>"
        if line is not None:
            where += f":{line}"
        super().__init__(f"{where}: {message}")


class SourceError(OSError):
    """A frame source (file, camera, device) cannot be opened or read; the message names it."""
