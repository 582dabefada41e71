"""Regenerate docs/wind-stability.png: the paper's Figs. 13-14 on the two wind sessions.

    python docs/make_wind_figures.py ../shared/data/wind-wada2010

Each session (``air.csv``, ``air_1.csv``, 30 anemometer stations) is built at its stations,
rebuilt on a common 0.25 m grid over the 4 m x 3.5 m room by Monte Carlo and by
Nadaraya-Watson imputation (kernel 0.5 m), and the two sessions' reconstructions are
compared cell by cell (summed pairwise sKLD, eqs. 20-22).  Rows: MC, NW; columns: the
reconstructed flow of the first session, its trust factor, the stability of the two sessions.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import cliffmap
from cliffmap.evaluate.stability import stability
from cliffmap.plot import layers as plot
from cliffmap.use.impute import impute

folder = Path(sys.argv[1])
GRID = {"step": 0.25, "bounds": (0.0, 4.0, 0.0, 3.5)}
sessions = [
    cliffmap.build_map(cliffmap.read(folder / name), radius=0.5, locations="stations")
    for name in ("air.csv", "air_1.csv")
]
figure, axes = plt.subplots(2, 3, figsize=(19, 11), layout="constrained")
for row, method in zip(axes, ("mc", "nw"), strict=True):
    rebuilt = [impute(s, method, 0.5, random_state=0, **GRID) for s in sessions]
    values = stability(rebuilt)
    plot.plot_modes(rebuilt[0], row[0])
    row[0].plot(sessions[0].x, sessions[0].y, "+", color="tab:blue", ms=8)
    row[0].set_title(f"{method.upper()} reconstruction, session 1 (stations: +)")
    plot.plot_trust(rebuilt[0], row[1])
    plot.plot_values(
        rebuilt[0],
        values,
        row[2],
        cmap="magma_r",
        label="summed sKLD [nats]",
        title=f"{method.upper()} stability, 2 sessions: median {np.nanmedian(values):.2f}",
    )
    print(
        f"{method}: stability median {np.nanmedian(values):.2f}, max {np.nanmax(values):.2f} nats; "
        f"trust median {np.nanmedian(rebuilt[0].dataset['trust']):.3f}"
    )
plot.save_figure(figure, Path(__file__).with_name("wind-stability.png"), dpi=70)
