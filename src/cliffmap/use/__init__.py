"""Using a map: queries (:mod:`~cliffmap.use.query`), the flow-aware cost
(:mod:`~cliffmap.use.cost`), motion prediction (:mod:`~cliffmap.use.predict`), dense maps
from sparse ones (:mod:`~cliffmap.use.impute`), online updates (:mod:`~cliffmap.use.online`)
and time-of-day maps (:mod:`~cliffmap.use.temporal`)."""
