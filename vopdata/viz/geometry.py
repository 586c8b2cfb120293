"""Pure numpy geometry behind the recording and the stills: what to draw, not how.

Every function takes the columnar arrays of :class:`~vopdata.records.SampleArrays` for the ``n``
selected samples and returns flat instance arrays plus ``lengths`` (instances per sample), the
layout ``rr.send_columns(...).partition(lengths)`` wants.

Frames: world quantities (robot pose, obstacles, LiDAR points in the world view) are in the world
frame; velocity-space quantities (label intervals, VO outlines, the robot's own velocity) are in
the *robot* frame (x forward, y left, m/s), the frame the labels are defined in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vopdata.errors import ConfigError
from vopdata.kinds import (
    KINDS,
    KindInfo,
    bounding_radius,
    check_known,
    object_clearance,
    present,
)
from vopdata.records import ScanGeometry
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_KIND,
    OBS_OBJECT,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    ROBOT_VX,
    ROBOT_VY,
    ROBOT_X,
    ROBOT_Y,
    ROBOT_YAW,
    beam_angles,
    object_rows,
)

__all__ = [
    "KindShapes",
    "MIN_ARROW_SPEED",
    "VO_ARC_POINTS",
    "interval_segments",
    "kind_shapes",
    "lidar_points_world",
    "nearest_obstacle_distance",
    "obstacle_shapes",
    "obstacle_velocity_arrows",
    "region_boundaries",
    "ring",
    "robot_velocity_in_robot_frame",
    "vo_outlines",
    "wedge_polygons",
]

# An obstacle slower than this (m/s) gets no velocity arrow.
MIN_ARROW_SPEED = 0.02
VO_ARC_POINTS = 17  # odd: the point nearest the apex is on the outline


def lidar_points_world(scans: np.ndarray, robot: np.ndarray, geometry: ScanGeometry):
    """The valid returns of each scan as world-frame points.

    Args:
        scans: (n, B) ranges in metres, robot frame; +inf / NaN / >= range_max = no return.
        robot: (n, ROBOT_FIELDS) world-frame robot states.
        geometry: the scan layout (beam ``j`` at ``-pi + j * 2*pi/B``, robot frame).

    Returns:
        ``(points (K, 2) float32, lengths (n,) int64)``; a sample with a NaN pose has none.
    """
    scans = np.asarray(scans, dtype=np.float32)
    n, beams = scans.shape
    angles = beam_angles(beams)  # (B,) robot frame
    pose = np.asarray(robot[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]], dtype=np.float64)  # (n, 3)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(scans) & (scans >= geometry.range_min) & (scans < geometry.range_max)
    valid &= np.asarray(np.isfinite(pose).all(axis=1))[:, None]  # (n, B)
    world_angle = pose[:, 2:3] + angles[None, :]  # (n, B) beam direction in the world frame
    px = pose[:, 0:1] + scans * np.cos(world_angle)  # (n, B)
    py = pose[:, 1:2] + scans * np.sin(world_angle)
    points = np.stack([px[valid], py[valid]], axis=-1).astype(np.float32)  # (K, 2), row-major
    return points, valid.sum(axis=1).astype(np.int64)


@dataclass(frozen=True)
class KindShapes:
    """The present rows of one kind in ``n`` samples, ready to draw (world frame, m).

    Attributes:
        info: the kind (its ``draw`` says which of the arrays below hold the rows).
        dynamic: (K,) bool, moving obstacles.
        lengths: (n,) int64 rows per sample.
        centers: (K, 2) float32 disk centres (``draw == "disk"``; else empty).
        radii: (K,) float32 disk radii (``draw == "disk"``; else empty).
        strips: (K, P, 2) float32 outlines (``"outline"``: closed; ``"wall"``: as the kind's
            outline runs, a segment's two ends; ``"disk"``: empty).
        labels: (K,) str: ``"object N"`` on the first piece of each object of several rows
            (``OBS_OBJECT``: a mesh's pieces, which follow one another), "" on every other.
    """

    info: KindInfo
    dynamic: np.ndarray
    lengths: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    strips: np.ndarray
    labels: np.ndarray


def kind_shapes(obstacles: np.ndarray, info: KindInfo, footprints: np.ndarray | None = None):
    """One kind's present rows as :class:`KindShapes`.

    Args:
        obstacles: (n, M, OBSTACLE_FIELDS) world-frame rows.
        info: the kind, one that is drawn (``info.draw`` set).
        footprints: (n, M, Kv, 2) world-frame vertices, for a kind with ``vertices``.
    """
    mask = present(obstacles, info.kind)  # (n, M)
    # Row-major so instances stay grouped per sample; within a sample, an object's pieces
    # (OBS_OBJECT) follow one another, from its first row.
    first = object_rows(obstacles)  # (n, M)
    key = np.where(first >= 0, first, np.arange(mask.shape[1])[None, :])  # (n, M)
    i, m = np.nonzero(mask)
    order = np.lexsort((m, key[i, m], i))
    i, m = i[order], m[order]
    ob = obstacles[i, m]  # (K, F)
    count = np.zeros(mask.shape, np.int64)
    np.add.at(count, (i, key[i, m]), 1)
    head = (key[i, m] == m) & (count[i, key[i, m]] > 1)  # first piece of a many-piece object
    ids = np.nan_to_num(ob[:, OBS_OBJECT], nan=-1.0).astype(np.int64).astype(str)  # (K,)
    labels = np.where(head, np.char.add("object ", ids), "")
    verts = None
    if info.vertices:
        verts = None if footprints is None else np.asarray(footprints)[i, m]  # (K, Kv, 2)
        if verts is None and len(ob):
            raise ConfigError(f"the viewer: obstacle kind {int(info.kind)} ({info.name}) is drawn "
                              "from its vertices, and these samples have no footprints")  # fmt: skip
    empty = np.zeros((0, 2), np.float32)
    if info.draw == "disk":
        centers = ob[:, [OBS_X, OBS_Y]].astype(np.float32)
        radii = info.radius(ob).astype(np.float32)
        strips = np.zeros((0, 2, 2), np.float32)
    else:
        centers, radii = empty, np.zeros(0, np.float32)
        assert info.outline is not None  # a drawn kind has one (KindInfo.__post_init__)
        strips = info.outline(ob, verts).astype(np.float32)  # (K, P, 2) world
    return KindShapes(info, ob[:, OBS_DYNAMIC] > 0.5, mask.sum(axis=1).astype(np.int64),
                      centers, radii, strips, labels)  # fmt: skip


def obstacle_shapes(obstacles: np.ndarray, footprints: np.ndarray | None = None):
    """Every drawn kind of :data:`~vopdata.kinds.KINDS`, as a list of :class:`KindShapes`.

    A kind drawn from its vertices is left out when there are no ``footprints`` (data from
    before schema 1.2.0, which holds no such rows).

    Raises:
        ConfigError: a present row's kind is unknown or not drawn (one line, naming it).
    """
    check_known(obstacles, "draw", "the viewer")
    return [kind_shapes(obstacles, info, footprints) for info in KINDS.values()
            if info.draw and not (info.vertices and footprints is None)]  # fmt: skip


def obstacle_velocity_arrows(obstacles: np.ndarray, min_speed: float = MIN_ARROW_SPEED):
    """Velocity arrows of the moving obstacles: ``(origins (K, 2), vectors (K, 2), lengths)``.

    The arrow shows one second of motion (its length in metres equals the speed in m/s). One
    arrow per object (``OBS_OBJECT``), from its first row: a mesh's pieces move as one.
    """
    ob = obstacles
    first = object_rows(ob)  # (n, M)
    later = (first >= 0) & (first != np.arange(first.shape[1])[None, :])  # an object's later row
    with np.errstate(invalid="ignore"):
        speed = np.hypot(ob[..., OBS_VX], ob[..., OBS_VY])  # (n, M)
        mask = ~np.isnan(ob[..., OBS_X]) & (speed > min_speed) & ~later
    sel = ob[mask]  # (K, F)
    origins = sel[:, [OBS_X, OBS_Y]].astype(np.float32)
    vectors = sel[:, [OBS_VX, OBS_VY]].astype(np.float32)
    return origins, vectors, mask.sum(axis=1).astype(np.int64)


def robot_velocity_in_robot_frame(robot: np.ndarray) -> np.ndarray:
    """(n, 2) the robot's world-frame velocity rotated into its own frame (m/s)."""
    yaw = robot[:, ROBOT_YAW].astype(np.float64)
    vx, vy = robot[:, ROBOT_VX].astype(np.float64), robot[:, ROBOT_VY].astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * vx + s * vy, -s * vx + c * vy], axis=-1).astype(np.float32)


