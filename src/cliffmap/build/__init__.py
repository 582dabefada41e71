"""Building a map: plan the grid, discretise observations into tiles, fit every location,
assemble the map (:mod:`~cliffmap.build.tiles`), in memory or tile by tile with checkpoints
(:mod:`~cliffmap.build.driver`, :mod:`~cliffmap.build.checkpoint`) or on Dask
(:mod:`~cliffmap.build.distributed`)."""

from __future__ import annotations

from typing import Any

__all__ = ["build_map"]


def __getattr__(name: str) -> Any:
    """``build_map`` on first use (PEP 562): the observation store imports ``tiles``
    without pulling in the driver, which imports the store."""
    if name == "build_map":
        from cliffmap.build.driver import build_map

        return build_map
    raise AttributeError(f"module 'cliffmap.build' has no attribute {name!r}")
