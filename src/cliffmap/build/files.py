"""A map from observation files or an observation store: which build runs, and where.

:func:`build_from_files` is what ``cliffmap build`` does before it saves:

* one observation store (``cliffmap ingest``), or ``dask`` / ``scheduler`` /
  ``tile`` given: tile by tile in bounded memory (:func:`~cliffmap.build.driver.build_tiled`),
  on ``jobs`` local processes or a Dask cluster (:mod:`cliffmap.build.distributed`);
* ``window`` given: one map per clock window (:class:`~cliffmap.use.temporal.TimeOfDayMaps`);
* else in memory (:func:`~cliffmap.build.driver.build_map`), with per-tile
  checkpoints in ``checkpoint`` and ``resume``.

Every way gives the same map of the same observations.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cliffmap.errors import InputError
from cliffmap.io.inputs import Note, read_inputs

if TYPE_CHECKING:
    from cliffmap.map import CliffMap
    from cliffmap.use.temporal import TimeOfDayMaps

__all__ = ["build_from_files", "is_tiled"]

#: The common reader options when none is given (what a store's ingest fixed).
_DEFAULT_READING = {"frame_rate": None, "dequantize": True, "random_state": 0}


def is_tiled(
    inputs: Sequence[str],
    *,
    dask: bool = False,
    scheduler: str | None = None,
    tile: int | None = None,
) -> bool:
    """Whether a build of ``inputs`` runs tile by tile (a store, Dask, or a tile size given)."""
    from cliffmap.io.store import is_store

    return any(is_store(p) for p in inputs) or dask or bool(scheduler) or bool(tile)


def build_from_files(
    inputs: Sequence[str],
    fmt: str = "auto",
    explicit: dict[str, Any] | None = None,
    given: dict[str, Any] | None = None,
    *,
    method: str = "shrinkage",
    jobs: int = 1,
    progress: bool = False,
    tile: int | None = None,
    dask: bool = False,
    scheduler: str | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    resume: bool = False,
    window: float | None = None,
    utc_offset: float = 0.0,
    note: Note | None = None,
    **options: Any,
) -> CliffMap | TimeOfDayMaps:
    """Build the map of observation files (or of one observation store).

    Parameters
    ----------
    inputs : sequence of str
        Observation files, or one observation store folder.
    fmt, explicit, given
        How the files are read (:func:`cliffmap.io.inputs.read_inputs`):
        the format, the options every reader must take and the common ones
        (``frame_rate``, ``dequantize``, ``random_state``).  A store was read
        at ingest: none may be given with it.
    method : {"shrinkage", "paper"}
        The estimator's method (:class:`~cliffmap.fit.SWGMM`).
    jobs : int
        Local processes (``-1``: all cores); with ``dask``, the local
        cluster's workers.
    progress : bool
        Show progress on stderr.
    tile, dask, scheduler
        Build tile by tile: nodes per side of a tile; on a new local Dask
        cluster; on the Dask cluster at this address.
    checkpoint, resume
        An in-memory build's checkpoint folder, and whether to resume from it
        (:func:`~cliffmap.build.driver.build_map`).
    window, utc_offset
        One map per clock window of ``window`` s (:class:`~cliffmap.use.temporal.TimeOfDayMaps`).
    note : callable, optional
        Told what the readers left out (:func:`~cliffmap.io.inputs.read_inputs`).
    **options
        The plan's: ``step``, ``radius``, ``bounds``, ``locations``,
        ``min_observations``, ``sensor``, ``occupancy``, ``max_locations``.

    Returns
    -------
    CliffMap or TimeOfDayMaps
        A map records the reader options in its ``reader_options`` attribute
        (JSON); a time-of-day file for ``window``.
    """
    explicit, given = explicit or {}, dict(_DEFAULT_READING if given is None else given)
    if window is not None and resume:
        raise InputError("--resume does not apply to --window builds (they keep no checkpoint)")
    if scheduler is not None:
        from cliffmap.build.distributed import scheduler_address

        scheduler_address(scheduler)  # a bad address fails before the inputs are read
    run = {"jobs": jobs, "progress": progress, "tile": tile, "dask": dask, "scheduler": scheduler}
    if is_tiled(inputs, dask=dask, scheduler=scheduler, tile=tile):
        if resume or window is not None:
            raise InputError("--resume and --window are for builds in memory, not a store or Dask")
        cliffmap, recorded = _build_in_tiles(
            inputs,
            fmt,
            (explicit, given),
            {**options, "fit_params": {"method": method}},
            run,
            note,
        )
    else:
        observations = read_inputs(inputs, fmt, explicit, note=note, **given)
        if window is not None:
            from cliffmap.use.temporal import TimeOfDayMaps

            return TimeOfDayMaps.build(
                observations,
                window,
                utc_offset=utc_offset,
                **options,
                jobs=jobs,
                progress=progress,
                method=method,
            )
        from cliffmap.build.driver import build_map

        cliffmap = build_map(
            observations,
            **options,
            jobs=jobs,
            progress=progress,
            checkpoint=None if checkpoint is None else Path(checkpoint),
            resume=resume,
            method=method,
        )
        recorded = json.dumps({**given, **explicit}, sort_keys=True)
    cliffmap.dataset.attrs["reader_options"] = recorded
    return cliffmap


def _build_in_tiles(
    inputs: Sequence[str],
    fmt: str,
    reader: tuple[dict[str, Any], dict[str, Any]],
    options: dict[str, Any],
    run: dict[str, Any],
    note: Note | None,
) -> tuple[Any, str]:
    """A build tile by tile (a store, or Dask): the map and the reader options to record.

    ``reader`` are the explicit and common reader options, ``options`` the
    plan's, ``run`` says where the tiles run (``jobs``, ``progress``,
    ``dask``, ``scheduler``, ``tile``).
    """
    from cliffmap.build.distributed import client_for
    from cliffmap.build.driver import build_tiled, plan_for
    from cliffmap.build.tiles import DEFAULT_TILE, TableSource
    from cliffmap.io.store import ObservationStore, is_store
    from cliffmap.observations import validate

    explicit, common = reader
    if is_store(inputs[0]) and len(inputs) == 1:
        if explicit or common != _DEFAULT_READING or fmt != "auto":
            raise InputError("reader options were fixed at ingest; give none with a store")
        source: Any = ObservationStore.open(inputs[0])
        plan = plan_for(source, **options)
        recorded = str(source.metadata.get("reader_options", "{}"))
    elif any(is_store(p) for p in inputs):
        raise InputError("an observation store must be the only input")
    else:
        observations = validate(read_inputs(inputs, fmt, explicit, note=note, **common))
        plan = plan_for(observations, **options)
        source = TableSource(observations)
        recorded = json.dumps({**common, **explicit}, sort_keys=True)
    size, progress = run["tile"] or DEFAULT_TILE, run["progress"]
    if not (run["dask"] or run["scheduler"]):
        return build_tiled(plan, source, tile=size, jobs=run["jobs"], progress=progress), recorded
    workers = (os.cpu_count() or 1) if run["jobs"] == -1 else run["jobs"]
    with client_for(run["scheduler"], workers) as client:
        return build_tiled(plan, source, tile=size, progress=progress, client=client), recorded