def interval_segments(labels: np.ndarray):
    """Each direction's safe interval as a radial segment in velocity space.

    Args:
        labels: (n, d, 2) float (v_lo, v_hi) per direction ``-pi + j * 2*pi/d`` (robot frame);
            empty intervals (``v_hi <= v_lo``) and NaN rows are skipped.

    Returns:
        ``(segments (K, 2, 2) float32 from v_lo to v_hi, lengths (n,) int64)``.
    """
    labels = np.asarray(labels, dtype=np.float64)
    n, d, _ = labels.shape
    ang = beam_angles(d)  # (d,)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (d, 2) unit directions
    with np.errstate(invalid="ignore"):
        keep = labels[..., 1] > labels[..., 0]  # (n, d); False for NaN
    lo = labels[..., 0][keep][:, None] * u[np.nonzero(keep)[1]]  # (K, 2)
    hi = labels[..., 1][keep][:, None] * u[np.nonzero(keep)[1]]
    return np.stack([lo, hi], axis=1).astype(np.float32), keep.sum(axis=1).astype(np.int64)


def region_boundaries(labels: np.ndarray):
    """The outer (v_hi) and inner (v_lo) boundary of each sample's region, closed.

    Args:
        labels: (n, d, 2) float (v_lo, v_hi); NaN rows get no boundary.

    Returns:
        ``(strips (K, d + 1, 2) float32, lengths (n,) int64)``: two strips (outer, then inner)
        per sample with a finite label. An empty direction pulls both to radius 0.
    """
    labels = np.asarray(labels, dtype=np.float64)
    n, d, _ = labels.shape
    ok = np.isfinite(labels).all(axis=(1, 2))  # (n,)
    ang = np.append(beam_angles(d), np.pi)  # (d + 1,) closed
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (d + 1, 2)
    lab = labels[ok]  # (k, d, 2)
    empty = ~(lab[..., 1] > lab[..., 0])  # (k, d)
    radius = np.where(empty[..., None], 0.0, lab)  # (k, d, 2)
    radius = np.concatenate([radius, radius[:, :1]], axis=1)  # (k, d + 1, 2) closed
    outer = radius[..., 1, None] * u  # (k, d + 1, 2)
    inner = radius[..., 0, None] * u
    strips = np.stack([outer, inner], axis=1).reshape(-1, d + 1, 2)  # (2k, d + 1, 2)
    return strips.astype(np.float32), 2 * ok.astype(np.int64)


