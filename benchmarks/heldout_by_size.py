"""Held-out nats per observation by the size of the training half, from ``heldout.py --csv``.

    python benchmarks/heldout_by_size.py ROWS.csv [ROWS.csv ...] [--against kde]

Where one model wins and where it loses: the scored cells of each data set
(Edinburgh days pooled) grouped by their number of training observations,
the pooled figure of every model in each group, the difference of the first
model to ``--against``, and the share of cells (and of held-out
observations) where ``--against`` is the better.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from heldout import _markdown

SIZES = [9, 50, 200, 1000, 5000, np.inf]
LABELS = ["10–50", "51–200", "201–1000", "1001–5000", "> 5000"]


def by_size(rows: pd.DataFrame, against: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The table by training size, and the per-data-set share of cells ``against`` wins."""
    rows = rows.assign(
        group=np.where(rows["dataset"].str.startswith("edinburgh-"), "edinburgh", rows["dataset"]),
        size=pd.cut(rows["n_train"], SIZES, labels=LABELS),
    )
    models = list(dict.fromkeys(rows["model"]))
    first = models[0]
    sums = rows.groupby(["group", "size", "model"], observed=True, sort=False)[
        ["loglik", "n_test"]
    ].sum()
    nats = (sums["loglik"] / sums["n_test"]).unstack("model")[models]
    counts = rows[rows["model"] == first].groupby(["group", "size"], observed=True, sort=False)
    table = pd.DataFrame({"cells": counts.size(), "held-out obs": counts["n_test"].sum()}).join(
        nats.round(3)
    )
    table[f"{first} − {against}"] = (nats[first] - nats[against]).round(3)
    table = table.reset_index()
    cell = rows.pivot_table(
        index=["group", "dataset", "location", "fold"], columns="model", values="loglik"
    )
    n = rows[rows["model"] == first].set_index(["group", "dataset", "location", "fold"])["n_test"]
    wins = cell[against] > cell[first]
    share = pd.DataFrame(
        {
            "cells": n.groupby(level="group", sort=False).size(),
            f"{against} better, share of cells": wins.groupby(level="group", sort=False).mean(),
            "share of held-out obs": (n * wins).groupby(level="group", sort=False).sum()
            / n.groupby(level="group", sort=False).sum(),
        }
    ).round(3)
    return table, share.reset_index()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("csv", nargs="+", type=Path)
    parser.add_argument("--against", default="kde")
    args = parser.parse_args()
    rows = pd.concat([pd.read_csv(path) for path in args.csv], ignore_index=True)
    table, share = by_size(rows, args.against)
    print(_markdown(table) + "\n\n" + _markdown(share))


if __name__ == "__main__":
    main()
