"""Edge cases, input validation, the records adapter and the config."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vopdata.errors import ConfigError
from vopdata.labels import (
    Box,
    Circle,
    LabelConfig,
    Segment,
    direction_angles,
    labels_from_records,
    safe_velocity_region,
    safe_velocity_regions,
)
from vopdata.labels.scenes import training_arena
from vopdata.records import LabelMeta
from vopdata.schema import OBSTACLE_FIELDS, ROBOT_FIELDS, ObstacleKind

CFG = LabelConfig()
FULL = np.tile([0.0, 4.5], (360, 1)).astype(np.float32)


def test_empty_scene_is_full_everywhere():
    np.testing.assert_array_equal(safe_velocity_region((1.0, 2.0, 3.0), [], CFG), FULL)
    out = safe_velocity_regions(np.zeros((3, 3)), config=CFG)
    assert out.shape == (3, 360, 2) and out.dtype == np.float32
    np.testing.assert_array_equal(out, np.broadcast_to(FULL, (3, 360, 2)))


def test_all_nan_rows_are_absent():
    circles = np.full((2, 3, 5), np.nan)
    circles[1, 1] = (2.0, 0.0, 0.5, 0.0, 0.0)
    out = safe_velocity_regions(np.zeros((2, 3)), circles=circles)
    np.testing.assert_array_equal(out[0], FULL)
    np.testing.assert_array_equal(out[1], safe_velocity_region((0, 0, 0), [Circle(2.0, 0.0, 0.5)]))


def test_direction_convention():
    """Direction j points at -pi + j*2*pi/d in the robot frame (x forward, y left)."""
    ang = direction_angles(360)
    assert ang[0] == -math.pi and ang[180] == 0.0 and math.isclose(ang[270], math.pi / 2)
    # A wall 1 m to the robot's left: only the left half is limited, hardest straight left.
    robot = (5.0, 5.0, math.pi / 2)  # facing world +y, so its left is world -x
    region = safe_velocity_region(robot, [Segment(4.0, -5.0, 4.0, 15.0)], CFG)
    assert np.isclose(region[270, 1], 0.65, atol=1e-5)  # (1.0 - 0.35) / 1 s
    np.testing.assert_array_equal(region[:180], FULL[:180])
    assert region[200:341, 1].max() < 4.5  # within ~80 deg of left the wall is in reach


def test_static_circle_closed_form():
    """A static disk ahead: hi = first-hit distance of the ray on the grown disk, over tau."""
    region = safe_velocity_region((0, 0, 0), [Circle(2.0, 0.0, 0.5)], CFG)
    big_r = 0.85
    for j in range(170, 191):
        phi = direction_angles(360)[j]
        b = 2.0 * math.cos(phi)
        disc = b * b - (4.0 - big_r**2)
        want = b - math.sqrt(disc) if disc >= 0 else 4.5
        assert math.isclose(region[j, 1], want, abs_tol=1e-5), j
        assert region[j, 0] == 0.0


def test_tangent_ray():
    """The ray at 10 degrees grazes the grown disk; 9 degrees hits, 11 misses."""
    dist = 3.0
    big_r = dist * math.sin(math.radians(10.0))
    region = safe_velocity_region((0, 0, 0), [Circle(dist, 0.0, big_r - 0.35)], CFG)
    graze = dist * math.cos(math.radians(10.0))
    assert np.isfinite(region).all()
    assert math.isclose(region[190, 1], graze, abs_tol=1e-3) or region[190, 1] == 4.5
    assert region[189, 1] < graze + 1e-3
    assert region[191, 1] == 4.5


def test_obstacle_centred_on_robot_empties_everything():
    for ob in (Circle(1.0, 1.0, 0.5), Box(1.0, 1.0, 0.4, 0.5, 0.5), Segment(0.0, 1.0, 2.0, 1.0)):
        region = safe_velocity_region((1.0, 1.0, 0.0), [ob, Circle(5.0, 5.0, 0.5)], CFG)
        np.testing.assert_array_equal(region, np.zeros((360, 2), np.float32))


def test_zero_length_segment_is_a_point():
    seg = safe_velocity_region((0, 0, 0.3), [Segment(1.5, -0.5, 1.5, -0.5)], CFG)
    point = safe_velocity_region((0, 0, 0.3), [Circle(1.5, -0.5, 0.0)], CFG)
    np.testing.assert_array_equal(seg, point)
    assert seg[:, 1].min() < 4.5  # it does block something


def test_approaching_obstacle_forces_a_minimum_speed():
    """A pedestrian that reaches a standing robot within tau: 0 is in its VO, so each blocked
    direction becomes [b, v_max] (outrun it) or empty."""
    region = safe_velocity_region((0, 0, 0), [Circle(1.5, 0.0, 0.5, vx=-1.5)], CFG)
    back = region[0]  # straight away from it
    # Running away at s: gap 1.5 - 0.85 = 0.65 closes at (1.5 - s) for 1 s -> s >= 0.85.
    np.testing.assert_allclose(back, [0.85, 4.5], atol=1e-5)
    np.testing.assert_array_equal(region[180], [0.0, 0.0])  # straight at it: empty


def test_moving_box_matches_equivalent_circle_when_square_is_tiny():
    tiny = safe_velocity_region((0, 0, 0), [Box(2.0, 1.0, 0.3, 0.0, 0.0, vx=-0.5, vy=0.2)], CFG)
    point = safe_velocity_region((0, 0, 0), [Circle(2.0, 1.0, 0.0, vx=-0.5, vy=0.2)], CFG)
    np.testing.assert_array_equal(tiny, point)


# ----------------------------------------------------------------- validation and errors


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"directions": 0}, "directions"),
        ({"directions": 2.5}, "directions"),
        ({"directions": True}, "directions"),
        ({"v_max": 0.0}, "v_max"),
        ({"v_max": float("inf")}, "v_max"),
        ({"horizon": -1.0}, "horizon"),
        ({"robot_radius": float("nan")}, "robot_radius"),
        ({"robot_radius": "0.3"}, "robot_radius"),
        ({"box_model": "circles"}, "box_model"),
    ],
)
def test_config_errors_name_the_field(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        LabelConfig(**kwargs)


def test_config_id_and_dict():
    assert CFG.config_id == "d360_v4.5_h1.0_r0.35_exact"
    other = LabelConfig(directions=72, v_max=3, horizon=2, box_model="corners")
    assert other.config_id == "d72_v3.0_h2.0_r0.35_corners"
    assert LabelConfig.from_dict(other.to_dict()) == other
    assert other.to_dict() == {
        "directions": 72,
        "v_max": 3.0,
        "horizon": 2.0,
        "robot_radius": 0.35,
        "box_model": "corners",
    }
    meta = other.to_meta()
    assert isinstance(meta, LabelMeta) and meta.config_id == other.config_id
    with pytest.raises(ConfigError, match="unknown fields"):
        LabelConfig.from_dict({"directions": 3, "speed": 1})


def test_input_errors():
    with pytest.raises(ConfigError, match="robots"):
        safe_velocity_regions(np.zeros((2, 4)))
    with pytest.raises(ConfigError, match="circles"):
        safe_velocity_regions(np.zeros((2, 3)), circles=np.zeros((2, 1, 4)))
    half = np.zeros((1, 1, 7))
    half[0, 0, 5] = np.nan
    with pytest.raises(ConfigError, match=r"boxes\[0, 0\] is partly NaN"):
        safe_velocity_regions(np.zeros((1, 3)), boxes=half)
    with pytest.raises(ConfigError, match="radius"):
        safe_velocity_regions(np.zeros((1, 3)), circles=np.array([[[1.0, 0, -0.1, 0, 0]]]))
    with pytest.raises(ConfigError, match="Circle, Box, Segment or Polygon"):
        safe_velocity_region((0, 0, 0), [(1.0, 2.0)])


# ----------------------------------------------------------------- records adapter


def _records_from_arena(sc):
    n = sc["robots"].shape[0]
    robot = np.zeros((n, ROBOT_FIELDS))
    robot[:, :3] = sc["robots"]
    rows = []
    for c in np.moveaxis(sc["circles"], 1, 0):
        r = np.full((n, OBSTACLE_FIELDS), np.nan)
        r[:, 1], r[:, 2:4], r[:, 4] = ObstacleKind.CIRCLE, c[:, :2], 0.0
        r[:, 5] = r[:, 6] = 2 * c[:, 2]
        r[:, 7:9] = c[:, 3:5]
        rows.append(r)
    for b in np.moveaxis(sc["boxes"], 1, 0):
        r = np.full((n, OBSTACLE_FIELDS), np.nan)
        r[:, 1], r[:, 2:5], r[:, 5:7], r[:, 7:9] = ObstacleKind.BOX, b[:, :3], b[:, 3:5], b[:, 5:7]
        rows.append(r)
    for s in np.moveaxis(sc["segments"], 1, 0):
        r = np.full((n, OBSTACLE_FIELDS), np.nan)
        r[:, 1] = ObstacleKind.SEGMENT
        r[:, 2:4] = 0.5 * (s[:, :2] + s[:, 2:4])
        r[:, 4] = np.arctan2(s[:, 3] - s[:, 1], s[:, 2] - s[:, 0])
        r[:, 5] = np.hypot(s[:, 3] - s[:, 1], s[:, 2] - s[:, 0])
        r[:, 6], r[:, 7:9] = 0.0, 0.0
        rows.append(r)
    rows.append(np.full((n, OBSTACLE_FIELDS), np.nan))  # an absent row
    return robot, np.stack(rows, axis=1)  # (B, 6), (B, M, OBSTACLE_FIELDS)


@pytest.mark.parametrize("model", ["exact", "corners"])
def test_labels_from_records_matches_array_api(model):
    sc = training_arena(20, np.random.default_rng(11))
    robot, obstacles = _records_from_arena(sc)
    cfg = LabelConfig(box_model=model)
    np.testing.assert_allclose(
        labels_from_records(robot, obstacles, cfg),
        safe_velocity_regions(**sc, config=cfg),
        atol=1e-5,
    )


def test_labels_from_records_errors():
    robot, obstacles = _records_from_arena(training_arena(2, np.random.default_rng(0)))
    bad = obstacles.copy()
    bad[1, 3, 1] = 7.0
    with pytest.raises(ConfigError, match=r"obstacles\[1, 3\] has unknown kind"):
        labels_from_records(robot, bad, CFG)
    bad = obstacles.copy()
    bad[0, 0, 7] = np.nan
    with pytest.raises(ConfigError, match="NaN fields"):
        labels_from_records(robot, bad, CFG)
    with pytest.raises(ConfigError, match="obstacles must have shape"):
        labels_from_records(robot, obstacles[..., :10], CFG)