def wedge_polygons(labels_row: np.ndarray) -> np.ndarray:
    """One sample's intervals as filled wedges: (K, 4, 2) float64 quads (velocity space).

    Wedge ``j`` spans angles ``theta_j +- pi/d`` between radii v_lo and v_hi, so neighbouring
    directions tile the safe region without gaps.
    """
    lab = np.asarray(labels_row, dtype=np.float64)  # (d, 2)
    d = lab.shape[0]
    ang = beam_angles(d)  # (d,)
    half = np.pi / d
    with np.errstate(invalid="ignore"):
        keep = lab[:, 1] > lab[:, 0]
    a0, a1 = (ang - half)[keep], (ang + half)[keep]  # (K,)
    lo, hi = lab[keep, 0], lab[keep, 1]
    e0 = np.stack([np.cos(a0), np.sin(a0)], axis=-1)  # (K, 2)
    e1 = np.stack([np.cos(a1), np.sin(a1)], axis=-1)
    quad = [lo[:, None] * e0, hi[:, None] * e0, hi[:, None] * e1, lo[:, None] * e1]
    return np.stack(quad, axis=1)  # (K, 4, 2)


def ring(radius: float, points: int = 129) -> np.ndarray:
    """(points, 2) float32 closed circle of ``radius`` around the origin."""
    t = np.linspace(0.0, 2.0 * np.pi, points)
    return (radius * np.stack([np.cos(t), np.sin(t)], axis=-1)).astype(np.float32)


