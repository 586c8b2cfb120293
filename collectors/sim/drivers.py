"""Who drives the robots: the built-in ``basic`` driver and plug-in policies.

The observation (documented contract for plug-ins)
--------------------------------------------------
A driver sees all ``E`` envs of a shard at once. ``Observation.vector`` is ``(E, B + 5)``
float32 with columns::

    [0, B)   LiDAR ranges in metres, robot frame, beam j at -pi + j * 2*pi/B (as logged, with
             noise); a missing return is written as range_max here (never inf)
    B, B+1   goal position in the robot frame (x forward, y left), metres
    B+2, B+3 robot velocity in the robot frame (vx, vy), m/s
    B+4      yaw rate wz, rad/s

A driver returns commands ``(E, 3)``: vx, vy in the robot frame (m/s) and wz (rad/s). The
tracker clips them to the robot's limits and follows them with bounded acceleration.

Plug-ins:

* a Python callable ``f(vector: np.ndarray (E, B+5) float32) -> array-like (E, 3)``, named as
  ``module:function`` (importable in every worker process);
* a TorchScript file whose ``forward(x: Tensor (E, B+5) float32) -> Tensor (E, 3)``; it runs on
  the CPU under ``torch.no_grad()`` with one intra-op thread per worker.

Plug-ins are stateless from the collector's point of view (their state is not checkpointed, so
a resumed chain replays exactly only for stateless policies).

The vo driver
-------------
``--driver vo --predictor P`` commands, every step and for all envs in one batch, the safe
velocity nearest the preferred one (towards the goal) in a region that P gives: a VOP-Net
(checkpoint or export; its histories built as in training, with the sim's poses for an
ego-motion model), ``gt`` (the exact label of the sim's state), ``baseline:static`` or
``baseline:cluster``. The rule and its margin: ``docs/closed_loop.md``. Drivers that need more
than the vector read the sim's own state from ``Observation.scans / robot / obstacles``.

The basic driver
----------------
Goal seeking with LiDAR-reactive avoidance and exploration noise, with no learning, producing the
paper's kind of data (near misses and collisions included). Per episode it draws a cruise
speed in ``[speed_min, speed_max]`` (up to 4.5 m/s), a safety margin, a braking gain and a noise
scale and a reaction time. Each step it pools the scan into sectors, moves each pooled point
closer by its closing speed (from the previous scan, beyond the robot's own motion) times the
reaction time, evaluates candidate headings by the free distance the robot disk can travel
along each (a swept-disk test against those points), picks the best trade-off between clearance and goal direction, brakes in proportion to
the remaining clearance, yaws towards its motion, and adds Ornstein-Uhlenbeck noise.
"""

from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numba
import numpy as np

from vopdata.errors import ConfigError

if TYPE_CHECKING:
    from vopdata.policy.layout import ObservationLayout

__all__ = [
    "Observation",
    "Driver",
    "BasicDriverParams",
    "BasicDriver",
    "CallableDriver",
    "TorchScriptDriver",
    "PolicyDriver",
    "VODriver",
    "VODriverParams",
    "nearest_safe_velocity",
    "make_driver",
    "observation_size",
]


def observation_size(beams: int) -> int:
    """Length of ``Observation.vector`` rows for a scan of ``beams`` beams."""
    return beams + 5


@dataclass(frozen=True)
class Observation:
    """What every driver sees at one instant, for ``E`` envs.

    The sim also hands over its privileged state of the instant (None when a caller builds an
    observation by hand): predictor-guided drivers read the logged scans and poses, as
    training does, and the ``gt`` region reads the obstacles.

    Attributes:
        vector: (E, B + 5) float32, the documented layout above.
        range_max: the LiDAR's max range (missing returns are written as this in ``vector``).
        scans: (E, B) float32 ranges as logged, m, robot frame; +inf = no return.
        robot: (E, ROBOT_FIELDS) world-frame robot rows (x, y, yaw, vx, vy, wz).
        obstacles: (E, M, OBSTACLE_FIELDS) world-frame obstacle rows.
        footprints: (E, M, K, 2) vertices of the POLYGON rows; filled only for a driver whose
            ``wants_footprints`` is True (None otherwise, and without mesh obstacles).
    """

    vector: np.ndarray
    range_max: float
    scans: np.ndarray | None = None
    robot: np.ndarray | None = None
    obstacles: np.ndarray | None = None
    footprints: np.ndarray | None = None

    @property
    def beams(self) -> int:
        return self.vector.shape[1] - 5

    @property
    def ranges(self) -> np.ndarray:
        return self.vector[:, : self.beams]

    @property
    def goal(self) -> np.ndarray:
        return self.vector[:, self.beams : self.beams + 2]

    @property
    def velocity(self) -> np.ndarray:
        return self.vector[:, self.beams + 2 :]


