"""Obstacle kinds in one place: the table of kinds and what every stage needs of each.

A stored obstacle row (the ``OBS_*`` columns of :mod:`vopdata.schema`) means a shape by its
``OBS_KIND`` code. :data:`KINDS` maps each code to a :class:`KindInfo` that carries, for that
kind, everything the stages outside the label kernel need:

* the columns a present row of it uses, and which of them are sizes that must be >= 0
  (:func:`check_rows`, which the labeller and evaluation run);
* the distance from a point to its true surface (:func:`clearance`: evaluation's breakdowns,
  the viewer's clearance plot) and its bounding radius (:func:`bounding_radius`);
* how the viewer and the stills draw it (:func:`outlines`, ``draw``, ``layer``, ``vo``);
* the polygons the sim's ORCA crowds avoid when it is a static obstacle (``orca``).

Every consumer iterates :data:`KINDS`; a present row of a kind that is not in it, or of a kind
without what a consumer needs, is refused in one line naming the kind (:func:`kind_info`), so a
new kind that misses a consumer fails loudly instead of not being drawn.

The label kernel (:mod:`vopdata.labels._kernel`) and the sim's LiDAR visibility
(:mod:`vopdata.collectors.sim.lidar`) do their compiled per-kind maths themselves, keyed by the
same codes. ``docs/extending.md`` lists every file a new kind touches.

Frames and units: world frame, metres, radians, m/s throughout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

from vopdata.crowd.orca import box_polygon, circle_polygon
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
    object_rows,
)

__all__ = [
    "KINDS",
    "KindInfo",
    "bounding_radius",
    "check_known",
    "check_rows",
    "clearance",
    "kind_info",
    "object_clearance",
    "orca_polygons",
    "outlines",
    "present",
]

CIRCLE_OUTLINE_POINTS = 33  # closed polygon of a drawn circle (32 sides)

# (n, 1, 2) points, (n, M, F) rows, (n, M, K, 2) vertices or None -> (n, M) signed distance, m.
Distance = Callable[[np.ndarray, np.ndarray, "np.ndarray | None"], np.ndarray]
# (K, F) rows of one kind, (K, Kv, 2) their vertices or None -> (K, P, 2) world polylines.
Outline = Callable[[np.ndarray, "np.ndarray | None"], np.ndarray]
# one (F,) row and its convex pieces ((k, 2) ccw, world) or None -> ORCA polygons / segments.
OrcaPolygons = Callable[[np.ndarray, "list[np.ndarray] | None"], "list[np.ndarray]"]


@dataclass(frozen=True)
class KindInfo:
    """What a stored row of one kind means, and what each stage needs of it.

    Attributes:
        kind: the ``OBS_KIND`` code.
        name: a lower-case name for messages and docs.
        uses: ``OBS_*`` columns a present row of this kind must hold as finite numbers.
        sizes: those of ``uses`` that are lengths and must be >= 0.
        shape: what the sizes mean.
        distance: signed distance from points to its true surface (:func:`clearance`).
        radius: (..., M) rows -> the radius of the circle about each row's centre that holds it.
        outline: its world-frame polyline for drawing (closed: the first point repeated last);
            None: it cannot be drawn as an outline.
        draw: how the viewer and the stills draw it: ``"disk"`` (centre and ``radius``),
            ``"outline"`` (its closed ``outline``, coloured moving / static) or ``"wall"``
            (its ``outline`` in the wall style); None: not drawn, so a row of it is refused.
        layer: the rerun entity its rows are drawn on (``world/...``).
        vo: the viewer draws its velocity obstacle, from its bounding circle (an outer
            approximation, drawn for orientation only).
        vertices: its geometry is its vertices on the footprints topic (``outline``,
            ``distance`` and ``orca`` take them), not its row alone.
        orca: the polygons (ccw, world frame) or two-point segments an ORCA crowd avoids for
            a static obstacle of this kind; None: the crowd model refuses it.
    """

    kind: int
    name: str
    uses: tuple[int, ...]
    sizes: tuple[int, ...]
    shape: str
    distance: Distance
    radius: Callable[[np.ndarray], np.ndarray]
    outline: Outline | None = None
    draw: str | None = None
    layer: str | None = None
    vo: bool = False
    vertices: bool = False
    orca: OrcaPolygons | None = None

    def __post_init__(self) -> None:
        if self.draw not in (None, "disk", "outline", "wall"):
            raise ConfigError(f"KindInfo {self.name}: draw must be disk, outline, wall or None, "
                              f"got {self.draw!r}")  # fmt: skip
        if self.draw is not None and (self.layer is None or self.outline is None):
            raise ConfigError(f"KindInfo {self.name}: a drawn kind needs a layer and an outline")


def _local(dx: np.ndarray, dy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-frame offsets from an obstacle's centre, rotated into its own frame."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


def _offsets(p: np.ndarray, ob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, M) world-frame offsets of points p (n, 1, 2) from each obstacle's centre."""
    return p[..., 0] - ob[..., OBS_X], p[..., 1] - ob[..., OBS_Y]


