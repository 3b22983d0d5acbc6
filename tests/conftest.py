"""Shared fixtures. `shared_dir` is ../shared (read-only data for tests and CI; absent in a user's clone)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("BOOK_SHARED_DIR", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} is absent: these tests need the project's shared data "
                    "(set BOOK_SHARED_DIR to its path)")
    return SHARED


@pytest.fixture(autouse=True)
def _seed_everything():
    import numpy as np
    import torch

    np.random.seed(0)
    torch.manual_seed(0)
    yield
