"""The pure geometry behind the recording and stills, against slow obvious versions."""

from __future__ import annotations

import numpy as np
import pytest

from vopdata.labels import LabelConfig, labels_from_records
from vopdata.records import ScanGeometry
from vopdata.schema import OBSTACLE_FIELDS, ObstacleKind
from vopdata.viz import geometry as geo


def _obstacle(kind, x, y, yaw=0.0, sx=1.0, sy=1.0, vx=0.0, vy=0.0, dynamic=0):
    row = np.full(OBSTACLE_FIELDS, np.nan, np.float64)
    row[:10] = [0, kind, x, y, yaw, sx, sy, vx, vy, dynamic]
    row[10] = 1.0
    return row


def test_lidar_points_match_a_loop():
    rng = np.random.default_rng(3)
    g = ScanGeometry(beams=12, range_min=0.1, range_max=5.0)
    scans = rng.uniform(0.0, 6.0, (4, 12)).astype(np.float32)
    scans[1, 3] = np.inf
    scans[2, 5] = np.nan
    robot = rng.normal(size=(4, 6)).astype(np.float32)
    robot[3, 0] = np.nan  # no pose: no points
    pts, lens = geo.lidar_points_world(scans, robot, g)
    expect = []
    for i in range(4):
        row = []
        for j in range(12):
            r = float(scans[i, j])
            if not np.isfinite(robot[i, :3]).all() or not (0.1 <= r < 5.0):
                continue
            a = float(robot[i, 2]) - np.pi + j * 2 * np.pi / 12
            row.append((robot[i, 0] + r * np.cos(a), robot[i, 1] + r * np.sin(a)))
        expect.append(row)
    assert lens.tolist() == [len(r) for r in expect]
    assert lens[3] == 0
    np.testing.assert_allclose(
        pts, np.concatenate([np.reshape(r, (-1, 2)) for r in expect]), atol=1e-5
    )


def test_shapes_boxes_walls_and_arrows():
    ob = np.stack(
        [
            _obstacle(ObstacleKind.CIRCLE, 1.0, 2.0, sx=0.6, vx=1.0, dynamic=1),
            _obstacle(ObstacleKind.BOX, 0.0, 0.0, yaw=np.pi / 2, sx=2.0, sy=1.0),
            _obstacle(ObstacleKind.SEGMENT, 5.0, 0.0, yaw=0.0, sx=4.0, sy=0.0),
            np.full(OBSTACLE_FIELDS, np.nan),
        ]
    )[None]  # (1, 4, F)
    shapes = {k.info.name: k for k in geo.obstacle_shapes(ob)}  # no footprints: no polygons
    assert list(shapes) == ["circle", "box", "segment"]
    disk = shapes["circle"]
    assert disk.lengths.tolist() == [1] and disk.radii.tolist() == [pytest.approx(0.3)]
    assert disk.dynamic.tolist() == [True] and disk.centers.tolist() == [[1.0, 2.0]]
    strips, lens = shapes["box"].strips, shapes["box"].lengths
    assert strips.shape == (1, 5, 2) and lens.tolist() == [1]
    # A 2 x 1 box turned by 90 degrees spans x in [-0.5, 0.5], y in [-1, 1]; the outline closes.
    np.testing.assert_allclose(np.abs(strips[0, :4]).max(axis=0), [0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(strips[0, 0], strips[0, 4])
    segs = shapes["segment"].strips
    np.testing.assert_allclose(segs[0], [[3.0, 0.0], [7.0, 0.0]], atol=1e-6)
    origins, vectors, lens = geo.obstacle_velocity_arrows(ob)
    assert lens.tolist() == [1]  # only the moving circle
    np.testing.assert_allclose(vectors, [[1.0, 0.0]])
    near = geo.nearest_obstacle_distance(np.zeros((1, 6)), ob)
    assert near[0] == pytest.approx(-0.5)  # inside the box: signed, 0.5 m from its side


def test_interval_segments_and_boundaries_skip_empty_directions():
    lab = np.zeros((2, 4, 2), np.float32)
    lab[0, 0] = [1.0, 2.0]  # direction -pi
    lab[0, 2] = [0.0, 3.0]  # direction 0
    lab[1] = np.nan
    segs, lens = geo.interval_segments(lab)
    assert lens.tolist() == [2, 0]
    np.testing.assert_allclose(segs[0], [[-1.0, 0.0], [-2.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(segs[1], [[0.0, 0.0], [3.0, 0.0]], atol=1e-6)
    edges, lens = geo.region_boundaries(lab)
    assert lens.tolist() == [2, 0] and edges.shape == (2, 5, 2)
    np.testing.assert_allclose(edges[0, 2], [3.0, 0.0], atol=1e-6)  # outer through v_hi
    np.testing.assert_allclose(edges[0, 0], edges[0, 4], atol=1e-6)  # closed
    quads = geo.wedge_polygons(lab[0])
    assert quads.shape == (2, 4, 2)


@pytest.mark.parametrize("w", [(0.0, 0.0), (0.5, -0.4)])
def test_vo_outline_meets_the_label_along_the_axis(w):
    """A static circle ahead: the VO's nearest point is the label's v_hi straight at it."""
    cfg = LabelConfig(directions=360, horizon=1.0, robot_radius=0.35)
    robot = np.array([[0.0, 0.0, 0.3, 0.0, 0.0, 0.0]])
    # World position 3 m along the robot's heading; velocity w given in the robot frame.
    c, s = np.cos(0.3), np.sin(0.3)
    wx, wy = c * w[0] - s * w[1], s * w[0] + c * w[1]
    ob = _obstacle(ObstacleKind.CIRCLE, 3 * c, 3 * s, sx=1.0, vx=wx, vy=wy)[None, None]
    strips, lens = geo.vo_outlines(robot, ob, cfg.robot_radius, cfg.horizon, reach=10.0)
    assert lens.tolist() == [1]
    outline = strips[0] - np.asarray(w, np.float32)  # back to relative velocity
    # The cut-off disc sits at p / tau = (3, 0) with radius (0.5 + 0.35) / tau.
    assert np.linalg.norm(outline, axis=1).min() == pytest.approx(3.0 - 0.85, abs=1e-3)
    if w == (0.0, 0.0):
        label = labels_from_records(robot, ob, cfg)[0]  # (360, 2)
        ahead = label[180]  # direction 0 in the robot frame
        assert ahead[1] == pytest.approx(3.0 - 0.85, abs=0.02)
    # Both tangent rays leave the apex at the cone's half-angle asin(r / |p|).
    half = np.arcsin(0.85 / 3.0)
    ang = np.arctan2(outline[[0, -1], 1], outline[[0, -1], 0])
    np.testing.assert_allclose(np.sort(ang), [-half, half], atol=1e-5)


def test_vo_skips_walls_and_touching_obstacles():
    robot = np.zeros((1, 6))
    ob = np.stack(
        [
            _obstacle(ObstacleKind.SEGMENT, 2.0, 0.0, sx=3.0),
            _obstacle(ObstacleKind.CIRCLE, 0.2, 0.0, sx=0.4),  # overlaps the robot disk
        ]
    )[None]
    strips, lens = geo.vo_outlines(robot, ob, 0.35, 1.0, reach=5.0)
    assert lens.tolist() == [0] and strips.shape[0] == 0
