"""Fitting one location's SWGMM: Mean Shift proposes, EM refines."""

from cliffmap.fit.em import EMResult, expectation_maximisation
from cliffmap.fit.estimator import SWGMM
from cliffmap.fit.mean_shift import MeanShiftResult, mean_shift, silverman_bandwidth

__all__ = [
    "SWGMM",
    "EMResult",
    "MeanShiftResult",
    "expectation_maximisation",
    "mean_shift",
    "silverman_bandwidth",
]
