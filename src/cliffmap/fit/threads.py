"""Numba's threads for the compiled fit kernels: idle threads sleep instead of spinning.

The kernels (:mod:`cliffmap.fit.em_kernel`, :mod:`cliffmap.fit.mean_shift_kernel`)
run locations in parallel with ``numba.prange``.  On Linux Numba's threads are
OpenMP's (GNU libgomp), whose idle threads busy-wait for the next parallel
region by default; a build launches hundreds of short regions, and on a
machine whose cores are taken that spinning steals the core from the working
thread (measured on 24 Aug under load: 3.8 s CPU end to end against 2.9 s).
``OMP_WAIT_POLICY=PASSIVE`` makes them sleep.  It is only a default: a value
already in the environment is kept, and it must be set before the OpenMP
runtime loads, which Numba does at the first parallel call, after this import.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