# -- per-kind geometry -----------------------------------------------------------------------


def _circle_distance(p: np.ndarray, ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """Centre distance minus radius (size_x is the diameter)."""
    dx, dy = _offsets(p, ob)
    return np.hypot(dx, dy) - 0.5 * ob[..., OBS_SIZE_X]


def _box_distance(p: np.ndarray, ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """Signed distance to a rectangle, in the box's own frame."""
    lx, ly = _local(*_offsets(p, ob), ob[..., OBS_YAW])
    qx = np.abs(lx) - 0.5 * ob[..., OBS_SIZE_X]
    qy = np.abs(ly) - 0.5 * ob[..., OBS_SIZE_Y]
    return np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)


def _segment_distance(p: np.ndarray, ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """Distance to the segment along the wall's own x."""
    lx, ly = _local(*_offsets(p, ob), ob[..., OBS_YAW])
    half = 0.5 * ob[..., OBS_SIZE_X]
    return np.hypot(lx - np.clip(lx, -half, half), ly)


def _polygon_distance(p: np.ndarray, ob: np.ndarray, verts: np.ndarray | None) -> np.ndarray:
    """(n, M) signed distance from points p (n, 1, 2) to ccw convex polygons (n, M, K, 2);
    without vertices, to the bounding circle (size_x about x, y), a lower bound of the true one."""
    if verts is None:
        return _circle_distance(p, ob)
    verts = np.asarray(verts, dtype=np.float64)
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


def _half_size_x(ob: np.ndarray) -> np.ndarray:
    return 0.5 * ob[..., OBS_SIZE_X]


def _box_radius(ob: np.ndarray) -> np.ndarray:
    """The circumscribed circle."""
    return 0.5 * np.hypot(ob[..., OBS_SIZE_X], np.nan_to_num(ob[..., OBS_SIZE_Y]))


def _circle_outline(ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """(K, 33, 2) closed polygons."""
    x, y = ob[:, OBS_X, None], ob[:, OBS_Y, None]  # (K, 1)
    a = np.linspace(0.0, 2.0 * np.pi, CIRCLE_OUTLINE_POINTS)[None, :]  # (1, P)
    r = 0.5 * ob[:, OBS_SIZE_X, None]
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=-1)


def _box_outline(ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """(K, 5, 2) the corners, closed."""
    x, y = ob[:, OBS_X, None], ob[:, OBS_Y, None]  # (K, 1)
    c, s = np.cos(ob[:, OBS_YAW, None]), np.sin(ob[:, OBS_YAW, None])  # (K, 1)
    # Corners in the box frame, closed: (5, 2) unit signs times the half sides.
    sign = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1], [1, 1]], dtype=np.float64)
    lx = sign[None, :, 0] * (0.5 * ob[:, OBS_SIZE_X, None])  # (K, 5) box frame
    ly = sign[None, :, 1] * (0.5 * ob[:, OBS_SIZE_Y, None])
    return np.stack([x + c * lx - s * ly, y + s * lx + c * ly], axis=-1)


