"""cliffmap: Circular-Linear Flow Field maps (CLiFF-map, Kucner et al., RA-L 2017).

>>> import cliffmap
>>> observations = cliffmap.read(cliffmap.example_path(), format="edinburgh")  # doctest: +SKIP
>>> flow_map = cliffmap.build_map(observations, step=0.5, radius=0.5)        # doctest: +SKIP
>>> flow_map.save("forum.nc")                                                # doctest: +SKIP
"""

from cliffmap._version import __version__
from cliffmap.build import build_map
from cliffmap.datasets import example_path
from cliffmap.errors import InputError, MapFormatError
from cliffmap.fit import SWGMM
from cliffmap.io import read
from cliffmap.io.maps.netcdf import load
from cliffmap.map import CliffMap

__all__ = [
    "SWGMM",
    "CliffMap",
    "InputError",
    "MapFormatError",
    "__version__",
    "build_map",
    "example_path",
    "load",
    "read",
]
