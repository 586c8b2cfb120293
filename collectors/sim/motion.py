"""Motion models of the dynamic obstacles: the seam that crowd models plug into.

A motion model owns how dynamic obstacles move; :class:`~vopdata.collectors.sim.obstacles.
ObstacleField` owns where they are (placement, sizes, activation) and calls the model:

* ``reset(field, idx, levels, rng_world)`` when envs ``idx`` start an episode, after the field
  placed their obstacles; it returns their first velocities (the field zeroes static and
  inactive slots);
* ``step(field, dt, episode_step, levels, robot, rng_world)`` once per control step, to move
  ``field.pos`` and ``field.vel`` of every env from ``t_k`` to ``t_{k+1}``; ``robot`` is the
  (E, ROBOT_FIELDS) world-frame robot state at ``t_k``, which a crowd model needs to avoid it;
* ``get_state()`` / ``set_state(state)``: everything it keeps between steps, for resume.

A model with parameters declares them on its class, so that the recipe loader
(:mod:`~vopdata.collectors.sim.scenario`) needs no edit for it:

* ``params_type``: a frozen dataclass whose field defaults are the model's defaults; a recipe
  sets them in its ``motion.<name>`` section, and the model reads them as
  ``scenario.motion.params`` (also ``scenario.motion.<name>``);
* ``read_params(section)``: a static method that validates that section and returns a
  ``params_type``; ``section`` (a :class:`~vopdata.collectors.sim.scenario.Section`) reads
  each field against its default and names the file and the field on any error.

Every draw comes from ``rng_world``, so a model stays deterministic for a seed and resumes
byte-identically. A recipe picks a model with ``motion.model`` (default ``linear``), from
:data:`MOTION_MODELS`. ``docs/extending.md`` walks through adding one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from vopdata.kinds import orca_polygons

if TYPE_CHECKING:  # the field and the recipe import this module, not the other way round
    from vopdata.collectors.sim.arena import SlotLayout
    from vopdata.collectors.sim.obstacles import ObstacleField
    from vopdata.collectors.sim.scenario import Scenario, Section
    from vopdata.crowd.orca import ObstacleSet, OrcaWorkspace

__all__ = [
    "MOTION_MODELS",
    "LinearMotion",
    "MotionModel",
    "OrcaConfig",
    "OrcaMotion",
    "ReplayConfig",
    "ReplayMotion",
    "make_motion",
    "speed_envelope",
]


class MotionModel(Protocol):
    """What the obstacle field calls; see the module docstring."""

    def reset(
        self, field: ObstacleField, idx: np.ndarray, levels: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray: ...

    def step(
        self,
        field: ObstacleField,
        dt: float,
        episode_step: np.ndarray,
        levels: np.ndarray,
        robot: np.ndarray,
        rng: np.random.Generator,
    ) -> None: ...

    def get_state(self) -> dict: ...

    def set_state(self, state: dict) -> None: ...


def speed_envelope(scenario: Scenario, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v_min^d, v_max^d) per level, m/s."""
    m = scenario.motion
    frac = (np.asarray(levels, dtype=np.float64) + 1.0) / scenario.curriculum.levels
    vmax = np.maximum(m.speed_min, frac * m.speed_max)
    return 0.5 * vmax, vmax


