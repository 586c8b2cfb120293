"""Obstacle shapes of the scalar API, all in the world frame, and the polygon check."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from vopdata.errors import ConfigError

__all__ = ["Box", "Circle", "Polygon", "Segment", "check_polygons", "polygon_counts"]


@dataclass(frozen=True)
class Circle:
    """A disk of ``radius`` metres centred at (x, y), moving at (vx, vy) m/s."""

    x: float
    y: float
    radius: float
    vx: float = 0.0
    vy: float = 0.0


@dataclass(frozen=True)
class Box:
    """A rectangle centred at (x, y), rotated by ``yaw``; ``size_x``, ``size_y`` are full side
    lengths along the box's own axes; it moves (without turning) at (vx, vy) m/s."""

    x: float
    y: float
    yaw: float
    size_x: float
    size_y: float
    vx: float = 0.0
    vy: float = 0.0


@dataclass(frozen=True)
class Segment:
    """A static wall of zero thickness from (x0, y0) to (x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float


@dataclass(frozen=True)
class Polygon:
    """A convex polygon with world-frame ``vertices`` (k >= 3 (x, y) pairs, counter-clockwise)
    moving (without turning) at (vx, vy) m/s. Bad vertices are a one-line :class:`ConfigError`."""

    vertices: tuple[tuple[float, float], ...]
    vx: float = 0.0
    vy: float = 0.0

    def __post_init__(self) -> None:
        arr = np.asarray(self.vertices, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ConfigError(f"Polygon vertices must be (k, 2) x, y pairs, got shape {arr.shape}")
        check_polygons(arr[None, None], "Polygon vertices")
        object.__setattr__(self, "vertices", tuple(map(tuple, arr.tolist())))


# Relative tolerance of the convexity test: a turn this small (against the squared size of
# the polygon) counts as straight, so rounding in stored float32 vertices is not refused.
_CONVEX_TOL = 1e-9


def polygon_counts(polygons: np.ndarray) -> np.ndarray:
    """(..., P) int64 vertex count of each NaN-padded polygon of shape (..., P, K, 2)."""
    return (~np.isnan(polygons[..., 0])).sum(axis=-1)


_BAD_MESSAGES = {
    1: "has a vertex with one NaN coordinate",
    2: "has NaN vertices before its last one; pad at the end",
    3: "has {count} vertices; a polygon needs >= 3",
    4: "has zero area; list its vertices counter-clockwise",
    5: "is clockwise; list its vertices counter-clockwise",
    6: "is not convex (it turns clockwise at vertex {vertex}); split it into convex pieces",
    7: "crosses itself; give a convex outline once round",
}


@njit(cache=True)
def _check(flat: np.ndarray, counts: np.ndarray, tol: float) -> tuple[int, int, int, int]:
    """First bad polygon of ``flat`` (n, K, 2): (index, code, count, vertex); code 0 if none.

    Codes as in ``_BAD_MESSAGES``. Convexity: no clockwise turn beyond ``tol`` times the
    squared longest edge; once round: the turns (exterior angles) sum to 2 pi, not 4 pi.
    """
    n, k = flat.shape[0], flat.shape[1]
    for p in range(n):
        c = 0
        for i in range(k):
            nx, ny = flat[p, i, 0] != flat[p, i, 0], flat[p, i, 1] != flat[p, i, 1]
            if nx != ny:
                return p, 1, 0, 0
            if not nx:
                if c != i:
                    return p, 2, 0, 0
                c += 1
        counts[p] = c
        if c == 0:
            continue
        if c < 3:
            return p, 3, c, 0
        area2 = 0.0
        size2 = 0.0
        for i in range(c):
            j = i + 1 if i + 1 < c else 0
            area2 += flat[p, i, 0] * flat[p, j, 1] - flat[p, j, 0] * flat[p, i, 1]
            ex, ey = flat[p, j, 0] - flat[p, i, 0], flat[p, j, 1] - flat[p, i, 1]
            size2 = max(size2, ex * ex + ey * ey)
        if area2 == 0.0:
            return p, 4, c, 0
        if area2 < 0.0:
            return p, 5, c, 0
        # Every exterior angle of an all-left-turning outline is below pi, so going round
        # twice (4 pi) needs c >= 5: for triangles and quads the atan2 sum is skipped.
        star = c >= 5
        winding = 0.0
        for i in range(c):
            j = i + 1 if i + 1 < c else 0
            m = j + 1 if j + 1 < c else 0
            ex, ey = flat[p, j, 0] - flat[p, i, 0], flat[p, j, 1] - flat[p, i, 1]
            fx, fy = flat[p, m, 0] - flat[p, j, 0], flat[p, m, 1] - flat[p, j, 1]
            turn = ex * fy - ey * fx
            if turn < -tol * size2:
                return p, 6, c, j
            if star:
                winding += math.atan2(turn, ex * fx + ey * fy)
        if winding > 3.0 * math.pi:
            return p, 7, c, 0
    return -1, 0, 0, 0


def check_polygons(polygons: np.ndarray, name: str = "polygons") -> np.ndarray:
    """Validates NaN-padded polygons (..., P, K, 2); returns their (..., P) vertex counts.

    A polygon's vertices are a leading run of finite rows, the rest all NaN; an all-NaN
    polygon is absent. A present one needs k >= 3 vertices, counter-clockwise order and a
    convex outline (compiled: the record path checks every stored footprint).

    Raises:
        ConfigError: one line naming the first bad polygon and what is wrong with it.
    """
    arr = np.asarray(polygons, dtype=np.float64)
    if np.isinf(arr).any():
        raise ConfigError(f"{name} hold inf values")
    lead = arr.shape[:-2]
    flat = np.ascontiguousarray(arr.reshape((-1,) + arr.shape[-2:]))
    counts = np.zeros(flat.shape[0], dtype=np.int64)
    bad, code, count, vertex = _check(flat, counts, _CONVEX_TOL)
    if code:
        at = [int(i) for i in np.unravel_index(bad, lead)] if lead else []
        msg = _BAD_MESSAGES[code].format(count=count, vertex=vertex)
        raise ConfigError(f"{name}{at} {msg}")
    return counts.reshape(lead)
