"""Evaluating flow maps (Kucner et al. 2017, Sec. IV): the k-NN divergence of eq. 19 and
the histogram baseline, with its log-density."""

from cliffmap.evaluate.divergence import (
    DivergenceResult,
    default_scale,
    knn_divergence,
    knn_divergence_details,
)
from cliffmap.evaluate.histogram import (
    HistogramGrid,
    HistogramMap,
    bilinear_weights,
    histogram,
    histogram_logpdf,
    sample_histogram,
)

__all__ = [
    "DivergenceResult",
    "HistogramGrid",
    "HistogramMap",
    "bilinear_weights",
    "default_scale",
    "histogram",
    "histogram_logpdf",
    "knn_divergence",
    "knn_divergence_details",
    "sample_histogram",
]
