"""The curriculum obstacles (paper §V-D), vectorized over ``E`` envs x ``S`` obstacle slots.

Obstacles are kinematic: this module owns their state and the arena's mocap bodies show it.

With ``L`` curriculum levels (10 in the paper) and level ``l``:

* **count** of a group with ``count: curriculum``: ``n_o = floor(max_count * (1 + l) / L)``
  (the paper's ``floor(N_o * 0.1 * (1 + l_c))``), computed in integers so that it is exact;
How dynamic obstacles move is the recipe's motion model (``motion.model``, default the paper's
``linear``: :mod:`vopdata.collectors.sim.motion`); this module places them and keeps their state.

Static obstacles (posts, cuboids) are placed uniformly in the zone per episode; boxes get a yaw
uniform in [0, pi) and a size drawn from their group's list.
"""

from __future__ import annotations

import numpy as np

from vopdata.collectors.sim.arena import PARK_Z, SlotLayout
from vopdata.collectors.sim.motion import make_motion
from vopdata.collectors.sim.scenario import Scenario
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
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
)

__all__ = ["active_counts", "ObstacleField"]


def active_counts(scenario: Scenario, levels: np.ndarray) -> np.ndarray:
    """Active obstacles per group at each level: (n,) levels -> (n, groups) int."""
    lv = np.asarray(levels, dtype=np.int64)
    L = scenario.curriculum.levels
    out = np.zeros((lv.shape[0], len(scenario.obstacles)), dtype=np.int64)
    for gi, g in enumerate(scenario.obstacles):
        out[:, gi] = g.max_count if g.count == "max" else (g.max_count * (1 + lv)) // L
    return out


