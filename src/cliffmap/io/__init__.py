"""Files in and out: observation readers (:mod:`cliffmap.io.observations`), map formats
(:mod:`cliffmap.io.maps`) and the partitioned observation store (:mod:`cliffmap.io.store`,
:mod:`cliffmap.io.ingest`).

The observation readers' entry points are re-exported here:

>>> from cliffmap.io import read
>>> observations = read("tracks.24Aug.txt")            # doctest: +SKIP
"""

from cliffmap.io.observations import (
    FORMATS,
    detect_format,
    read,
    read_atc,
    read_edinburgh,
    read_eth_ucy,
    read_generic_csv,
    read_rosbag,
    read_station,
    read_thor,
    read_thor_magni,
)

__all__ = [
    "FORMATS",
    "detect_format",
    "read",
    "read_atc",
    "read_edinburgh",
    "read_eth_ucy",
    "read_generic_csv",
    "read_rosbag",
    "read_station",
    "read_thor",
    "read_thor_magni",
]