class Driver:
    """Base class: ``act`` maps an observation to commands; ``reset`` starts new episodes."""

    wants_footprints = False  # the sim fills Observation.footprints (mesh pieces) if True

    def reset(self, mask: np.ndarray, rng: np.random.Generator) -> None:
        """Episodes start in the envs where ``mask`` (E,) is True."""

    def act(self, obs: Observation, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        pass


@dataclass(frozen=True)
class BasicDriverParams:
    """Knobs of the basic driver; per-episode values are drawn uniformly from each range."""

    speed_min: float = 1.0  # cruise speed range, m/s
    speed_max: float = 4.5
    margin_min: float = 0.0  # extra clearance kept around the robot disk, m
    margin_max: float = 0.4
    brake_gain_min: float = 0.8  # allowed speed = gain * (free distance - margin), 1/s
    brake_gain_max: float = 3.5
    noise_min: float = 0.05  # OU noise scale on the command, relative to the cruise speed
    noise_max: float = 0.35
    noise_time: float = 0.5  # OU correlation time, s
    react_min: float = 0.0  # s: approaching returns count as this much closer (per episode)
    react_max: float = 0.3
    lookahead: float = 3.0  # free distance that counts as fully clear, m
    goal_weight: float = 0.8  # heading preference for the goal direction
    yaw_gain: float = 3.0  # wz = yaw_gain * heading error, 1/s
    candidates: float = 36  # candidate headings around the robot
    sectors: float = 72  # scan pooling sectors
    radius: float = 0.35  # robot disk radius, m

    def __post_init__(self) -> None:
        for lo in ("speed", "margin", "brake_gain", "noise", "react"):
            a, b = getattr(self, f"{lo}_min"), getattr(self, f"{lo}_max")
            if a > b:
                raise ValueError(f"{lo}_min ({a}) must be <= {lo}_max ({b})")
        if self.speed_max > 4.5 + 1e-9:
            raise ValueError(f"speed_max must be <= 4.5 m/s, got {self.speed_max}")
        for k in ("candidates", "sectors"):
            v = getattr(self, k)
            if v < 4 or float(v) != int(v):
                raise ValueError(f"{k} must be an integer >= 4, got {v}")


@numba.njit(cache=True)
def _basic_kernel(ranges, goal, vel, range_max, radius, margin, brake, vdes, react, lookahead,
                  goal_w, yaw_gain, dt, n_cand, n_sec, cos_d, sin_d, prev, out):  # fmt: skip
    """Reactive goal seeking for every env; writes commands (E, 3) into ``out``.

    ``prev`` (E, n_sec) holds last step's pooled ranges (NaN after a reset) and is updated.
    ``cos_d``, ``sin_d`` (n_sec, n_cand + 1): cos and sin of (sector angle - candidate angle),
    and in the last column of the sector angle itself.
    """
    e_n, b_n = ranges.shape
    per = b_n // n_sec
    inc_c = 2.0 * np.pi / n_cand
    sec_w = 2.0 * np.pi / n_sec
    free = np.empty(n_cand)
    cur = np.empty(n_sec)
    for e in range(e_n):
        rr = radius + margin[e]
        free[:] = range_max
        vx, vy = vel[e, 0], vel[e, 1]
        # Pool the scan: the nearest return of each sector, at the sector's centre angle.
        for s in range(n_sec):
            r = range_max
            for j in range(s * per, (s + 1) * per if s < n_sec - 1 else b_n):
                if ranges[e, j] < r:
                    r = ranges[e, j]
            cur[s] = r
        # Last step's sector that looked where this one looks, given the robot's turn.
        shift = int(np.round(vel[e, 2] * dt / sec_w))
        for s in range(n_sec):
            r = cur[s]
            p = prev[e, (s + shift) % n_sec]
            if r >= range_max:
                continue
            phi = -np.pi + (s * per + 0.5 * per) * 2.0 * np.pi / b_n
            cphi, sphi = cos_d[s, n_cand], sin_d[s, n_cand]
            # Closing speed of what the sector sees, beyond the robot's own motion: moving
            # obstacles are treated as if already ``react`` seconds closer.
            if p == p and p < range_max and abs(p - r) < 0.5:
                closing = (p - r) / dt - (vx * cphi + vy * sphi)
                if closing > 0.3:
                    r = max(r - min(closing, 3.0) * react[e], 0.0)
            half = np.pi / 2 if r <= rr else np.arcsin(rr / r)
            c0 = int(np.ceil((phi - half + np.pi) / inc_c))
            c1 = int(np.floor((phi + half + np.pi) / inc_c))
            for ci in range(c0, c1 + 1):
                c = ci % n_cand
                along = r * cos_d[s, c]
                if along <= 0.0:
                    continue
                lat = r * sin_d[s, c]
                f = along - np.sqrt(max(rr * rr - lat * lat, 0.0))
                if f < free[c]:
                    free[c] = f
        prev[e, :] = cur
        gx, gy = goal[e, 0], goal[e, 1]
        gd = np.sqrt(gx * gx + gy * gy)
        ga = np.arctan2(gy, gx)
        best, best_score, best_free = 0.0, -1e18, 0.0
        for c in range(n_cand):
            ca = -np.pi + c * inc_c
            f = max(free[c], 0.0)
            d = (ca - ga + np.pi) % (2.0 * np.pi) - np.pi
            score = min(f, lookahead, gd + rr) / lookahead - goal_w * abs(d) / np.pi
            if score > best_score:
                best_score, best, best_free = score, ca, f
        v = min(vdes[e], brake[e] * (best_free - margin[e]), 1.5 * gd)
        if v < 0.0:
            v = 0.0
        v *= 0.5 + 0.5 * np.cos(best)  # a quadruped moves fastest forwards
        out[e, 0] = v * np.cos(best)
        out[e, 1] = v * np.sin(best)
        out[e, 2] = yaw_gain * best


class BasicDriver(Driver):
    """The built-in goal-seeking, LiDAR-reactive driver with exploration noise (vectorized)."""

    def __init__(self, envs: int, dt: float, params: BasicDriverParams | None = None) -> None:
        self.p = params or BasicDriverParams()
        self.dt = float(dt)
        self.vdes = np.full(envs, self.p.speed_min)
        self.margin = np.full(envs, self.p.margin_min)
        self.brake = np.full(envs, self.p.brake_gain_min)
        self.noise = np.full(envs, self.p.noise_min)
        self.react = np.full(envs, self.p.react_min)
        self.prev = np.full((envs, int(self.p.sectors)), np.nan)
        self.ou = np.zeros((envs, 3))
        self._out = np.zeros((envs, 3))
        self._tables: int | None = None  # the beam count the angle tables are for
        self._cos_d: np.ndarray | None = None
        self._sin_d: np.ndarray | None = None

    def _angle_tables(self, beams: int) -> None:
        n_sec, n_cand = int(self.p.sectors), int(self.p.candidates)
        per = beams // n_sec
        phi = -np.pi + (np.arange(n_sec) * per + 0.5 * per) * 2.0 * np.pi / beams  # (S,)
        ca = np.r_[-np.pi + np.arange(n_cand) * 2.0 * np.pi / n_cand, 0.0]  # (C + 1,)
        d = phi[:, None] - ca[None, :]  # (S, C + 1)
        self._cos_d, self._sin_d = np.cos(d), np.sin(d)
        self._tables = beams

    def reset(self, mask, rng) -> None:
        n = int(np.count_nonzero(mask))
        if n == 0:
            return
        p = self.p
        u = rng.random((n, 5))
        self.vdes[mask] = p.speed_min + u[:, 0] * (p.speed_max - p.speed_min)
        self.margin[mask] = p.margin_min + u[:, 1] * (p.margin_max - p.margin_min)
        self.brake[mask] = p.brake_gain_min + u[:, 2] * (p.brake_gain_max - p.brake_gain_min)
        self.noise[mask] = p.noise_min + u[:, 3] * (p.noise_max - p.noise_min)
        self.react[mask] = p.react_min + u[:, 4] * (p.react_max - p.react_min)
        self.prev[mask] = np.nan
        self.ou[mask] = 0.0

    def act(self, obs: Observation, rng) -> np.ndarray:
        p = self.p
        if self._tables != obs.beams:
            self._angle_tables(obs.beams)
        _basic_kernel(
            obs.ranges, obs.goal, obs.velocity, float(obs.range_max), p.radius, self.margin,
            self.brake, self.vdes, self.react, p.lookahead, p.goal_weight, p.yaw_gain, self.dt,
            int(p.candidates), int(p.sectors), self._cos_d, self._sin_d, self.prev, self._out,
        )  # fmt: skip
        # Ornstein-Uhlenbeck exploration noise, scaled by each episode's cruise speed.
        a = self.dt / p.noise_time
        sigma = (self.noise * self.vdes)[:, None] * np.array([1.0, 1.0, 0.5])
        self.ou += -a * self.ou + np.sqrt(2.0 * a) * sigma * rng.standard_normal(self.ou.shape)
        return self._out + self.ou

    def get_state(self) -> dict:
        return {
            k: getattr(self, k).copy()
            for k in ("vdes", "margin", "brake", "noise", "react", "prev", "ou")
        }

    def set_state(self, state: dict) -> None:
        for k, v in state.items():
            getattr(self, k)[...] = v


class CallableDriver(Driver):
    """Wraps ``f(vector (E, B+5) float32) -> (E, 3)``."""

    def __init__(self, fn, name: str = "callable") -> None:
        self.fn = fn
        self.name = name

    def act(self, obs: Observation, rng) -> np.ndarray:
        cmd = np.asarray(self.fn(obs.vector), dtype=np.float64)
        if cmd.shape != (obs.vector.shape[0], 3):
            raise ConfigError(
                f"driver {self.name}: returned shape {cmd.shape}, expected ({obs.vector.shape[0]}, 3)"
            )
        return cmd


class TorchScriptDriver(CallableDriver):
    """A TorchScript policy file: ``forward(Tensor (E, B+5)) -> Tensor (E, 3)``.

    A file that records the observation layout it was trained on
    (:class:`vopdata.policy.layout.ObservationLayout`) is checked against this run's before the
    first step; one without the record (older files) is run as it is, and a shape error on its
    first call becomes one line naming the file and the sizes.
    """

    def __init__(self, path: str | Path) -> None:
        import torch

        from vopdata.policy.layout import LAYOUT_FILE, ObservationLayout

        torch.set_num_threads(1)
        extra = {LAYOUT_FILE: ""}
        try:
            with (
                warnings.catch_warnings()
            ):  # torch deprecates TorchScript; the format is ours to accept
                warnings.simplefilter("ignore", DeprecationWarning)
                module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
        except (RuntimeError, ValueError, OSError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"driver: {path}: not a loadable TorchScript file ({first})"
            ) from None
        module.eval()
        self.layout = ObservationLayout.from_extra_files(extra, str(path))
        # (layout, words) of what this run feeds, set before the first step
        self._given: tuple[ObservationLayout, str] | None = None
        self._first = True

        def fn(vec: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return module(torch.from_numpy(np.ascontiguousarray(vec))).double().numpy()

        super().__init__(fn, name=str(path))

    def expect(self, given: ObservationLayout, words: str) -> None:
        """Refuse, in one line, a run whose observation the policy was not trained on.

        Args:
            given: the :class:`~vopdata.policy.layout.ObservationLayout` this run feeds.
            words: how the run came to it, for the message (``"no --predictor"``, ...).
        """
        self._given = (given, words)
        rec = self.layout
        if rec is None or (rec.beams, rec.directions) == (given.beams, given.directions):
            return
        if rec.beams != given.beams:
            fix = f"collect with a scenario whose LiDAR has {rec.beams} beams"
        elif given.directions == 0:
            fix = f"pass --predictor MODEL (a VOP-Net of {rec.directions} directions)"
        elif rec.directions == 0:
            fix = "drop --predictor"
        else:
            fix = f"pass a --predictor of {rec.directions} directions"
        raise ConfigError(
            f"{self.name}: trained on {rec.size}-value observations ({rec.describe()}); this run "
            f"gives {given.size} ({words}): {fix}"
        )

    def act(self, obs: Observation, rng) -> np.ndarray:
        if not self._first:
            return super().act(obs, rng)
        from vopdata.policy.layout import ObservationLayout

        if self._given is None:  # driven on the sim's vector alone
            self.expect(ObservationLayout(obs.beams), "no --predictor")
        try:
            cmd = super().act(obs, rng)
        except RuntimeError as exc:  # an unrecorded file fed the wrong size: torch's traceback
            if self.layout is not None:
                raise
            lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()]
            said = lines[-1].removeprefix("RuntimeError: ") if lines else type(exc).__name__
            assert self._given is not None  # expect() set it just above, if not before
            given, words = self._given
            raise ConfigError(
                f"{self.name}: the policy cannot take this run's {given.size}-value observations "
                f"({words}; torch: {said}); the file records no observation layout: pass the "
                "--predictor it was trained with (or none), or save it again with "
                "examples/train_policy.py"
            ) from None
        self._first = False
        return cmd


def load_callable(spec: str):
    """Import ``module:function``."""
    mod, _, attr = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"driver: cannot import {spec!r} ({exc})") from None
    if not callable(fn):
        raise ConfigError(f"driver: {spec!r} is not callable")
    return fn


