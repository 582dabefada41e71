"""Regenerate the "after" pictures of docs/plots.md (issue 12 point 11).

    python -m cliffmap build ../shared/data/edinburgh-forum/tracks.24Aug.txt -o edi.nc
    python -m cliffmap build \\
        ../shared/data/atc-20121024-1hz/split_data_random/atc-1024-10_train.csv \\
        --step 1 --radius 1 -o atc.nc
    python -m cliffmap build ../shared/data/wind-wada2010/air.csv --format station --at-stations \\
        --radius 0.5 -o wind.nc
    python docs/make_plot_pictures.py MAPS_FOLDER ../shared/data docs/pictures

Each layer is drawn as ``cliffmap plot`` draws it, on a figure of
``layers.map_figure(map)`` (the map's aspect).  The "before" pictures are
``cliffmap plot ... --dpi 60`` of the code before these changes, on the same maps.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np

import cliffmap
from cliffmap.grid import Grid, associate
from cliffmap.plot import layers

maps, data, out = (Path(a) for a in sys.argv[1:4])
inputs = {
    "edi": (data / "edinburgh-forum/tracks.24Aug.txt", {}),
    "atc": (data / "atc-20121024-1hz/split_data_random/atc-1024-10_train.csv", {}),
    "wind": (data / "wind-wada2010/air.csv", {"format": "station"}),
}
for name, (path, options) in inputs.items():
    flow_map = cliffmap.load(maps / f"{name}.nc")
    observations = cliffmap.read(path, **options)
    for layer in ("modes", "motion", "trust", "observations"):
        figure, ax = layers.map_figure(flow_map)
        if layer == "observations":
            layers.plot_observations(observations, ax)
        else:
            getattr(layers, f"plot_{layer}")(flow_map, ax)
        layers.save_figure(figure, out / f"after-{name}-{layer}.png", dpi=60)
        print(out / f"after-{name}-{layer}.png")
    if name == "edi":
        index = 400
        here = Grid.points(flow_map.x[[index]], flow_map.y[[index]])
        _, idx = associate(here, observations["x"].to_numpy(), observations["y"].to_numpy(),
                           float(flow_map.dataset.attrs["radius"]))  # fmt: skip
        moving = observations.iloc[idx]
        samples = moving[moving["speed"] > 0][["theta", "speed"]].to_numpy()
        figure = layers.plot_location(flow_map, index, samples)
        layers.save_figure(figure, out / "after-edi-location.png", dpi=60)
        print(out / "after-edi-location.png", np.round(samples.shape, 0))
