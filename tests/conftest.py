"""Shared fixtures: where the real data sets are, and seeded generators."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

TWO_PI = 2 * np.pi


def data_root() -> Path | None:
    """The shared real data folder (``../shared/data`` or $CLIFFMAP_DATA)."""
    candidates = [
        os.environ.get("CLIFFMAP_DATA"),
        Path(__file__).resolve().parents[2] / "shared" / "data",
    ]
    for candidate in candidates:
        if candidate and Path(candidate).is_dir():
            return Path(candidate)
    return None


@pytest.fixture
def data_dir() -> Path:
    root = data_root()
    if root is None:
        pytest.skip("real data folder not found (../shared/data or $CLIFFMAP_DATA)")
    return root


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def flow(rng, n, theta, speed, sd_theta=0.15, sd_speed=0.1):
    """n observations of one flow, θ wrapped to [0, 2π)."""
    return np.column_stack(
        [rng.normal(theta, sd_theta, n) % TWO_PI, rng.normal(speed, sd_speed, n)]
    )