class ObstacleField:
    """Obstacle states of ``E`` envs. All arrays are world frame, metres, m/s, radians.

    Attributes:
        active: (E, S) bool.
        pos: (E, S, 2) centre.
        vel: (E, S, 2) velocity (0 for static obstacles).
        yaw: (E, S) box yaw (0 for cylinders).
        dims: (E, S, 3) full box sides x, y, z (cylinders: diameter, diameter, height).
        half: (E, S, 2) half extents of the world-aligned bounding box (for reflection).
        present: (E, S) bool, active slots that are in the scene now: all of them, except for
            a model whose obstacles enter and leave mid-episode (recorded pedestrians).
        choice: (E, S) index of a slot's size in its group's ``sizes`` (boxes) or ``radii``
            (cylinders); 0 otherwise.
        motion: the recipe's motion model, which moves the dynamic obstacles.
    """

    def __init__(self, scenario: Scenario, layout: SlotLayout, envs: int) -> None:
        self.sc = scenario
        self.layout = layout
        E, S = envs, layout.slots
        self.active = np.zeros((E, S), dtype=bool)
        self.present = np.zeros((E, S), dtype=bool)
        self.pos = np.zeros((E, S, 2))
        self.vel = np.zeros((E, S, 2))
        self.yaw = np.zeros((E, S))
        self.dims = np.zeros((E, S, 3))
        self.half = np.zeros((E, S, 2))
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
        self.motion = make_motion(scenario, layout, envs)

    # -- state I/O (checkpoints) -----------------------------------------------------------
    _FIELDS = ("active", "pos", "vel", "yaw", "dims", "half", "choice")

    def get_state(self) -> dict:
        return {**{k: getattr(self, k).copy() for k in self._FIELDS},
                "present": self.present.copy(), "motion": self.motion.get_state()}  # fmt: skip

    def set_state(self, state: dict) -> None:
        for k in self._FIELDS:
            getattr(self, k)[...] = state[k]
        self.present[...] = state.get("present", state["active"])
        # A state saved before the motion seam kept the linear model's halt counters here.
        self.motion.set_state(state["motion"] if "motion" in state else {"halt": state["halt"]})

    # -- episodes ---------------------------------------------------------------------------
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
        half = self.half[idx].copy()
        for gi, g in enumerate(self.sc.obstacles):
            sel = self.layout.group == gi
            if not sel.any():
                continue
            if g.shape == "box":
                sizes = self._box_sizes[gi]
                if g.placement == "fixed":  # furniture: slot k keeps its size and yaw
                    pick = np.broadcast_to(np.arange(sel.sum()) % len(sizes), (n, sel.sum()))
                    yaw[:, sel] = np.array([pose[2] for pose in g.poses])[None, :]
                else:
                    pick = np.minimum((u[:, sel, 2] * len(sizes)).astype(np.int64), len(sizes) - 1)
                    yaw[:, sel] = np.pi * u[:, sel, 3]
                dims[:, sel, :] = sizes[pick]
                choice[:, sel] = pick
            elif g.shape == "mesh":  # only the yaw is drawn
                if g.placement == "fixed":
                    yaw[:, sel] = np.array([pose[2] for pose in g.poses])[None, :]
                else:
                    yaw[:, sel] = 2.0 * np.pi * u[:, sel, 3]
                # The turned footprint's half extents about the body origin keep it in the
                # zone (placement, reflection), as a box's do; a fixed mesh is never moved.
                verts = np.concatenate(self.layout.pieces[int(np.flatnonzero(sel)[0])])
                c, s = np.cos(yaw[:, sel, None]), np.sin(yaw[:, sel, None])  # (n, k, 1)
                half[:, sel, 0] = np.abs(c * verts[:, 0] - s * verts[:, 1]).max(-1)
                half[:, sel, 1] = np.abs(s * verts[:, 0] + c * verts[:, 1]).max(-1)
            elif g.radii:  # cylinders of a radius drawn per slot and episode
                radii = np.asarray(g.radii)
                pick = np.minimum((u[:, sel, 2] * len(radii)).astype(np.int64), len(radii) - 1)
                dims[:, sel, 0] = dims[:, sel, 1] = 2.0 * radii[pick]
                half[:, sel, :] = radii[pick][..., None]
                choice[:, sel] = pick
        c, s = np.abs(np.cos(yaw)), np.abs(np.sin(yaw))
        half[:, is_box, 0] = 0.5 * (c * dims[..., 0] + s * dims[..., 1])[:, is_box]
        half[:, is_box, 1] = 0.5 * (s * dims[..., 0] + c * dims[..., 1])[:, is_box]
        x0, x1, y0, y1 = self.zone
        lo_x, hi_x = x0 + half[..., 0], x1 - half[..., 0]
        lo_y, hi_y = y0 + half[..., 1], y1 - half[..., 1]
        pos = np.stack([lo_x + u[..., 0] * (hi_x - lo_x), lo_y + u[..., 1] * (hi_y - lo_y)], -1)
        for gi, g in enumerate(self.sc.obstacles):
            sel = self.layout.group == gi
            if g.placement == "grid" and sel.any():
                pos[:, sel] = self._grid_positions(g, u[:, sel, 0:2], half[:, sel])
            elif g.placement == "fixed" and sel.any():
                pos[:, sel] = np.array([pose[:2] for pose in g.poses])[None]
        self.active[idx] = active
        self.present[idx] = active
        self.pos[idx] = pos
        self.yaw[idx] = yaw
        self.dims[idx] = dims
        self.half[idx] = half
        self.choice[idx] = choice
        # The motion model draws after the placement, as the linear model always did.
        vel = self.motion.reset(self, idx, lv, rng)  # (n, S, 2) world frame, m/s
        vel[:, ~self.layout.dynamic] = 0.0
        vel[~active] = 0.0
        self.vel[idx] = vel

    def _grid_positions(self, g, u: np.ndarray, half: np.ndarray) -> np.ndarray:
        """(n, k, 2) cell centres of a ``grid`` group's slots, jittered, kept inside the zone."""
        x0, x1, y0, y1 = self.zone
        rows, cols = g.grid
        k = np.arange(u.shape[1])
        cx = x0 + (k % cols + 0.5) * (x1 - x0) / cols  # (k,) row-major cells
        cy = y0 + (k // cols + 0.5) * (y1 - y0) / rows
        px = cx[None] + (2.0 * u[..., 0] - 1.0) * g.jitter  # (n, k) uniform in +-jitter
        py = cy[None] + (2.0 * u[..., 1] - 1.0) * g.jitter
        px = np.clip(px, x0 + half[..., 0], x1 - half[..., 0])
        py = np.clip(py, y0 + half[..., 1], y1 - half[..., 1])
        return np.stack([px, py], axis=-1)

    def model_keys(self) -> np.ndarray:
        """(E, S) model-variant keys: -1 for inactive slots, else the size choice."""
        return np.where(self.active, self.choice, -1)

    # -- motion -----------------------------------------------------------------------------
    def step(self, dt: float, episode_step: np.ndarray, levels: np.ndarray, robot: np.ndarray,
             rng: np.random.Generator) -> None:  # fmt: skip
        """Move every env's obstacles one control step with the recipe's motion model.

        Args:
            dt: control period, s.
            episode_step: (E,) the episode step just done, counted from 1.
            levels: (E,) curriculum levels.
            robot: (E, ROBOT_FIELDS) world-frame robot state at the step's start.
            rng: the world stream.
        """
        self.motion.step(self, dt, episode_step, levels, robot, rng)

    def advance(self, dt: float) -> None:
        """Straight-line motion over ``dt`` s, reflected specularly at the zone's boundary."""
        self.pos += self.vel * dt
        x0, x1, y0, y1 = self.zone
        moving = self.layout.dynamic[None, :]  # static obstacles stay put, even on the edge
        for ax, (lo0, hi0) in enumerate(((x0, x1), (y0, y1))):
            lo = lo0 + self.half[..., ax]
            hi = hi0 - self.half[..., ax]
            p = self.pos[..., ax]
            v = self.vel[..., ax]
            below, above = (p < lo) & moving, (p > hi) & moving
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
        pos[:, self.layout.is_mesh, 2] = 0.0  # a mesh's body frame is on the floor already
        pos[~self.present] = (0.0, 0.0, PARK_Z)
        quat = np.zeros((E, S, 4))
        quat[..., 0] = np.cos(0.5 * self.yaw)
        quat[..., 3] = np.sin(0.5 * self.yaw)
        return pos, quat

    def rows(self) -> np.ndarray:
        """Logged obstacle rows (E, S + W, OBSTACLE_FIELDS); NaN rows for inactive slots.

        Each row's OBS_OBJECT is its slot's row id: a mesh's POLYGON pieces share their slot's.
        The visible fraction is NaN here; the env fills it in from the scan.
        """
        E, S = self.active.shape
        W = self._wall_rows.shape[0]
        out = np.empty((E, self.layout.rows, OBSTACLE_FIELDS))
        o = out[:, :S]
        o[..., OBS_ID] = np.arange(S)
        o[..., OBS_OBJECT] = np.arange(S)  # a slot is one object; a mesh's pieces name it
        o[..., OBS_KIND] = self.layout.kind
        o[..., OBS_X] = self.pos[..., 0]
        o[..., OBS_Y] = self.pos[..., 1]
        o[..., OBS_YAW] = self.yaw
        o[..., OBS_SIZE_X] = self.dims[..., 0]
        o[..., OBS_SIZE_Y] = self.dims[..., 1]
        o[..., OBS_VX] = self.vel[..., 0]
        o[..., OBS_VY] = self.vel[..., 1]
        o[..., OBS_DYNAMIC] = self.layout.dynamic
        out[:, S : S + W] = self._wall_rows
        out[..., OBS_VISIBLE] = np.nan
        if self.layout.is_mesh.any():
            self._mesh_rows(out)
        o[~self.present] = np.nan
        return out

    # -- mesh slots -------------------------------------------------------------------------
    def _mesh_pieces(self):
        """(row, slot, body-frame ccw vertices (k, 2)) of every mesh footprint piece."""
        lay = self.layout
        out = [(int(s), int(s), lay.pieces[s][0]) for s in np.flatnonzero(lay.is_mesh)]
        base = lay.slots + lay.walls.shape[0]
        for x, (s, k) in enumerate(
            zip(lay.extra_slot.tolist(), lay.extra_piece.tolist(), strict=True)
        ):
            out.append((base + x, s, lay.pieces[s][k]))
        return out

    def _world(self, slot: int, verts: np.ndarray) -> np.ndarray:
        """(E, k, 2) world-frame vertices of body-frame ``verts`` on slot ``slot`` of each env."""
        c, s = np.cos(self.yaw[:, slot, None]), np.sin(self.yaw[:, slot, None])  # (E, 1)
        x = self.pos[:, slot, 0, None] + c * verts[None, :, 0] - s * verts[None, :, 1]
        y = self.pos[:, slot, 1, None] + s * verts[None, :, 0] + c * verts[None, :, 1]
        return np.stack([x, y], axis=-1)

    def _mesh_rows(self, out: np.ndarray) -> None:
        """POLYGON rows of the mesh slots' pieces: x, y the piece's vertex mean (inside it),
        size_x = size_y its bounding diameter about that point, the slot's yaw and velocity."""
        for row, slot, verts in self._mesh_pieces():
            mean = verts.mean(axis=0)
            diam = 2.0 * float(np.linalg.norm(verts - mean, axis=1).max())
            centre = self._world(slot, mean[None])[:, 0]  # (E, 2)
            r = out[:, row]
            r[:, OBS_ID] = row
            r[:, OBS_OBJECT] = slot  # the id of the slot row, the mesh's first piece
            r[:, OBS_KIND] = ObstacleKind.POLYGON
            r[:, OBS_X], r[:, OBS_Y] = centre[:, 0], centre[:, 1]
            r[:, OBS_YAW] = self.yaw[:, slot]
            r[:, OBS_SIZE_X] = r[:, OBS_SIZE_Y] = diam
            r[:, OBS_VX], r[:, OBS_VY] = self.vel[:, slot, 0], self.vel[:, slot, 1]
            r[:, OBS_DYNAMIC] = self.layout.dynamic[slot]
            r[:, OBS_VISIBLE] = np.nan
            r[~self.present[:, slot]] = np.nan

    def footprints(self) -> np.ndarray | None:
        """(E, rows, K, 2) world-frame vertices of the mesh pieces' POLYGON rows (NaN-padded,
        all NaN for other rows and absent slots), aligned with :meth:`rows`; None: no meshes."""
        pieces = self._mesh_pieces()
        if not pieces:
            return None
        k = max(len(v) for _, _, v in pieces)
        E = self.active.shape[0]
        out = np.full((E, self.layout.rows, k, 2), np.nan)
        for row, slot, verts in pieces:
            w = self._world(slot, verts)
            w[~self.present[:, slot]] = np.nan
            out[:, row, : len(verts)] = w
        return out


def _wall_rows(layout: SlotLayout) -> np.ndarray:
    """Rows of the walls: SEGMENT kind, centre, yaw along the wall, size_x = length."""
    S = layout.slots
    rows = np.zeros((layout.walls.shape[0], OBSTACLE_FIELDS))
    for k, (x0, y0, x1, y1) in enumerate(layout.walls):
        rows[k, OBS_ID] = rows[k, OBS_OBJECT] = S + k
        rows[k, OBS_KIND] = ObstacleKind.SEGMENT
        rows[k, OBS_X], rows[k, OBS_Y] = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        rows[k, OBS_YAW] = np.arctan2(y1 - y0, x1 - x0)
        rows[k, OBS_SIZE_X] = np.hypot(x1 - x0, y1 - y0)
    return rows
