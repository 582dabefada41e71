"""Shared fixtures: where the real data sets are, and seeded generators."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from cliffmap.errors import InputError

TWO_PI = 2 * np.pi


def data_root() -> Path | None:
    """The shared real data folder: ``$CLIFFMAP_DATA``, else ``../shared/data`` beside the repo.

    The one place the tests look for it (:func:`data_path` and the ``data_dir``
    fixture skip when it is absent; collection-time parametrisations list it).
    """
    env = os.environ.get("CLIFFMAP_DATA")
    candidate = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    return candidate if candidate.is_dir() else None


def _skip_reason() -> str:
    where = os.environ.get("CLIFFMAP_DATA") or "../shared/data"
    return f"real data folder not found ({where}; set CLIFFMAP_DATA to the shared/data folder)"


def data_path(*parts: str) -> Path:
    """A file or folder of the shared data folder, or skip the test saying which is missing."""
    root = data_root()
    if root is None:
        pytest.skip(_skip_reason())
    path = root.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{Path(*parts)} is not in the real data folder {root}")
    return path


@pytest.fixture
def data_dir() -> Path:
    """The shared real data folder, or skip the test."""
    root = data_root()
    if root is None:
        pytest.skip(_skip_reason())
    return root


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def flow(rng, n, theta, speed, sd_theta=0.15, sd_speed=0.1):
    """n observations of one flow, θ wrapped to [0, 2π)."""
    return np.column_stack(
        [rng.normal(theta, sd_theta, n) % TWO_PI, rng.normal(speed, sd_speed, n)]
    )


def one_line_error(result, *fragments):
    """Exit 2, one ``cliffmap: error:`` line on stderr with each of ``fragments``, no traceback."""
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("cliffmap: error:"), result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


# ------------------------------------------------ fuzzing (tests/test_hostile.py, test_rosbag.py)
_TOKENS = [b"nan", b"inf", b"-1e308", b"1e19", b"\x00", b"\xff\xfe", b",", b"\n", b"\r", b"<", b"-"]


def mutants(data, seed, count):
    """``count`` seeded mutations of ``data``: flipped bytes, tokens, cuts, repeats."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        out = bytearray(data)
        for _ in range(int(rng.integers(1, 4))):
            at = int(rng.integers(0, max(len(out), 1)))
            kind = int(rng.integers(0, 5))
            if kind == 0:
                out[at : at + 1] = bytes([int(rng.integers(0, 256))])
            elif kind == 1:
                out[at:at] = _TOKENS[int(rng.integers(0, len(_TOKENS)))]
            elif kind == 2:
                del out[at:]
            elif kind == 3:
                del out[at : at + int(rng.integers(1, 40))]
            else:
                out[at:at] = out[at : at + int(rng.integers(1, 200))] * 3
        yield bytes(out)


def succeeds_or_names(call, path):
    """``call()`` succeeds or raises an InputError whose one line names ``path``."""
    try:
        call()
    except InputError as exc:
        assert str(exc).startswith(str(path)), str(exc)
        assert "\n" not in str(exc), str(exc)
