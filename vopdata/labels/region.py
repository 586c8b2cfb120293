"""Public labelling API: world-frame scenes in, robot-frame safe velocity regions out."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from vopdata.errors import ConfigError
from vopdata.kinds import check_rows
from vopdata.labels._kernel import PACKED_FIELDS, kernel_arrays, kernel_records
from vopdata.labels.config import LabelConfig
from vopdata.labels.shapes import Box, Circle, Polygon, Segment, check_polygons
from vopdata.schema import OBS_KIND, OBS_X, OBSTACLE_FIELDS, ROBOT_FIELDS, ObstacleKind, beam_angles

__all__ = [
    "safe_velocity_region",
    "safe_velocity_regions",
    "labels_from_records",
    "direction_angles",
    "pack_scene",
]

# World-frame rounded-rectangle rows before the robot-frame transform, shape (B, M, 8):
# x, y, yaw, half side x, half side y, own radius, vx, vy.
_W_FIELDS = 8


def direction_angles(directions: int) -> np.ndarray:
    """(d,) float64 robot-frame angle of each direction: ``-pi + j * 2*pi / d``."""
    return beam_angles(directions)


def _as_array(
    name: str, value: ArrayLike | None, batch: int, width: int, nonneg: tuple[int, ...] = ()
) -> np.ndarray:
    """Validates an obstacle array argument of shape (B, N, width); None -> (B, 0, width).

    An all-NaN row is an absent obstacle; a partly NaN row, inf, or a negative value in one
    of the ``nonneg`` columns (radius, sizes) is a :class:`ConfigError` naming ``name``.
    """
    if value is None:
        return np.zeros((batch, 0, width), dtype=np.float64)
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[0] != batch or arr.shape[2] != width:
        raise ConfigError(f"{name} must have shape (B={batch}, N, {width}), got {tuple(arr.shape)}")
    nan = np.isnan(arr)  # (B, N, width)
    partial = nan.any(axis=-1) & ~nan.all(axis=-1)  # (B, N)
    if partial.any():
        b, n = np.argwhere(partial)[0]
        raise ConfigError(
            f"{name}[{b}, {n}] is partly NaN; an absent obstacle must be an all-NaN row"
        )
    if np.isinf(arr).any():
        raise ConfigError(f"{name} holds inf values")
    for col in nonneg:
        if (arr[..., col] < 0).any():
            raise ConfigError(f"{name} column {col} (radius/size) must be >= 0")
    return arr


def _world_rows(
    circles: np.ndarray, boxes: np.ndarray, segments: np.ndarray, box_model: str
) -> np.ndarray:
    """Stacks all obstacles into world-frame rounded-rectangle rows (B, M, 8), NaN = absent."""
    parts = []
    if circles.shape[1]:
        rows: np.ndarray = np.full(circles.shape[:2] + (_W_FIELDS,), np.nan)  # (B, Nc, 8)
        rows[..., 0:2] = circles[..., 0:2]
        rows[..., 2:5] = 0.0
        rows[..., 5] = circles[..., 2]
        rows[..., 6:8] = circles[..., 3:5]
        parts.append(rows)
    if boxes.shape[1]:
        if box_model == "exact":
            rows = np.empty(boxes.shape[:2] + (_W_FIELDS,))  # (B, Nb, 8)
            rows[..., 0:3] = boxes[..., 0:3]
            rows[..., 3:5] = 0.5 * boxes[..., 3:5]
            rows[..., 5] = 0.0
            rows[..., 6:8] = boxes[..., 5:7]
        else:  # "corners": four zero-radius circles at the corners, moving with the box
            c, s = np.cos(boxes[..., 2]), np.sin(boxes[..., 2])  # (B, Nb)
            hx, hy = 0.5 * boxes[..., 3], 0.5 * boxes[..., 4]
            corners = []
            for sa, sb in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
                r = np.zeros(boxes.shape[:2] + (_W_FIELDS,))
                r[..., 0] = boxes[..., 0] + sa * hx * c - sb * hy * s
                r[..., 1] = boxes[..., 1] + sa * hx * s + sb * hy * c
                r[..., 6:8] = boxes[..., 5:7]
                corners.append(r)
            rows = np.stack(corners, axis=2).reshape(boxes.shape[0], -1, _W_FIELDS)  # (B, 4Nb, 8)
            rows[np.repeat(np.isnan(boxes[..., 0]), 4, axis=1)] = np.nan
        parts.append(rows)
    if segments.shape[1]:
        rows = np.empty(segments.shape[:2] + (_W_FIELDS,))  # (B, Ns, 8)
        dx = segments[..., 2] - segments[..., 0]
        dy = segments[..., 3] - segments[..., 1]
        rows[..., 0] = 0.5 * (segments[..., 0] + segments[..., 2])
        rows[..., 1] = 0.5 * (segments[..., 1] + segments[..., 3])
        rows[..., 2] = np.arctan2(dy, dx)
        rows[..., 3] = 0.5 * np.hypot(dx, dy)
        rows[..., 4:8] = 0.0
        parts.append(rows)
    if not parts:
        return np.zeros((circles.shape[0], 0, _W_FIELDS))
    return np.concatenate(parts, axis=1)


def _to_robot_frame(robots: np.ndarray, rows: np.ndarray, robot_radius: float) -> np.ndarray:
    """World-frame rows (B, M, 8) -> packed robot-frame rows (B, M, PACKED_FIELDS).

    Position p' = R(yaw)^T (p - p_robot), velocity v' = R(yaw)^T v, box yaw' = yaw - yaw_robot;
    the radius grows by the robot radius (the Minkowski sum with the robot disk).
    """
    cr = np.cos(robots[:, 2])[:, None]  # (B, 1)
    sr = np.sin(robots[:, 2])[:, None]
    dx = rows[..., 0] - robots[:, 0:1]  # (B, M)
    dy = rows[..., 1] - robots[:, 1:2]
    out = np.empty(rows.shape[:2] + (PACKED_FIELDS,))  # (B, M, 9)
    out[..., 0] = cr * dx + sr * dy
    out[..., 1] = -sr * dx + cr * dy
    yaw = rows[..., 2] - robots[:, 2:3]
    out[..., 2] = np.cos(yaw)
    out[..., 3] = np.sin(yaw)
    out[..., 4] = rows[..., 3]
    out[..., 5] = rows[..., 4]
    out[..., 6] = rows[..., 5] + robot_radius
    out[..., 7] = cr * rows[..., 6] + sr * rows[..., 7]
    out[..., 8] = -sr * rows[..., 6] + cr * rows[..., 7]
    # Exact zeros keep the cheaper static path for still obstacles after the rotation.
    still = (rows[..., 6] == 0.0) & (rows[..., 7] == 0.0)
    out[..., 7][still] = 0.0
    out[..., 8][still] = 0.0
    out[np.isnan(rows[..., 0])] = np.nan
    return np.ascontiguousarray(out)


def _check_robots(robots: ArrayLike) -> np.ndarray:
    arr = np.ascontiguousarray(robots, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ConfigError(f"robots must have shape (B, 3) = x, y, yaw; got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ConfigError("robots must be finite (no NaN/inf poses)")
    return arr


def _check_scene(
    robots: ArrayLike,
    circles: ArrayLike | None,
    boxes: ArrayLike | None,
    segments: ArrayLike | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The validated (B, 3), (B, Nc, 5), (B, Nb, 7) and (B, Ns, 4) arrays of a batched scene."""
    robots = _check_robots(robots)
    n = robots.shape[0]
    return (
        robots,
        _as_array("circles", circles, n, 5, nonneg=(2,)),
        _as_array("boxes", boxes, n, 7, nonneg=(3, 4)),
        _as_array("segments", segments, n, 4),
    )


