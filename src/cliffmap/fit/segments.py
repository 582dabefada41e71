"""Observations of many locations in flat arrays: one contiguous segment per location.

The batched fits (:func:`cliffmap.fit.batch.fit_many`) keep the samples of all
their locations concatenated, in location order, so that every per-location
sum is one ``np.add.reduceat`` over the segments and no Python loop runs per
location or per observation.  A sum over a segment reads only that segment,
so a location's numbers do not depend on which other locations share the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Segments"]


@dataclass(frozen=True)
class Segments:
    """Concatenated observations of ``L`` locations, each segment non-empty.

    Attributes
    ----------
    theta, rho, weight : ndarray, shape (N,)
        Orientation in ``[0, 2π)``, speed, weight (count) of every observation.
    starts : ndarray, shape (L + 1,)
        Segment ``l`` is ``starts[l]:starts[l + 1]``.
    """

    theta: NDArray[np.float64]
    rho: NDArray[np.float64]
    weight: NDArray[np.float64]
    starts: NDArray[np.int64]

    @classmethod
    def concatenate(
        cls, theta: list[NDArray], rho: list[NDArray], weight: list[NDArray]
    ) -> Segments:
        """Segments from one array per location."""
        counts = np.array([len(t) for t in theta], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)])
        return cls(np.concatenate(theta), np.concatenate(rho), np.concatenate(weight), starts)

    def arrays(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(theta, rho, weight, starts)``, as the compiled kernels take them
        (:func:`~cliffmap.fit.em_kernel.segment_at`)."""
        return self.theta, self.rho, self.weight, self.starts

    @property
    def counts(self) -> NDArray[np.int64]:
        return np.diff(self.starts)

    @property
    def location(self) -> NDArray[np.int64]:
        """Index (0..L-1) of the location of every observation."""
        return np.repeat(np.arange(self.counts.size), self.counts)

    def sum(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-segment sums of ``values`` (N, ...) -> (L, ...)."""
        return np.add.reduceat(values, self.starts[:-1], axis=0)

    def take(self, locations: NDArray[np.int64]) -> tuple[Segments, NDArray[np.int64]]:
        """The segments of ``locations`` (increasing), and their observations' indices."""
        counts = self.counts[locations]
        starts = np.concatenate([[0], np.cumsum(counts)])
        index = np.arange(starts[-1]) + np.repeat(self.starts[locations] - starts[:-1], counts)
        taken = Segments(self.theta[index], self.rho[index], self.weight[index], starts)
        return taken, index
