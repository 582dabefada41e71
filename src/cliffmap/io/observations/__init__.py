"""Observation readers: every supported file format to a validated observations table.

>>> from cliffmap import example_path
>>> from cliffmap.io.observations import read
>>> read(example_path(), format="edinburgh").attrs["sensor"]
'fixed'

:func:`read` picks the reader by ``format`` (one of :data:`FORMATS`, default
``"auto"``: :func:`detect_format`).  The tables are described in
:mod:`cliffmap.observations`.
"""

from cliffmap.io.observations.detect import detect_format
from cliffmap.io.observations.edinburgh import read_edinburgh
from cliffmap.io.observations.generic import read_generic_csv
from cliffmap.io.observations.readers import (
    FORMATS,
    read,
    read_atc,
    read_eth_ucy,
    read_station,
    read_thor,
    read_thor_magni,
)
from cliffmap.io.observations.rosbag import read_rosbag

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
