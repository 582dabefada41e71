"""Evaluating flow maps (Kucner et al. 2017, Sec. IV): the k-NN divergence of eq. 19 and
the histogram baseline."""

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
    sample_histogram,
)

__all__ = [
    "DivergenceResult",
    "HistogramGrid",
    "HistogramMap",
    "bilinear_weights",
    "default_scale",
    "histogram",
    "knn_divergence",
    "knn_divergence_details",
    "sample_histogram",
]
