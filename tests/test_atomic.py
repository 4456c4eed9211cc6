"""atomic: published files have the default mode; a failure leaves neither target nor temporary."""

from __future__ import annotations

import os
import stat

import pytest

from videomocap.atomic import atomic_path, write_bytes_atomic, write_text_atomic


def test_published_file_has_the_mode_open_would_give(tmp_path):
    mask = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "a.txt", "hello\n")
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(mask)
    assert (tmp_path / "a.txt").read_text() == "hello\n"
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644


def test_failure_leaves_nothing_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "sub" / "b.bin"
    write_bytes_atomic(target, b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            assert tmp.suffix == ".bin" and tmp.parent == target.parent
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in target.parent.iterdir()) == ["b.bin"]
