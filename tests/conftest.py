"""Shared fixtures: where the real data lives, and small helpers every test package uses."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest-xdist worker per core: one thread each for BLAS (OpenBLAS spins
    # its idle threads; set before numpy is first imported, which it is not yet here), OpenCV and
    # torch, or they oversubscribe the cores (torch's convolutions ran several times slower).
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items):
    """Run the ``slow`` tests first (stable order otherwise): pytest-xdist deals the first quarter
    of the tests round robin and the rest on demand, so the long ones start early instead of
    leaving one worker busy at the end while the other idles."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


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