def vo_outlines(robot: np.ndarray, obstacles: np.ndarray, robot_radius: float, horizon: float,
                reach: float):  # fmt: skip
    """Outline of each obstacle's truncated velocity obstacle in the robot's velocity space.

    The VO of an obstacle (relative position ``p``, combined radius ``r = r_obs + r_A``, velocity
    ``w``) over horizon ``tau`` is ``w + {u : |t*u - p| <= r for some t in (0, tau]}``: a cone
    from ``w`` around ``p`` with half-angle ``asin(r/|p|)``, cut off near the apex by the disc of
    radius ``r/tau`` at ``p/tau``. The outline runs out along one tangent ray (to ``reach``),
    back to the tangent point, around the near side of that disc, and out along the other ray.

    Kinds with ``vo`` in :data:`~vopdata.kinds.KINDS` are drawn, from their bounding circle:
    circles their own, boxes the circumscribed one (an outer approximation, drawn for
    orientation only); walls and polygons are skipped. Obstacles already touching the robot
    disk have no cone and are skipped.

    Args:
        robot: (n, ROBOT_FIELDS) world-frame robot states.
        obstacles: (n, M, OBSTACLE_FIELDS) world-frame obstacles, NaN rows absent.
        robot_radius: r_A, metres.
        horizon: tau, seconds.
        reach: length of the tangent rays from the apex, m/s.

    Returns:
        ``(strips (K, P, 2) float32 robot frame m/s, lengths (n,) int64)``, P = 4 + arc points.

    Raises:
        ConfigError: a present row's kind is unknown (one line, naming it).
    """
    ob = np.asarray(obstacles, dtype=np.float64)
    rb = np.asarray(robot, dtype=np.float64)
    check_known(ob, where="velocity obstacles")
    drawn = np.isin(ob[..., OBS_KIND], [k for k, info in KINDS.items() if info.vo])  # (n, M)
    r = bounding_radius(ob) + robot_radius  # (n, M)
    yaw = rb[:, ROBOT_YAW][:, None]  # (n, 1)
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = ob[..., OBS_X] - rb[:, ROBOT_X][:, None], ob[..., OBS_Y] - rb[:, ROBOT_Y][:, None]
    px, py = c * dx + s * dy, -s * dx + c * dy  # (n, M) robot frame
    wx = c * ob[..., OBS_VX] + s * ob[..., OBS_VY]  # (n, M) obstacle velocity, robot frame
    wy = -s * ob[..., OBS_VX] + c * ob[..., OBS_VY]
    dist = np.hypot(px, py)
    with np.errstate(invalid="ignore"):
        mask = drawn & np.isfinite(dist + wx + wy + r + yaw) & (dist > r)  # (n, M)
    dist, r = dist[mask], r[mask]  # (K,)
    phi = np.arctan2(py[mask], px[mask])
    alpha = np.arcsin(r / dist)  # cone half-angle
    tangent = np.sqrt(dist**2 - r**2) / horizon  # apex to tangent point, m/s
    # Near arc of the cut-off disc, from the left tangent point round to the right one.
    arc = np.linspace(0.0, 1.0, VO_ARC_POINTS)[None, :]  # (1, A)
    arc_ang = (phi + alpha + 0.5 * np.pi)[:, None] + arc * (np.pi - 2.0 * alpha)[:, None]  # (K, A)
    cx, cy = (np.cos(phi) * dist / horizon)[:, None], (np.sin(phi) * dist / horizon)[:, None]
    rho = (r / horizon)[:, None]
    arc_x, arc_y = cx + rho * np.cos(arc_ang), cy + rho * np.sin(arc_ang)  # (K, A)
    left, right = phi + alpha, phi - alpha  # (K,) tangent ray directions
    xs = np.concatenate(
        [
            (reach * np.cos(left))[:, None],
            (tangent * np.cos(left))[:, None],
            arc_x,
            (tangent * np.cos(right))[:, None],
            (reach * np.cos(right))[:, None],
        ],
        axis=1,
    )  # (K, P)
    ys = np.concatenate(
        [
            (reach * np.sin(left))[:, None],
            (tangent * np.sin(left))[:, None],
            arc_y,
            (tangent * np.sin(right))[:, None],
            (reach * np.sin(right))[:, None],
        ],
        axis=1,
    )
    strips = np.stack([xs + wx[mask][:, None], ys + wy[mask][:, None]], axis=-1)  # (K, P, 2)
    return strips.astype(np.float32), mask.sum(axis=1).astype(np.int64)


def nearest_obstacle_distance(
    robot: np.ndarray, obstacles: np.ndarray, footprints=None
) -> np.ndarray:
    """(n,) distance from the robot centre to the nearest obstacle surface (m); NaN: none.

    ``footprints``: the POLYGON rows' vertices (see :func:`vopdata.kinds.clearance`). Per
    object (:func:`vopdata.kinds.object_clearance`), which gives the same nearest distance.
    """
    dist = object_clearance(robot[:, [ROBOT_X, ROBOT_Y]], obstacles, footprints)  # (n, M)
    has = ~np.all(np.isnan(dist), axis=1)
    out = np.full(len(dist), np.nan)
    out[has] = np.nanmin(dist[has], axis=1)
    return out
