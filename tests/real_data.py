"""The shared real recordings (../shared/data/real beside the checkout): paths, or a clean skip when absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import REPO

REAL = REPO.parent / "shared" / "data" / "real"


def real_folder(name: str) -> Path:
    """``../shared/data/real/<name>``, skipping the test with a clear reason when it is absent (a user's clone)."""
    path = REAL / name
    if not path.is_dir():
        pytest.skip(f"real recording {path} absent (CI has ../shared/data/real beside the checkout)")
    return path
