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


@pytest.fixture(scope="session")
def fade_face():
    """``fade(alphas) -> list of (150, 200) float32 grey frames``: an lfw_subset training face, 60 px
    wide at (x, y) = (100, 50), blended by each alpha into a noise texture of its own mean and
    contrast over a smooth background (0: the face, 1: noise). For the face followers' tests."""
    import cv2
    import numpy as np

    from tracking.face.detection.training_data import lfw_training_faces

    rng = np.random.default_rng(7)
    bg = cv2.GaussianBlur(rng.random((150, 200)).astype(np.float32), (0, 0), 3) * 0.3 + 0.35
    face = cv2.resize(lfw_training_faces()[5].astype(np.float32), (60, 60), interpolation=cv2.INTER_CUBIC)
    noise = cv2.GaussianBlur(rng.random((60, 60)).astype(np.float32), (0, 0), 1.2)
    noise = (noise - noise.mean()) / noise.std() * face.std() + face.mean()

    def fade(alphas):
        frames = []
        for a in alphas:
            img = bg.copy()
            img[50:110, 100:160] = (1 - a) * face + a * noise
            frames.append(img)
        return frames

    return fade


@pytest.fixture(scope="session")
def write_wmv():
    """``write_wmv(path, frames, fps=10) -> path``: a Windows Media video (WMV2 in an ASF container,
    as PyAV's FFmpeg encodes it) of (H, W, 3) uint8 BGR frames, H and W even. For the tests that
    videos are recognised by their content, whatever container FFmpeg decodes."""
    import av

    def write(path, frames, fps=10):
        h, w = frames[0].shape[:2]
        with av.open(str(path), mode="w", format="asf") as out:
            s = out.add_stream("wmv2", rate=int(fps))
            s.width, s.height, s.pix_fmt = w, h, "yuv420p"
            for f in frames:
                for p in s.encode(av.VideoFrame.from_ndarray(f, format="bgr24")):
                    out.mux(p)
            for p in s.encode():
                out.mux(p)
        return path

    return write