class PolicyDriver(Driver):
    """A Stage-3 policy that reads VOP-Net's prediction: the paper's loop, closed.

    The policy is a TorchScript file, ``forward(Tensor (E, N + 5 + 2d)) -> Tensor (E, 3)``, whose
    input is the wrapped observation of ``vopdata.envs.VOPNetWrapper`` (the table in
    :mod:`vopdata.policy`): the sim's observation vector, then the predictor's (d, 2) region,
    row-major. The driver keeps each env's scan history (a :class:`vopdata.policy.HistoryBuffer`
    whose first frame repeats at an episode's start, as in training; with the robot's
    world-frame poses for an ego-motion predictor) and runs the predictor batched over the envs
    every step. Its history is part of its state, so collection resumes exactly.

    With ``predictor="gt"`` the region is the exact label of the sim's state (the paper's
    GT-VOP-Nav ablation, ``VOPNetWrapper(ground_truth=True)``); a baseline's region is refused.

    Args:
        path: the policy's TorchScript file.
        predictor: a VOP-Net export or checkpoint (:func:`vopdata.policy.load_predictor`), or
            ``gt``.
        envs: E.
        dt: control period, s.
        radius: the robot disk's radius (the ``gt`` labels), m.
    """

    def __init__(self, path: str | Path, predictor: str | Path, envs: int, *, dt: float = 0.02,
                 radius: float = 0.35) -> None:  # fmt: skip
        self.policy = TorchScriptDriver(path)
        src = str(predictor)
        if src.startswith("baseline:"):
            raise ConfigError(
                f"--predictor {src}: a policy reads a VOP-Net's region or the exact one (gt), "
                "not a baseline's; pass a checkpoint, an export or gt"
            )
        self.source, self.wants_footprints = _region_source(src, envs, dt, radius)
        self.region_kind = "gt" if src == "gt" else "vopnet"  # the layout's name for it
        self.predictor_path = src
        self._new = np.ones(envs, dtype=bool)  # envs whose next frame starts an episode

    def reset(self, mask, rng) -> None:
        self._new |= np.asarray(mask, bool)

    def act(self, obs: Observation, rng) -> np.ndarray:
        # Scans as logged (+inf = no return), as training reads them.
        region = self.source.regions(obs, self._new)  # (E, d, 2) m/s
        self._new[:] = False
        if self.policy._given is None:  # before the first step: the policy's recorded layout
            from vopdata.policy.layout import ObservationLayout

            d = region.shape[1]
            self.policy.expect(ObservationLayout(obs.beams, d, self.region_kind),
                               f"base {obs.beams + 5}, then {2 * d} values of {d} directions "
                               f"from --predictor {self.predictor_path}")  # fmt: skip
        wrapped = np.concatenate([obs.vector, region.reshape(len(region), -1)], axis=1)
        return self.policy.act(Observation(wrapped.astype(np.float32), obs.range_max), rng)

    def get_state(self) -> dict:
        return {"source": self.source.get_state(), "new": self._new.copy()}

    def set_state(self, state: dict) -> None:
        self.source.set_state(state["source"])
        self._new[...] = state["new"]


