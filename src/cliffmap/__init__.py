"""cliffmap: Circular-Linear Flow Field maps (CLiFF-map, Kucner et al., RA-L 2017).

>>> import cliffmap
>>> observations = cliffmap.read(cliffmap.example_path(), format="edinburgh")
>>> flow_map = cliffmap.build_map(observations, step=0.5, radius=0.5)
>>> flow_map
<CliffMap: 792 locations, 675 with a distribution>
>>> flow_map.save("forum.nc")  # doctest: +SKIP

The names below are imported when first used (PEP 562), so ``import cliffmap``
loads neither Numba nor xarray, and sets nothing in the process.
"""

from __future__ import annotations

import importlib

from cliffmap._version import __version__

TYPE_CHECKING = False  # typing is not imported at run time: Ctrl-C while starting is ours to catch
if TYPE_CHECKING:
    from typing import Any

#: Public name → the module that defines it.
_EXPORTS = {
    "SWGMM": "cliffmap.fit.estimator",
    "CliffMap": "cliffmap.map",
    "InputError": "cliffmap.errors",
    "MapFormatError": "cliffmap.errors",
    "build_map": "cliffmap.build.driver",
    "example_path": "cliffmap.datasets",
    "load": "cliffmap.io.maps.netcdf",
    "read": "cliffmap.io.observations.readers",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    """Import a public name on first use (PEP 562)."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'cliffmap' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
