"""Shared fixtures: where the shared data lives, and skipping (or failing under CI) without it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """``$VIDEOMOCAP_DATA`` or ``../shared/data`` beside the repository."""
    return Path(os.environ.get("VIDEOMOCAP_DATA", REPO.parent / "shared" / "data"))


def require_data(*parts: str) -> Path:
    """The path ``data_root()/parts``; skip when absent, fail under ``CI=true`` (CI has it)."""
    path = data_root().joinpath(*parts)
    if not path.exists():
        message = f"shared data not found: {path} (set VIDEOMOCAP_DATA)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return require_data()


@pytest.fixture(scope="session")
def cmu_dir() -> Path:
    return require_data("cmu")
