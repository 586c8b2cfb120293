"""Convex-polygon obstacles: Box agreement, the brute-force oracle, the dense reference, the
record path and the one-line validation errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_labels_oracle import STEP, _assert_agrees, _settings
from vo_oracle import oracle_region

from vopdata import kinds
from vopdata.errors import ConfigError
from vopdata.labels import (
    LabelConfig,
    Polygon,
    labels_from_records,
    safe_velocity_region,
    safe_velocity_regions,
)
from vopdata.labels.dense import safe_velocity_regions_dense
from vopdata.labels.shapes import check_polygons
from vopdata.schema import (
    OBS_KIND,
    OBS_SIZE_X,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBSTACLE_FIELDS,
    ObstacleKind,
)


def _box_corners(x, y, yaw, sx, sy):
    """(4, 2) ccw corners of a box."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            (x + a * 0.5 * sx * c - b * 0.5 * sy * s, y + a * 0.5 * sx * s + b * 0.5 * sy * c)
            for a, b in ((1, 1), (-1, 1), (-1, -1), (1, -1))
        ]
    )


def _random_polygons(rng, b, p, k, spread=3.0):
    """(b, p, k, 2) convex ccw polygons (points on ellipses at sorted angles), some absent."""
    out = np.full((b, p, k, 2), np.nan)
    for i in range(b):
        for j in range(p):
            if rng.random() < 0.15:
                continue
            n = int(rng.integers(3, k + 1))
            ang = np.sort(rng.uniform(-np.pi, np.pi, n))
            ax, ay, rot = rng.uniform(0.05, 0.9), rng.uniform(0.05, 0.9), rng.uniform(-3, 3)
            ex, ey = ax * np.cos(ang), ay * np.sin(ang)
            cx, cy = rng.uniform(-spread, spread, 2)
            out[i, j, :n, 0] = cx + np.cos(rot) * ex - np.sin(rot) * ey
            out[i, j, :n, 1] = cy + np.sin(rot) * ex + np.cos(rot) * ey
    return out


def test_box_is_a_polygon_to_float_precision():
    rng = np.random.default_rng(3)
    n = 300
    boxes = np.c_[
        rng.uniform(-2.5, 2.5, (n, 2)),
        rng.uniform(-np.pi, np.pi, n),
        rng.uniform(0.05, 1.5, (n, 2)),
        rng.uniform(-1.5, 1.5, (n, 2)) * (rng.random((n, 1)) < 0.5),  # half static
    ]
    robots = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    polys = np.stack([_box_corners(*b[:5]) for b in boxes])[:, None]  # (n, 1, 4, 2)
    for cfg in (LabelConfig(), LabelConfig(horizon=2.0, directions=97)):
        as_box = safe_velocity_regions(robots, boxes=boxes[:, None], config=cfg)
        as_poly = safe_velocity_regions(
            robots, config=cfg, polygons=polys, polygon_velocities=boxes[:, None, 5:7]
        )
        np.testing.assert_allclose(as_poly, as_box, atol=1e-5)
        assert ((as_box[..., 1] > 0) & (as_box[..., 1] < cfg.v_max)).mean() > 0.05
        assert (as_box[..., 0] > 0).any()  # some moving boxes reach the standing robot


def test_polygon_kernel_matches_dense_reference():
    rng = np.random.default_rng(5)
    n = 200
    polys = _random_polygons(rng, n, 3, 7)
    vel = rng.uniform(-1.5, 1.5, (n, 3, 2)) * (rng.random((n, 3, 1)) < 0.6)
    robots = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n)]
    circles = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(0.1, 0.4, n), np.zeros((n, 2))]
    for cfg in (LabelConfig(), LabelConfig(horizon=0.5, robot_radius=0.1, directions=61)):
        kw = dict(config=cfg, polygons=polys, polygon_velocities=vel)
        fast = safe_velocity_regions(robots, circles[:, None], **kw)
        dense = safe_velocity_regions_dense(robots, circles[:, None], **kw)
        np.testing.assert_allclose(fast, dense, atol=1e-5)
        assert (fast[..., 0] > 0).mean() > 0.003  # the 0-in-VO rule is exercised


coord = st.floats(-2.5, 2.5, allow_nan=False)
vel = st.floats(-2.0, 2.0, allow_nan=False)


