"""Shared fixtures: single-threaded BLAS (before numpy loads) and the ../shared folder."""

from pathlib import Path

import pytest

import shm  # noqa: F401  (sets single-threaded BLAS before numpy is imported)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="session")
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared is not beside this checkout")
    return SHARED
