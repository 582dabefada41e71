"""Sphinx configuration of the cliffmap documentation.

Build (warnings are errors, as in ``.ci/run``)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

The API pages are autodoc of the installed (or ``src/``) package.  Importing the
modules loads NumPy, pandas, xarray and matplotlib, nothing heavier: Numba is mocked
(its kernels are private and nothing in a docstring needs them compiled), and the
optional extras (Dask, rosbags, plotly, scikit-learn) are imported by the package only
inside the functions that use them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
os.environ.setdefault("MPLBACKEND", "Agg")

from cliffmap import __version__  # noqa: E402

project = "cliffmap"
author = "cliffmap developers"
copyright = "cliffmap developers, MIT licence"  # noqa: A001
release = version = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "evaluation/table1*.md"]
# evaluation/ holds one run's output; its REPORT.md is a page, the tables are files.

myst_enable_extensions = ["dollarmath", "deflist"]
myst_heading_anchors = 3

autodoc_mock_imports = ["numba"]
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types
autosummary_generate = False

numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "furo"
html_title = f"cliffmap {release}"
html_static_path: list[str] = []

# Every documented function and method lists its parameters (numpydoc PR01), checked in
# the build.  Left out: fit/ (being reworked; its missing sections are listed in the
# issue), and the result and settings classes whose fields are documented as Attributes.
numpydoc_validation_checks = {"PR01"}
numpydoc_validation_exclude = {
    r"^cliffmap\.fit\.",
    r"\.(DivergenceResult|HistogramGrid|HistogramMap|DayEvaluation|Protocol|Grid|MotionTimes"
    r"|Layout|ObservationStore|PathCost|UpdateResult|Rollouts|Plan|Source|Tile)$",
}
