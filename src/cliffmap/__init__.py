"""cliffmap: Circular-Linear Flow Field maps (CLiFF-map, Kucner et al., RA-L 2017)."""

from cliffmap.errors import InputError, MapFormatError
from cliffmap.fit import SWGMM

__version__ = "0.1.0"

__all__ = ["SWGMM", "InputError", "MapFormatError", "__version__"]
