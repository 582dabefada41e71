"""Tiles of a build on a Dask cluster (``cliffmap build --dask`` / ``--scheduler``).

The plan and the source are sent to every worker once (``scatter`` with
``broadcast``); each task is one tile (:func:`cliffmap.build.driver.fit_tile`),
which reads its own observations and halo: from an
:class:`~cliffmap.io.store.ObservationStore` on a file system the workers share,
or from the scattered table.  Only the tiles' counts and mixtures come back.
The map is the one :func:`cliffmap.build.driver.build_map` makes, whatever the
number of workers or the order tiles finish in.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.build.tiles import Plan, Source, Tile
from cliffmap.errors import InputError, reason

__all__ = ["client_for", "run_tiles"]


def run_tiles(
    client: Any, plan: Plan, source: Source, tiles: Sequence[NDArray[np.int64]]
) -> Iterator[Tile]:
    """Fit every tile on the cluster of ``client``, yielding tiles as they finish.

    Parameters
    ----------
    client : distributed.Client
        The Dask client.
    plan : Plan
        The build's plan.
    source : Source
        Where the tiles' observations are read from.
    tiles : sequence of ndarray of int
        Each tile's location indices.
    """
    from distributed import as_completed

    from cliffmap.build.driver import fit_tile

    plan_on_workers = client.scatter(plan, broadcast=True)
    source_on_workers = client.scatter(source, broadcast=True)
    futures = client.map(
        fit_tile, [plan_on_workers] * len(tiles), [source_on_workers] * len(tiles), tiles
    )
    for future in as_completed(futures):
        yield future.result()


#: Seconds to connect to a scheduler and hear its handshake.
CONNECT_TIMEOUT = 10

_PROTOCOLS = ("tcp", "tls", "ucx", "inproc")


def scheduler_address(text: str) -> str:
    """A Dask scheduler address, ``[tcp://]host:port``, checked before connecting.

    Parameters
    ----------
    text : str
        The address given (``--scheduler``).

    Raises
    ------
    InputError
        A web address (the dashboard's), no port, or a port out of range.
    """
    protocol, sep, rest = text.partition("://")
    if not sep:
        protocol, rest = "tcp", text
    if protocol not in _PROTOCOLS:
        hint = (
            " (the dashboard's? the scheduler's is tcp://host:8786)" if "http" in protocol else ""
        )
        raise InputError(
            f"--scheduler must be [tcp://]host:port, not {text!r}: "
            f"{protocol}:// is not a Dask protocol{hint}"
        )
    host, colon, port = rest.rpartition(":")
    if protocol != "inproc" and not (colon and host and port.isdigit() and 0 < int(port) < 65536):
        raise InputError(f"--scheduler must be [tcp://]host:port with a port, not {text!r}")
    return f"{protocol}://{rest}"


@contextlib.contextmanager
def client_for(scheduler: str | None = None, workers: int = 1) -> Iterator[Any]:
    """A Dask client: of the cluster at ``scheduler``, else of a new local cluster.

    The local cluster has ``workers`` single-threaded worker processes and no
    dashboard; it and the client are closed on leaving.  After a successful
    build the workers are first stopped with time to exit
    (:data:`WORKER_EXIT_TIMEOUT`): Dask's own close gives each 4 s, then kills
    it with "Worker process still alive after 4.0 seconds, killing", which a
    loaded machine reaches.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    workers : int
        Worker processes of the local cluster.

    Raises
    ------
    InputError
        Dask is not installed, or the scheduler cannot be reached.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--dask and --scheduler need Dask: pip install 'cliffmap[dask]'") from None

    if scheduler is not None:
        address = scheduler_address(scheduler)
        try:
            _handshake(address, CONNECT_TIMEOUT)
            client = Client(address, timeout=f"{CONNECT_TIMEOUT}s")
        except Exception as exc:  # refused, timed out, or an answer that is not Dask's
            raise InputError(
                f"cannot reach the Dask scheduler {scheduler} ({reason(exc)})"
            ) from None
        with client:
            yield client
        return
    with LocalCluster(
        n_workers=workers, threads_per_worker=1, dashboard_address=None, processes=True
    ) as cluster:
        with Client(cluster) as client:
            yield client
        _stop_workers(cluster)


def _handshake(address: str, timeout: float) -> None:
    """Open a Dask comm to ``address`` and close it, all within ``timeout`` s.

    ``Client(timeout=...)`` bounds the connection but not the first read: a
    server that accepts and never answers would hang it.  Raises
    ``TimeoutError`` then, or what the comm raised (refused, not Dask's protocol).
    """
    import asyncio

    from distributed.comm import connect

    async def probe() -> None:
        comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout)
        await comm.close()

    try:
        asyncio.run(probe())
    except asyncio.TimeoutError:
        raise TimeoutError(f"no answer within {timeout:g} s") from None


#: Seconds each local worker process is given to exit once a build is done.
WORKER_EXIT_TIMEOUT = 60.0


def _stop_workers(cluster: Any, timeout: float = WORKER_EXIT_TIMEOUT) -> None:
    """Stop the local cluster's worker processes (nannies), waiting up to ``timeout`` s each."""
    for nanny in list(cluster.workers.values()):
        cluster.sync(nanny.close, timeout=timeout, reason="cliffmap: build done")