def _segment_outline(ob: np.ndarray, verts: np.ndarray | None = None) -> np.ndarray:
    """(K, 2, 2) the two end points."""
    x, y = ob[:, OBS_X, None], ob[:, OBS_Y, None]  # (K, 1)
    c, s = np.cos(ob[:, OBS_YAW, None]), np.sin(ob[:, OBS_YAW, None])  # (K, 1)
    half = 0.5 * ob[:, OBS_SIZE_X, None]  # size_x is the wall length, yaw runs along it
    t = np.array([-1.0, 1.0])[None, :] * half  # (K, 2) along the wall
    return np.stack([x + c * t, y + s * t], axis=-1)


def _polygon_outline(ob: np.ndarray, verts: np.ndarray | None) -> np.ndarray:
    """(K, Kv + 1, 2): each ring closes on its first vertex, which also fills the padding."""
    if verts is None:
        raise ConfigError("outlines: polygon rows are drawn from their vertices (footprints)")
    verts = np.asarray(verts, dtype=np.float64)  # (K, Kv, 2)
    ring = np.concatenate([verts, verts[:, :1]], axis=1)  # (K, Kv + 1, 2)
    first = np.broadcast_to(verts[:, :1], ring.shape)
    return np.where(np.isnan(ring), first, ring)


