"""Thread settings are the build's, not the import's (issue 11 point 4)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

# fresh interpreters: this test process may have loaded the kernels already
IMPORT = """
import os
before = dict(os.environ)
import cliffmap, cliffmap.fit
import cliffmap.fit.em_kernel, cliffmap.fit.mean_shift_kernel, cliffmap.fit.ridgeline_kernel
assert dict(os.environ) == before, set(os.environ.items()) ^ set(before.items())
print("ok")
"""

BUILD = """
import os
before = os.environ.get("OMP_WAIT_POLICY")
import cliffmap
from cliffmap.build import driver
seen = []
fit_many = driver.fit_many
def recording(*args, **kwargs):
    seen.append(os.environ.get("OMP_WAIT_POLICY"))
    return fit_many(*args, **kwargs)
driver.fit_many = recording
observations = cliffmap.read(cliffmap.example_path(), format="edinburgh")
cliffmap.build_map(observations, step=2.0, radius=1.0, bounds=(4, 8, 4, 8))
assert seen and set(seen) == {EXPECTED}, seen
# (joblib, which builds in processes import, sets KMP_* variables of Intel's OpenMP: not ours)
assert os.environ.get("OMP_WAIT_POLICY") == before
print("ok")
"""


def _run(code: str, preset: str | None = None) -> None:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if preset is not None:
        env["OMP_WAIT_POLICY"] = preset
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_importing_the_fit_leaves_the_environment_unchanged():
    _run(IMPORT)


@pytest.mark.slow
@pytest.mark.parametrize("preset", [None, "ACTIVE"])
def test_a_build_sleeps_idle_openmp_threads_and_restores_the_environment(preset):
    """PASSIVE for the build's fits unless the user set a value (which wins); then as before."""
    _run(BUILD.replace("EXPECTED", repr(preset or "PASSIVE")), preset)
