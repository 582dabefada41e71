"""Regenerate docs/edinburgh-27aug.png, the README's picture (paper Fig. 10 a-c).

    python docs/make_readme_figure.py ../shared/data/edinburgh-forum/tracks.27Aug.txt MAP.nc

MAP.nc is the map of that day from ``cliffmap build`` at 0.5 m step and radius.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import cliffmap
from cliffmap.plot import layers as plot

observations = cliffmap.read(sys.argv[1])
flow_map = cliffmap.load(sys.argv[2])
figure, axes = plt.subplots(1, 3, figsize=(24, 6.5), layout="constrained")
plot.plot_observations(observations, axes[0])
plot.plot_modes(flow_map, axes[1])
plot.plot_motion(flow_map, axes[2])
figure.suptitle(f"Edinburgh Informatics Forum, {Path(sys.argv[1]).name}: 0.5 m grid, 0.5 m radius")
plot.save_figure(figure, Path(__file__).with_name("edinburgh-27aug.png"), dpi=80)
