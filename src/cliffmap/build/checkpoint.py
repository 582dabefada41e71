"""Per-tile checkpoints, so that an interrupted long build can be resumed.

A build fits its locations in tiles (fixed runs of consecutive locations).
Each finished tile is written to its own small file in a checkpoint folder
beside the output; ``--resume`` reuses the tiles already there and fits the
rest.  Fits are deterministic, so a resumed build gives the identical map.

The folder holds ``manifest.json`` (the format, and a fingerprint of
everything the fits depend on: the samples of every location, the fit
parameters and the tiling) and ``tile-NNNNNN.npz`` files of plain numeric
arrays, read with ``allow_pickle=False``: nothing in a checkpoint can run
code.  Each tile file carries the SHA-256 digest of its arrays, its tile
number and the build's fingerprint: a tile edited afterwards (or copied from
another build) is refused, not used.  A checkpoint of a different build is
refused rather than mixed in; an unreadable tile file is fitted again.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cliffmap.errors import InputError
from cliffmap.fileutil import atomic_path

__all__ = ["Checkpoint", "checkpoint_dir", "fingerprint"]

Mixture = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]

_FORMAT = "cliffmap-checkpoint-1"


def checkpoint_dir(output: str | Path) -> Path:
    """The hidden checkpoint folder of a build writing ``output``: ``.NAME.checkpoint``.

    Parameters
    ----------
    output : str or pathlib.Path
        The map file the build writes; the folder is beside it.
    """
    output = Path(output)
    return output.parent / f".{output.name}.checkpoint"


def fingerprint(
    samples: Sequence[NDArray[np.float64]],
    groups: Sequence[NDArray[Any] | None],
    weights: Sequence[NDArray[np.float64]],
    params: dict[str, Any],
    tile: int,
) -> str:
    """SHA-256 of every location's samples, track ids and weights, the fit parameters, tile size.

    Parameters
    ----------
    samples : sequence of ndarray
        Each location's (θ, ρ) samples.
    groups : sequence of ndarray or None
        Each location's track ids.
    weights : sequence of ndarray
        Each location's sample weights.
    params : dict
        The fit parameters.
    tile : int
        Locations per tile.
    """
    digest = hashlib.sha256()
    digest.update(json.dumps(params, sort_keys=True, default=str).encode())
    digest.update(f"tile={tile};locations={len(samples)}".encode())
    for X, g, w in zip(samples, groups, weights, strict=True):
        block = np.ascontiguousarray(X, dtype=np.float64)
        digest.update(np.int64(block.shape[0]).tobytes())
        digest.update(block.tobytes())
        digest.update(np.ascontiguousarray(w, dtype=np.float64).tobytes())
        digest.update(_ids_bytes(g))
    return digest.hexdigest()


def _ids_bytes(groups: NDArray[Any] | None) -> bytes:
    """Track ids as bytes: numeric ids by dtype and value, others by their text."""
    if groups is None:
        return b"-"
    ids = np.asarray(groups)
    if ids.dtype.kind in "biuf":  # 0.2 s less than the text of a day's 450 k ids
        return ids.dtype.str.encode() + np.ascontiguousarray(ids).tobytes()
    return "\x1f".join(map(str, ids)).encode()


class Checkpoint:
    """The checkpoint folder of one build.

    Parameters
    ----------
    directory : pathlib.Path
        Where the tiles go (created if needed).
    key : str
        :func:`fingerprint` of the build.
    resume : bool
        Reuse the tiles of an earlier, interrupted run of the same build.
        Without it, an existing folder is cleared first.

    Raises
    ------
    InputError
        ``resume`` is asked for, but the folder belongs to a different build
        (other data or parameters).
    """

    def __init__(self, directory: Path, key: str, *, resume: bool) -> None:
        self.directory = Path(directory)
        self.key = key
        manifest = self.directory / "manifest.json"
        if resume and manifest.is_file():
            try:
                found = json.loads(manifest.read_text())
            except (OSError, ValueError):
                found = {}
            if found != {"format": _FORMAT, "fingerprint": key}:
                raise InputError(
                    "the checkpoint is of a different build (other data or options); "
                    "rerun without --resume to start afresh",
                    self.directory,
                )
        elif self.directory.exists():
            self.remove()
        self.directory.mkdir(parents=True, exist_ok=True)
        with atomic_path(manifest) as tmp:
            tmp.write_text(json.dumps({"format": _FORMAT, "fingerprint": key}))

    def _path(self, tile: int) -> Path:
        return self.directory / f"tile-{tile:06d}.npz"

    def _digest(self, tile: int, arrays: Sequence[NDArray[Any]]) -> str:
        """SHA-256 of a tile's arrays (dtype, shape, bytes), its number and the build's key."""
        digest = hashlib.sha256(f"{self.key};tile={tile}".encode())
        for array in arrays:
            digest.update(f"{array.dtype.str}{array.shape}".encode())
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    def load(self, tile: int, size: int) -> list[Mixture] | None:
        """The fitted mixtures of ``tile`` (``size`` locations), or None if not done.

        Parameters
        ----------
        tile : int
            Tile number.
        size : int
            Its number of locations (a file of another size is not used).

        Raises
        ------
        InputError
            The tile's arrays do not match the digest it carries.
        """
        try:
            with self._path(tile).open("rb") as handle, np.load(handle, allow_pickle=False) as data:
                arrays = [data[k] for k in ("counts", "weights", "means", "covs")]
                digest = str(data["digest"]) if "digest" in data else ""
        except Exception:  # any damage (truncated zip, empty file, not an npz): fit it again
            return None
        if digest != self._digest(tile, arrays):
            raise InputError(
                "this checkpoint tile does not match its digest (edited, or of another build); "
                "rerun without --resume to start afresh",
                self._path(tile),
            )
        counts, w, mu, cov = arrays
        shapes_ok = (
            counts.shape == (size,)
            and bool(np.all(counts >= 0))
            and counts.sum() == w.shape[0]
            and w.shape == (w.size,)
            and mu.shape == (w.size, 2)
            and cov.shape == (w.size, 2, 2)
        )
        values_ok = shapes_ok and all(np.isfinite(a).all() for a in (w, mu, cov)) and (w >= 0).all()
        if not values_ok:
            return None
        bounds = np.concatenate([[0], np.cumsum(counts)])
        return [(w[a:b], mu[a:b], cov[a:b]) for a, b in itertools.pairwise(bounds)]

    def save(self, tile: int, mixtures: Sequence[Mixture]) -> None:
        """Store the mixtures of a finished tile (atomically).

        Parameters
        ----------
        tile : int
            Tile number.
        mixtures : sequence of (weights, means, covariances)
            One per fitted location of the tile.
        """
        arrays = {
            "counts": np.array([m[0].size for m in mixtures], dtype=np.int64),
            "weights": np.concatenate([m[0] for m in mixtures] or [np.empty(0)]),
            "means": np.concatenate([m[1] for m in mixtures] or [np.empty((0, 2))]),
            "covs": np.concatenate([m[2] for m in mixtures] or [np.empty((0, 2, 2))]),
        }
        digest = np.array(self._digest(tile, list(arrays.values())))
        with atomic_path(self._path(tile)) as tmp, tmp.open("wb") as handle:
            np.savez(handle, allow_pickle=False, digest=digest, **arrays)

    def remove(self) -> None:
        """Delete the folder (after the map is safely written)."""
        shutil.rmtree(self.directory, ignore_errors=True)