def _check_polygons(
    polygons: ArrayLike | None, velocities: ArrayLike | None, batch: int
) -> tuple[np.ndarray, np.ndarray]:
    """The validated (B, P, K, 2) vertices and (B, P, 2) velocities; None -> no polygons."""
    if polygons is None:
        if velocities is not None:
            raise ConfigError("polygon_velocities given without polygons")
        return np.zeros((batch, 0, 3, 2)), np.zeros((batch, 0, 2))
    arr = np.ascontiguousarray(polygons, dtype=np.float64)
    if arr.ndim != 4 or arr.shape[0] != batch or arr.shape[3] != 2:
        raise ConfigError(f"polygons must have shape (B={batch}, P, K, 2), got {tuple(arr.shape)}")
    check_polygons(arr)
    if velocities is None:
        vel = np.zeros(arr.shape[:2] + (2,))
    else:
        vel = np.ascontiguousarray(velocities, dtype=np.float64)
        if vel.shape != arr.shape[:2] + (2,):
            raise ConfigError(
                f"polygon_velocities must have shape {arr.shape[:2] + (2,)}, got {vel.shape}"
            )
    absent = np.isnan(arr[:, :, 0, 0])  # (B, P)
    if not np.isfinite(vel[~absent]).all():
        raise ConfigError("polygon_velocities of present polygons must be finite")
    return arr, np.where(absent[..., None], 0.0, vel)


