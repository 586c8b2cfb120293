"""Obstacle kinds in one place: the table of kinds and their shared numpy geometry.

A stored obstacle row (the ``OBS_*`` columns of :mod:`vopdata.schema`) means a shape by its
``OBS_KIND`` code. This module owns what every stage needs to know per kind:

* :data:`KINDS`, the table: each kind's name, the columns a present row of it uses, and which
  of them are sizes that must be >= 0;
* :func:`check_rows`, the validation of stored rows (the labeller and evaluation run it);
* :func:`clearance`, the distance from a point to each obstacle's true surface (evaluation's
  breakdowns, the viewer's clearance plot);
* :func:`outlines`, world-frame polylines for drawing, and :func:`bounding_radius`.

The label kernel (:mod:`vopdata.labels._kernel`) and the sim's LiDAR visibility
(:mod:`vopdata.collectors.sim.lidar`) do their compiled per-kind maths themselves, keyed by the
same codes. ``docs/extending.md`` lists every file a new kind touches.

Frames and units: world frame, metres, radians, m/s throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from vopdata.errors import ConfigError
from vopdata.schema import (
    OBS_KIND,
    OBS_SIZE_X,
    OBS_SIZE_Y,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBS_YAW,
    OBSTACLE_FIELDS,
    ObstacleKind,
)

__all__ = ["KINDS", "KindInfo", "bounding_radius", "check_rows", "clearance", "outlines", "present"]

CIRCLE_OUTLINE_POINTS = 33  # closed polygon of a drawn circle (32 sides)


@dataclass(frozen=True)
class KindInfo:
    """What a stored row of one kind means.

    Attributes:
        kind: the ``OBS_KIND`` code.
        name: a lower-case name for messages and docs.
        uses: ``OBS_*`` columns a present row of this kind must hold as finite numbers.
        sizes: those of ``uses`` that are lengths and must be >= 0.
        shape: what the sizes mean.
    """

    kind: ObstacleKind
    name: str
    uses: tuple[int, ...]
    sizes: tuple[int, ...]
    shape: str


_MOTION = (OBS_X, OBS_Y, OBS_VX, OBS_VY)
KINDS: dict[ObstacleKind, KindInfo] = {
    ObstacleKind.CIRCLE: KindInfo(
        ObstacleKind.CIRCLE, "circle", _MOTION + (OBS_SIZE_X,), (OBS_SIZE_X,),
        "a disk: size_x = size_y = diameter",
    ),
    ObstacleKind.BOX: KindInfo(
        ObstacleKind.BOX, "box", _MOTION + (OBS_YAW, OBS_SIZE_X, OBS_SIZE_Y),
        (OBS_SIZE_X, OBS_SIZE_Y), "a rectangle: size_x, size_y full sides along its own x/y",
    ),
    ObstacleKind.SEGMENT: KindInfo(
        ObstacleKind.SEGMENT, "segment", _MOTION + (OBS_YAW, OBS_SIZE_X), (OBS_SIZE_X,),
        "a wall of zero thickness: centre, yaw along it, size_x = length",
    ),
    ObstacleKind.POLYGON: KindInfo(
        ObstacleKind.POLYGON, "polygon", _MOTION + (OBS_SIZE_X,), (OBS_SIZE_X,),
        "a convex polygon: vertices on the footprints topic, size_x = bounding diameter",
    ),
}  # fmt: skip


def present(obstacles: np.ndarray, kind: ObstacleKind | None = None) -> np.ndarray:
    """(..., M) bool: rows that are present (OBS_X set), of ``kind`` when given."""
    ob = np.asarray(obstacles)
    mask = ~np.isnan(ob[..., OBS_X])
    return mask if kind is None else mask & (ob[..., OBS_KIND] == kind)


def _row_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kind codes, columns each kind uses, columns that are sizes), for :func:`_first_bad`."""
    codes = np.array(list(KINDS), dtype=np.float64)
    uses = np.zeros((len(KINDS), OBSTACLE_FIELDS), dtype=np.bool_)
    sizes = np.zeros_like(uses)
    for i, info in enumerate(KINDS.values()):
        uses[i, list(info.uses)] = True
        sizes[i, list(info.sizes)] = True
    return codes, uses, sizes


_ROW_TABLES = _row_tables()


