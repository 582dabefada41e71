"""Observation readers: every supported file format to a validated observations table.

>>> from cliffmap import example_path
>>> from cliffmap.io.observations import read
>>> read(example_path(), format="edinburgh").attrs["sensor"]
'fixed'

:func:`read` picks the reader by ``format`` (one of :data:`FORMATS`, default
``"auto"``: :func:`detect_format`).  The tables are described in
:mod:`cliffmap.observations`.
"""

from cliffmap.io import _READER_NAMES
from cliffmap.io.observations.detect import detect_format as detect_format
from cliffmap.io.observations.edinburgh import read_edinburgh as read_edinburgh
from cliffmap.io.observations.generic import read_generic_csv as read_generic_csv
from cliffmap.io.observations.readers import FORMATS as FORMATS
from cliffmap.io.observations.readers import read as read
from cliffmap.io.observations.readers import read_atc as read_atc
from cliffmap.io.observations.readers import read_eth_ucy as read_eth_ucy
from cliffmap.io.observations.readers import read_station as read_station
from cliffmap.io.observations.readers import read_thor as read_thor
from cliffmap.io.observations.readers import read_thor_magni as read_thor_magni
from cliffmap.io.observations.rosbag import read_rosbag as read_rosbag

# the names cliffmap.io re-exports on first use: listed there, which imports none of them
__all__ = list(_READER_NAMES)
