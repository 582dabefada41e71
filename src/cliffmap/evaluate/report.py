"""Tables and figures of an evaluation (paper Table I and Figs. 6–9, 11–12).

Everything here is drawn from the per-location results of
:func:`cliffmap.evaluate.protocol.evaluate_day` (columns
:data:`~cliffmap.evaluate.protocol.COLUMNS`), so a figure can be redrawn from
the CSV without refitting anything.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from cliffmap.evaluate.histogram import FLOOR_WEIGHT
from cliffmap.evaluate.protocol import DayEvaluation, Protocol
from cliffmap.fileutil import atomic_path
from cliffmap.map import CliffMap
from cliffmap.plot import layers as plots

__all__ = [
    "JUDGES",
    "PAPER_TABLE_I_MEAN",
    "SUMMARY_COLUMNS",
    "divergence_maps_figure",
    "kernel_boxplot_figure",
    "markdown_table",
    "reconstruction_figure",
    "summary",
    "table_one",
    "write_report",
]

#: Columns of ``summary.csv``.
SUMMARY_COLUMNS = [
    "day",
    "method",
    "spacing_m",
    "kernel_m",
    "mean_divergence_bits",
    "n_locations",
    "mean_loglik_nats",
]

#: The two judges of Table I: column of :func:`summary` → (short name, title).
JUDGES = {
    "mean_divergence_bits": (
        "divergence_bits",
        "k-NN divergence (eq. 19), bits; lower is better",
    ),
    "mean_loglik_nats": (
        "loglik_nats",
        "mean log-likelihood, nats per moving observation; higher is better",
    ),
}

#: The "Mean" row of the paper's Table I (bits; nine September days, MATLAB code).
PAPER_TABLE_I_MEAN = {
    "CLiFF": 4.872,
    "Hist.": 5.447,
    "Hist. interp 1m": 6.046,
    "Hist. interp 4m": 6.115,
    "MC 1m": 5.527,
    "MC 4m": 6.087,
    "NW 1m": 5.833,
    "NW 4m": 6.144,
}


def summary(results: pd.DataFrame, common: bool = True) -> pd.DataFrame:
    """Mean divergence, number of scored locations and mean log-likelihood per
    (day, method, spacing, kernel).

    With ``common`` (the default), each mean is over the locations that every
    model it is compared with could score: the dense CLiFF-map and histogram
    share one set, and so do all reconstructions from one sub-grid (every
    method and kernel) — a model that leaves a hard location without a
    distribution is not rewarded for it.  Otherwise each mean is over the
    locations that model scored.  ``mean_loglik_nats`` is the mean of
    ``loglik_nats`` over the same locations as the divergence (a location
    without a moving observation, possible with station data, is left out of
    it).  Rows keep the order of first appearance.

    Parameters
    ----------
    results : pandas.DataFrame
        The per-location scores of one or more days.
    common : bool
        Average over the locations every compared model scored (see above).
    """
    keys = ["day", "method", "spacing_m", "kernel_m"]
    scored = results[np.isfinite(results["divergence_bits"])]
    if common and not scored.empty:
        dense = scored["method"].isin(["cliff", "histogram"])
        group = np.where(dense, -1.0, scored["spacing_m"].to_numpy())
        kernel = scored["kernel_m"].fillna(-1.0).map("{:g}".format)
        frame = scored.assign(_group=group, _model=scored["method"] + "/" + kernel)
        models = frame.groupby(["day", "protocol", "_group"])["_model"].transform("nunique")
        per_location = frame.groupby(["day", "protocol", "_group", "location"])["_model"]
        scored = scored[(per_location.transform("nunique") == models).to_numpy()]
    table = (
        scored.groupby(keys, sort=False, dropna=False)
        .agg(
            mean_divergence_bits=("divergence_bits", "mean"),
            n_locations=("divergence_bits", "count"),
            mean_loglik_nats=("loglik_nats", "mean"),
        )
        .reset_index()
    )
    return table[SUMMARY_COLUMNS]


def table_one(
    table: pd.DataFrame, kernel: float, judge: str = "mean_divergence_bits"
) -> pd.DataFrame:
    """The shape of the paper's Table I: one row per day and a mean row, of one judge.

    ``table`` is a :func:`summary` of one protocol; the MC and NW columns are
    those of the given kernel size (the full sweep is in ``table`` itself);
    ``judge`` is a key of :data:`JUDGES` (bits, the paper's, or nats).

    Parameters
    ----------
    table : pandas.DataFrame
        A :func:`summary` of one protocol.
    kernel : float
        The kernel size σ, m, of the MC and NW columns.
    judge : str
        A key of :data:`JUDGES`.
    """
    if judge not in JUDGES:
        raise ValueError(f"judge must be one of {', '.join(JUDGES)}, not {judge!r}")
    columns: dict[str, pd.Series] = {}

    def column(name: str, method: str, spacing: float | None, with_kernel: bool) -> None:
        rows = table[table["method"] == method]
        if spacing is not None:
            rows = rows[np.isclose(rows["spacing_m"], spacing)]
        if with_kernel:
            rows = rows[np.isclose(rows["kernel_m"], kernel)]
        columns[name] = rows.set_index("day")[judge]

    column("CLiFF", "cliff", None, False)
    column("Hist.", "histogram", None, False)
    spacings = sorted(table.loc[table["method"] == "hist_interp", "spacing_m"].unique())
    for method, label, with_kernel in (
        ("hist_interp", "Hist. interp", False),
        ("mc", "MC", True),
        ("nw", "NW", True),
    ):
        for spacing in spacings:
            column(f"{label} {spacing:g}m", method, spacing, with_kernel)
    days = list(dict.fromkeys(table["day"]))
    out = pd.DataFrame(columns).reindex(days)
    out.loc["Mean"] = out.mean()
    out.index.name = "day"
    return out


def markdown_table(frame: pd.DataFrame, digits: int = 3) -> str:
    """A pipe table of ``frame`` (index as the first column), numbers to ``digits`` places.

    Parameters
    ----------
    frame : pandas.DataFrame
        The table.
    digits : int
        Decimal places of the numbers.
    """

    def cell(value: object) -> str:
        if isinstance(value, float | np.floating):
            return "" if np.isnan(value) else f"{value:.{digits}f}"
        return str(value)

    header = [str(frame.index.name or ""), *map(str, frame.columns)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for index, row in frame.iterrows():
        lines.append("| " + " | ".join([cell(index), *map(cell, row.to_list())]) + " |")
    return "\n".join(lines)


def kernel_boxplot_figure(results: pd.DataFrame, title: str = "") -> Figure:
    """Box plots of divergence against kernel size, MC beside NW, per spacing (paper Fig. 9).

    The dense CLiFF-map's divergences are the leftmost box of each panel, as
    the reference the reconstructions are "close to".

    Parameters
    ----------
    results : pandas.DataFrame
        The per-location scores of one day and protocol.
    title : str
        Figure title.
    """
    spacings = sorted(results.loc[results["method"].isin(["mc", "nw"]), "spacing_m"].unique())
    figure = Figure(figsize=(5.5 * max(1, len(spacings)), 4.5), layout="constrained")
    axes = figure.subplots(1, max(1, len(spacings)), squeeze=False)[0]
    dense = results.loc[results["method"] == "cliff", "divergence_bits"].dropna()
    for ax, spacing in zip(axes, spacings, strict=False):
        rows = results[np.isclose(results["spacing_m"], spacing)]
        kernels = sorted(rows["kernel_m"].dropna().unique())
        data, positions, colours = [dense.to_numpy()], [0.0], ["0.6"]
        for i, kernel in enumerate(kernels, start=1):
            for offset, method, colour in ((-0.18, "mc", "tab:blue"), (0.18, "nw", "tab:orange")):
                sel = rows[(rows["method"] == method) & np.isclose(rows["kernel_m"], kernel)]
                data.append(sel["divergence_bits"].dropna().to_numpy())
                positions.append(i + offset)
                colours.append(colour)
        boxes = ax.boxplot(
            data, positions=positions, widths=0.3, patch_artist=True, showfliers=False
        )
        for patch, colour in zip(boxes["boxes"], colours, strict=True):
            patch.set_facecolor(colour)
        ax.set_xticks(range(len(kernels) + 1), ["dense", *(f"{k:g}" for k in kernels)])
        ax.set_xlabel("kernel size σ [m]")
        ax.set_ylabel("divergence [bits]")
        ax.set_title(f"from a {spacing:g} m sub-grid")
        ax.plot([], [], "s", color="tab:blue", label="MC")
        ax.plot([], [], "s", color="tab:orange", label="NW")
        ax.legend(loc="upper right")
    figure.suptitle(title)
    return figure


def divergence_maps_figure(
    cliffmap: CliffMap, results: pd.DataFrame, panels: list[tuple[str, pd.DataFrame]]
) -> Figure:
    """Divergence per location as a map and as a histogram, one column per model (Figs. 6–8).

    ``panels`` lists (title, rows of ``results`` for one model); all maps
    share one colour scale.

    Parameters
    ----------
    cliffmap : CliffMap
        The dense map whose locations the divergences belong to.
    results : pandas.DataFrame
        The per-location scores (:attr:`~cliffmap.evaluate.protocol.DayEvaluation.results`).
    panels : list of (str, pandas.DataFrame)
        One (title, rows) per model.
    """
    figure = Figure(figsize=(4.8 * len(panels), 7.5), layout="constrained")
    axes = figure.subplots(2, len(panels), squeeze=False, height_ratios=[3, 2])
    finite = results["divergence_bits"].to_numpy()
    finite = finite[np.isfinite(finite)]
    low, high = np.quantile(finite, [0.02, 0.98]) if finite.size else (0.0, 1.0)
    bins = np.linspace(low, high, 30)
    for (title, rows), top, bottom in zip(panels, axes[0], axes[1], strict=True):
        values = np.full(cliffmap.n_locations, np.nan)
        values[rows["location"].to_numpy()] = rows["divergence_bits"].to_numpy()
        plots.plot_values(cliffmap, values, top, cmap="magma_r", label="bits", title=title)
        for artist in top.collections:
            artist.set_clim(low, high)
        scored = rows["divergence_bits"].dropna()
        bottom.hist(scored.clip(low, high), bins=bins, color="0.4")
        bottom.set_xlabel(f"divergence [bits]; mean {scored.mean():.2f}, n = {scored.size}")
        bottom.set_ylabel("locations")
    return figure


def reconstruction_figure(sparse: CliffMap, mc: CliffMap, nw: CliffMap, title: str) -> Figure:
    """Sparse input, MC and NW reconstructions side by side (paper Figs. 11–12).

    Parameters
    ----------
    sparse : CliffMap
        The sparse input map.
    mc, nw : CliffMap
        Its Monte Carlo and Nadaraya–Watson reconstructions.
    title : str
        Figure title.
    """
    figure = Figure(figsize=(16, 5.2), layout="constrained")
    axes = figure.subplots(1, 3)
    for ax, (name, cliffmap) in zip(
        axes, (("sparse input", sparse), ("MC", mc), ("NW", nw)), strict=True
    ):
        plots.plot_modes(cliffmap, ax, min_weight=0.05)
        kernel = cliffmap.dataset.attrs.get("kernel")
        ax.set_title(name if kernel is None else f"{name}, kernel {float(kernel):g} m")
    axes[0].plot(sparse.x, sparse.y, "+", color="tab:blue", ms=7, mew=1.2)
    figure.suptitle(title)
    return figure


def _slug(value: float) -> str:
    return f"{value:g}".replace(".", "p")


def write_report(
    directory: Path,
    evaluations: dict[str, DayEvaluation],
    protocol: Protocol,
    *,
    table_kernel: float,
    notes: dict[str, str] | None = None,
    dpi: int = 120,
) -> list[Path]:
    """Write every table and figure of an evaluation into ``directory`` (each file atomically).

    Files: ``divergence.csv`` (every per-location score, both judges),
    ``summary.csv`` (the paper's in-sample protocol, :data:`SUMMARY_COLUMNS`),
    ``summary_heldout.csv``, ``table1.md``/``table1.csv`` (and ``_heldout``;
    one block per judge of :data:`JUDGES`, the CSV's first column naming it),
    ``REPORT.md`` (which judge decides, settings, sample counts, wall times,
    the tables beside the paper's), and per day
    ``<day>/kernels_<protocol>.png`` (Fig. 9), ``<day>/divergence_dense.png``
    (Fig. 6), ``<day>/divergence_<s>m.png`` (Figs. 7–8) and
    ``<day>/reconstruction_<s>m.png`` (Figs. 11–12).

    Returns the paths written.

    Parameters
    ----------
    directory : pathlib.Path
        The output folder (created).
    evaluations : dict of str to DayEvaluation
        Day name → :func:`~cliffmap.evaluate.protocol.evaluate_day` result.
    protocol : Protocol
        The settings the evaluations ran with.
    table_kernel : float
        Kernel size σ, m, of the MC and NW columns of Table I.
    notes : dict of str to str, optional
        A note per day for the report (e.g. what the reader dropped).
    dpi : int
        Resolution of the figures.
    """
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def text(path: Path, content: str) -> None:
        with atomic_path(path) as tmp:
            Path(tmp).write_text(content, encoding="utf-8")
        written.append(path)

    def csv(path: Path, frame: pd.DataFrame, index: bool = False) -> None:
        with atomic_path(path) as tmp:
            frame.to_csv(tmp, index=index, float_format="%.6g")
        written.append(path)

    def figure(path: Path, fig: Figure) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        plots.save_figure(fig, path, dpi=dpi)
        written.append(path)

    results = pd.concat([e.results for e in evaluations.values()], ignore_index=True)
    csv(directory / "divergence.csv", results)
    tables: dict[str, dict[str, pd.DataFrame]] = {}
    for name, suffix in (("in-sample", ""), ("held-out", "_heldout")):
        rows = results[results["protocol"] == name]
        if rows.empty:
            continue
        table = summary(rows)
        csv(directory / f"summary{suffix}.csv", table)
        tables[name] = {judge: table_one(table, table_kernel, judge) for judge in JUDGES}
        both = pd.concat(
            {JUDGES[judge][0]: one for judge, one in tables[name].items()}, names=["judge"]
        )
        csv(directory / f"table1{suffix}.csv", both, index=True)
        text(directory / f"table1{suffix}.md", _judge_blocks(tables[name]) + "\n")

    for day, evaluation in evaluations.items():
        folder = directory / day
        for name in evaluation.dense:
            rows = evaluation.results[evaluation.results["protocol"] == name]
            if rows["method"].isin(["mc", "nw"]).any():
                title = f"{day}, {name}: reconstruction vs kernel"
                figure(folder / f"kernels_{name}.png", kernel_boxplot_figure(rows, title))
        rows = evaluation.results[evaluation.results["protocol"] == protocol.protocols[0]]
        dense = evaluation.dense[protocol.protocols[0]]
        groups = {
            "dense": [
                ("dense CLiFF-map", rows[rows["method"] == "cliff"]),
                ("dense histogram", rows[rows["method"] == "histogram"]),
            ]
        }
        for spacing in protocol.spacings:
            at = np.isclose(rows["spacing_m"], spacing)
            panels = groups[f"{_slug(spacing)}m"] = []
            for method, label in (("mc", "MC"), ("nw", "NW")):
                chosen = (rows["method"] == method) & np.isclose(rows["kernel_m"], table_kernel)
                if (at & chosen).any():
                    panels.append(
                        (f"{label} from {spacing:g} m, σ = {table_kernel:g} m", rows[at & chosen])
                    )
            if (at & (rows["method"] == "hist_interp")).any():
                panels.append(
                    (
                        f"hist. interp. from {spacing:g} m",
                        rows[at & (rows["method"] == "hist_interp")],
                    )
                )
        for suffix, panels in groups.items():
            if panels:
                path = folder / f"divergence_{suffix}.png"
                figure(path, divergence_maps_figure(dense, rows, panels))
        for spacing in protocol.spacings:
            key = (protocol.protocols[0], spacing)
            wanted = (("sparse", None), ("mc", table_kernel), ("nw", table_kernel))
            sparse, mc, nw = (evaluation.reconstructions.get((*key, m, k)) for m, k in wanted)
            if sparse is not None and mc is not None and nw is not None:
                title = f"{day}: rebuilt from a {spacing:g} m sub-grid"
                path = folder / f"reconstruction_{_slug(spacing)}m.png"
                figure(path, reconstruction_figure(sparse, mc, nw, title))
    report = _report_text(results, evaluations, protocol, tables, table_kernel, notes)
    text(directory / "REPORT.md", report)
    return written


def _judge_blocks(tables: dict[str, pd.DataFrame]) -> str:
    """Table I of each judge (:data:`JUDGES`) under its title, as markdown."""
    return "\n\n".join(
        f"**{JUDGES[judge][1]}**\n\n{markdown_table(table)}" for judge, table in tables.items()
    )


def _report_text(
    results: pd.DataFrame,
    evaluations: dict[str, DayEvaluation],
    protocol: Protocol,
    tables: dict[str, dict[str, pd.DataFrame]],
    table_kernel: float,
    notes: dict[str, str] | None,
) -> str:
    counts = results.groupby("protocol")["n_observations"].describe()[["min", "50%", "max"]]
    samples = results.groupby("protocol")["n_samples"].describe()[["min", "50%", "max"]]
    paper = pd.DataFrame([PAPER_TABLE_I_MEAN], index=["paper (Table I mean)"])
    lines = [
        "# cliffmap evaluate",
        "",
        "Two judges of each model at each location: the divergence of the paper (eq. 19, k-NN,",
        "bits, d = 2, θ periodic) between the observations there and samples drawn from the",
        "model (Kucner et al. 2017, Sec. IV-A), and the mean log-density of the moving",
        "observations there under the model (nats per observation).",
        "",
        "## Which judge decides",
        "",
        "The held-out log-likelihood (Table I, held-out, nats; higher is better). At a",
        "location, its expectation is E_p[log q] = -H(p) - KL(p || q) for the flow p there and",
        "a model q fitted to other tracks: H(p) is the same for every model, so the difference",
        "between two models' log-likelihoods is an unbiased estimate of the difference of their",
        "divergences from the flow, computed from the observations and the model's density",
        "alone. The k-NN divergence estimates the same divergence through samples drawn from",
        "the model and nearest-neighbour distances on axes scaled per location, with a bias",
        "that depends on the sample sizes and on the model. On synthetic truths of known",
        "divergence the log-likelihood orders the models as their true divergence does more",
        "faithfully than the k-NN estimate, most of all at small n (benchmarks/judge_study.py;",
        "docs/evaluation.md, section 'Which judge').",
        "In-sample, both judges reward a model that reproduces its own data (a fine",
        "histogram): those tables are the paper's protocol, for comparison, not a verdict.",
        "",
        "## Settings",
        "",
        f"- dense map: step {protocol.step:g} m, radius {protocol.radius:g} m; "
        f"scored locations have >= {protocol.min_observations} observations",
        f"- sparse sub-grids: {', '.join(f'{s:g}' for s in protocol.spacings)} m; "
        f"kernels σ: {', '.join(f'{k:g}' for k in protocol.kernels)} m; "
        f"{protocol.virtual_samples} virtual observations per imputed location",
        f"- histogram bins: {protocol.theta_bin:g} rad × {protocol.speed_bin:g} m/s; "
        f"mixtures fitted by the {protocol.method!r} method",
        f"- k = {protocol.k}; samples per location m = max(n, {protocol.min_samples}); "
        f"seed {protocol.seed}",
        f"- held-out: {protocol.test_fraction:.0%} of the tracks scored, the rest fitted",
        f"- Table I's MC and NW columns use σ = {table_kernel:g} m (every kernel: summary.csv)",
        "- reconstructions are scored at the rebuilt locations only (not on the sub-grid)",
        "- each mean is over the locations that every model it is compared with scored",
        "  (dense: CLiFF and histogram; one sub-grid: every reconstruction and kernel)",
        "- log-likelihood: of the moving observations only (speed > 0; a no-motion",
        "  observation has no direction and the models are densities of motion); a",
        f"  histogram's density is mixed with {FLOOR_WEIGHT:.0%} of a broad density (uniform",
        "  in θ, half-normal in ρ of scale twice the root-mean-square moving speed of the",
        "  fitted observations), so an empty bin is not -inf; the mixtures' densities are",
        "  used as they are; the k-NN judge samples the histograms without that floor",
        "",
        "Observations per scored location (min / median / max):",
        "",
        markdown_table(counts, digits=0),
        "",
        "Samples drawn per location and model:",
        "",
        markdown_table(samples, digits=0),
        "",
        "## Days",
        "",
    ]
    for day, evaluation in evaluations.items():
        note = (notes or {}).get(day, "")
        lines.append(f"- {day}: {evaluation.seconds:.1f} s{'; ' + note if note else ''}")
    for name, by_judge in tables.items():
        lines += ["", f"## Table I, {name}", "", _judge_blocks(by_judge)]
    lines += [
        "",
        "For comparison, the paper's mean row (nine September 2009 days, its own code; bits):",
        "",
        markdown_table(paper),
        "",
        "Compare orderings and gaps, not digits: the absolute bits depend on the",
        "estimator's scaling, the samples drawn and the dequantization (docs/definitions.md).",
        "",
    ]
    return "\n".join(lines)