def polygon_rows(polygons: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """World-frame segment rows (B, P*K, 8) of the edges of validated polygons, NaN = absent.

    The dense reference's view of a polygon: one capsule per edge (rounded-rectangle rows with
    hy = 0), moving with the polygon. Row ``p*K + i`` is edge i of polygon p.
    """
    b, p, k, _ = polygons.shape
    count = (~np.isnan(polygons[..., 0])).sum(-1)  # (B, P)
    idx = np.arange(k)
    nxt = np.where(idx + 1 < count[..., None], idx + 1, 0)  # (B, P, K)
    a = polygons
    e = np.take_along_axis(polygons, nxt[..., None].repeat(2, -1), axis=-2)
    rows = np.full((b, p, k, _W_FIELDS), np.nan)
    dx, dy = e[..., 0] - a[..., 0], e[..., 1] - a[..., 1]
    rows[..., 0] = 0.5 * (a[..., 0] + e[..., 0])
    rows[..., 1] = 0.5 * (a[..., 1] + e[..., 1])
    rows[..., 2] = np.arctan2(dy, dx)
    rows[..., 3] = 0.5 * np.hypot(dx, dy)
    rows[..., 4:6] = 0.0
    rows[..., 6:8] = velocities[:, :, None, :]
    rows[(idx >= count[..., None])] = np.nan
    return rows.reshape(b, p * k, _W_FIELDS)


def pack_scene(
    robots: ArrayLike,
    circles: ArrayLike | None = None,
    boxes: ArrayLike | None = None,
    segments: ArrayLike | None = None,
    config: LabelConfig | None = None,
) -> np.ndarray:
    """Validates world-frame inputs and packs them into robot-frame rounded rectangles.

    Returns:
        (B, M, PACKED_FIELDS) float64 rows (columns ``_kernel.P_*``), as the dense reference
        :mod:`vopdata.labels.dense` consumes them.
    """
    config = LabelConfig() if config is None else config
    robots, circles, boxes, segments = _check_scene(robots, circles, boxes, segments)
    rows = _world_rows(circles, boxes, segments, config.box_model)
    return _to_robot_frame(robots, rows, config.robot_radius)


def _direction_tables(config: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """(d,) robot-frame direction vectors scaled by the horizon, as the kernels take them."""
    ang = direction_angles(config.directions)
    return config.horizon * np.cos(ang), config.horizon * np.sin(ang)


def safe_velocity_regions(
    robots: ArrayLike,
    circles: ArrayLike | None = None,
    boxes: ArrayLike | None = None,
    segments: ArrayLike | None = None,
    config: LabelConfig | None = None,
    *,
    polygons: ArrayLike | None = None,
    polygon_velocities: ArrayLike | None = None,
) -> np.ndarray:
    """Exact safe velocity regions for a batch of world-frame scenes (Algorithm 1).

    Args:
        robots: (B, 3) world-frame robot pose x, y, yaw.
        circles: (B, Nc, 5) x, y, radius, vx, vy; or None.
        boxes: (B, Nb, 7) x, y, yaw, size_x, size_y (full sides), vx, vy; or None.
        segments: (B, Ns, 4) x0, y0, x1, y1 static walls of zero thickness; or None.
        config: the :class:`LabelConfig`; defaults to ``LabelConfig()``.
        polygons: (B, P, K, 2) convex polygons, k >= 3 counter-clockwise vertices each, padded
            with NaN vertices after the last and all-NaN when absent; or None.
        polygon_velocities: (B, P, 2) vx, vy of each polygon (it does not turn); None: static.
        An all-NaN obstacle row is an absent obstacle. Velocities are world-frame, absolute.

    Returns:
        (B, d, 2) float32 (v_lo, v_hi) per direction ``j`` at robot-frame angle
        ``-pi + j*2*pi/d``; an empty interval is (0, 0).
    """
    config = LabelConfig() if config is None else config
    robots, circles, boxes, segments = _check_scene(robots, circles, boxes, segments)
    n = robots.shape[0]
    polys, poly_vel = _check_polygons(polygons, polygon_velocities, n)
    ux, uy = _direction_tables(config)
    out = np.empty((n, config.directions, 2), dtype=np.float32)  # (B, d, 2)
    kernel_arrays(
        robots, circles, boxes, segments, polys, poly_vel, config.box_model == "corners",
        config.robot_radius, ux, uy, config.v_max, config.horizon, out,
    )  # fmt: skip
    return out


def safe_velocity_region(
    robot: Sequence[float],
    obstacles: Sequence[Circle | Box | Segment] = (),
    config: LabelConfig | None = None,
) -> np.ndarray:
    """The safe velocity region of one world-frame scene.

    Args:
        robot: world-frame pose (x, y, yaw).
        obstacles: :class:`Circle`, :class:`Box`, :class:`Segment` and :class:`Polygon`
            instances.
        config: the :class:`LabelConfig`; defaults to ``LabelConfig()``.

    Returns:
        (d, 2) float32 (v_lo, v_hi) per robot-frame direction, as :func:`safe_velocity_regions`.
    """
    circles: list[tuple[float, ...]] = []
    boxes: list[tuple[float, ...]] = []
    segments: list[tuple[float, ...]] = []
    polygons: list[Polygon] = []
    for ob in obstacles:
        if isinstance(ob, Circle):
            circles.append((ob.x, ob.y, ob.radius, ob.vx, ob.vy))
        elif isinstance(ob, Box):
            boxes.append((ob.x, ob.y, ob.yaw, ob.size_x, ob.size_y, ob.vx, ob.vy))
        elif isinstance(ob, Segment):
            segments.append((ob.x0, ob.y0, ob.x1, ob.y1))
        elif isinstance(ob, Polygon):
            polygons.append(ob)
        else:
            raise ConfigError(
                "obstacles must be Circle, Box, Segment or Polygon instances, got "
                f"{type(ob).__name__}"
            )
    pose = np.asarray(robot, dtype=np.float64)
    if pose.shape != (3,):
        raise ConfigError(f"robot must be (x, y, yaw), got shape {pose.shape}")

    def arr(rows: Sequence[tuple[float, ...]], width: int) -> np.ndarray:
        return np.asarray(rows, dtype=np.float64).reshape(1, len(rows), width)

    k = max((len(p.vertices) for p in polygons), default=3)
    verts = np.full((1, len(polygons), k, 2), np.nan)  # (1, P, K, 2) NaN-padded
    for i, p in enumerate(polygons):
        verts[0, i, : len(p.vertices)] = p.vertices
    vel = np.array([[(p.vx, p.vy) for p in polygons]], dtype=np.float64).reshape(1, -1, 2)
    return safe_velocity_regions(
        pose[None], arr(circles, 5), arr(boxes, 7), arr(segments, 4), config=config,
        polygons=verts, polygon_velocities=vel,
    )[0]  # fmt: skip


def _record_footprints(obstacles: np.ndarray, footprints: ArrayLike | None) -> np.ndarray:
    """The validated (B, M, K, 2) float64 footprints of stored rows; (B, M, 0, 2) if unused."""
    poly = ~np.isnan(obstacles[..., OBS_X]) & (obstacles[..., OBS_KIND] == ObstacleKind.POLYGON)
    if footprints is None:
        if poly.any():
            b, m = np.argwhere(poly)[0]
            raise ConfigError(
                f"obstacles[{b}, {m}] is a POLYGON (kind 3) row but no footprints were given; "
                "pass the shard's footprint vertices (SampleArrays.footprints)"
            )
        return np.zeros(obstacles.shape[:2] + (0, 2))
    fp = np.ascontiguousarray(footprints, dtype=np.float64)
    if fp.ndim != 4 or fp.shape[:2] != obstacles.shape[:2] or fp.shape[3] != 2:
        raise ConfigError(
            f"footprints must have shape {obstacles.shape[:2] + ('K', 2)}, got {fp.shape}"
        )
    count = check_polygons(fp, "footprints")
    missing = poly & (count == 0)
    if missing.any():
        b, m = np.argwhere(missing)[0]
        raise ConfigError(f"obstacles[{b}, {m}] is a POLYGON (kind 3) row with no footprint")
    return fp


def labels_from_records(
    robot: ArrayLike,
    obstacles: ArrayLike,
    config: LabelConfig | None = None,
    footprints: ArrayLike | None = None,
) -> np.ndarray:
    """Labels for stored samples: robot rows and obstacle rows as in :mod:`vopdata.records`.

    Args:
        robot: (B, ROBOT_FIELDS) world-frame x, y, yaw, vx, vy, wz (only the pose is used).
        obstacles: (B, M, OBSTACLE_FIELDS) world-frame obstacle rows (OBS_* columns); a row
            whose OBS_X is NaN is absent. CIRCLE: size_x = diameter; BOX: size_x, size_y full
            sides; SEGMENT: centre x, y, yaw along the wall, size_x = length, velocity used
            as stored (a moving wall is labelled exactly too). Every present row counts,
            whatever its OBS_VISIBLE / OBS_DYNAMIC flags: the label is ground truth. A present
            row with NaN in a field its kind uses (including velocity) is a ConfigError.
            POLYGON: its vertices in ``footprints``, velocity from the row.
        config: the :class:`LabelConfig`; defaults to ``LabelConfig()``.
        footprints: (B, M, K, 2) world-frame ccw vertices of the POLYGON rows (NaN-padded,
            all NaN for other rows), as :attr:`SampleArrays.footprints`; None when no row is a
            polygon.

    Returns:
        (B, d, 2) float32 labels, as :func:`safe_velocity_regions`.
    """
    config = LabelConfig() if config is None else config
    robot = np.asarray(robot, dtype=np.float64)
    obstacles = np.asarray(obstacles, dtype=np.float64)
    if robot.ndim != 2 or robot.shape[1] != ROBOT_FIELDS:
        raise ConfigError(f"robot must have shape (B, {ROBOT_FIELDS}), got {robot.shape}")
    if (
        obstacles.ndim != 3
        or obstacles.shape[0] != robot.shape[0]
        or obstacles.shape[2] != OBSTACLE_FIELDS
    ):
        raise ConfigError(
            f"obstacles must have shape (B={robot.shape[0]}, M, {OBSTACLE_FIELDS}), "
            f"got {obstacles.shape}"
        )
    robots = _check_robots(robot[:, :3])
    check_rows(obstacles)
    fp = _record_footprints(obstacles, footprints)
    ux, uy = _direction_tables(config)
    out = np.empty((robots.shape[0], config.directions, 2), dtype=np.float32)  # (B, d, 2)
    kernel_records(
        robots, np.ascontiguousarray(obstacles), fp, config.box_model == "corners",
        config.robot_radius, ux, uy, config.v_max, config.horizon, out,
    )  # fmt: skip
    return out
