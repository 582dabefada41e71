"""Fitting SWGMMs: Mean Shift proposes, EM refines, one compiled path (:mod:`.batch`)."""

from cliffmap.fit.batch import Fit, fit_many
from cliffmap.fit.estimator import SWGMM

__all__ = ["SWGMM", "Fit", "fit_many"]
