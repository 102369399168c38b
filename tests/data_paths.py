"""Where the workplace's shared test data lives (../shared/data from the repo root), if present."""

from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
SEVEN_SCENES = DATA / "7scenes"
YCB = DATA / "ycb"


def require_dir(path: Path) -> Path:
    if not path.is_dir():
        pytest.skip(f"shared test data not found at {path.resolve()} (only present inside the workplace)")
    return path