# -- the predictor-guided driver ---------------------------------------------------------------

VO_SOURCES = ("gt", "baseline:static", "baseline:cluster")  # predictors that are not files
CLUSTER_HISTORY = 5  # frames the tracking baseline associates over, as `vopdata eval`'s


@dataclass(frozen=True)
class VODriverParams:
    """Knobs of the ``vo`` driver (a recipe's ``driver.params``).

    Attributes:
        predictor: a checkpoint or export path, ``gt``, ``baseline:static`` or
            ``baseline:cluster``.
        speed: preferred speed towards the goal, m/s (slowed to ``1.5 x`` the goal distance
            near the goal, as the basic driver does).
        yaw_gain: wz = yaw_gain * heading error of the commanded motion, 1/s.
        margin_deg: angular margin, degrees: direction j keeps only the speeds that every
            direction within this angle of it allows (:func:`erode_region`), so the command
            keeps off the edges of the obstacles' cones instead of grazing them; 0 is the bare
            rule.
    """

    predictor: str
    speed: float = 2.0
    yaw_gain: float = 3.0
    margin_deg: float = 10.0

    def __post_init__(self) -> None:
        if not isinstance(self.predictor, str) or not self.predictor:
            raise ValueError("predictor: needs a checkpoint, an export, gt or baseline:NAME")
        for k in ("speed", "yaw_gain"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < np.inf):
                raise ValueError(f"{k} must be a finite number > 0, got {v!r}")
        m = self.margin_deg
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not (0 <= m < 180):
            raise ValueError(f"margin_deg must be a number in [0, 180), got {m!r}")
        if self.speed > 4.5 + 1e-9:
            raise ValueError(f"speed must be <= 4.5 m/s, got {self.speed}")


