"""Shared fixtures: where the real data lives, and small helpers every test package uses."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest-xdist worker per core: one intra-op thread each, or torch's
    # convolutions (the face detector's) oversubscribe the cores and run several times slower.
    import torch

    torch.set_num_threads(1)
DATA_REAL = (REPO / ".." / "shared" / "data-real").resolve()


def skip_or_fail(reason: str) -> None:
    """Skip a test whose prerequisite is missing on a developer's machine; fail it in CI.

    CI (``CI=true``) installs everything and has ``../shared`` beside the clone, so a missing
    prerequisite there is a broken set-up, not a reason to pass quietly.
    """
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI: {reason}")
    pytest.skip(reason)


@pytest.fixture(name="skip_or_fail", scope="session")
def skip_or_fail_fixture():
    """:func:`skip_or_fail` for conftest files and tests that cannot import this module."""
    return skip_or_fail


@pytest.fixture(scope="session")
def data_real() -> Path:
    """``../shared/data-real`` beside the repository; skips with a reason when absent (fails in CI)."""
    if not DATA_REAL.is_dir():
        skip_or_fail(f"real data not found at {DATA_REAL} (it sits beside the repository as ../shared/data-real)")
    return DATA_REAL


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root folder."""
    return REPO
