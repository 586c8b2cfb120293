"""``E`` arena envs stepping in lockstep: physics, LiDAR, obstacles, driver, episodes, curriculum.

Timeline of one control step ``k`` (time ``t_k = k * dt``), for all envs at once:

1. the observation at ``t_k`` is ready: obstacles (mocap) and robot at ``t_k``, scan cast then;
2. the driver maps it to a command; the tracker turns it into servo references;
3. ``mj_step``: MuJoCo's collision detection runs at the ``t_k`` configuration (so the contact
   flag belongs to the same instant as the scan and the logged obstacle states), then the
   state advances to ``t_{k+1}``;
4. the sample of ``t_k`` is emitted (:class:`~vopdata.records.StepBatch`) with its
   termination: COLLISION (a contact), else GOAL (within ``goal_radius``), else TIMEOUT (the
   episode's last step); the curriculum level moves at an episode's end (final goal distance
   below ``promote_distance``: +1; above ``demote_distance``: -1);
5. obstacles move to ``t_{k+1}``; finished envs start new episodes (robot in the start region
   facing the goal, goal in the goal region, obstacles re-drawn for the level); the scan at
   ``t_{k+1}`` is cast.

Randomness comes from three independent streams spawned from one ``SeedSequence``: the world
(placements, motion, levels), the sensor (LiDAR noise) and the driver (its draws), so turning
sensor noise off leaves the world's draws in place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, cast

import mujoco
import mujoco.batch
import numpy as np

from vopdata.collectors.sim.arena import ArenaModel, ModelVariants, build_arena
from vopdata.collectors.sim.depth import DepthCamera
from vopdata.collectors.sim.drivers import Driver, Observation
from vopdata.collectors.sim.lidar import Lidar
from vopdata.collectors.sim.obstacles import ObstacleField
from vopdata.collectors.sim.robot import VelocityTracker
from vopdata.collectors.sim.scenario import Scenario
from vopdata.records import StepBatch
from vopdata.schema import (
    OBS_VISIBLE,
    ROBOT_FIELDS,
    ROBOT_VX,
    ROBOT_VY,
    ROBOT_WZ,
    ROBOT_X,
    ROBOT_Y,
    ROBOT_YAW,
    Termination,
)

__all__ = ["NEAR_MISS", "LevelStats", "SimEnvs"]

_NONE, _GOAL = int(Termination.NONE), int(Termination.GOAL)
_COLLISION, _TIMEOUT = int(Termination.COLLISION), int(Termination.TIMEOUT)
NEAR_MISS = 0.15  # m: a sample whose clearance (true range minus robot radius) is below this


@dataclass
class LevelStats:
    """Episode outcomes and sample counts per curriculum level (arrays of length ``levels``)."""

    levels: int
    episodes: np.ndarray = field(init=False)
    goal: np.ndarray = field(init=False)
    collision: np.ndarray = field(init=False)
    timeout: np.ndarray = field(init=False)
    samples: np.ndarray = field(init=False)
    near_miss_samples: np.ndarray = field(init=False)
    collision_samples: np.ndarray = field(init=False)

    _KEYS = ("episodes", "goal", "collision", "timeout", "samples", "near_miss_samples",
             "collision_samples")  # fmt: skip

    def __post_init__(self) -> None:
        for k in self._KEYS:
            setattr(self, k, np.zeros(self.levels, dtype=np.int64))

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in self._KEYS}

    @classmethod
    def from_dict(cls, levels: int, d: dict) -> LevelStats:
        s = cls(levels)
        for k in cls._KEYS:
            getattr(s, k)[:] = d.get(k, 0)
        return s

    def add(self, other: LevelStats) -> None:
        for k in self._KEYS:
            getattr(self, k)[:] += getattr(other, k)

    def table(self) -> str:
        """A per-level text table of success and collision rates.

        ``ended`` counts the episodes that ended in the recorded samples, the number that
        ``vopdata info`` reports as ended (its episode total also counts running ones).
        """
        lines = ["level     ended  success  collision  timeout  near-miss/sample  collision/sample"]
        for lv in range(self.levels):
            n, s = int(self.episodes[lv]), int(self.samples[lv])
            if n == 0 and s == 0:
                continue
            f = lambda a, d: f"{a / d:8.3f}" if d else "     n/a"  # noqa: E731
            lines.append(
                f"{lv:5d}  {n:8d}  {f(self.goal[lv], n)} {f(self.collision[lv], n)}  "
                f"{f(self.timeout[lv], n)}  {f(self.near_miss_samples[lv], s):>16}  "
                f"{f(self.collision_samples[lv], s):>16}"
            )
        n = int(self.episodes.sum())
        fa = lambda a: f"{a / n:8.3f}" if n else "     n/a"  # noqa: E731 - no episode ended
        lines.append(f"  all  {n:8d}  {fa(self.goal.sum())} {fa(self.collision.sum())}  "
                     f"{fa(self.timeout.sum())}")  # fmt: skip
        return "\n".join(lines)


class SimEnvs:
    """``envs`` parallel arena envs of one scenario, driven by ``driver``.

    Args:
        scenario: the validated recipe.
        envs: number of envs ``E``.
        seed: a ``SeedSequence`` (or int) that fixes every random draw.
        driver: who drives; the caller makes it (see :func:`drivers.make_driver`).
        arena: a prebuilt arena of this scenario (built when None).
    """

    def __init__(self, scenario: Scenario, envs: int, seed, driver: Driver,
                 arena: ArenaModel | None = None) -> None:  # fmt: skip
        sc = self.sc = scenario
        self.E = E = int(envs)
        self.arena = arena or build_arena(sc)
        self.driver = driver
        ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        world, sensor, drv = ss.spawn(3)
        self.rng_world = np.random.Generator(np.random.PCG64(world))
        self.rng_sensor = np.random.Generator(np.random.PCG64(sensor))
        self.rng_driver = np.random.Generator(np.random.PCG64(drv))
        self.batch = mujoco.batch.Batch(self.arena.model, E, nthread=1)
        b = self.batch
        self._qpos, self._qvel, self._ctrl = b.bind("qpos"), b.bind("qvel"), b.bind("ctrl")
        self._mpos, self._mquat = b.bind("mocap_pos"), b.bind("mocap_quat")
        self._ncon = b.bind("ncon")
        self._warm = b.bind("qacc_warmstart")
        lay = self.arena.layout
        self._variants = ModelVariants(self.arena, sc)
        self._models = [self.arena.model] * E
        r = self.arena.robot
        self._qa, self._da = np.array(r.qpos_adr), np.array(r.dof_adr)
        self._act = np.array(r.actuators)
        self.lidar = Lidar(sc.lidar, self.arena, E)
        self.depth = DepthCamera(sc.depth.camera, self.arena, E) if sc.depth.enabled else None
        self._depth: np.ndarray | None = None
        self._fp: np.ndarray | None = None  # the mesh pieces' vertices of the observed instant
        self.obstacles = ObstacleField(sc, lay, E)
        self.tracker = VelocityTracker(sc.robot, sc.dt, E)
        self.levels = np.zeros(E, dtype=np.int64)
        self.episode_count = np.zeros(E, dtype=np.int64)
        self.ep_step = np.zeros(E, dtype=np.int64)
        self.goal = np.zeros((E, 2))
        self.step_index = 0
        self.stats = LevelStats(sc.curriculum.levels)
        self._obs: Observation | None = None
        self._ranges: np.ndarray | None = None
        self._clear: np.ndarray | None = None

    # -- episodes ---------------------------------------------------------------------------
    def start(self) -> None:
        """Draw initial curriculum levels and start an episode in every env."""
        c = self.sc.curriculum
        if c.initial_level == "uniform":
            self.levels[:] = self.rng_world.integers(0, c.levels, self.E)
        else:
            self.levels[:] = int(c.initial_level)
        self.batch.reset()
        self._new_episodes(np.ones(self.E, dtype=bool))
        self._sync_mocap()
        self._observe()

    def _new_episodes(self, mask: np.ndarray) -> None:
        idx = np.flatnonzero(mask)
        n = idx.shape[0]
        if n == 0:
            return
        a = self.sc.arena
        u = self.rng_world.random((n, 5))
        sx0, sx1, sy0, sy1 = a.start_region
        gx0, gx1, gy0, gy1 = a.goal_region
        start = np.stack([sx0 + u[:, 0] * (sx1 - sx0), sy0 + u[:, 1] * (sy1 - sy0)], -1)
        goal = np.stack([gx0 + u[:, 2] * (gx1 - gx0), gy0 + u[:, 3] * (gy1 - gy0)], -1)
        # Face the goal, give or take 0.3 rad.
        yaw = np.arctan2(goal[:, 1] - start[:, 1], goal[:, 0] - start[:, 0]) + 0.6 * (u[:, 4] - 0.5)
        q = self._qpos
        q[idx] = 0.0
        q[idx[:, None], self._qa[None, :]] = np.stack([start[:, 0], start[:, 1], yaw], -1)
        self._qvel[idx] = 0.0
        self._ctrl[idx] = 0.0
        self._warm[idx] = 0.0
        self.goal[idx] = goal
        self.ep_step[idx] = 0
        self.obstacles.reset(mask, self.levels, self.rng_world)
        self._set_models(idx)
        self.tracker.reset(mask)
        self.driver.reset(mask, self.rng_driver)

    def _set_models(self, idx: np.ndarray) -> None:
        """Point envs ``idx`` at the model variant of their episode's obstacles."""
        keys = self.obstacles.model_keys()
        for e in idx.tolist():
            self._models[e] = self._variants.get(keys[e])
        self.batch.set_models(self._models)

    def _sync_mocap(self) -> None:
        pos, quat = self.obstacles.mocap()
        mid = self.arena.slot_mocap
        self._mpos[:, mid] = pos
        self._mquat[:, mid] = quat

    # -- observation ------------------------------------------------------------------------
    def robot_state(self) -> np.ndarray:
        """(E, ROBOT_FIELDS) world-frame pose and velocity at the current instant."""
        out = np.empty((self.E, ROBOT_FIELDS))
        q = self._qpos[:, self._qa]
        v = self._qvel[:, self._da]
        out[:, ROBOT_X], out[:, ROBOT_Y], out[:, ROBOT_YAW] = q[:, 0], q[:, 1], q[:, 2]
        out[:, ROBOT_VX], out[:, ROBOT_VY], out[:, ROBOT_WZ] = v[:, 0], v[:, 1], v[:, 2]
        return out

    def _observe(self) -> None:
        robot = self.robot_state()
        x, y, yaw = robot[:, ROBOT_X], robot[:, ROBOT_Y], robot[:, ROBOT_YAW]
        rows = self.obstacles.rows()
        dist, gid = self.lidar.cast_envs(self.batch, self._models, self._qpos, self._mpos,
                                         self._mquat, x, y, yaw, rows)  # fmt: skip
        B = self.sc.lidar.beams
        vec = np.empty((self.E, B + 5), dtype=np.float32)
        near = np.empty(self.E)
        self._ranges = self.lidar.ranges(dist, self.rng_sensor, vector=vec, clear=near)
        self._clear = near - self.sc.robot.radius
        if self.depth is not None:
            self._depth = self.depth.cast(self.batch, x, y, yaw)
        # The POLYGON rows (mesh pieces) need their vertices for their object's span; computed
        # once per instant, for the driver's view and the step's sample too.
        self._fp = self.obstacles.footprints()
        rows[..., OBS_VISIBLE] = self.lidar.visible(dist, gid, x, y, yaw, rows, self._fp)
        self._rows = rows
        self._robot = robot
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy = self.goal[:, 0] - x, self.goal[:, 1] - y
        vec[:, B] = c * dx + s * dy  # world -> robot frame
        vec[:, B + 1] = -s * dx + c * dy
        vx, vy = robot[:, ROBOT_VX], robot[:, ROBOT_VY]
        vec[:, B + 2] = c * vx + s * vy
        vec[:, B + 3] = -s * vx + c * vy
        vec[:, B + 4] = robot[:, ROBOT_WZ]
        self._obs = self._observation(vec)

    def _observation(self, vec: np.ndarray) -> Observation:
        """The driver's view of the current instant: the vector and the sim's own state."""
        fp = self._fp if self.driver.wants_footprints else None
        return Observation(vec, float(self.sc.lidar.range_max), self._ranges, self._robot,
                           self._rows, fp)  # fmt: skip

    @property
    def observation(self) -> Observation:
        return cast(Observation, self._obs)  # None only before start() / set_state()

    # -- stepping ---------------------------------------------------------------------------
    def step(self) -> StepBatch:
        """Advance one control step; returns the sample of the instant just observed."""
        sc = self.sc
        obs, robot = self._obs, self._robot
        assert obs is not None and self._ranges is not None  # start() observed the first instant
        cmd = self.tracker.clip_command(self.driver.act(obs, self.rng_driver))
        ref = self.tracker.update(cmd, robot[:, ROBOT_YAW])
        self._ctrl[:, self._act] = ref
        self.batch.step(nstep=1)
        collision = self._ncon > 0  # contacts of the t_k configuration
        if sc.robot.substeps > 1:
            self.batch.step(nstep=sc.robot.substeps - 1)
        gd = self.goal_distance()  # of the t_k robot, still in self._robot
        term = self._termination(collision, gd)
        rows = self._rows
        out = StepBatch(
            time_ns=self.step_index * sc.dt_ns,
            env_ids=np.arange(self.E, dtype=np.int64),
            episode_ids=self.episode_count * self.E + np.arange(self.E),
            steps=self.ep_step.copy(),
            ranges=self._ranges,
            robot=robot,
            command=cmd,
            goal=self.goal.copy(),
            obstacles=rows,
            collision=collision.copy(),
            termination=term,
            curriculum_level=self.levels.astype(np.int8),
            depth=self._depth,
            # The mesh pieces' vertices, of the instant the rows were observed.
            footprints=self._fp,
        )
        self._account(self.levels, collision, self._clear, term)
        done = term != _NONE
        self._promote(done, gd)
        self.obstacles.step(sc.dt, self.ep_step + 1, self.levels, robot, self.rng_world)
        self.ep_step += 1
        self.episode_count[done] += 1
        self.step_index += 1
        self._new_episodes(done)
        self._sync_mocap()
        self._observe()
        return out

    def _termination(self, collision: np.ndarray, gd: np.ndarray) -> np.ndarray:
        """(E,) int8 codes of the current instant: COLLISION, else GOAL, else TIMEOUT."""
        term = np.zeros(self.E, dtype=np.int8)
        term[self.ep_step >= self.sc.episode_steps - 1] = _TIMEOUT
        term[gd < self.sc.episode.goal_radius] = _GOAL
        term[collision] = _COLLISION
        return term

    def _promote(self, done: np.ndarray, gd: np.ndarray) -> None:
        """Curriculum: promotion / demotion of finished envs on their final goal distance."""
        c = self.sc.curriculum
        up = done & (gd < c.promote_distance)
        down = done & (gd > c.demote_distance)
        self.levels[up] = np.minimum(self.levels[up] + 1, c.levels - 1)
        self.levels[down] = np.maximum(self.levels[down] - 1, 0)

    def _account(self, levels, collision, clear, t) -> None:
        """Add samples (their levels, collision flags, clearances, codes) to the statistics."""
        st, lv = self.stats, np.asarray(levels, dtype=np.int64)
        L = st.levels
        st.samples += np.bincount(lv, minlength=L)
        near = (~collision) & (clear < NEAR_MISS)
        st.near_miss_samples += np.bincount(lv[near], minlength=L)
        st.collision_samples += np.bincount(lv[collision], minlength=L)
        done = t != _NONE
        st.episodes += np.bincount(lv[done], minlength=L)
        st.goal += np.bincount(lv[t == _GOAL], minlength=L)
        st.collision += np.bincount(lv[t == _COLLISION], minlength=L)
        st.timeout += np.bincount(lv[t == _TIMEOUT], minlength=L)

    # -- checkpoints ------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue exactly from this instant."""
        assert self._obs is not None  # start() or set_state() observed the first instant
        return {
            "batch_state": self.batch.state.copy(),
            "obstacles": self.obstacles.get_state(),
            "tracker": self.tracker.ref.copy(),
            "levels": self.levels.copy(),
            "episode_count": self.episode_count.copy(),
            "ep_step": self.ep_step.copy(),
            "goal": self.goal.copy(),
            "step_index": self.step_index,
            "rng": [g.bit_generator.state for g in (self.rng_world, self.rng_sensor, self.rng_driver)],
            "driver": self.driver.get_state(),
            "stats": self.stats.to_dict(),
            "obs": {
                "ranges": self._ranges, "clear": self._clear,
                "robot": self._robot, "vector": self._obs.vector, "rows": self._rows,
                "depth": self._depth,
            },
        }  # fmt: skip

    def set_state(self, s: dict) -> None:
        self.batch.state[...] = s["batch_state"]
        self.obstacles.set_state(s["obstacles"])
        self._set_models(np.arange(self.E))
        self.tracker.ref[...] = s["tracker"]
        self.levels[...] = s["levels"]
        self.episode_count[...] = s["episode_count"]
        self.ep_step[...] = s["ep_step"]
        self.goal[...] = s["goal"]
        self.step_index = int(s["step_index"])
        for g, st in zip((self.rng_world, self.rng_sensor, self.rng_driver), s["rng"], strict=True):
            g.bit_generator.state = st
        self.driver.set_state(s["driver"])
        self.stats = LevelStats.from_dict(self.sc.curriculum.levels, s["stats"])
        o = s["obs"]
        self._ranges, self._clear = o["ranges"], o["clear"]
        self._robot, self._rows, self._depth = o["robot"], o["rows"], o.get("depth")
        self._fp = self.obstacles.footprints()  # the restored obstacles' (as _observe does)
        self._obs = self._observation(o["vector"])
        self._sync_mocap()

    # -- accessors for RL environments (vopdata.envs) ---------------------------------------
    @property
    def current_ranges(self) -> np.ndarray:
        """(E, N) float32 logged ranges of the current instant, m (+inf = no return)."""
        return cast(np.ndarray, self._ranges)  # None only before start() / set_state()

    @property
    def current_robot(self) -> np.ndarray:
        """(E, ROBOT_FIELDS) world-frame robot rows of the current instant."""
        return self._robot

    @property
    def current_obstacles(self) -> np.ndarray:
        """(E, M, OBSTACLE_FIELDS) world-frame obstacle rows of the current instant."""
        return self._rows

    @property
    def current_footprints(self) -> np.ndarray | None:
        """(E, M, K, 2) world-frame vertices of the current instant's POLYGON rows (mesh
        pieces), aligned with :attr:`current_obstacles`; None without mesh obstacles."""
        return self.obstacles.footprints()

    def goal_distance(self) -> np.ndarray:
        """(E,) distance from the robot to its goal at the current instant, m."""
        r = self._robot
        return np.hypot(self.goal[:, 0] - r[:, ROBOT_X], self.goal[:, 1] - r[:, ROBOT_Y])

    def pending_termination(self) -> np.ndarray:
        """(E,) int8 termination code the current instant will be logged with by :meth:`step`.

        Termination does not depend on the command taken at an instant (contacts of its
        configuration, its goal distance, its step), so it is known as soon as it is observed;
        contacts come from MuJoCo's position stage at the current state, which leaves the state
        and the next :meth:`step` untouched.
        """
        self.batch.forward(stage=mujoco.mjtStage.mjSTAGE_POS.value)
        return self._termination(self._ncon > 0, self.goal_distance())

    def end_episodes(self, mask: np.ndarray, codes: np.ndarray) -> None:
        """End the episodes of envs ``mask`` at the current instant and start new ones there.

        Does for those envs what :meth:`step` does at an episode's last sample (statistics,
        curriculum, respawn, observation) without advancing time; the other envs keep their
        state and observation exactly. An env whose code is NONE is restarted without
        counting an episode outcome.

        Args:
            mask: (E,) bool, the envs to end.
            codes: (E,) termination codes of their current instant (see
                :meth:`pending_termination`).
        """
        mask = np.asarray(mask, dtype=bool)
        if not mask.any():
            return
        codes = np.asarray(codes, dtype=np.int8)
        assert self._obs is not None and self._clear is not None  # start() observed an instant
        self._account(self.levels[mask], codes[mask] == _COLLISION, self._clear[mask], codes[mask])
        self._promote(mask & (codes != _NONE), self.goal_distance())
        self.episode_count[mask] += 1
        old: tuple[Any, ...] = (
            self._obs.vector,
            self._ranges,
            self._clear,
            self._robot,
            self._rows,
            self._depth,
        )
        self._new_episodes(mask)
        self._sync_mocap()
        self._observe()
        # Re-observing casts every env; keep the untouched envs' instant as it was.
        keep = ~mask
        new = (self._obs.vector, self._ranges, self._clear, self._robot, self._rows, self._depth)
        for o, n in zip(old, new, strict=True):
            if n is not None:
                n[keep] = o[keep]
