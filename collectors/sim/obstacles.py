"""The curriculum obstacle model (paper §V-D), vectorized over ``E`` envs x ``S`` obstacle slots.

Obstacles are kinematic: this module owns their state and the arena's mocap bodies show it.

With ``L`` curriculum levels (10 in the paper) and level ``l``:

* **count** of a group with ``count: curriculum``: ``n_o = floor(max_count * (1 + l) / L)``
  (the paper's ``floor(N_o * 0.1 * (1 + l_c))``), computed in integers so that it is exact;
* **speed envelope** of dynamic obstacles: ``v_max^d = max(v_min^obj, (l + 1) / L * v_max^obj)``,
  ``v_min^d = 0.5 * v_max^d``; a new velocity has a speed uniform in the envelope and a
  direction uniform on the circle;
* **stochastic updates** every ``change_interval`` control steps of an episode, with
  ``p_change = change_prob_per_level * l``: with probability ``1 - halt_prob`` the obstacle
  accelerates, ``v += a_d`` with ``a_d = (r - 0.5) * v_max^obj * (1 + l) / L`` and ``r``
  uniform in [0, 1]^2 (one draw per axis, so an update turns as well as speeds up or slows
  down); otherwise it halts (``v = 0``) and resumes at a random envelope velocity
  ``halt_steps`` later. This is ``v_new = v_old + (a_d f_a - (1 - f_a) v_old) f_c``.
  ASSUMPTION: the speed after an acceleration is clipped to ``v_max^d`` so that the envelope
  holds (the paper does not say).
* **motion**: straight lines, reflected specularly at the obstacle zone's boundary (the whole
  obstacle stays inside the zone, so the start and goal regions stay clear). Obstacles pass
  through one another (kinematic, as in the paper's description); only the robot collides.

Static obstacles (posts, cuboids) are placed uniformly in the zone per episode; boxes get a yaw
uniform in [0, pi) and a size drawn from their group's list.
"""

from __future__ import annotations

import numpy as np

from vopdata.collectors.sim.arena import PARK_Z, SlotLayout
from vopdata.collectors.sim.scenario import Scenario
from vopdata.records import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_SIZE_X,
    OBS_SIZE_Y,
    OBS_VISIBLE,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBS_YAW,
    OBSTACLE_FIELDS,
    ObstacleKind,
)  # fmt: skip


def active_counts(scenario: Scenario, levels: np.ndarray) -> np.ndarray:
    """Active obstacles per group at each level: (n,) levels -> (n, groups) int."""
    lv = np.asarray(levels, dtype=np.int64)
    L = scenario.curriculum.levels
    out = np.zeros((lv.shape[0], len(scenario.obstacles)), dtype=np.int64)
    for gi, g in enumerate(scenario.obstacles):
        out[:, gi] = g.max_count if g.count == "max" else (g.max_count * (1 + lv)) // L
    return out


