"""Building a map: plan the grid, discretise observations into tiles, fit every location,
assemble the map (:mod:`~cliffmap.build.tiles`), in memory or tile by tile with checkpoints
(:mod:`~cliffmap.build.driver`, :mod:`~cliffmap.build.checkpoint`) or on Dask
(:mod:`~cliffmap.build.distributed`)."""

from cliffmap.build.driver import build_map

__all__ = ["build_map"]
