"""Figures of maps and observations (:mod:`~cliffmap.plot.layers`)."""