def speed_envelope(scenario: Scenario, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v_min^d, v_max^d) per level, m/s."""
    m = scenario.motion
    frac = (np.asarray(levels, dtype=np.float64) + 1.0) / scenario.curriculum.levels
    vmax = np.maximum(m.speed_min, frac * m.speed_max)
    return 0.5 * vmax, vmax


class ObstacleField:
    """Obstacle states of ``E`` envs. All arrays are world frame, metres, m/s, radians.

    Attributes:
        active: (E, S) bool.
        pos: (E, S, 2) centre.
        vel: (E, S, 2) velocity (0 for static obstacles).
        yaw: (E, S) box yaw (0 for cylinders).
        dims: (E, S, 3) full box sides x, y, z (cylinders: diameter, diameter, height).
        half: (E, S, 2) half extents of the world-aligned bounding box (for reflection).
        halt: (E, S) control steps until a halted obstacle resumes (0: not halted).
        choice: (E, S) index of a box slot's size in its group's ``sizes`` (0 for cylinders).
    """

    def __init__(self, scenario: Scenario, layout: SlotLayout, envs: int) -> None:
        self.sc = scenario
        self.layout = layout
        E, S = envs, layout.slots
        self.active = np.zeros((E, S), dtype=bool)
        self.pos = np.zeros((E, S, 2))
        self.vel = np.zeros((E, S, 2))
        self.yaw = np.zeros((E, S))
        self.dims = np.zeros((E, S, 3))
        self.half = np.zeros((E, S, 2))
        self.halt = np.zeros((E, S), dtype=np.int64)
        self.choice = np.zeros((E, S), dtype=np.int64)  # size index of box slots
        cyl = ~layout.is_box
        self.dims[:, cyl, 0] = self.dims[:, cyl, 1] = 2.0 * layout.radius[cyl]
        self.dims[:, cyl, 2] = layout.height[cyl]
        self.half[:, cyl, :] = layout.radius[cyl, None]
        # slot index of each group's first slot, for activation by count
        self._first = np.zeros(len(scenario.obstacles), dtype=np.int64)
        self._first[1:] = np.cumsum([g.max_count for g in scenario.obstacles])[:-1]
        self._rank = np.arange(S) - self._first[layout.group] if S else np.zeros(0, np.int64)
        self._box_sizes = [np.array(g.sizes, dtype=np.float64) for g in scenario.obstacles]
        z = scenario.arena.obstacle_zone
        self.zone = np.array(z, dtype=np.float64)  # x0, x1, y0, y1
        self._wall_rows = _wall_rows(layout)

    # -- state I/O (checkpoints) -----------------------------------------------------------
    _FIELDS = ("active", "pos", "vel", "yaw", "dims", "half", "halt", "choice")

    def get_state(self) -> dict:
        return {k: getattr(self, k).copy() for k in self._FIELDS}

    def set_state(self, state: dict) -> None:
        for k in self._FIELDS:
            getattr(self, k)[...] = state[k]

    # -- episodes ---------------------------------------------------------------------------
    def _random_velocity(self, levels: np.ndarray, rng, shape) -> np.ndarray:
        """(n, k, 2) velocities with speeds uniform in each level's envelope."""
        vmin, vmax = speed_envelope(self.sc, levels)
        u = rng.random(shape + (2,))
        speed = vmin[:, None] + u[..., 0] * (vmax - vmin)[:, None]
        ang = 2.0 * np.pi * u[..., 1]
        return np.stack([speed * np.cos(ang), speed * np.sin(ang)], axis=-1)

    def reset(self, mask: np.ndarray, levels: np.ndarray, rng: np.random.Generator) -> None:
        """New episode obstacles in envs ``mask`` (E,), at curriculum ``levels`` (E,)."""
        idx = np.flatnonzero(mask)
        n, S = idx.shape[0], self.layout.slots
        if n == 0 or S == 0:
            return
        lv = levels[idx]
        counts = active_counts(self.sc, lv)  # (n, G)
        active = self._rank[None, :] < counts[:, self.layout.group]  # (n, S)
        u = rng.random((n, S, 4))
        is_box = self.layout.is_box
        dims = self.dims[idx].copy()
        choice = np.zeros((n, S), dtype=np.int64)
        yaw = np.zeros((n, S))
        for gi, sizes in enumerate(self._box_sizes):
            sel = self.layout.group == gi
            if self.sc.obstacles[gi].shape != "box" or not sel.any():
                continue
            pick = np.minimum((u[:, sel, 2] * len(sizes)).astype(np.int64), len(sizes) - 1)
            dims[:, sel, :] = sizes[pick]
            choice[:, sel] = pick
            yaw[:, sel] = np.pi * u[:, sel, 3]
        c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
        half = self.half[idx].copy()
        half[:, is_box, 0] = 0.5 * (c * dims[..., 0] + s * dims[..., 1])[:, is_box]
        half[:, is_box, 1] = 0.5 * (s * dims[..., 0] + c * dims[..., 1])[:, is_box]
        x0, x1, y0, y1 = self.zone
        lo_x, hi_x = x0 + half[..., 0], x1 - half[..., 0]
        lo_y, hi_y = y0 + half[..., 1], y1 - half[..., 1]
        pos = np.stack([lo_x + u[..., 0] * (hi_x - lo_x), lo_y + u[..., 1] * (hi_y - lo_y)], -1)
        vel = self._random_velocity(lv, rng, (n, S))
        vel[:, ~self.layout.dynamic] = 0.0
        vel[~active] = 0.0
        self.active[idx] = active
        self.pos[idx] = pos
        self.vel[idx] = vel
        self.yaw[idx] = yaw
        self.dims[idx] = dims
        self.half[idx] = half
        self.halt[idx] = 0
        self.choice[idx] = choice

    def model_keys(self) -> np.ndarray:
        """(E, S) model-variant keys: -1 for inactive slots, else the size choice."""
        return np.where(self.active, self.choice, -1)

    # -- motion -----------------------------------------------------------------------------
    def step(self, dt: float, episode_step: np.ndarray, levels: np.ndarray, rng) -> None:
        """Advance every env one control step; ``episode_step`` (E,) counts the step just done."""
        m = self.sc.motion
        L = self.sc.curriculum.levels
        moving = self.active & self.layout.dynamic[None, :]  # (E, S)
        # Halted obstacles resume at a random velocity once their pause is over.
        halted = self.halt > 0
        if halted.any():
            self.halt[halted] -= 1
            resume = halted & (self.halt == 0)
            if resume.any():
                e_idx = np.flatnonzero(resume.any(axis=1))
                v = self._random_velocity(levels[e_idx], rng, (e_idx.shape[0], self.layout.slots))
                sub, sel = self.vel[e_idx], resume[e_idx]
                sub[sel] = v[sel]
                self.vel[e_idx] = sub
        due = (episode_step > 0) & (episode_step % m.change_interval == 0)  # (E,)
        if due.any():
            e_idx = np.flatnonzero(due)
            lv = levels[e_idx].astype(np.float64)
            u = rng.random((e_idx.shape[0], self.layout.slots, 4))
            p_change = m.change_prob_per_level * lv
            change = (u[..., 0] < p_change[:, None]) & moving[e_idx] & (self.halt[e_idx] == 0)
            accel = change & (u[..., 1] >= m.halt_prob)
            stop = change & ~accel
            scale = (m.speed_max * (1.0 + lv) / L)[:, None, None]
            a_d = (u[..., 2:4] - 0.5) * scale  # (n, S, 2)
            vel = self.vel[e_idx]
            vel = np.where(accel[..., None], vel + a_d, vel)
            _, vmax = speed_envelope(self.sc, levels[e_idx])
            sp = np.linalg.norm(vel, axis=-1)
            k = np.minimum(1.0, vmax[:, None] / np.maximum(sp, 1e-12))
            vel = np.where(accel[..., None], vel * k[..., None], vel)
            vel[stop] = 0.0
            self.vel[e_idx] = vel
            halt = self.halt[e_idx]
            halt[stop] = m.halt_steps
            self.halt[e_idx] = halt
        # Straight-line motion with specular reflection at the zone boundary.
        self.pos += self.vel * dt
        x0, x1, y0, y1 = self.zone
        for ax, (lo0, hi0) in enumerate(((x0, x1), (y0, y1))):
            lo = lo0 + self.half[..., ax]
            hi = hi0 - self.half[..., ax]
            p = self.pos[..., ax]
            v = self.vel[..., ax]
            below, above = p < lo, p > hi
            p[below] = 2.0 * lo[below] - p[below]
            v[below] = np.abs(v[below])
            p[above] = 2.0 * hi[above] - p[above]
            v[above] = -np.abs(v[above])

    # -- views ------------------------------------------------------------------------------
    def mocap(self) -> tuple[np.ndarray, np.ndarray]:
        """Mocap positions (E, S, 3) and quaternions (E, S, 4, wxyz) of the slot bodies."""
        E, S = self.active.shape
        pos = np.empty((E, S, 3))
        pos[..., :2] = self.pos
        pos[..., 2] = 0.5 * self.dims[..., 2]  # every obstacle stands on the floor
        pos[~self.active] = (0.0, 0.0, PARK_Z)
        quat = np.zeros((E, S, 4))
        quat[..., 0] = np.cos(0.5 * self.yaw)
        quat[..., 3] = np.sin(0.5 * self.yaw)
        return pos, quat

    def rows(self) -> np.ndarray:
        """Logged obstacle rows (E, S + W, OBSTACLE_FIELDS); NaN rows for inactive slots.

        The visible fraction is NaN here; the env fills it in from the scan.
        """
        E, S = self.active.shape
        W = self._wall_rows.shape[0]
        out = np.empty((E, S + W, OBSTACLE_FIELDS))
        o = out[:, :S]
        o[..., OBS_ID] = np.arange(S)
        o[..., OBS_KIND] = np.where(self.layout.is_box, ObstacleKind.BOX, ObstacleKind.CIRCLE)
        o[..., OBS_X] = self.pos[..., 0]
        o[..., OBS_Y] = self.pos[..., 1]
        o[..., OBS_YAW] = self.yaw
        o[..., OBS_SIZE_X] = self.dims[..., 0]
        o[..., OBS_SIZE_Y] = self.dims[..., 1]
        o[..., OBS_VX] = self.vel[..., 0]
        o[..., OBS_VY] = self.vel[..., 1]
        o[..., OBS_DYNAMIC] = self.layout.dynamic
        out[:, S:] = self._wall_rows
        out[..., OBS_VISIBLE] = np.nan
        o[~self.active] = np.nan
        return out


def _wall_rows(layout: SlotLayout) -> np.ndarray:
    """Rows of the walls: SEGMENT kind, centre, yaw along the wall, size_x = length."""
    S = layout.slots
    rows = np.zeros((layout.walls.shape[0], OBSTACLE_FIELDS))
    for k, (x0, y0, x1, y1) in enumerate(layout.walls):
        rows[k, OBS_ID] = S + k
        rows[k, OBS_KIND] = ObstacleKind.SEGMENT
        rows[k, OBS_X], rows[k, OBS_Y] = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        rows[k, OBS_YAW] = np.arctan2(y1 - y0, x1 - x0)
        rows[k, OBS_SIZE_X] = np.hypot(x1 - x0, y1 - y0)
    return rows