def nearest_safe_velocity(region: np.ndarray, preferred: np.ndarray) -> np.ndarray:
    """The safe velocity nearest the preferred one, for each of ``E`` regions.

    Direction ``j`` of ``d`` points at ``lambda_j = -pi + j * 2*pi/d`` (the label convention,
    robot frame) with unit vector ``u_j``; its safe speeds are the segment
    ``{s * u_j : v_lo_j <= s <= v_hi_j}``. Per direction the nearest point of that segment to
    the preferred velocity ``p`` is ``clip(p . u_j, v_lo_j, v_hi_j) * u_j``; the answer is the
    nearest of those over all non-empty directions (the first on a tie). A direction with
    ``v_hi <= v_lo`` is empty (the metrics' convention); an empty region gives (0, 0), a stop.

    Args:
        region: (E, d, 2) (v_lo, v_hi) per direction, m/s.
        preferred: (E, 2) preferred velocity (vx, vy), robot frame, m/s.

    Returns:
        (E, 2) float64 commanded velocity, robot frame, m/s.
    """
    region = np.asarray(region, np.float64)
    pref = np.asarray(preferred, np.float64)
    E, d, _ = region.shape
    lam = -np.pi + np.arange(d) * (2.0 * np.pi / d)  # (d,) robot frame, rad
    u = np.stack([np.cos(lam), np.sin(lam)], axis=1)  # (d, 2)
    lo, hi = region[..., 0], region[..., 1]  # (E, d) m/s
    ok = hi > lo  # (E, d) non-empty directions
    s = np.clip(pref @ u.T, lo, hi)  # (E, d) speed of the nearest point along each direction
    pts = s[..., None] * u[None]  # (E, d, 2)
    dist = np.sum((pts - pref[:, None, :]) ** 2, axis=2)  # (E, d) squared, (m/s)^2
    dist[~ok] = np.inf
    j = np.argmin(dist, axis=1)  # (E,)
    out = pts[np.arange(E), j]  # (E, 2)
    out[~ok.any(axis=1)] = 0.0
    return out


