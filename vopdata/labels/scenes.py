"""Random training-arena scenes for benchmarks and tests (world frame).

The arena is 10 m x 5 m centred at the origin, bounded by its two long walls (segments at
y = +-2.5). It holds 8 pedestrians (circles r = 0.5 m, speed uniform in [0, 1.5] m/s, heading
uniform), 2 posts (static circles r = 0.2 m) and 4 static boxes at uniform yaw, of sizes
0.5 x 0.5, 0.5 x 0.5, 1.2 x 0.6 and 1.2 x 0.6 m. The robot pose is uniform in the arena with
0.5 m margin and uniform yaw. No obstacle overlaps the robot (clearance >= 0.05 m), so every
scene has a non-trivial label; obstacles may overlap each other.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = [
    "ARENA_HALF_X",
    "ARENA_HALF_Y",
    "BOX_SIZES",
    "PEDESTRIANS",
    "PEDESTRIAN_MAX_SPEED",
    "PEDESTRIAN_RADIUS",
    "POSTS",
    "POST_RADIUS",
    "training_arena",
]

ARENA_HALF_X = 5.0
ARENA_HALF_Y = 2.5
PEDESTRIANS = 8
PEDESTRIAN_RADIUS = 0.5
PEDESTRIAN_MAX_SPEED = 1.5
POSTS = 2
POST_RADIUS = 0.2
BOX_SIZES = ((0.5, 0.5), (0.5, 0.5), (1.2, 0.6), (1.2, 0.6))


def _rect_dist(
    px: np.ndarray, py: np.ndarray, yaw: np.ndarray, hx: np.ndarray, hy: np.ndarray
) -> np.ndarray:
    """Distance from the origin-relative points (px, py) to rectangles, all (B, N)."""
    c, s = np.cos(yaw), np.sin(yaw)
    lx = np.abs(c * px + s * py) - hx
    ly = np.abs(-s * px + c * py) - hy
    return np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0))


def training_arena(
    batch: int, rng: np.random.Generator, robot_radius: float = 0.35
) -> dict[str, np.ndarray]:
    """Draws ``batch`` independent training-arena scenes.

    Returns:
        dict with ``robots`` (B, 3), ``circles`` (B, 10, 5), ``boxes`` (B, 4, 7) and
        ``segments`` (B, 2, 4), ready for :func:`vopdata.labels.safe_velocity_regions`.
    """
    mx, my = ARENA_HALF_X - 0.5, ARENA_HALF_Y - 0.5
    robots = np.stack(
        [
            rng.uniform(-mx, mx, batch),
            rng.uniform(-my, my, batch),
            rng.uniform(-np.pi, np.pi, batch),
        ],
        axis=1,
    )  # (B, 3)
    clear = robot_radius + 0.05

    def place(n: int, dist_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """Uniform positions (B, n, 2), redrawn where they come too close to the robot."""
        pos = np.stack([rng.uniform(-mx, mx, (batch, n)), rng.uniform(-my, my, (batch, n))], -1)
        for _ in range(1000):
            bad = dist_fn(pos[..., 0] - robots[:, :1], pos[..., 1] - robots[:, 1:2]) < clear
            if not bad.any():
                return pos
            k = int(bad.sum())
            pos[bad] = np.stack([rng.uniform(-mx, mx, k), rng.uniform(-my, my, k)], -1)
        raise RuntimeError("could not place obstacles clear of the robot")

    radii = np.array([PEDESTRIAN_RADIUS] * PEDESTRIANS + [POST_RADIUS] * POSTS)  # (10,)
    cpos = place(radii.size, lambda dx, dy: np.hypot(dx, dy) - radii)
    speed = rng.uniform(0.0, PEDESTRIAN_MAX_SPEED, (batch, PEDESTRIANS))
    heading = rng.uniform(-np.pi, np.pi, (batch, PEDESTRIANS))
    vel = np.zeros((batch, radii.size, 2))
    vel[:, :PEDESTRIANS, 0] = speed * np.cos(heading)
    vel[:, :PEDESTRIANS, 1] = speed * np.sin(heading)
    circles = np.concatenate(
        [cpos, np.broadcast_to(radii, (batch, radii.size))[..., None], vel], axis=-1
    )  # (B, 10, 5)

    sizes = np.array(BOX_SIZES)  # (4, 2)
    yaw = rng.uniform(-np.pi, np.pi, (batch, len(BOX_SIZES)))
    bpos = place(
        len(BOX_SIZES),
        lambda dx, dy: _rect_dist(dx, dy, yaw, 0.5 * sizes[:, 0], 0.5 * sizes[:, 1]),
    )
    boxes = np.concatenate(
        [
            bpos,
            yaw[..., None],
            np.broadcast_to(sizes, (batch,) + sizes.shape),
            np.zeros((batch, len(BOX_SIZES), 2)),
        ],
        axis=-1,
    )  # (B, 4, 7)

    walls = np.array(
        [
            [-ARENA_HALF_X, -ARENA_HALF_Y, ARENA_HALF_X, -ARENA_HALF_Y],
            [-ARENA_HALF_X, ARENA_HALF_Y, ARENA_HALF_X, ARENA_HALF_Y],
        ]
    )
    segments = np.broadcast_to(walls, (batch,) + walls.shape).copy()  # (B, 2, 4)
    return {"robots": robots, "circles": circles, "boxes": boxes, "segments": segments}