def _circle_orca(row: np.ndarray, pieces: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """The 8-sided polygon that circumscribes the disk, so an agent never enters it."""
    return [circle_polygon(row[OBS_X], row[OBS_Y], 0.5 * row[OBS_SIZE_X])]


def _box_orca(row: np.ndarray, pieces: list[np.ndarray] | None = None) -> list[np.ndarray]:
    return [box_polygon(row[OBS_X], row[OBS_Y], row[OBS_YAW], row[OBS_SIZE_X], row[OBS_SIZE_Y])]


def _segment_orca(row: np.ndarray, pieces: list[np.ndarray] | None = None) -> list[np.ndarray]:
    return [_segment_outline(row[None])[0]]  # (2, 2): an ORCA segment


def _polygon_orca(row: np.ndarray, pieces: list[np.ndarray] | None) -> list[np.ndarray]:
    if pieces is None:
        raise ConfigError("orca_polygons: polygon rows need their convex pieces")
    return list(pieces)


_MOTION = (OBS_X, OBS_Y, OBS_VX, OBS_VY)
KINDS: dict[int, KindInfo] = {
    ObstacleKind.CIRCLE: KindInfo(
        ObstacleKind.CIRCLE, "circle", _MOTION + (OBS_SIZE_X,), (OBS_SIZE_X,),
        "a disk: size_x = size_y = diameter",
        distance=_circle_distance, radius=_half_size_x, outline=_circle_outline, draw="disk",
        layer="world/obstacles/circles", vo=True, orca=_circle_orca,
    ),
    ObstacleKind.BOX: KindInfo(
        ObstacleKind.BOX, "box", _MOTION + (OBS_YAW, OBS_SIZE_X, OBS_SIZE_Y),
        (OBS_SIZE_X, OBS_SIZE_Y), "a rectangle: size_x, size_y full sides along its own x/y",
        distance=_box_distance, radius=_box_radius, outline=_box_outline, draw="outline",
        layer="world/obstacles/boxes", vo=True, orca=_box_orca,
    ),
    ObstacleKind.SEGMENT: KindInfo(
        ObstacleKind.SEGMENT, "segment", _MOTION + (OBS_YAW, OBS_SIZE_X), (OBS_SIZE_X,),
        "a wall of zero thickness: centre, yaw along it, size_x = length",
        distance=_segment_distance, radius=_half_size_x, outline=_segment_outline, draw="wall",
        layer="world/walls", orca=_segment_orca,
    ),
    ObstacleKind.POLYGON: KindInfo(
        ObstacleKind.POLYGON, "polygon", _MOTION + (OBS_SIZE_X,), (OBS_SIZE_X,),
        "a convex polygon: vertices on the footprints topic, size_x = bounding diameter",
        distance=_polygon_distance, radius=_half_size_x, outline=_polygon_outline,
        draw="outline", layer="world/obstacles/polygons", vertices=True, orca=_polygon_orca,
    ),
}  # fmt: skip


def _known() -> str:
    return ", ".join(f"{int(k)} {i.name}" for k, i in KINDS.items())


def kind_info(code: float, needs: str | None = None, where: str = "obstacles") -> KindInfo:
    """The :class:`KindInfo` of an ``OBS_KIND`` code, refusing what is not there.

    Args:
        code: the stored code (a float from a row, or an int).
        needs: a :class:`KindInfo` attribute the caller needs (``"orca"``, ``"draw"``); None:
            only that the kind is known.
        where: who asks, for the message.

    Raises:
        ConfigError: one line naming the kind: it is not in :data:`KINDS`, or it lacks ``needs``.
    """
    info = KINDS.get(int(code)) if float(code).is_integer() else None
    if info is None:
        raise ConfigError(f"{where}: unknown obstacle kind {float(code):g} (OBS_KIND; known: "
                          f"{_known()})")  # fmt: skip
    if needs is not None and not getattr(info, needs):
        raise ConfigError(f"{where}: obstacle kind {int(code)} ({info.name}) has no "
                          f"KindInfo.{needs} in vopdata.kinds.KINDS")  # fmt: skip
    return info


def check_known(obstacles: np.ndarray, needs: str | None = None, where: str = "obstacles") -> None:
    """Refuse present rows whose kind is not in :data:`KINDS` (or lacks ``needs``), in one line."""
    ob = np.asarray(obstacles)
    codes = np.unique(ob[..., OBS_KIND][~np.isnan(ob[..., OBS_X])])
    for code in codes.tolist():
        kind_info(code, needs, where)


def present(obstacles: np.ndarray, kind: int | None = None) -> np.ndarray:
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


def _tables_key() -> tuple[object, ...]:
    return tuple((int(k), i.uses, i.sizes) for k, i in KINDS.items())


_ROW_TABLES = _row_tables()
_ROW_TABLES_KEY = _tables_key()


def _current_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:data:`_ROW_TABLES`, rebuilt when :data:`KINDS` changed (a kind registered later)."""
    global _ROW_TABLES, _ROW_TABLES_KEY
    key = _tables_key()
    if key != _ROW_TABLES_KEY:
        _ROW_TABLES, _ROW_TABLES_KEY = _row_tables(), key
    return _ROW_TABLES


@numba.njit(cache=True)
def _first_bad(
    rows: np.ndarray, codes: np.ndarray, uses: np.ndarray, sizes: np.ndarray
) -> np.ndarray:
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
    codes, uses, sizes = _current_tables()
    bad, negative, nan, inf = _first_bad(ob.reshape(-1, ob.shape[-1]), codes, uses, sizes)
    if bad >= 0:
        b, m = np.unravel_index(bad, ob.shape[:-1])
        raise ConfigError(
            f"{name}[{b}, {m}] has unknown kind {float(ob[b, m, OBS_KIND]):g} (OBS_KIND; known: "
            f"{_known()})"
        )
    if negative >= 0:
        raise ConfigError(f"{name} sizes (OBS_SIZE_X, OBS_SIZE_Y) must be >= 0")
    if nan >= 0:
        b, m = np.unravel_index(nan, ob.shape[:-1])
        raise ConfigError(f"{name}[{b}, {m}] is present (OBS_X set) but has NaN fields")
    if inf >= 0:
        raise ConfigError(f"{name} hold inf values")


def clearance(
    points: np.ndarray, obstacles: np.ndarray, footprints: np.ndarray | None = None
) -> np.ndarray:
    """Distance from each point to each obstacle's true surface (negative inside).

    Args:
        points: (n, 2) world-frame positions (the robot centre).
        obstacles: (n, M, OBSTACLE_FIELDS) world-frame obstacles, NaN rows absent.
        footprints: (n, M, K, 2) world-frame vertices of the rows whose kind has
            ``vertices`` (POLYGON; NaN-padded), as :attr:`SampleArrays.footprints`; None: such
            a row counts as its bounding circle (size_x about x, y), whose distance is a lower
            bound of the true one.

    Returns:
        (n, M) float64 distances in metres; NaN for absent rows and unknown kinds (which
        :func:`check_rows` refuses before any stage computes distances).
    """
    ob = np.asarray(obstacles, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)[:, None, :]  # (n, 1, 2)
    kind = ob[..., OBS_KIND]
    out = np.full(kind.shape, np.nan)
    for code, info in KINDS.items():
        mine = kind == code
        if mine.any():
            out = np.where(mine, info.distance(p, ob, footprints), out)
    return np.where(np.isnan(ob[..., OBS_X]), np.nan, out)


def object_clearance(
    points: np.ndarray, obstacles: np.ndarray, footprints: np.ndarray | None = None
) -> np.ndarray:
    """:func:`clearance` per *object* (``OBS_OBJECT``, schema 1.3.0) instead of per row.

    An object's distance sits on its first row (the row whose id is its object id): the least
    over its rows, which outside the object is the distance to the union of its pieces; its
    other rows are NaN, so a reader counting obstacles counts a mesh once. A row whose object
    is not in its message counts as its own object.

    Returns:
        (n, M) float64 distances in metres, as :func:`clearance`.
    """
    d = clearance(points, obstacles, footprints)
    first = object_rows(obstacles)  # (n, M)
    own = np.arange(d.shape[1])[None, :]
    piece = (first >= 0) & (first != own)  # a later row of an object of several rows
    if not piece.any():
        return d
    n_idx = np.broadcast_to(np.arange(d.shape[0])[:, None], d.shape)
    out = d.copy()
    np.fmin.at(out, (n_idx[piece], first[piece]), d[piece])
    out[piece] = np.nan
    return out


def bounding_radius(obstacles: np.ndarray) -> np.ndarray:
    """(..., M) radius of the circle about each row's centre that holds it (m); NaN: absent
    rows and unknown kinds. Each kind's ``radius``: circles their radius; boxes the
    circumscribed circle; segments half their length; polygons half their bounding diameter.
    """
    ob = np.asarray(obstacles, dtype=np.float64)
    kind = ob[..., OBS_KIND]
    r = np.full(kind.shape, np.nan)
    for code, info in KINDS.items():
        mine = kind == code
        if mine.any():
            r = np.where(mine, info.radius(ob), r)
    return np.where(np.isnan(ob[..., OBS_X]), np.nan, r)


def outlines(rows: np.ndarray, kind: int, vertices: np.ndarray | None = None) -> np.ndarray:
    """World-frame polylines of rows that are all of one ``kind``.

    Args:
        rows: (K, OBSTACLE_FIELDS) present rows of ``kind``.
        kind: their kind.
        vertices: (K, Kv, 2) their world-frame vertices, for kinds drawn from them (polygons).

    Returns:
        (K, P, 2) float64 points: a closed polygon for circles (P = 33), boxes (P = 5, the
        corners) and polygons (P = Kv + 1), the two end points for a segment (P = 2).

    Raises:
        ConfigError: the kind is unknown or has no outline (one line, naming it).
    """
    info = kind_info(kind, "outline", "outlines")
    assert info.outline is not None  # kind_info refused a kind without one
    return info.outline(np.asarray(rows, dtype=np.float64), vertices)


def orca_polygons(row: np.ndarray, pieces: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """What an ORCA crowd avoids for one static obstacle row: ccw world-frame polygons, or
    (2, 2) segments (walls).

    Args:
        row: (OBSTACLE_FIELDS,) a present row.
        pieces: the world-frame ccw convex pieces of a kind with ``vertices`` (a mesh's).

    Raises:
        ConfigError: the kind is unknown or has no ORCA polygons (one line, naming it).
    """
    orca = kind_info(row[OBS_KIND], "orca", "ORCA obstacles").orca
    assert orca is not None  # kind_info refused a kind without one
    return orca(row, pieces)