class LinearMotion:
    """The paper's curriculum motion (§V-D): straight lines, stochastic updates, halts.

    With ``L`` curriculum levels and level ``l``:

    * **speed envelope**: ``v_max^d = max(v_min^obj, (l + 1) / L * v_max^obj)``,
      ``v_min^d = 0.5 * v_max^d``; a new velocity has a speed uniform in the envelope and a
      direction uniform on the circle;
    * **stochastic updates** every ``change_interval`` control steps of an episode, with
      ``p_change = change_prob_per_level * l``: with probability ``1 - halt_prob`` the obstacle
      accelerates, ``v += a_d`` with ``a_d = (r - 0.5) * v_max^obj * (1 + l) / L`` and ``r``
      uniform in [0, 1]^2 (one draw per axis, so an update turns as well as speeds up or slows
      down); otherwise it halts (``v = 0``) and resumes at a random envelope velocity
      ``halt_steps`` later. This is ``v_new = v_old + (a_d f_a - (1 - f_a) v_old) f_c``.
      ASSUMPTION: the speed after an acceleration is clipped to ``v_max^d`` so that the
      envelope holds (the paper does not say);
    * **motion**: straight lines, reflected specularly at the obstacle zone's boundary (the
      whole obstacle stays inside the zone, so the start and goal regions stay clear).
      Obstacles pass through one another (kinematic, as in the paper's description), and they
      ignore the robot.

    Attributes:
        halt: (E, S) control steps until a halted obstacle resumes (0: not halted).
    """

    def __init__(self, scenario: Scenario, layout: SlotLayout, envs: int) -> None:
        self.sc = scenario
        self.layout = layout
        self.halt = np.zeros((envs, layout.slots), dtype=np.int64)

    def get_state(self) -> dict:
        return {"halt": self.halt.copy()}

    def set_state(self, state: dict) -> None:
        self.halt[...] = state["halt"]

    def _random_velocity(self, levels: np.ndarray, rng, shape) -> np.ndarray:
        """(n, k, 2) world-frame velocities with speeds uniform in each level's envelope."""
        vmin, vmax = speed_envelope(self.sc, levels)
        u = rng.random(shape + (2,))
        speed = vmin[:, None] + u[..., 0] * (vmax - vmin)[:, None]
        ang = 2.0 * np.pi * u[..., 1]
        return np.stack([speed * np.cos(ang), speed * np.sin(ang)], axis=-1)

    def reset(self, field, idx, levels, rng) -> np.ndarray:
        self.halt[idx] = 0
        return self._random_velocity(levels, rng, (idx.shape[0], self.layout.slots))

    def step(self, field, dt, episode_step, levels, robot, rng) -> None:
        """Advance every env one control step; ``episode_step`` (E,) counts the step just done."""
        m = self.sc.motion
        L = self.sc.curriculum.levels
        moving = field.active & self.layout.dynamic[None, :]  # (E, S)
        # Halted obstacles resume at a random velocity once their pause is over.
        halted = self.halt > 0
        if halted.any():
            self.halt[halted] -= 1
            resume = halted & (self.halt == 0)
            if resume.any():
                e_idx = np.flatnonzero(resume.any(axis=1))
                v = self._random_velocity(levels[e_idx], rng, (e_idx.shape[0], self.layout.slots))
                sub, sel = field.vel[e_idx], resume[e_idx]
                sub[sel] = v[sel]
                field.vel[e_idx] = sub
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
            vel = field.vel[e_idx]
            vel = np.where(accel[..., None], vel + a_d, vel)
            _, vmax = speed_envelope(self.sc, levels[e_idx])
            sp = np.linalg.norm(vel, axis=-1)
            k = np.minimum(1.0, vmax[:, None] / np.maximum(sp, 1e-12))
            vel = np.where(accel[..., None], vel * k[..., None], vel)
            vel[stop] = 0.0
            field.vel[e_idx] = vel
            halt = self.halt[e_idx]
            halt[stop] = m.halt_steps
            self.halt[e_idx] = halt
        field.advance(dt)


def _dynamic_slots(layout: SlotLayout) -> np.ndarray:
    return np.flatnonzero(layout.dynamic)


@dataclass(frozen=True)
class OrcaConfig:
    """Parameters of the ``orca`` crowd model (RVO2's names; see ``vopdata.crowd``)."""

    time_horizon: float = 3.0  # tau, s: how far ahead agents avoid each other (and the robot)
    time_horizon_obst: float = 1.0  # tau_obst, s: the same for walls, boxes and posts
    neighbor_dist: float = 5.0  # m: agents farther than this are ignored
    max_neighbors: int = 10
    pref_speed: tuple[float, float] = (1.0, 1.5)  # m/s, drawn per agent and episode
    max_speed: float = 2.0  # m/s
    r_react: float = 0.5  # fraction of agents that avoid the robot, drawn per episode
    goal_radius: float = 0.3  # m: an agent this close to its goal gets a new one


