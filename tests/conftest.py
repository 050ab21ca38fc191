"""Shared fixtures: where the real data lives, and small helpers every test package uses."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_REAL = (REPO / ".." / "shared" / "data-real").resolve()


@pytest.fixture(scope="session")
def data_real() -> Path:
    """``../shared/data-real`` beside the repository; skips with a reason when absent."""
    if not DATA_REAL.is_dir():
        pytest.skip(f"real data not found at {DATA_REAL} (it sits beside the repository as ../shared/data-real)")
    return DATA_REAL


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root folder."""
    return REPO
