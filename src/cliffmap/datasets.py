"""The example data bundled with the package (see ``cliffmap/data/README.md``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["example_path"]


def example_path() -> Path:
    """Path of the bundled Edinburgh Informatics Forum day (25 Aug 2009, gzip).

    Cite B. Majecka, "Statistical models of pedestrian behaviour in the
    Forum", MSc Dissertation, University of Edinburgh, 2009.
    """
    return Path(str(resources.files("cliffmap") / "data" / "tracks.25Aug.txt.gz"))
