"""The small observation file the command-line tests build from: two crossing flows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd


def two_flows_csv(path: Path, n: int = 1500, seed: int = 4) -> Path:
    """Write ``n`` velocities of two crossing flows (45° and 135°, 1 m/s) on a 4 x 3 m floor
    over 300 s, as a generic CSV (columns t, x, y, vx, vy), and return ``path``."""
    rng = np.random.default_rng(seed)
    theta = np.where(rng.random(n) < 0.5, np.pi / 4, 3 * np.pi / 4) + rng.normal(0, 0.1, n)
    speed = rng.normal(1.0, 0.1, n)
    frame = pd.DataFrame(
        {
            "t": np.sort(rng.uniform(0, 300, n)),
            "x": rng.uniform(0, 4, n),
            "y": rng.uniform(0, 3, n),
            "vx": speed * np.cos(theta),
            "vy": speed * np.sin(theta),
        }
    )
    frame.to_csv(path, index=False)
    return path