@_settings
@given(
    seed=st.integers(0, 2**32 - 1),
    robot=st.tuples(coord, coord, st.floats(-np.pi, np.pi)),
    velocity=st.tuples(vel, vel),
    moving=st.booleans(),
    horizon=st.sampled_from([0.5, 1.0, 2.0]),
)
def test_polygon_matches_oracle(seed, robot, velocity, moving, horizon):
    """One convex polygon against the brute-force oracle on its true shape, static and moving."""
    rng = np.random.default_rng(seed)
    verts = _random_polygons(rng, 1, 1, 8, spread=2.0)[0, 0]
    while np.isnan(verts[0, 0]):
        verts = _random_polygons(rng, 1, 1, 8, spread=2.0)[0, 0]
    verts = verts[~np.isnan(verts[:, 0])]
    vx, vy = velocity if moving else (0.0, 0.0)
    cfg = LabelConfig(horizon=horizon)
    got = safe_velocity_region(robot, [Polygon(verts, vx, vy)], cfg)
    which = np.arange(0, 360, 15)
    ref = oracle_region(
        robot, [("polygon", verts, vx, vy)], 360, cfg.v_max, horizon, cfg.robot_radius, which,
        STEP,
    )  # fmt: skip
    _assert_agrees(got[which], ref)


def test_records_path_labels_polygons():
    """kernel_records (what `vopdata label` and the collector use) == the array path."""
    rng = np.random.default_rng(11)
    n, p, k = 60, 3, 6
    polys = _random_polygons(rng, n, p, k)
    vel = rng.uniform(-1.0, 1.0, (n, p, 2)) * (rng.random((n, p, 1)) < 0.5)
    robots = np.c_[rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n), np.zeros((n, 3))]
    # One circle row first, then the polygon rows; the footprints align with the rows.
    rows = np.full((n, 1 + p, OBSTACLE_FIELDS), np.nan)
    rows[:, 0, OBS_KIND] = ObstacleKind.CIRCLE
    rows[:, 0, OBS_X : OBS_Y + 1] = rng.uniform(-3, 3, (n, 2))
    rows[:, 0, OBS_SIZE_X] = 0.5
    rows[:, 0, OBS_VX : OBS_VY + 1] = 0.0
    here = ~np.isnan(polys[:, :, 0, 0])
    rows[:, 1:, OBS_KIND] = np.where(here, ObstacleKind.POLYGON, np.nan)
    centre = np.nansum(polys, axis=2) / np.maximum((~np.isnan(polys[..., 0])).sum(-1), 1)[..., None]
    rows[:, 1:, OBS_X : OBS_Y + 1] = np.where(here[..., None], centre, np.nan)
    rows[:, 1:, OBS_SIZE_X] = np.where(here, 3.0, np.nan)
    rows[:, 1:, OBS_VX : OBS_VY + 1] = np.where(here[..., None], vel, np.nan)
    footprints = np.full((n, 1 + p, k, 2), np.nan)
    footprints[:, 1:] = polys
    cfg = LabelConfig()
    got = labels_from_records(robots, rows, cfg, footprints=footprints)
    circles = np.c_[rows[:, 0, OBS_X : OBS_Y + 1], np.full(n, 0.25), np.zeros((n, 2))]
    want = safe_velocity_regions(
        robots[:, :3], circles[:, None], config=cfg, polygons=polys, polygon_velocities=vel
    )
    np.testing.assert_array_equal(got, want)
    assert (got[..., 1] < cfg.v_max).mean() > 0.05
    with pytest.raises(ConfigError, match=r"POLYGON \(kind 3\) row but no footprints"):
        labels_from_records(robots, rows, cfg)


@pytest.mark.parametrize(
    ("verts", "message"),
    [
        ([(0, 0), (0, 1), (1, 1), (1, 0)], r"is clockwise; list its vertices counter-clockwise"),
        ([(0, 0), (2, 0), (1, 0.2), (2, 2), (0, 2)], r"is not convex .* at vertex 2"),
        ([(0, 0), (1, 0)], r"has 2 vertices; a polygon needs >= 3"),
        ([(0, 0), (1, 0), (2, 0)], r"has zero area"),
        (
            [(np.cos(a), np.sin(a)) for a in np.arange(5) * 4 * np.pi / 5],  # a pentagram
            r"crosses itself",
        ),
        ([(0, 0), (1, np.nan), (0, 1)], r"a vertex with one NaN coordinate"),
        ([(0, 0), (1, 0), (0, np.inf)], r"inf"),
    ],
)
def test_bad_polygons_get_one_line(verts, message):
    with pytest.raises(ConfigError, match=message) as err:
        Polygon(verts)
    assert "\n" not in str(err.value)


