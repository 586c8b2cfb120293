"""Decoding of the ``/env_KKKK/footprints`` topic (since schema 1.2.0) into per-row polygons.

A ``FootprintArray`` message lists polygons by obstacle id with flat vertex arrays; the reader
turns them into ``(n, M, K, 2)`` float32 vertices aligned with the sample's decoded obstacle
rows (the POLYGON rows of the same id), NaN-padded, as :attr:`SampleArrays.footprints` holds
them and :func:`vopdata.labels.labels_from_records` takes them.
"""

from __future__ import annotations

import os

import numba
import numpy as np

from vopdata import schema
from vopdata.errors import ShardError
from vopdata.schema import OBS_ID, OBS_KIND, OBS_X, ObstacleKind

__all__ = ["align_footprints", "footprint_columns"]

_POLYGON = float(ObstacleKind.POLYGON)


@numba.njit(cache=True)
def _align(
    at: np.ndarray,
    ids: np.ndarray,
    counts: np.ndarray,
    n_poly: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    obstacles: np.ndarray,
    out: np.ndarray,
) -> tuple[int, int]:
    """Scatters message i's polygons into out[at[i], m] for the row m of the same id.

    Returns (0, 0) on success, else (1 + message, polygon): a polygon with fewer than three
    vertices, vertices that overrun x[], or an id that no POLYGON row of the sample has.
    """
    n_m = obstacles.shape[1]
    for i in range(at.shape[0]):
        s = at[i]
        off = 0
        for j in range(n_poly[i]):
            k = counts[i, j]
            if k < 3 or k > out.shape[2] or off + k > xs.shape[1]:
                return i + 1, j
            row = -1
            for m in range(n_m):
                ob = obstacles[s, m]
                if ob[OBS_X] == ob[OBS_X] and ob[OBS_KIND] == _POLYGON and ob[OBS_ID] == ids[i, j]:
                    row = m
                    break
            if row < 0:
                return i + 1, j
            for v in range(k):
                out[s, row, v, 0] = xs[i, off + v]
                out[s, row, v, 1] = ys[i, off + v]
            off += k
    return 0, 0


def footprint_columns(
    cols: dict[str, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids (n, P) uint32, counts (n, P) int64, polygons per message (n,), x (n, V), y (n, V))."""
    n = len(cols["header.stamp.sec"])
    ids = np.asarray(cols.get("obstacle_id", np.zeros((n, 0))), dtype=np.float64)
    counts = np.asarray(cols.get("vertex_count", np.zeros((n, 0))), dtype=np.int64)
    if ids.ndim == 1:  # every message without polygons
        ids, counts = ids.reshape(n, 0), counts.reshape(n, 0)
    n_poly = np.asarray(cols.get("obstacle_id#len", np.zeros(n)), dtype=np.int64)
    xs = np.asarray(cols.get("x", np.zeros((n, 0))), dtype=np.float32).reshape(n, -1)
    ys = np.asarray(cols.get("y", np.zeros((n, 0))), dtype=np.float32).reshape(n, -1)
    return ids, counts, n_poly, xs, ys


def align_footprints(
    path: str | os.PathLike[str], cols: dict[str, np.ndarray], at: np.ndarray, obstacles: np.ndarray
) -> np.ndarray:
    """(n, M, K, 2) float32 footprints of decoded FootprintArray columns, matched at samples ``at``.

    Raises:
        ShardError: one line naming the shard, when a polygon is malformed or names an obstacle
            id that is not a POLYGON row of its sample.
    """
    ids, counts, n_poly, xs, ys = footprint_columns(cols)
    k = int(counts.max()) if counts.size else 0
    out = np.full(obstacles.shape[:2] + (max(k, 3), 2), np.nan, np.float32)
    bad, j = _align(np.asarray(at, np.int64), ids, counts, n_poly, xs, ys,
                    np.asarray(obstacles, np.float32), out)  # fmt: skip
    if bad:
        raise ShardError(
            f"{path}: footprint {j} of a {schema.FOOTPRINTS} message (sample {int(at[bad - 1])}) "
            "has fewer than 3 vertices, overruns its x/y arrays or names no POLYGON obstacle "
            "row; re-collect this shard"
        )
    return out