def erode_region(region: np.ndarray, half: int) -> np.ndarray:
    """Each direction's interval intersected with those of its ``half`` neighbours each side.

    ``v_lo_j' = max v_lo_i`` and ``v_hi_j' = min v_hi_i`` over ``|i - j| <= half`` (indices
    wrapping round the circle): a speed survives in direction j only if every direction
    within ``half`` steps of it allows it too.

    Args:
        region: (E, d, 2) (v_lo, v_hi), m/s.
        half: neighbours each side, >= 0.

    Returns:
        (E, d, 2) float64.
    """
    region = np.asarray(region, np.float64)
    if half <= 0:
        return region
    d = region.shape[1]
    half = min(int(half), d // 2)
    idx = (np.arange(d)[:, None] + np.arange(-half, half + 1)[None, :]) % d  # (d, 2h+1)
    lo = region[..., 0][:, idx].max(axis=2)  # (E, d)
    hi = region[..., 1][:, idx].min(axis=2)
    return np.stack([lo, hi], axis=2)


class _RegionSource(Protocol):
    """Where a driver's safe-velocity regions come from: a model, a baseline or the labels."""

    def regions(self, obs: Observation, new: np.ndarray) -> np.ndarray:
        """(E, d, 2) m/s regions at ``obs``; ``new`` (E,) marks envs starting an episode."""
        ...

    def get_state(self) -> dict[str, Any]: ...

    def set_state(self, state: dict[str, Any]) -> None: ...


class _ModelRegions:
    """A VOP-Net's prediction from histories built as in training (poses for ego-motion)."""

    def __init__(self, path: str, envs: int) -> None:
        import torch

        from vopdata.policy import HistoryBuffer, load_predictor

        # One intra-op thread per worker, as for TorchScript drivers: a worker is one chain, and
        # more threads than free cores make a small batch several times slower.
        torch.set_num_threads(1)
        self.predictor = load_predictor(path)
        p = self.predictor
        self.history = HistoryBuffer(envs, p.history, p.beams, ego_motion=p.ego_motion)

    def regions(self, obs: Observation, new: np.ndarray) -> np.ndarray:
        self.predictor.require_beams(obs.beams, "the scenario's LiDAR")
        h = self.history
        h.step(_scans(obs), new, _poses(obs) if h.poses is not None else None)
        return self.predictor.predict(h.scans, h.poses)  # (E, d, 2) m/s

    def get_state(self) -> dict:
        h = self.history
        return {"scans": h.scans.copy(), "poses": None if h.poses is None else h.poses.copy()}

    def set_state(self, state: dict) -> None:
        self.history.scans[...] = state["scans"]
        if self.history.poses is not None:
            self.history.poses[...] = state["poses"]


class _StaticRegions:
    """Baseline 3 on the current scan (every return a static point)."""

    def __init__(self, config) -> None:
        self.config = config

    def regions(self, obs: Observation, new: np.ndarray) -> np.ndarray:
        from vopdata.evaluate.baselines import static_world_regions
        from vopdata.records import ScanGeometry

        geo = ScanGeometry(beams=obs.beams, range_max=obs.range_max)
        return static_world_regions(_scans(obs), self.config, geo)

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        pass


class _GroundTruthRegions:
    """The exact label of the sim's state, as ``VOPNetWrapper(ground_truth=True)`` gives it."""

    def __init__(self, config) -> None:
        self.config = config

    def regions(self, obs: Observation, new: np.ndarray) -> np.ndarray:
        from vopdata.labels import labels_from_records

        if obs.robot is None or obs.obstacles is None:
            raise ConfigError("driver vo, predictor gt: needs the sim's state in the observation")
        return labels_from_records(obs.robot, obs.obstacles, self.config, obs.footprints)

    def get_state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        pass


class _ClusterRegions:
    """Baseline 2 online: each new scan is clustered once (world frame, with its own pose),
    circles are tracked over the last :data:`CLUSTER_HISTORY` frames exactly as
    :func:`vopdata.evaluate.baselines.estimate_scene` tracks a sample's history (an episode's
    first frame repeats, as one frame), and the estimated scene is labelled exactly.

    Per env, ``slots`` (E, T) names the buffer slot of each history frame, oldest first;
    repeated frames share a slot, which is how the tracker sees a repeat.
    """

    def __init__(self, config, envs: int, dt: float, params=None) -> None:
        from vopdata.evaluate.baselines import ClusterTrackConfig

        self.config = config
        self.params = params or ClusterTrackConfig()
        self.dt = float(dt)
        T, K = CLUSTER_HISTORY, self.params.max_circles
        self.slots = np.zeros((envs, T), np.int64)
        self.circ = np.full((envs, T, K, 3), np.nan)  # world x, y, radius per slot
        self.ncirc = np.zeros((envs, T), np.int64)
        self.t_s = np.zeros((envs, T))  # s, the slot's frame time (act calls x dt)
        self.calls = 0

    def regions(self, obs: Observation, new: np.ndarray) -> np.ndarray:
        from vopdata.detect import cluster_frames
        from vopdata.evaluate.baselines import _track_kernel
        from vopdata.labels import safe_velocity_regions

        p = self.params
        E, T = self.slots.shape
        poses = np.ascontiguousarray(_poses(obs), np.float64)
        circ, nc, segs, ns = cluster_frames(_scans(obs), poses, obs.range_max, p)
        # The newest frame takes the lowest slot the kept T - 1 frames do not use.
        used = np.zeros((E, T), bool)
        np.put_along_axis(used, self.slots[:, 1:], True, axis=1)
        free = np.argmin(used, axis=1)  # (E,)
        rows = np.arange(E)
        self.slots[:, :-1] = self.slots[:, 1:].copy()
        self.slots[:, -1] = free
        new = np.asarray(new, bool)
        self.slots[new] = free[new, None]  # an episode's first frame fills the history
        self.circ[rows, free] = circ
        self.ncirc[rows, free] = nc
        self.t_s[rows, free] = self.calls * self.dt
        self.calls += 1
        hist = self.slots + rows[:, None] * T  # (E, T) into the flattened slots
        vel = np.zeros((E, p.max_circles, 2))
        _track_kernel(hist, self.circ.reshape(E * T, -1, 3), self.ncirc.reshape(-1),
                      self.t_s.reshape(-1), p.gate_abs, p.max_speed, p.static_speed, vel)  # fmt: skip
        circles = np.concatenate([circ, vel], axis=-1)  # (E, K, 5) x, y, r, vx, vy
        circles[np.isnan(circles[..., 0])] = np.nan
        return safe_velocity_regions(poses, circles=circles, segments=segs, config=self.config)

    def get_state(self) -> dict:
        return {k: getattr(self, k).copy() for k in ("slots", "circ", "ncirc", "t_s")} | {
            "calls": self.calls
        }

    def set_state(self, state: dict) -> None:
        for k in ("slots", "circ", "ncirc", "t_s"):
            getattr(self, k)[...] = state[k]
        self.calls = int(state["calls"])


def _scans(obs: Observation) -> np.ndarray:
    """(E, N) ranges as logged (+inf = no return); the vector's copy when built by hand."""
    return obs.scans if obs.scans is not None else obs.ranges


def _poses(obs: Observation) -> np.ndarray:
    """(E, 3) world-frame x, y (m), yaw (rad) of the robot, from the sim's state."""
    from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW

    if obs.robot is None:
        raise ConfigError("driver: an ego-motion predictor needs the robot pose in the observation")
    return obs.robot[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]


def _region_source(src: str, envs: int, dt: float, radius: float) -> tuple[_RegionSource, bool]:
    """The region source named by ``src`` and whether it reads the mesh pieces' footprints.

    Args:
        src: a checkpoint or export path, ``gt``, ``baseline:static`` or ``baseline:cluster``.
        envs: E.
        dt: control period, s (the tracking baseline's frame period).
        radius: the robot disk's radius (labels of ``gt`` and the baselines), m.
    """
    from vopdata.labels import LabelConfig

    config = LabelConfig(robot_radius=float(radius))
    if src == "gt":
        return _GroundTruthRegions(config), True
    if src == "baseline:static":
        return _StaticRegions(config), False
    if src == "baseline:cluster":
        return _ClusterRegions(config, envs, dt), False
    return _ModelRegions(src, envs), False


class VODriver(Driver):
    """Drives each env at the safe velocity nearest the preferred one (``docs/closed_loop.md``).

    Every step the region source gives the (E, d, 2) safe region of every env, batched: a
    VOP-Net (checkpoint or export, its histories built as in training, with odometry for
    ego-motion models), ``baseline:static``, ``baseline:cluster`` or ``gt`` (the exact label of
    the sim's state). The preferred velocity points at the goal at ``speed`` (slowed to 1.5 x
    the goal distance near it); the command is :func:`nearest_safe_velocity` of the two, and
    the robot yaws towards its commanded motion (towards the goal when it stops). It draws no
    random numbers; its histories are its state, so collection resumes exactly.

    Args:
        params: the :class:`VODriverParams`.
        envs: E.
        dt: control period, s.
        radius: the robot disk's radius (labels of ``gt`` and the baselines), m.
    """

    def __init__(self, params: VODriverParams, envs: int, dt: float, radius: float) -> None:
        self.p = params
        self.source, self.wants_footprints = _region_source(params.predictor, envs, dt, radius)
        self._new = np.ones(envs, dtype=bool)  # envs whose next frame starts an episode
        self.region: np.ndarray | None = None  # (E, d, 2) of the last step, for inspection

    def reset(self, mask, rng) -> None:
        self._new |= np.asarray(mask, bool)

    def act(self, obs: Observation, rng) -> np.ndarray:
        region = self.source.regions(obs, self._new)
        self._new[:] = False
        goal = obs.goal.astype(np.float64)  # (E, 2) robot frame, m
        gd = np.hypot(goal[:, 0], goal[:, 1])
        speed = np.minimum(self.p.speed, 1.5 * gd)
        pref = goal * (speed / np.maximum(gd, 1e-9))[:, None]  # (E, 2) m/s towards the goal
        half = int(round(self.p.margin_deg / (360.0 / region.shape[1])))
        eroded = erode_region(region, half)
        v = nearest_safe_velocity(eroded, pref)  # (E, 2) m/s
        # The margin is a preference: where it leaves nothing, the bare region decides.
        bare = ~(eroded[..., 1] > eroded[..., 0]).any(axis=1)
        if bare.any() and half > 0:
            v[bare] = nearest_safe_velocity(region[bare], pref[bare])
        moving = np.hypot(v[:, 0], v[:, 1]) > 1e-6
        heading = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), np.arctan2(goal[:, 1], goal[:, 0]))
        self.region = region
        return np.concatenate([v, (self.p.yaw_gain * heading)[:, None]], axis=1)

    def get_state(self) -> dict:
        return {"source": self.source.get_state(), "new": self._new.copy()}

    def set_state(self, state: dict) -> None:
        self.source.set_state(state["source"])
        self._new[...] = state["new"]


def make_driver(kind: str, path: str | None, params: dict, *, envs: int, dt: float,
                radius: float) -> Driver:  # fmt: skip
    """The driver named by a recipe's ``driver`` section."""
    if kind == "basic":
        p = dict(params)
        p.setdefault("radius", radius)
        return BasicDriver(envs, dt, BasicDriverParams(**p))
    if kind in ("torchscript", "callable", "policy"):
        if path is None:  # the recipe reader refuses this already; a direct call gets one line
            raise ConfigError(f"driver.path: a {kind} driver needs a path, got None")
        if kind == "torchscript":
            return TorchScriptDriver(path)
        if kind == "callable":
            return CallableDriver(load_callable(path), name=path)
        return PolicyDriver(path, params["predictor"], envs, dt=dt, radius=radius)
    if kind == "vo":
        try:
            vp = VODriverParams(**params)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"driver.params: {exc}") from None
        return VODriver(vp, envs, dt, radius)
    raise ConfigError(f"driver.kind: unknown driver {kind!r}")
