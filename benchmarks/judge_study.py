r"""Which judge ranks per-location models by their true divergence from the flow?

    python benchmarks/judge_study.py [--truths 5] [--sizes 30,100,300,1000]
        [--mc 20000] [--seed 0] [--csv OUT]

``cliffmap evaluate`` judges each model of a location twice against the
observations there: by the paper's k-NN divergence (eq. 19) and by the mean
held-out log-likelihood.  Here the truth is known, so both judges can be
checked against the quantity they stand for, the Kullback–Leibler divergence
:math:`\mathrm{KL}(p \| q)` of a model q from the flow p.

Truths
    ``--truths`` SWGMMs (:mod:`cliffmap.swgmm`, truncated at ρ = 0) for each
    number of components J = 1..4, drawn at random (:func:`random_truth`):
    mean orientations uniform, mean speeds in U(0.4, 1.6) m/s, σθ log-uniform
    in [0.08, 0.6] rad, σρ log-uniform in [0.05, 0.3] m/s, correlation in
    U(-0.6, 0.6), weights Dirichlet(2, …, 2).
Samples
    For each truth and each size n of ``--sizes``: a fitting sample of n
    draws and an independent judging sample of n draws (the held-out tracks
    of a location, as i.i.d. draws).
Models
    Fitted to the fitting sample (:func:`candidates`): ``cliffmap.SWGMM``
    with ``method="cv"`` and ``method="paper"``; histograms (the evaluation's
    :mod:`cliffmap.evaluate.histogram`, bins θ × ρ of 0.12 rad × 1 m/s — the
    paper's —, 0.12 × 0.1, 0.4 × 0.2 and 1.0 × 0.5) whose density is mixed
    with 1 % of the broad floor, so that the divergence from the truth is
    finite; and the cylinder KDE of ``benchmarks/heldout.py`` (bandwidths by
    5-fold cross-validation on the fitting sample).  The k-NN judge samples
    each model's own density (for a histogram: 1 % of the draws from the
    floor; ``cliffmap evaluate`` samples the bare histogram).
True divergence
    :math:`\mathrm{KL}(p\|q) \approx \frac1N \sum_{i=1}^{N} \log p(X_i) - \log q(X_i)`,
    :math:`X_i \sim p`, N = ``--mc`` draws per truth, shared by its models
    (nats; its Monte Carlo standard error is printed).
Judges
    On the judging sample X (n draws) of each (truth, size):
    ``k-NN``, the divergence of :func:`cliffmap.evaluate.divergence.knn_divergence`
    between X and m = max(n, 500) draws from the model, axes scaled from X as
    in the evaluation (:func:`~cliffmap.evaluate.divergence.default_scale`),
    k = 1; ``loglik``, :math:`\frac1n \sum_i \log q(X_i)`.
Agreement
    For each (truth, size), the Spearman rank correlation between the judge's
    verdict (k-NN divergence; minus the log-likelihood) and the true KL over
    the models, 1 when the judge orders the models as the true KL does; the
    table gives its mean over the truths, how often the judge's best model is
    the truly best one, and the mean regret (true KL of the judge's pick minus
    the smallest true KL, nats).  "Pooled" is the Spearman correlation over
    every (truth, model) pair of a size: the k-NN estimate aims at KL itself,
    while the log-likelihood only estimates :math:`-H(p) - \mathrm{KL}(p\|q)`,
    whose entropy term differs between truths, so it is not expected to rank
    across truths (which no model choice asks of it).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from heldout import CylinderKDE  # benchmarks/heldout.py, next to this script
from scipy.stats import spearmanr

from cliffmap import SWGMM, swgmm
from cliffmap.errors import ConvergenceWarning
from cliffmap.evaluate.divergence import default_scale, knn_divergence
from cliffmap.evaluate.histogram import (
    FLOOR_WEIGHT,
    HistogramGrid,
    broad_speed_scale,
    histogram,
    histogram_logpdf,
    sample_histogram,
)

TWO_PI = 2.0 * np.pi
COMPONENTS = (1, 2, 3, 4)
"""Numbers of components of the truths."""
HISTOGRAM_BINS = ((0.12, 1.0), (0.12, 0.1), (0.4, 0.2), (1.0, 0.5))
"""Histogram bins (θ rad, ρ m/s) of the candidates; the first is the paper's."""
MIN_SAMPLES = 500
"""Fewest draws from a model for the k-NN judge (the evaluation's default)."""


