"""The most a file or an option may make cliffmap allocate, checked before the work.

A hostile or mistaken input (a small gzip expanding to gigabytes, a file that
is one huge line, a map or an image declaring billions of cells, an extent of
kilometres at a fine step) is refused with a one-line error naming it, rather
than exhausting memory.  Each limit is far above what real data sets need and
can be raised by an environment variable (read at import), or for the number
of grid locations by ``max_locations`` (``--max-locations``).
"""

from __future__ import annotations

import os

__all__ = [
    "MAX_IMAGE_PIXELS",
    "MAX_INPUT_BYTES",
    "MAX_LINE_BYTES",
    "MAX_LOCATIONS",
    "MAX_MAP_BYTES",
    "MAX_MAP_TEXT_BYTES",
    "mebibytes",
]

MiB = 2**20


def _setting(name: str, default: float) -> int:
    """The whole number in the environment variable ``name``, else ``default``."""
    value = os.environ.get(name, "")
    try:
        return int(float(value)) if value.strip() else int(default)
    except ValueError:
        return int(default)


MAX_INPUT_BYTES = _setting("CLIFFMAP_MAX_INPUT_MB", 512) * MiB
"""Most bytes (decompressed) a reader takes from one observations file: 512 MiB
(``CLIFFMAP_MAX_INPUT_MB``).  ``cliffmap ingest`` reads larger row-wise files in chunks."""

MAX_LINE_BYTES = _setting("CLIFFMAP_MAX_LINE_MB", 8) * MiB
"""Longest line of a text file, 8 MiB (``CLIFFMAP_MAX_LINE_MB``); the longest
line of the Edinburgh files (one track) is 82 kB."""

MAX_MAP_BYTES = _setting("CLIFFMAP_MAX_MAP_MB", 2048) * MiB
"""Most bytes of arrays a map file may declare, 2 GiB (``CLIFFMAP_MAX_MAP_MB``):
about 3.5 million locations of 8 components."""

MAX_MAP_TEXT_BYTES = _setting("CLIFFMAP_MAX_MAP_TEXT_MB", 32) * MiB
"""Largest XML or CSV map file, 32 MiB (``CLIFFMAP_MAX_MAP_TEXT_MB``): reading one takes
about 14 times its size in memory (measured on 24 Aug's map; ``cliffmap info`` of a
60 MiB XML map peaked at 1.1 GB), so under 1 GB; that is about 15 000 fitted locations
in XML, 37 000 in CSV."""

MAX_IMAGE_PIXELS = _setting("CLIFFMAP_MAX_IMAGE_PIXELS", 10**8)
"""Most pixels of an occupancy image, 10⁸ (``CLIFFMAP_MAX_IMAGE_PIXELS``): 10 000
pixels square, 500 m at 5 cm.  Above 1.8·10⁸, Pillow refuses the image itself."""

MAX_LOCATIONS = _setting("CLIFFMAP_MAX_LOCATIONS", 2 * 10**6)
"""Most grid locations a build allocates, 2 million (``--max-locations``,
``CLIFFMAP_MAX_LOCATIONS``): a 700 m square at 0.5 m."""


def mebibytes(n: int) -> str:
    """``n`` bytes in words, e.g. ``"512 MiB"``."""
    return f"{n / MiB:,.0f} MiB"
