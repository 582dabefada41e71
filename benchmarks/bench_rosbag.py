"""Benchmark: reading people tracks from a ROS1 bag and a ROS2 mcap bag.

    python benchmarks/bench_rosbag.py [--people 400]

Writes, in a temporary folder, one bag of each kind holding the two crossing flows of
``tests/test_rosbag.py`` (10 Hz ``people_msgs/People`` messages, ``--people`` walkers per
flow) and prints the time :func:`cliffmap.io.read` takes for each.  Not part of the test suite.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from cliffmap.io import read
from test_rosbag import Bag, crossing_flows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--people", type=int, default=400, help="walkers per flow")
    frames = crossing_flows(np.random.default_rng(0), n_people=parser.parse_args().people)
    positions = sum(len(persons) for _, persons in frames)
    with tempfile.TemporaryDirectory() as folder:
        for kind in ("ros1", "mcap"):
            bag = Bag(Path(folder) / f"bench-{kind}", kind)
            for stamp, persons in frames:
                bag.write("/people", bag.people(stamp, persons), stamp)
            path = bag.close()
            start = time.perf_counter()
            observations = read(path)
            seconds = time.perf_counter() - start
            print(
                f"{kind}: {len(frames)} messages, {positions} positions -> "
                f"{len(observations)} velocities in {seconds:.2f} s "
                f"({positions / seconds:,.0f} positions/s)"
            )


if __name__ == "__main__":
    main()