@dataclass(frozen=True)
class Truth:
    """An SWGMM truth: weights (J,), means (J, 2), covariances (J, 2, 2)."""

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` draws (θ, ρ), truncated at ρ = 0 (:func:`cliffmap.swgmm.sample`)."""
        return swgmm.sample(n, self.weights, self.means, self.covariances, rng)[0]

    def logpdf(self, X: np.ndarray) -> np.ndarray:
        """Log-density, nats (:func:`cliffmap.swgmm.logpdf`)."""
        return swgmm.logpdf(X, self.weights, self.means, self.covariances)


def random_truth(n_components: int, rng: np.random.Generator) -> Truth:
    r"""A random SWGMM of ``n_components`` components (module docstring's ranges).

    Covariance :math:`\Sigma = \begin{pmatrix}\sigma_\theta^2 & r\sigma_\theta\sigma_\rho\\
    r\sigma_\theta\sigma_\rho & \sigma_\rho^2\end{pmatrix}`.
    """
    j = n_components
    sd_theta = np.exp(rng.uniform(np.log(0.08), np.log(0.6), j))
    sd_rho = np.exp(rng.uniform(np.log(0.05), np.log(0.3), j))
    r = rng.uniform(-0.6, 0.6, j)
    covariances = np.empty((j, 2, 2))
    covariances[:, 0, 0] = sd_theta**2
    covariances[:, 1, 1] = sd_rho**2
    covariances[:, 0, 1] = covariances[:, 1, 0] = r * sd_theta * sd_rho
    means = np.column_stack([rng.uniform(0, TWO_PI, j), rng.uniform(0.4, 1.6, j)])
    return Truth(rng.dirichlet(np.full(j, 2.0)), means, covariances)


@dataclass
class Model:
    """A fitted candidate: its log-density and a sampler ``draw(m, rng)``."""

    name: str
    logpdf: Callable[[np.ndarray], np.ndarray]
    draw: Callable[[int, np.random.Generator], np.ndarray]


def _swgmm(name: str, method: str, X: np.ndarray) -> Model:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        fitted = SWGMM(method=method).fit(X)
    w, mu, cov = fitted.weights_, fitted.means_, fitted.covariances_
    return Model(
        name,
        fitted.score_samples,
        lambda m, rng: swgmm.sample(m, w, mu, cov, rng)[0],
    )


def _histogram(theta_bin: float, speed_bin: float, X: np.ndarray) -> Model:
    r"""The floored histogram :math:`(1-\varepsilon) h + \varepsilon b` of the evaluation."""
    grid = HistogramGrid.make(float(X[:, 1].max()), theta_bin, speed_bin)
    counts = histogram(grid, X[:, 0], X[:, 1])
    scale = broad_speed_scale(X[:, 1])

    def draw(m: int, rng: np.random.Generator) -> np.ndarray:
        Y = sample_histogram(grid, counts, m, rng)
        broad = rng.random(m) < FLOOR_WEIGHT
        k = int(broad.sum())
        Y[broad] = np.column_stack([rng.uniform(0, TWO_PI, k), np.abs(rng.normal(0, scale, k))])
        return Y

    return Model(
        f"hist {theta_bin:g}×{speed_bin:g}",
        lambda Z: histogram_logpdf(grid, counts, Z, scale),
        draw,
    )


def _kde(X: np.ndarray, seed: int) -> Model:
    kde = CylinderKDE(random_state=seed).fit(X)
    h = kde.bandwidth_

    def draw(m: int, rng: np.random.Generator) -> np.ndarray:
        Y = kde.X_[rng.integers(len(kde.X_), size=m)] + rng.normal(size=(m, 2)) * h
        return np.column_stack([Y[:, 0] % TWO_PI, np.abs(Y[:, 1])])  # reflected at ρ = 0

    return Model("kde", kde.score_samples, draw)


def candidates(X: np.ndarray, seed: int) -> list[Model]:
    """Every candidate model of the study, fitted to ``X`` (module docstring)."""
    return [
        _swgmm("swgmm cv", "cv", X),
        _swgmm("swgmm paper", "paper", X),
        *(_histogram(t, s, X) for t, s in HISTOGRAM_BINS),
        _kde(X, seed),
    ]


def study(
    truths_per_size: int, sizes: Sequence[int], n_mc: int, seed: int, progress: bool = True
) -> pd.DataFrame:
    """Fit, judge and measure every (truth, size, model).

    Returns
    -------
    pandas.DataFrame
        One row per (truth, size, model): ``truth``, ``components``, ``n``,
        ``model``, ``kl`` (true KL, nats), ``kl_se`` (its Monte Carlo standard
        error), ``gap_se`` (that of its difference from the truly best model
        of the same truth and size, the draws being shared), ``knn_bits`` and
        ``loglik_nats`` (the judges), ``seconds`` (fit and judging).
    """
    rows = []
    started = time.perf_counter()
    truth_id = 0
    for j in COMPONENTS:
        for _ in range(truths_per_size):
            rng = np.random.default_rng([seed, truth_id])
            truth = random_truth(j, rng)
            Z = truth.sample(n_mc, rng)
            log_p = truth.logpdf(Z)
            for n in sizes:
                fit, judged = truth.sample(n, rng), truth.sample(n, rng)
                scale = default_scale(judged, judged)
                cell, gaps = [], []
                for model in candidates(fit, seed):
                    t0 = time.perf_counter()
                    gap = log_p - model.logpdf(Z)
                    Y = model.draw(max(n, MIN_SAMPLES), rng)
                    knn = knn_divergence(judged, Y, 1, scale=scale, random_state=rng)
                    gaps.append(gap)
                    cell.append(
                        {
                            "truth": truth_id,
                            "components": j,
                            "n": n,
                            "model": model.name,
                            "kl": gap.mean(),
                            "kl_se": gap.std() / np.sqrt(n_mc),
                            "knn_bits": knn,
                            "loglik_nats": model.logpdf(judged).mean(),
                            "seconds": time.perf_counter() - t0,
                        }
                    )
                best = gaps[int(np.argmin([row["kl"] for row in cell]))]
                for row, gap in zip(cell, gaps, strict=True):
                    row["gap_se"] = (gap - best).std() / np.sqrt(n_mc)
                rows += cell
            if progress:
                seconds = time.perf_counter() - started
                print(f"truth {truth_id} ({j} components): {seconds:.0f} s", file=sys.stderr)
            truth_id += 1
    return pd.DataFrame(rows)


def _spearman(a: pd.Series, b: pd.Series) -> float:
    return float(spearmanr(a, b).statistic)


def agreement(rows: pd.DataFrame) -> pd.DataFrame:
    """Per size and judge: mean within-truth Spearman ρ, best-pick rate, regret, pooled ρ.

    Verdicts are oriented so that smaller is better (``-loglik_nats``), so a
    judge that orders the models as the true KL does has ρ = 1.
    """
    verdicts = rows.assign(loglik=-rows["loglik_nats"], knn=rows["knn_bits"])
    out = []
    for n, by_size in verdicts.groupby("n"):
        for judge, label in (("knn", "k-NN divergence"), ("loglik", "held-out log-likelihood")):
            within, picked, regret = [], [], []
            for _, cell in by_size.groupby("truth"):
                within.append(_spearman(cell[judge], cell["kl"]))
                best = cell["kl"].min()
                choice = cell["kl"].to_numpy()[np.argmin(cell[judge].to_numpy())]
                picked.append(choice == best)
                regret.append(choice - best)
            out.append(
                {
                    "n": n,
                    "judge": label,
                    "mean Spearman ρ": np.mean(within),
                    "min ρ": np.min(within),
                    "picks the best": np.mean(picked),
                    "regret, nats": np.mean(regret),
                    "pooled ρ": _spearman(by_size[judge], by_size["kl"]),
                }
            )
    return pd.DataFrame(out)


def _markdown(table: pd.DataFrame) -> str:
    def cell(value: object) -> str:
        return f"{value:.3f}" if isinstance(value, float) else str(value)

    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * table.shape[1]]
    lines += ["| " + " | ".join(map(cell, row)) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: run the study and print its tables (markdown)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--truths", type=int, default=5, help="truths per number of components")
    parser.add_argument("--sizes", default="30,100,300,1000", help="sample sizes n")
    parser.add_argument("--mc", type=int, default=20000, help="draws for the true KL")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", default=None, help="write the per-model rows here")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    sizes = [int(n) for n in args.sizes.split(",")]
    rows = study(args.truths, sizes, args.mc, args.seed)
    if args.csv:
        rows.to_csv(args.csv, index=False)
    gap_se = rows.loc[rows["gap_se"] > 0, "gap_se"]
    print(
        f"{rows['truth'].nunique()} truths × {len(sizes)} sizes × {rows['model'].nunique()} "
        f"models, {time.perf_counter() - started:.0f} s. True KL from {args.mc} draws: "
        f"standard error at most {rows['kl_se'].max():.3f} nats; of a model's KL minus the "
        f"best one's, median {gap_se.median():.4f}, at most {gap_se.max():.3f}\n"
    )
    print(_markdown(agreement(rows)) + "\n")
    means = rows.pivot_table(index="model", columns="n", values="kl", sort=False)
    means.columns = [f"true KL, n = {n}" for n in means.columns]
    print("Mean true KL of each model over the truths (nats):\n")
    print(_markdown(means.reset_index()))


if __name__ == "__main__":
    main()
