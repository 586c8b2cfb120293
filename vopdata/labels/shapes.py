"""Obstacle shapes of the scalar API, all in the world frame, and the polygon check."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vopdata.errors import ConfigError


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

    def __post_init__(self):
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


def check_polygons(polygons: np.ndarray, name: str = "polygons") -> np.ndarray:
    """Validates NaN-padded polygons (..., P, K, 2); returns their (..., P) vertex counts.

    A polygon's vertices are a leading run of finite rows, the rest all NaN; an all-NaN
    polygon is absent. A present one needs k >= 3 vertices, counter-clockwise order and a
    convex outline.

    Raises:
        ConfigError: one line naming the first bad polygon and what is wrong with it.
    """
    arr = np.asarray(polygons, dtype=np.float64)
    if np.isinf(arr).any():
        raise ConfigError(f"{name} hold inf values")
    nan = np.isnan(arr)
    if (nan.any(axis=-1) & ~nan.all(axis=-1)).any():
        at = tuple(int(i) for i in np.argwhere(nan.any(axis=-1) & ~nan.all(axis=-1))[0][:-1])
        raise ConfigError(f"{name}{list(at)} has a vertex with one NaN coordinate")
    count = polygon_counts(arr)  # (..., P)
    k = arr.shape[-2]
    idx = np.arange(k)
    if (nan[..., 0] != (idx >= count[..., None])).any():
        at = tuple(
            int(i) for i in np.argwhere((nan[..., 0] != (idx >= count[..., None])).any(-1))[0]
        )
        raise ConfigError(f"{name}{list(at)} has NaN vertices before its last one; pad at the end")
    few = (count > 0) & (count < 3)
    if few.any():
        at = tuple(int(i) for i in np.argwhere(few)[0])
        raise ConfigError(f"{name}{list(at)} has {int(count[at])} vertices; a polygon needs >= 3")
    if not count.any():
        return count
    # Edge i runs from vertex i to vertex (i + 1) mod count; padded vertices give zero turns.
    nxt = np.where(idx + 1 < count[..., None], idx + 1, 0)  # (..., P, K)
    v = np.nan_to_num(arr)
    e = np.take_along_axis(v, nxt[..., None].repeat(2, -1), axis=-2) - v  # (..., P, K, 2)
    e = np.where((idx < count[..., None])[..., None], e, 0.0)
    e_next = np.take_along_axis(e, nxt[..., None].repeat(2, -1), axis=-2)
    turn = e[..., 0] * e_next[..., 1] - e[..., 1] * e_next[..., 0]  # (..., P, K)
    area2 = (v[..., 0] * np.take_along_axis(v[..., 1], nxt, -1)
             - np.take_along_axis(v[..., 0], nxt, -1) * v[..., 1]).sum(-1)  # (..., P)  # fmt: skip
    size2 = (e**2).sum(-1).max(-1)  # (..., P) squared longest edge
    cw = (count > 0) & (area2 <= 0.0)
    if cw.any():
        at = tuple(int(i) for i in np.argwhere(cw)[0])
        what = "has zero area" if area2[at] == 0.0 else "is clockwise"
        raise ConfigError(f"{name}{list(at)} {what}; list its vertices counter-clockwise")
    dot = e[..., 0] * e_next[..., 0] + e[..., 1] * e_next[..., 1]
    # All left turns that wind round more than once (a pentagram) are not convex either.
    turned = np.where(idx < count[..., None], np.arctan2(turn, dot), 0.0)  # (..., P, K)
    winding = turned.sum(-1)  # (..., P) 2*pi for a convex outline
    bent = (turn < -_CONVEX_TOL * size2[..., None]).any(-1) & (count > 0)
    loops = (count > 0) & ~bent & (winding > 3.0 * np.pi)
    if loops.any():
        at = tuple(int(i) for i in np.argwhere(loops)[0])
        raise ConfigError(f"{name}{list(at)} crosses itself; give a convex outline once round")
    if bent.any():
        at = tuple(int(i) for i in np.argwhere(bent)[0])
        j = int(np.argmax(turn[at] < -_CONVEX_TOL * size2[at])) + 1
        raise ConfigError(
            f"{name}{list(at)} is not convex (it turns clockwise at vertex {j % int(count[at])}); "
            "split it into convex pieces"
        )
    return count