def test_batched_padding_errors():
    polys = np.full((1, 1, 5, 2), np.nan)
    polys[0, 0, [0, 2, 3]] = [(0, 0), (1, 0), (0, 1)]  # a hole in the padding
    with pytest.raises(ConfigError, match=r"polygons\[0, 0\] has NaN vertices before its last"):
        safe_velocity_regions(np.zeros((1, 3)), polygons=polys)
    with pytest.raises(ConfigError, match=r"polygon_velocities must have shape \(1, 1, 2\)"):
        safe_velocity_regions(
            np.zeros((1, 3)), polygons=[[[(2, 0), (3, 0), (2, 1)]]], polygon_velocities=np.zeros(2)
        )


def test_older_reader_refuses_kind_3(monkeypatch):
    """A reader from before 1.2.0 (no POLYGON in its kind table) refuses such rows in one line."""
    rows = np.full((1, 1, OBSTACLE_FIELDS), np.nan)
    rows[0, 0, [OBS_KIND, OBS_X, OBS_Y, OBS_SIZE_X, OBS_VX, OBS_VY]] = [3, 1, 1, 1, 0, 0]
    kinds.check_rows(rows)  # this reader knows kind 3
    old = {k: v for k, v in kinds.KINDS.items() if k != ObstacleKind.POLYGON}
    monkeypatch.setattr(kinds, "KINDS", old)
    monkeypatch.setattr(kinds, "_ROW_TABLES", kinds._row_tables())  # built from the old table
    with pytest.raises(ConfigError) as err:
        kinds.check_rows(rows)
    assert str(err.value) == (
        "obstacles[0, 0] has unknown kind 3 (OBS_KIND; known: 0 circle, 1 box, 2 segment)"
    )


def test_static_polygon_pieces_match_dense_near_edges_and_with_straight_vertices():
    """Rectangles with mid-edge vertices (straight turns), thin slivers and robots close to
    edges and corners: the static piece chain (flats and clipped arcs) equals the dense path."""
    rng = np.random.default_rng(8)
    n = 300
    hx, hy = rng.uniform(0.02, 1.2, n), rng.uniform(0.002, 1.2, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    local = np.stack(
        [np.c_[hx, -hy], np.c_[hx, np.zeros(n)], np.c_[hx, hy], np.c_[np.zeros(n), hy],
         np.c_[-hx, hy], np.c_[-hx, -hy]], axis=1,
    )  # (n, 6, 2) ccw, two straight vertices  # fmt: skip
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    centre = rng.uniform(-1.5, 1.5, (n, 2))
    polys = np.stack([centre[:, None, 0] + c * local[..., 0] - s * local[..., 1],
                      centre[:, None, 1] + s * local[..., 0] + c * local[..., 1]], -1)  # fmt: skip
    robots = np.c_[np.zeros((n, 2)), rng.uniform(-np.pi, np.pi, n)]
    for cfg in (LabelConfig(), LabelConfig(directions=97, horizon=0.4, robot_radius=0.05)):
        kw = dict(config=cfg, polygons=polys[:, None])
        fast = safe_velocity_regions(robots, **kw)
        dense = safe_velocity_regions_dense(robots, **kw)
        np.testing.assert_allclose(fast, dense, atol=1e-5)
        assert ((fast[..., 1] > 0) & (fast[..., 1] < cfg.v_max)).mean() > 0.05


def test_triangles_and_quads_never_go_round_twice():
    """Why shapes._check skips the winding sum below 5 vertices: every outline of 3 or 4
    vertices that passes the turn test (all turns left, positive area) winds exactly once."""
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(20000):
        k = int(rng.integers(3, 5))
        v = rng.normal(size=(k, 2))
        e = np.roll(v, -1, axis=0) - v  # (k, 2) edges
        f = np.roll(e, -1, axis=0)
        turn = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        if area2 <= 0 or (turn < -1e-9 * float((e**2).sum(axis=1).max())).any():
            continue
        seen += 1
        winding = float(np.arctan2(turn, (e * f).sum(axis=1)).sum())
        assert winding == pytest.approx(2 * np.pi)
        # ... and the compiled check, which skips the sum for them, accepts every one.
        assert check_polygons(v[None, None]).tolist() == [[k]]
    assert seen > 1000
