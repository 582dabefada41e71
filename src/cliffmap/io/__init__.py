"""Files in and out: observation readers (:mod:`cliffmap.io.observations`), map formats
(:mod:`cliffmap.io.maps`) and the partitioned observation store (:mod:`cliffmap.io.store`,
:mod:`cliffmap.io.ingest`).

The observation readers' entry points are re-exported here, imported on first use
(PEP 562) so that the command line's help needs none of them:

>>> from cliffmap import example_path
>>> from cliffmap.io import read
>>> observations = read(example_path())  # the format is detected: an Edinburgh day
>>> observations.attrs["format"], len(observations)
('edinburgh', 39924)
"""

from __future__ import annotations

import importlib
from typing import Any

#: The names of the observation formats, ``--format``'s choices (:data:`FORMATS` maps
#: each to its reader; ``tests/test_readers.py`` checks they agree).
FORMAT_NAMES = (
    "auto",
    "csv",
    "edinburgh",
    "atc",
    "thor",
    "thor-magni",
    "lhmp",
    "eth-ucy",
    "station",
    "rosbag",
)

_READER_NAMES = (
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
)

__all__ = ["FORMAT_NAMES", *_READER_NAMES]


def __getattr__(name: str) -> Any:
    """The readers, from :mod:`cliffmap.io.observations` on first use (PEP 562)."""
    if name in _READER_NAMES:
        value = getattr(importlib.import_module("cliffmap.io.observations"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'cliffmap.io' has no attribute {name!r}")