class OrcaMotion:
    """Crowds: dynamic obstacles are ORCA agents walking to goals (``motion.orca``).

    * **Start positions** are re-drawn so that no two agents overlap, nor an agent and a static
      obstacle (ORCA assumes agents start apart).
    * **Goals** are uniform in the obstacle zone (kept ``radius`` from its edges) and drawn
      again when an agent comes within ``goal_radius``; each agent's preferred velocity points
      at its goal at its preferred speed (drawn per agent and episode from ``pref_speed``),
      slowing down so as not to overshoot.
    * **The robot** never reciprocates. A fraction ``r_react`` of each episode's agents (drawn
      from ``rng_world``; the nearest integer count) is reactive: they take full responsibility
      for avoiding it; the others ignore it.
    * **Static obstacles**: walls are ORCA segments, and each static slot is what its kind's
      ``KindInfo.orca`` gives (:data:`vopdata.kinds.KINDS`): boxes their 4-corner polygons,
      posts and trees the 8-sided polygons that circumscribe them
      (:func:`vopdata.crowd.circle_polygon`, so an agent never enters the true circle), meshes
      their footprint's convex pieces; a kind without one is refused in one line. Agents keep
      to the obstacle zone as the linear model does (reflection at its boundary, which ORCA's
      goals there rarely need).

    Attributes:
        goal: (E, S, 2) world-frame goals, m.
        pref_speed: (E, S) preferred speeds, m/s.
        reactive: (E, S) bool, agents that avoid the robot.
    """

    params_type = OrcaConfig

    @staticmethod
    def read_params(s: Section) -> OrcaConfig:
        """Validate a recipe's ``motion.orca`` section."""
        lo, hi = s.vec("pref_speed", 2, lo=0.0)
        max_speed = s.num("max_speed", lo=0.0, lo_open=True)
        if not lo <= hi <= max_speed:
            raise s.fail("pref_speed", f"must be [lo, hi] with lo <= hi <= max_speed "
                         f"({max_speed}), got {[lo, hi]}")  # fmt: skip
        return OrcaConfig(
            time_horizon=s.num("time_horizon", lo=0.0, lo_open=True),
            time_horizon_obst=s.num("time_horizon_obst", lo=0.0, lo_open=True),
            neighbor_dist=s.num("neighbor_dist", lo=0.0, lo_open=True),
            max_neighbors=s.num("max_neighbors", lo=0, integer=True),
            pref_speed=(lo, hi),
            max_speed=max_speed,
            r_react=s.num("r_react", lo=0.0, hi=1.0),
            goal_radius=s.num("goal_radius", lo=0.0, lo_open=True),
        )

    def __init__(self, scenario: Scenario, layout: SlotLayout, envs: int) -> None:
        self.sc = scenario
        self.cfg: OrcaConfig = scenario.motion.params
        self.layout = layout
        S = layout.slots
        self.goal = np.zeros((envs, S, 2))
        self.pref_speed = np.zeros((envs, S))
        self.reactive = np.zeros((envs, S), dtype=bool)
        self._polygons: list[list[np.ndarray]] = [[] for _ in range(envs)]
        self._packed: ObstacleSet | None = (
            None  # the ORCA obstacle set; envs are repacked as their episodes start
        )
        self._fresh: list[int] = []  # envs whose polygons changed since the last step
        self._workspace: OrcaWorkspace | None = (
            None  # neighbour order kept between steps (speed only)
        )

    def get_state(self) -> dict:
        return {"goal": self.goal.copy(), "pref_speed": self.pref_speed.copy(),
                "reactive": self.reactive.copy()}  # fmt: skip

    def set_state(self, state: dict) -> None:
        self.goal[...] = state["goal"]
        self.pref_speed[...] = state["pref_speed"]
        self.reactive[...] = state["reactive"]
        self._packed = None  # static obstacles are read again from the field on the next step

    def _draw_goals(self, field, rng, n: int, radius) -> np.ndarray:
        """(n, 2) goals uniform in the zone, ``radius`` (n,) m from its edges."""
        x0, x1, y0, y1 = field.zone
        u = rng.random((n, 2))
        return np.stack([x0 + radius + u[:, 0] * (x1 - x0 - 2 * radius),
                         y0 + radius + u[:, 1] * (y1 - y0 - 2 * radius)], axis=-1)  # fmt: skip

    def _static_polygons(
        self, field, e: int, rows: np.ndarray, footprints: np.ndarray | None = None
    ) -> list[np.ndarray]:
        """World-frame CCW polygons (and wall segments) that env ``e``'s agents avoid: the
        arena's walls, then each static slot as its kind's ``orca`` polygons
        (:func:`vopdata.kinds.orca_polygons`). A kind drawn from its vertices (a mesh) gives
        the convex pieces of its *object*: the vertices of every row whose OBS_OBJECT is the
        slot row's id. ORCA avoids a static mesh as those pieces, which touch, so no agent is
        steered between them; one concave polygon would buy nothing for avoidance.

        Args:
            rows: (E, R, OBSTACLE_FIELDS) the field's rows (:meth:`ObstacleField.rows`).
            footprints: (E, R, K, 2) their vertices (:meth:`ObstacleField.footprints`).
        """
        from vopdata.kinds import KINDS
        from vopdata.schema import OBS_ID, OBS_KIND, OBS_OBJECT

        out = [np.array([[x0, y0], [x1, y1]], dtype=np.float64) for x0, y0, x1, y1 in
               self.layout.walls]  # fmt: skip
        static = np.flatnonzero(field.active[e] & ~self.layout.dynamic)
        for k in static.tolist():
            row, pieces = rows[e, k], None
            info = KINDS.get(int(row[OBS_KIND])) if np.isfinite(row[OBS_KIND]) else None
            if footprints is not None and info is not None and info.vertices:
                mine = rows[e, :, OBS_OBJECT] == row[OBS_ID]  # the object's rows, in order
                pieces = [v[~np.isnan(v[:, 0])] for v in footprints[e, mine]]
            out.extend(orca_polygons(row, pieces))
        return out

    PLACE_TRIES = 24  # candidate spots per agent; the clearest one is kept if none is free

    def _place_apart(self, field, idx, rng) -> None:
        """Re-draw the agents' start positions so that they overlap no agent and no static
        obstacle: ORCA assumes agents start apart, and uniform placement does not ensure it."""
        from vopdata.kinds import clearance

        x0, x1, y0, y1 = field.zone
        slots = _dynamic_slots(self.layout)
        n, T = idx.shape[0], self.PLACE_TRIES
        rows = field.rows()[idx]  # (n, S + W, F) world frame
        # Only the posts, boxes, walls and mesh pieces: the agents' rows would be NaN (absent),
        # which leaves every minimum as it is, so they are left out rather than computed.
        keep = np.setdiff1d(np.arange(rows.shape[1]), slots)
        static_rep = np.repeat(rows[:, keep], T, axis=0)  # one row set per candidate
        fp = field.footprints()  # mesh pieces' vertices, None without meshes
        fp_rep = None if fp is None else np.repeat(fp[idx][:, keep], T, axis=0)
        # Every slot's candidates in one draw (the same numbers as one draw per slot, in slot
        # order) and their clearances to the static rows in few calls: when one env restarts,
        # clearance's cost is mostly per call. Chunks hold ~2M (point, row) pairs at most.
        r_all = 0.5 * field.dims[idx][:, slots, 0].T  # (K, n) agent radii, m
        u = rng.random((slots.shape[0], n, T, 2))
        lo, span = r_all[..., None], 2 * r_all[..., None]
        cand_all = np.stack([x0 + lo + u[..., 0] * (x1 - x0 - span),
                             y0 + lo + u[..., 1] * (y1 - y0 - span)], -1)  # (K, n, T, 2)  # fmt: skip
        free_all = np.full(cand_all.shape[:3], np.inf)  # (K, n, T) clearance to static rows, m
        if keep.shape[0]:
            step = max(1, 2_000_000 // (n * T * keep.shape[0]))
            for k0 in range(0, slots.shape[0], step):
                part = cand_all[k0 : k0 + step]
                c = clearance(part.reshape(-1, 2), np.tile(static_rep, (part.shape[0], 1, 1)),
                              None if fp_rep is None else np.tile(fp_rep, (part.shape[0], 1, 1, 1)))  # fmt: skip
                c = np.where(np.isnan(c), np.inf, c).min(axis=1)
                free_all[k0 : k0 + step] = c.reshape(part.shape[:3])
        placed = np.full((n, 0, 2), np.nan)
        placed_r = np.zeros((n, 0))
        for i, k in enumerate(slots.tolist()):
            r, cand = r_all[i], cand_all[i]  # (n,), (n, tries, 2)
            free = free_all[i] - r[:, None]  # (n, tries) clearance to what is placed
            if placed.shape[1]:
                d = np.linalg.norm(cand[:, :, None] - placed[:, None], axis=-1)  # (n, tries, k)
                free = np.minimum(free, (d - r[:, None, None] - placed_r[:, None]).min(axis=2))
            ok = free >= 0.05  # 5 cm apart at least
            best = np.where(ok.any(axis=1), np.argmax(ok, axis=1), np.argmax(free, axis=1))
            pos = cand[np.arange(n), best]  # (n, 2)
            on = field.active[idx, k]
            field.pos[idx[on], k] = pos[on]
            placed = np.concatenate([placed, np.where(on[:, None], pos, np.nan)[:, None]], 1)
            placed_r = np.concatenate([placed_r, r[:, None]], 1)

    def reset(self, field, idx, levels, rng) -> np.ndarray:
        cfg = self.cfg
        n, S = idx.shape[0], self.layout.slots
        self._place_apart(field, idx, rng)
        dyn = field.active[idx] & self.layout.dynamic[None, :]  # (n, S)
        radius = 0.5 * field.dims[idx, :, 0]  # (n, S) agent disks, m
        goals = self._draw_goals(field, rng, n * S, radius.reshape(-1)).reshape(n, S, 2)
        lo, hi = cfg.pref_speed
        speed = lo + rng.random((n, S)) * (hi - lo)
        keys = np.where(dyn, rng.random((n, S)), np.inf)  # the lowest keys are reactive
        count = np.floor(cfg.r_react * dyn.sum(axis=1) + 0.5).astype(np.int64)  # (n,)
        rank = np.argsort(np.argsort(keys, axis=1, kind="stable"), axis=1, kind="stable")
        self.reactive[idx] = dyn & (rank < count[:, None])
        self.goal[idx] = goals
        self.pref_speed[idx] = speed
        rows, fp = field.rows(), field.footprints()
        for e in idx.tolist():
            self._polygons[e] = self._static_polygons(field, e, rows, fp)
        self._fresh.extend(idx.tolist())
        return self._preferred(field.pos[idx], goals, speed, self.sc.dt)

    @staticmethod
    def _preferred(pos, goal, speed, dt) -> np.ndarray:
        """(..., 2) preferred velocities: towards the goal at ``speed``, not overshooting it."""
        to_goal = goal - pos
        dist = np.linalg.norm(to_goal, axis=-1)
        v = np.minimum(speed, dist / dt) / np.maximum(dist, 1e-9)
        return to_goal * v[..., None]

    def step(self, field, dt, episode_step, levels, robot, rng) -> None:
        from vopdata.crowd import OrcaWorkspace, orca_step, pack_obstacles
        from vopdata.schema import ROBOT_VX, ROBOT_VY, ROBOT_X, ROBOT_Y

        cfg = self.cfg
        if self._packed is None:  # first step, or after set_state: every env from the field
            rows, fp = field.rows(), field.footprints()
            self._polygons = [self._static_polygons(field, e, rows, fp) for e in range(len(rows))]
            self._packed = pack_obstacles(self._polygons)
            self._workspace = OrcaWorkspace()
        elif self._fresh:  # envs that started an episode since the last step
            envs = sorted(set(self._fresh))
            self._packed = self._packed.replace_envs(envs, [self._polygons[e] for e in envs])
        self._fresh = []
        dyn = field.active & self.layout.dynamic[None, :]  # (E, S)
        radius = 0.5 * field.dims[..., 0]  # (E, S) m
        arrived = dyn & (np.linalg.norm(self.goal - field.pos, axis=-1) < cfg.goal_radius)
        if arrived.any():
            self.goal[arrived] = self._draw_goals(field, rng, int(arrived.sum()), radius[arrived])
        pref = self._preferred(field.pos, self.goal, self.pref_speed, dt)  # (E, S, 2)
        bot = np.stack([robot[:, ROBOT_X], robot[:, ROBOT_Y], robot[:, ROBOT_VX],
                        robot[:, ROBOT_VY], np.full(robot.shape[0], self.sc.robot.radius)], -1)  # fmt: skip
        vel = orca_step(
            field.pos, field.vel, pref, radius, np.full(radius.shape, cfg.max_speed), dyn,
            cfg.time_horizon, cfg.time_horizon_obst, dt, cfg.neighbor_dist, cfg.max_neighbors,
            self._packed, bot, self.reactive, workspace=self._workspace,
        )  # fmt: skip
        field.vel[...] = np.where(dyn[..., None], vel, 0.0)
        field.advance(dt)


@dataclass(frozen=True)
class ReplayConfig:
    """Parameters of the ``replay`` model: dynamic obstacles follow recorded pedestrians.

    Each pedestrian is a disk of the dynamic cylinder group's ``radius``. ``data`` is a
    4-column ETH/UCY file (``frame ped_id x y``), relative to the recipe's folder unless
    absolute; ``vopdata collect sim --replay-data PATH`` replaces it.
    """

    data: str = ""
    step_s: float = 0.4  # s between consecutive frame ids of the file's usual spacing
    offset: tuple[float, float] = (0.0, 0.0)  # m: where the scene's centre goes in the arena
    rotation_deg: float = 0.0  # the scene is turned by this about its centre
    start_s: float | None = None  # the window's start in the file; None: drawn per episode


class ReplayMotion:
    """Recorded pedestrians (ETH/UCY) as the dynamic obstacles (``motion.replay``).

    Per episode each env replays a window of the scene as long as the episode: its start is
    ``start_s``, or drawn from ``rng_world``; the scene is turned by ``rotation_deg`` about its
    centre and moved to ``offset``. The pedestrians inside the obstacle zone take the dynamic
    slots, in order of first appearance, and enter and leave the scene as their tracks start
    and end (``field.present``); pedestrians beyond the slot count are left out.

    Attributes:
        start_s: (E,) the window start of each env's episode, s into the file.
        slot_track: (E, S) the pedestrian each slot replays this episode (a column of the
            episode's :class:`vopdata.crowd.tracks.Replay`), -1 for none.
    """

    params_type = ReplayConfig

    @staticmethod
    def read_params(s: Section) -> ReplayConfig:
        """Validate a recipe's ``motion.replay`` section (the file's existence is checked when
        the model is built, so that ``--replay-data`` can stand in for it)."""
        data = s.raw.get("data", "")
        if not isinstance(data, str) or not data:
            raise s.fail("data", "must name an ETH/UCY track file (or pass --replay-data)")
        start = s.raw.get("start_s")
        return ReplayConfig(
            data=s.resolve(data),
            step_s=s.num("step_s", lo=0.0, lo_open=True),
            offset=s.vec("offset", 2),
            rotation_deg=s.num("rotation_deg"),
            start_s=None if start is None else s.num("start_s", lo=0.0),
        )

    def __init__(self, scenario: Scenario, layout: SlotLayout, envs: int) -> None:
        from vopdata.crowd.tracks import read_tracks
        from vopdata.errors import ScenarioError

        self.sc = scenario
        self.cfg: ReplayConfig = scenario.motion.params
        self.layout = layout
        path = Path(self.cfg.data)
        if not path.is_file():
            raise ScenarioError(
                f"{scenario.source}: motion.replay.data: {path}: no such track file; pass "
                "--replay-data PATH (an ETH/UCY `frame ped_id x y` file)"
            )
        self.tracks = read_tracks(path, step_s=self.cfg.step_s)
        S = layout.slots
        self.start_s = np.zeros(envs)
        self.slot_track = np.full((envs, S), -1, dtype=np.int64)
        self._pos = np.zeros((envs, 0, S, 2), np.float32)  # (E, T, S, 2), filled per episode
        self._vel = np.zeros((envs, 0, S, 2), np.float32)
        self._here = np.zeros((envs, 0, S), bool)

    def get_state(self) -> dict:
        return {"start_s": self.start_s.copy(), "slot_track": self.slot_track.copy()}

    def set_state(self, state: dict) -> None:
        self.start_s[...] = state["start_s"]
        self.slot_track[...] = state["slot_track"]
        for e in range(self.start_s.shape[0]):
            self._fill(e, keep_mapping=True)

    def _window(self, start_s: float):
        from vopdata.crowd.tracks import place

        z = self.sc.arena.obstacle_zone
        return place(
            self.tracks, start_s=start_s, duration_s=self.sc.episode_steps * self.sc.dt,
            dt_s=self.sc.dt, offset=self.cfg.offset, rotation_rad=np.radians(self.cfg.rotation_deg),
            region=z,
        )  # fmt: skip

    def _fill(self, e: int, keep_mapping: bool = False) -> None:
        """Replay arrays of env ``e`` from its window start (and slot mapping)."""
        rep = self._window(float(self.start_s[e]))
        T = rep.positions.shape[0]
        if self._pos.shape[1] != T:
            E, S = self.slot_track.shape
            self._pos = np.zeros((E, T, S, 2), np.float32)
            self._vel = np.zeros((E, T, S, 2), np.float32)
            self._here = np.zeros((E, T, S), bool)
        slots = _dynamic_slots(self.layout)
        if not keep_mapping:
            seen = np.flatnonzero(rep.present.any(axis=0))  # tracks inside the zone
            first = np.argmax(rep.present[:, seen], axis=0)
            order = seen[np.argsort(first, kind="stable")][: len(slots)]
            self.slot_track[e] = -1
            self.slot_track[e, slots[: len(order)]] = order
        self._pos[e] = 0.0
        self._vel[e] = 0.0
        self._here[e] = False
        for k in slots.tolist():
            t = int(self.slot_track[e, k])
            if t >= 0:
                self._pos[e, :, k] = rep.positions[:, t]
                self._vel[e, :, k] = rep.velocities[:, t]
                self._here[e, :, k] = rep.present[:, t]

    def _show(self, field, idx: np.ndarray, clock: np.ndarray) -> None:
        c = np.minimum(clock, self._pos.shape[1] - 1)
        field.pos[idx] = np.where(self.slot_track[idx, :, None] >= 0,
                                  self._pos[idx, c], field.pos[idx])  # fmt: skip
        field.vel[idx] = self._vel[idx, c]
        field.present[idx] = field.active[idx] & self._here[idx, c]

    def reset(self, field, idx, levels, rng) -> np.ndarray:
        from vopdata.crowd.tracks import random_window_start

        duration = self.sc.episode_steps * self.sc.dt
        for e in idx.tolist():
            fixed = self.cfg.start_s
            self.start_s[e] = (random_window_start(self.tracks, duration, rng) if fixed is None
                               else fixed)  # fmt: skip
            self._fill(e)
        # A slot stays in the scene's model for the whole episode; it shows only while present.
        field.active[idx] &= ~self.layout.dynamic[None, :] | (self.slot_track[idx] >= 0)
        self._show(field, idx, np.zeros(idx.shape[0], np.int64))
        return field.vel[idx].copy()

    def step(self, field, dt, episode_step, levels, robot, rng) -> None:
        idx = np.arange(field.pos.shape[0])
        self._show(field, idx, np.asarray(episode_step, np.int64))


# ``motion.model`` of a recipe -> the class built with (scenario, layout, envs); a class with
# ``params_type`` and ``read_params`` takes parameters (see the module docstring).
MOTION_MODELS: dict[str, type] = {
    "linear": LinearMotion,
    "orca": OrcaMotion,
    "replay": ReplayMotion,
}


def make_motion(scenario: Scenario, layout: SlotLayout, envs: int) -> MotionModel:
    """The recipe's motion model for ``envs`` envs (the recipe was validated on load)."""
    return MOTION_MODELS[scenario.motion.model](scenario, layout, envs)