@numba.njit(cache=True)
def _first_bad(rows, codes, uses, sizes):
    """First flat row index of each fault, -1 for none: (unknown kind, negative size, NaN in
    a used column, inf in a used column), over present rows (OBS_X not NaN); compiled, since
    the labeller checks every stored row."""
    out = np.full(4, -1, np.int64)
    for i in range(rows.shape[0]):
        if rows[i, OBS_X] != rows[i, OBS_X]:
            continue
        k = -1
        for c in range(codes.shape[0]):
            if rows[i, OBS_KIND] == codes[c]:
                k = c
        if k < 0:
            if out[0] < 0:
                out[0] = i
            continue
        for col in range(rows.shape[1]):
            v = rows[i, col]
            if sizes[k, col] and v < 0.0 and out[1] < 0:
                out[1] = i
            if uses[k, col] and v != v and out[2] < 0:
                out[2] = i
            if uses[k, col] and (v == np.inf or v == -np.inf) and out[3] < 0:
                out[3] = i
    return out


def check_rows(obstacles: np.ndarray, name: str = "obstacles") -> None:
    """Refuse stored rows that no kind can use.

    Args:
        obstacles: (B, M, OBSTACLE_FIELDS) rows; an all-NaN OBS_X marks an absent row.
        name: what to call the array in messages.

    Raises:
        ConfigError: one line naming the first bad row: an unknown kind, a negative size, a
            NaN or an inf in a column its kind uses.
    """
    ob = np.ascontiguousarray(obstacles, dtype=np.float64)
    codes, uses, sizes = _ROW_TABLES
    bad, negative, nan, inf = _first_bad(ob.reshape(-1, ob.shape[-1]), codes, uses, sizes)
    if bad >= 0:
        b, m = np.unravel_index(bad, ob.shape[:-1])
        raise ConfigError(
            f"{name}[{b}, {m}] has unknown kind {float(ob[b, m, OBS_KIND]):g} (OBS_KIND; known: "
            f"{', '.join(f'{int(k)} {i.name}' for k, i in KINDS.items())})"
        )
    if negative >= 0:
        raise ConfigError(f"{name} sizes (OBS_SIZE_X, OBS_SIZE_Y) must be >= 0")
    if nan >= 0:
        b, m = np.unravel_index(nan, ob.shape[:-1])
        raise ConfigError(f"{name}[{b}, {m}] is present (OBS_X set) but has NaN fields")
    if inf >= 0:
        raise ConfigError(f"{name} hold inf values")


def _local(dx: np.ndarray, dy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame offsets from an obstacle's centre, rotated into its own frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


def _polygon_distance(p: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """(n, M) signed distance from points p (n, 1, 2) to ccw convex polygons (n, M, K, 2)."""
    count = (~np.isnan(verts[..., 0])).sum(-1)  # (n, M)
    k = verts.shape[-2]
    idx = np.arange(k)
    nxt = np.where(idx + 1 < count[..., None], idx + 1, 0)  # (n, M, K)
    a = verts
    b = np.take_along_axis(verts, nxt[..., None].repeat(2, -1), axis=-2)
    e = b - a
    q = p[:, :, None, :] - a  # (n, M, K, 2) point relative to each vertex
    ll = (e**2).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip((q * e).sum(-1) / ll, 0.0, 1.0)
    d = np.hypot(q[..., 0] - t * e[..., 0], q[..., 1] - t * e[..., 1])  # (n, M, K) to each edge
    edge = idx < count[..., None]
    dist = np.where(edge, d, np.inf).min(-1)
    side = e[..., 0] * q[..., 1] - e[..., 1] * q[..., 0]  # >= 0: left of a ccw edge
    inside = np.where(edge, side >= 0.0, True).all(-1)
    return np.where(count > 0, np.where(inside, -dist, dist), np.nan)


def clearance(points: np.ndarray, obstacles: np.ndarray, footprints=None) -> np.ndarray:
    """Distance from each point to each obstacle's true surface (negative inside).

    Args:
        points: (n, 2) world-frame positions (the robot centre).
        obstacles: (n, M, OBSTACLE_FIELDS) world-frame obstacles, NaN rows absent.
        footprints: (n, M, K, 2) world-frame vertices of the POLYGON rows (NaN-padded), as
            :attr:`SampleArrays.footprints`; None: a polygon counts as its bounding circle
            (size_x about x, y), whose distance is a lower bound of the true one.

    Returns:
        (n, M) float64 distances in metres; NaN for absent rows and unknown kinds.
    """
    ob = np.asarray(obstacles, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)[:, None, :]  # (n, 1, 2)
    dx = p[..., 0] - ob[..., OBS_X]  # (n, M) point relative to the obstacle centre, world frame
    dy = p[..., 1] - ob[..., OBS_Y]
    kind = ob[..., OBS_KIND]
    lx, ly = _local(dx, dy, ob[..., OBS_YAW])  # (n, M) obstacle frame
    # Circle: centre distance minus radius (size_x is the diameter).
    d_circle = np.hypot(dx, dy) - 0.5 * ob[..., OBS_SIZE_X]
    # Box: signed distance to a rectangle, in the box's own frame.
    qx = np.abs(lx) - 0.5 * ob[..., OBS_SIZE_X]
    qy = np.abs(ly) - 0.5 * ob[..., OBS_SIZE_Y]
    d_box = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
    # Segment: distance to the segment along the wall's own x.
    half = 0.5 * ob[..., OBS_SIZE_X]
    d_seg = np.hypot(lx - np.clip(lx, -half, half), ly)
    # Polygon: exact with its vertices, else its bounding circle (size_x is its diameter).
    is_poly = kind == ObstacleKind.POLYGON
    d_poly = d_circle
    if footprints is not None and is_poly.any():
        d_poly = _polygon_distance(p, np.asarray(footprints, dtype=np.float64))
    out = np.select(
        [kind == ObstacleKind.CIRCLE, kind == ObstacleKind.BOX, kind == ObstacleKind.SEGMENT,
         is_poly],
        [d_circle, d_box, d_seg, d_poly],
        default=np.nan,
    )  # fmt: skip
    return np.where(np.isnan(ob[..., OBS_X]), np.nan, out)


def bounding_radius(obstacles: np.ndarray) -> np.ndarray:
    """(..., M) radius of the circle about each row's centre that holds it (m); NaN: absent.

    Circles: their radius; boxes: the circumscribed circle; segments: half their length;
    polygons: half their stored bounding diameter.
    """
    ob = np.asarray(obstacles, dtype=np.float64)
    kind = ob[..., OBS_KIND]
    sx, sy = ob[..., OBS_SIZE_X], np.nan_to_num(ob[..., OBS_SIZE_Y])
    r = np.select(
        [
            kind == ObstacleKind.CIRCLE,
            kind == ObstacleKind.BOX,
            kind == ObstacleKind.SEGMENT,
            kind == ObstacleKind.POLYGON,
        ],
        [0.5 * sx, 0.5 * np.hypot(sx, sy), 0.5 * sx, 0.5 * sx],  # fmt: skip
        default=np.nan,
    )
    return np.where(np.isnan(ob[..., OBS_X]), np.nan, r)


def outlines(rows: np.ndarray, kind: ObstacleKind) -> np.ndarray:
    """World-frame polylines of rows that are all of one ``kind``.

    Args:
        rows: (K, OBSTACLE_FIELDS) present rows of ``kind``.
        kind: their kind.

    Returns:
        (K, P, 2) float64 points: a closed polygon for circles (P = 33) and boxes (P = 5, the
        corners), the two end points for a segment (P = 2).
    """
    ob = np.asarray(rows, dtype=np.float64)
    x, y = ob[:, OBS_X, None], ob[:, OBS_Y, None]  # (K, 1)
    if kind == ObstacleKind.CIRCLE:
        a = np.linspace(0.0, 2.0 * np.pi, CIRCLE_OUTLINE_POINTS)[None, :]  # (1, P)
        r = 0.5 * ob[:, OBS_SIZE_X, None]
        return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=-1)
    c, s = np.cos(ob[:, OBS_YAW, None]), np.sin(ob[:, OBS_YAW, None])  # (K, 1)
    if kind == ObstacleKind.BOX:
        # Corners in the box frame, closed: (5, 2) unit signs times the half sides.
        sign = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]], dtype=np.float64)
        lx = sign[None, :, 0] * (0.5 * ob[:, OBS_SIZE_X, None])  # (K, 5) box frame
        ly = sign[None, :, 1] * (0.5 * ob[:, OBS_SIZE_Y, None])
        return np.stack([x + c * lx - s * ly, y + s * lx + c * ly], axis=-1)
    if kind == ObstacleKind.SEGMENT:
        half = 0.5 * ob[:, OBS_SIZE_X, None]  # size_x is the wall length, yaw runs along it
        t = np.array([-1.0, 1.0])[None, :] * half  # (K, 2) along the wall
        return np.stack([x + c * t, y + s * t], axis=-1)
    raise ConfigError(f"outlines: unknown obstacle kind {kind!r}")
