"""Scenario recipes: the data files under ``datasets/`` that describe a sim arena and its defaults.

A scenario is a YAML file (see ``datasets/training.yaml`` for every field with comments). It is
validated completely on load, before anything is simulated; every problem raises one
:class:`~vopdata.errors.ScenarioError` whose message names the file and the field, e.g.
``datasets/x.yaml: lidar.beams: must be an integer >= 1, got 0``.

Names resolve as follows (:func:`resolve_scenario`): an existing path is used as given; otherwise
``NAME`` is looked up as ``NAME.yaml`` in the checkout's ``datasets/`` folder (next to the
installed package, for an editable install) and then in the packaged ``vopdata/recipes/`` folder
(``datasets/`` itself, installed under that name by a non-editable install: see
``pyproject.toml``), in that order.

World frame of every arena: x along the arena's length (start region at -x, goal at +x), y to
the left, the arena centred at the origin; units are metres, seconds and radians.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from vopdata.collectors.sim.motion import MOTION_MODELS
from vopdata.errors import ScenarioError
from vopdata.records import DepthGeometry

__all__ = [
    "ArenaConfig",
    "ObstacleGroup",
    "MotionConfig",
    "Section",
    "CurriculumConfig",
    "EpisodeConfig",
    "RobotConfig",
    "LidarConfig",
    "DepthConfig",
    "DriverConfig",
    "CollectDefaults",
    "Scenario",
    "load_scenario",
    "resolve_scenario",
    "scenario_from_dict",
    "scenario_dirs",
]

_REPO = Path(__file__).resolve().parents[2]


def scenario_dirs() -> list[Path]:
    """The folders searched for scenario names, in order (existing ones only)."""
    dirs = []
    if (_REPO / "pyproject.toml").is_file() and (_REPO / "collectors").is_dir():  # a checkout
        dirs.append(_REPO / "datasets")
    try:
        import vopdata

        dirs.append(Path(vopdata.__file__).resolve().parent / "recipes")
    except ImportError:  # pragma: no cover - vopdata is always importable here
        pass
    return [d for d in dirs if d.is_dir()]


def resolve_scenario(name_or_path: str | Path) -> Path:
    """The recipe file for a scenario name (``training``) or a path (``my/arena.yaml``).

    Raises:
        ScenarioError: no such file, and no recipe of that name in the searched folders.
    """
    p = Path(name_or_path)
    if p.suffix in {".yaml", ".yml"} or p.exists():
        if not p.is_file():
            raise ScenarioError(f"{p}: no such scenario file")
        return p
    for d in scenario_dirs():
        for suffix in (".yaml", ".yml"):
            f = d / f"{name_or_path}{suffix}"
            if f.is_file() and _is_scenario(f):
                return f
            if f.is_file():
                raise ScenarioError(
                    f"--scenario {name_or_path}: {f} is a dataset recipe, not a scenario (it has "
                    f"no arena section); pass one of {', '.join(scenario_names())}"
                )
    known = scenario_names()
    raise ScenarioError(
        f"--scenario {name_or_path}: no such scenario; pass a .yaml path or one of "
        f"{', '.join(known)}"
    )


def _is_scenario(path: Path) -> bool:
    """A recipe file is a scenario when it has an ``arena`` section (dataset recipes do not)."""
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(raw, dict) and "arena" in raw


def scenario_names() -> list[str]:
    """The scenario recipes found by name in :func:`scenario_dirs` (dataset recipes left out)."""
    return sorted({f.stem for d in scenario_dirs() for f in d.glob("*.yaml") if _is_scenario(f)})


# -- the typed recipe ------------------------------------------------------------------------


@dataclass(frozen=True)
class ArenaConfig:
    """The arena: a rectangle centred at the origin, with regions given as (x0, x1, y0, y1).

    Walls are zero-thickness segments ``(x0, y0, x1, y1)``; in MuJoCo each is a thin box whose
    solid lies on the side away from the arena centre, so that its inner face is exactly the
    logged segment.
    """

    size: tuple[float, float] = (10.0, 5.0)
    start_region: tuple[float, float, float, float] = (-5.0, -4.5, -2.0, 2.0)
    goal_region: tuple[float, float, float, float] = (4.5, 5.0, -2.0, 2.0)
    obstacle_zone: tuple[float, float, float, float] = (-4.0, 4.0, -2.5, 2.5)
    walls: tuple[tuple[float, float, float, float], ...] = (
        (-5.0, 2.5, 5.0, 2.5),
        (-5.0, -2.5, 5.0, -2.5),
    )
    wall_height: float = 2.0
    wall_thickness: float = 0.1
    terrain_roughness: float = 0.0


@dataclass(frozen=True)
class ObstacleGroup:
    """Up to ``max_count`` obstacles of one shape, placed in the obstacle zone per episode.

    ``count: curriculum`` gives ``floor(max_count * 0.1 * (1 + level))`` active obstacles at a
    curriculum level (the paper's ``n_o``); ``count: max`` always ``max_count``.
    Boxes draw their size from ``sizes`` (full side lengths x, y, z) and a yaw uniform in
    [0, pi) per episode. Cylinders have ``radius``, or with ``radii`` a radius drawn from that
    list per slot and episode.

    ``placement``: ``uniform`` (anywhere in the zone), ``grid`` (slot ``i`` in cell ``i`` of a
    ``grid = (rows, cols)`` tiling of the zone, row-major, moved by up to ``jitter`` m along
    each axis) or ``fixed`` (slot ``i`` at ``poses[i] = (x, y, yaw)``; a box takes
    ``sizes[i % len(sizes)]``).

    ``shape: mesh`` obstacles are ``mesh`` (a built-in furniture name of
    :data:`vopdata.meshes.BUILTIN`, or an OBJ/STL/PLY/GLB file relative to the recipe), scaled,
    rolled and pitched, standing on the floor; a yaw uniform in [0, 2 pi) per episode (the
    pose's with ``placement: fixed``). Their footprint in the robot's ``height_band`` is logged
    as one POLYGON row per convex piece, the pieces of one mesh sharing its ``object_id``.
    """

    name: str
    shape: str  # "cylinder", "box" or "mesh"
    dynamic: bool
    max_count: int
    radius: float = 0.0  # cylinders
    height: float = 0.0  # cylinders
    sizes: tuple[tuple[float, float, float], ...] = ()  # boxes
    count: str = "curriculum"
    radii: tuple[float, ...] = ()  # cylinders: one drawn per slot and episode
    placement: str = "uniform"
    grid: tuple[int, ...] = ()  # placement "grid": rows, cols
    jitter: float = 0.0  # placement "grid": m
    poses: tuple[tuple[float, float, float], ...] = ()  # placement "fixed": x, y (m), yaw (rad)
    mesh: str = ""  # shape "mesh": a built-in furniture name or a resolved mesh file path
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # shape "mesh": per-axis scale
    roll: float = 0.0  # shape "mesh": rad about x, applied before pitch
    pitch: float = 0.0  # shape "mesh": rad about y

    @property
    def max_radius(self) -> float:
        """The largest radius a cylinder of this group takes, m."""
        return max(self.radii) if self.radii else self.radius


@dataclass(frozen=True, init=False)
class MotionConfig:
    """How dynamic obstacles move: ``model`` names an entry of ``motion.MOTION_MODELS``.

    The flat fields are the paper's curriculum motion (§V-D), read by the ``linear`` model and
    :func:`~vopdata.collectors.sim.motion.speed_envelope`; they sit flat in a recipe's
    ``motion`` section and are recorded for every model, as they were before models took
    parameters. ``params`` holds the parameters of a model that declares them (its
    ``params_type``, from the recipe's ``motion.<model>`` section), None otherwise; they may
    also be given and read under the model's name, as the recipe spells them
    (``MotionConfig(model=m, **{m: p})``, ``scenario.motion.<model>``).
    """

    model: str = "linear"
    speed_min: float = 0.5  # v_min^obj, m/s
    speed_max: float = 1.5  # v_max^obj, m/s
    change_interval: int = 100  # control steps between stochastic updates
    change_prob_per_level: float = 0.05  # p_change = this * level
    halt_prob: float = 0.1  # a change halts the obstacle with this probability (1 - f_a)
    halt_steps: int = 100  # a halted obstacle resumes at a random velocity this many steps later
    params: Any = None

    def __init__(self, **values: Any) -> None:
        model = values.get("model", MotionConfig.model)
        if model in values:  # under the model's name; wins over ``params`` (dataclasses.replace)
            values["params"] = values.pop(model)
        names = {f.name: f.default for f in fields(MotionConfig)}
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise TypeError(f"MotionConfig: unknown field {unknown[0]!r}")
        for name, default in names.items():
            object.__setattr__(self, name, values.get(name, default))

    def __getattr__(self, name: str) -> Any:
        """``motion.<model>``: the parameters of the model in use, None for another model."""
        own = self.__dict__
        if name.startswith("__") or "params" not in own:  # copy and pickle probe half-built
            raise AttributeError(name)
        if name == own["model"]:
            return own["params"]
        if name in MOTION_MODELS:
            return None
        raise AttributeError(f"'MotionConfig' object has no attribute {name!r}")


@dataclass(frozen=True)
class CurriculumConfig:
    levels: int = 10
    initial_level: int | str = 0  # a level, or "uniform" over all levels
    promote_distance: float = 0.5  # final goal distance below this: level + 1
    demote_distance: float = 2.0  # final goal distance above this: level - 1


@dataclass(frozen=True)
class EpisodeConfig:
    duration: float = 10.0  # seconds; the episode times out after duration * control_hz steps
    goal_radius: float = 0.3  # the goal is reached within this distance (m)


@dataclass(frozen=True)
class RobotConfig:
    """A planar base: x/y slide joints and a yaw hinge driven by velocity servos.

    ``mjcf`` plugs in any MJCF file (relative to the recipe) whose body ``base_body`` becomes the
    base; ``None`` uses the built-in sphere robot (:func:`~vopdata.collectors.sim.robot.builtin_robot_xml`).
    """

    mjcf: str | None = None
    base_body: str = "base"
    radius: float = 0.35
    control_hz: float = 50.0
    substeps: int = 1
    max_speed: float = 4.5
    max_yaw_rate: float = 3.0
    max_accel: float = 4.0  # m/s^2, norm of the planar acceleration
    max_yaw_accel: float = 12.0  # rad/s^2
    # m above the floor: what the robot's body can touch; mesh obstacles' footprints are cut
    # to this band (the built-in robot is about 0.6 m tall).
    height_band: tuple[float, float] = (0.0, 0.6)


@dataclass(frozen=True)
class LidarConfig:
    beams: int = 360
    range_min: float = 0.05
    range_max: float = 10.0
    mount_height: float = 0.3
    noise_sigma: float = 0.01  # Gaussian range noise (m)
    dropout: float = 0.0  # probability that a beam returns nothing
    no_return: str = "inf"  # how a missing return is written: "inf" (schema policy) or "max"


@dataclass(frozen=True)
class DepthConfig:
    """An optional forward depth camera, ray cast like the LiDAR (the paper's 22 x 40 image).

    ``camera`` is the pinhole model and mount written into each shard (see
    :class:`~vopdata.records.DepthGeometry`); in a recipe its fields sit directly under
    ``depth:``. The default is a RealSense D435's field of view.
    """

    enabled: bool = False
    camera: DepthGeometry = DepthGeometry()


@dataclass(frozen=True)
class DriverConfig:
    """Who drives: ``basic``, a TorchScript file (``torchscript`` + path), ``module:function``
    (``callable`` + path), a policy that reads VOP-Net's prediction (``policy`` + path, with
    ``params: {predictor: FILE | gt}``), or the nearest safe velocity of a predicted region (``vo``,
    no path, ``params: {predictor: FILE | gt | baseline:static | baseline:cluster, speed,
    yaw_gain, margin_deg}``; see ``docs/closed_loop.md``). ``params`` go to the basic driver otherwise."""

    kind: str = "basic"
    path: str | None = None
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class CollectDefaults:
    envs: int = 64
    steps: int = 48
    shards: int = 4
    chain_shards: int = 4  # consecutive shards that continue one rollout (see collect.py)
    warmup_steps: int = 150  # unrecorded steps at the start of each chain


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    arena: ArenaConfig
    obstacles: tuple[ObstacleGroup, ...]
    motion: MotionConfig
    curriculum: CurriculumConfig
    episode: EpisodeConfig
    robot: RobotConfig
    lidar: LidarConfig
    driver: DriverConfig
    collect: CollectDefaults
    depth: DepthConfig = DepthConfig()

    @property
    def dt(self) -> float:
        """Control period in seconds."""
        return 1.0 / self.robot.control_hz

    @property
    def dt_ns(self) -> int:
        return int(round(1e9 / self.robot.control_hz))

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode.duration * self.robot.control_hz))

    def to_dict(self) -> dict:
        """A JSON-safe dict of every resolved field (recorded in shards and the manifest)."""
        d = asdict(self)
        d["obstacles"] = [asdict(g) for g in self.obstacles]
        # Fields added since the first recipes are left out while at their defaults, so an older
        # recipe records the same config (and so writes the same shard bytes) as it did.
        motion = d["motion"]
        params = motion.pop("params")
        if params is not None:  # under the model's name, where the recipe wrote it
            motion[self.motion.model] = params
        _drop_defaults(motion, MotionConfig, ("model",))
        _drop_defaults(d["robot"], RobotConfig, ("height_band",))
        for g in d["obstacles"]:
            _drop_defaults(g, ObstacleGroup, ("radii", "placement", "grid", "jitter", "poses",
                                              "mesh", "scale", "roll", "pitch"))  # fmt: skip
        return _jsonable(d)


def _drop_defaults(d: dict, cls, names) -> None:
    defaults = {f.name: f.default for f in fields(cls)}
    for name in names:
        if d.get(name) == defaults[name] or (d.get(name) in ((), []) and defaults[name] == ()):
            d.pop(name, None)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


# -- validation ------------------------------------------------------------------------------


class _Ctx:
    """Where we are in the file, for one-line error messages."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {path}: {msg}")


def _section(ctx: _Ctx, raw: Any, path: str, allowed: set[str]) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ctx.fail(path, f"must be a mapping, got {type(raw).__name__}")
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ctx.fail(
            f"{path}.{unknown[0]}", f"unknown field (allowed: {', '.join(sorted(allowed))})"
        )
    return raw


class Section:
    """One mapping of a recipe under validation, for a reader that lives with what it reads (a
    motion model's ``read_params``): each read takes its default from ``defaults`` and names
    the file and the field on any error.

    Attributes:
        raw: the mapping as written (unknown keys already refused; {} when left out).
        path: its dotted place in the recipe (``motion.<model>``).
        defaults: the dataclass of its fields at their defaults.
        base_dir: the recipe's folder, against which relative paths resolve.
    """

    def __init__(self, ctx: _Ctx, raw: Any, path: str, defaults: Any, base_dir: Path) -> None:
        self._ctx = ctx
        self.path = path
        self.defaults = defaults
        self.base_dir = base_dir
        self.raw = _section(ctx, raw, path, {f.name for f in fields(defaults)})

    def num(self, name: str, **kw: Any) -> Any:
        """A number (``lo``, ``hi``, ``lo_open``, ``integer`` as for every recipe field)."""
        return _num(self._ctx, self.raw, f"{self.path}.{name}", getattr(self.defaults, name), **kw)

    def vec(self, name: str, n: int, *, lo: float | None = None) -> tuple:
        """A list of ``n`` numbers, as a tuple."""
        default = getattr(self.defaults, name)
        return _vec(self._ctx, self.raw, f"{self.path}.{name}", default, n, lo=lo)

    def resolve(self, path: str) -> str:
        """A path from the recipe, relative to its folder unless absolute."""
        p = Path(path).expanduser()
        return str(p if p.is_absolute() else self.base_dir / p)

    def fail(self, name: str, msg: str) -> ScenarioError:
        """The error to raise for field ``name``: one line naming the file and the field."""
        return self._ctx.fail(f"{self.path}.{name}", msg)


def _num(ctx, raw, path, default, *, lo=None, hi=None, lo_open=False, integer=False):
    v = raw.get(path.rsplit(".", 1)[-1], default) if isinstance(raw, dict) else raw
    kind = "an integer" if integer else "a number"
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ctx.fail(path, f"must be {kind}, got {v!r}")
    if integer and not float(v).is_integer():
        raise ctx.fail(path, f"must be {kind}, got {v!r}")
    if not math.isfinite(v):
        raise ctx.fail(path, f"must be finite, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ctx.fail(path, f"must be {kind} {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ctx.fail(path, f"must be {kind} <= {hi}, got {v!r}")
    return int(v) if integer else float(v)


def _choice(ctx, raw, path, default, choices):
    v = raw.get(path.rsplit(".", 1)[-1], default)
    if v not in choices:
        raise ctx.fail(path, f"must be one of {', '.join(map(str, choices))}, got {v!r}")
    return v


def _vec(ctx, raw, path, default, n, *, lo=None):
    v = raw.get(path.rsplit(".", 1)[-1], default)
    if not isinstance(v, list | tuple) or len(v) != n:
        raise ctx.fail(path, f"must be a list of {n} numbers, got {v!r}")
    return tuple(_num(ctx, x, f"{path}[{i}]", None, lo=lo) for i, x in enumerate(v))


def _rect(ctx, raw, path, default):
    r = _vec(ctx, raw, path, default, 4)
    if not (r[0] < r[1] and r[2] < r[3]):
        raise ctx.fail(path, f"must be [x_min, x_max, y_min, y_max] with min < max, got {list(r)}")
    return r


def _arena(ctx, raw) -> ArenaConfig:
    d = ArenaConfig()
    raw = _section(ctx, raw, "arena", set(asdict(d)))
    size = _vec(ctx, raw, "arena.size", list(d.size), 2, lo=0.0)
    if min(size) <= 0:
        raise ctx.fail("arena.size", f"must be two lengths > 0, got {list(size)}")
    walls_raw = raw.get("walls", [list(w) for w in d.walls])
    if not isinstance(walls_raw, list):
        raise ctx.fail(
            "arena.walls", f"must be a list of [x0, y0, x1, y1] segments, got {walls_raw!r}"
        )
    walls = []
    for i, w in enumerate(walls_raw):
        if not isinstance(w, list | tuple) or len(w) != 4:
            raise ctx.fail(f"arena.walls[{i}]", f"must be [x0, y0, x1, y1], got {w!r}")
        seg = tuple(_num(ctx, x, f"arena.walls[{i}][{k}]", None) for k, x in enumerate(w))
        length = math.hypot(seg[2] - seg[0], seg[3] - seg[1])
        if length <= 1e-6:
            raise ctx.fail(f"arena.walls[{i}]", "has zero length")
        # The solid goes on the side away from the centre, so the centre must not be on the line.
        cross = (seg[2] - seg[0]) * (0 - seg[1]) - (seg[3] - seg[1]) * (0 - seg[0])
        if abs(cross) / length < 1e-6:
            raise ctx.fail(f"arena.walls[{i}]", "passes through the arena centre (0, 0)")
        walls.append(seg)
    rough = _num(ctx, raw, "arena.terrain_roughness", d.terrain_roughness, lo=0.0)
    if rough != 0.0:
        raise ctx.fail(
            "arena.terrain_roughness",
            "must be 0: the planar base slides at a fixed height, so floor roughness would change "
            "nothing it senses or does (see notes in collectors/sim/arena.py)",
        )
    return ArenaConfig(
        size=size,
        start_region=_rect(ctx, raw, "arena.start_region", list(d.start_region)),
        goal_region=_rect(ctx, raw, "arena.goal_region", list(d.goal_region)),
        obstacle_zone=_rect(ctx, raw, "arena.obstacle_zone", list(d.obstacle_zone)),
        walls=tuple(walls),
        wall_height=_num(ctx, raw, "arena.wall_height", d.wall_height, lo=0.0, lo_open=True),
        wall_thickness=_num(
            ctx, raw, "arena.wall_thickness", d.wall_thickness, lo=0.0, lo_open=True
        ),
        terrain_roughness=rough,
    )


_GROUP_FIELDS = {"name", "shape", "dynamic", "max_count", "radius", "height", "sizes", "count",
                 "radii", "placement", "grid", "jitter", "poses", "mesh", "scale", "roll",
                 "pitch"}  # fmt: skip
_MESH_FIELDS = ("mesh", "scale", "roll", "pitch")


def group_footprint(g: ObstacleGroup, band: tuple[float, float]):
    """The (cached) :class:`vopdata.meshes.Footprint` of a ``shape: mesh`` group."""
    from vopdata.meshes import mesh_footprint

    return mesh_footprint(g.mesh, z_lo=band[0], z_hi=band[1], scale=g.scale, roll=g.roll,
                          pitch=g.pitch)  # fmt: skip


def _mesh_group(ctx, g, p, base_dir: Path, band):
    """(mesh, scale, roll, pitch, footprint) of a ``shape: mesh`` group."""
    from vopdata.errors import MeshError
    from vopdata.meshes import BUILTIN

    for k in ("radius", "radii", "height", "sizes"):
        if k in g:
            raise ctx.fail(f"{p}.{k}", "is not for meshes; a mesh takes mesh, scale, roll, pitch")
    mesh = g.get("mesh")
    if not isinstance(mesh, str) or not mesh:
        raise ctx.fail(f"{p}.mesh", f"must be a built-in ({', '.join(BUILTIN)}) or a mesh file")
    if mesh not in BUILTIN:
        path = Path(mesh).expanduser()
        mesh = str((path if path.is_absolute() else base_dir / path).resolve())
    sc = g.get("scale", 1.0)
    if isinstance(sc, int | float) and not isinstance(sc, bool):
        scale = (_num(ctx, sc, f"{p}.scale", None, lo=0.0, lo_open=True),) * 3
    else:
        scale = _vec(ctx, g, f"{p}.scale", None, 3, lo=0.0)
        if min(scale) <= 0:
            raise ctx.fail(f"{p}.scale", f"must be a number or [x, y, z], all > 0, got {sc!r}")
    roll = _num(ctx, g, f"{p}.roll", 0.0)
    pitch = _num(ctx, g, f"{p}.pitch", 0.0)
    probe = ObstacleGroup("probe", "mesh", False, 0, mesh=mesh, scale=scale, roll=roll,
                          pitch=pitch)  # fmt: skip
    try:
        fp = group_footprint(probe, band)
    except MeshError as exc:
        raise ctx.fail(f"{p}.mesh", str(exc)) from None
    return mesh, scale, roll, pitch, fp


def _groups(ctx, raw, zone, base_dir: Path, band) -> tuple[ObstacleGroup, ...]:
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ctx.fail("obstacles", f"must be a list of obstacle groups, got {type(raw).__name__}")
    out, names = [], set()
    for i, g in enumerate(raw):
        p = f"obstacles[{i}]"
        g = _section(ctx, g, p, _GROUP_FIELDS)
        name = g.get("name", f"group{i}")
        if not isinstance(name, str) or not name or name in names:
            raise ctx.fail(f"{p}.name", f"must be a unique non-empty string, got {name!r}")
        names.add(name)
        shape = _choice(ctx, g, f"{p}.shape", None, ("cylinder", "box", "mesh"))
        if shape != "mesh":
            for k in _MESH_FIELDS:
                if k in g:
                    raise ctx.fail(f"{p}.{k}", "goes with shape: mesh")
        dyn = g.get("dynamic", False)
        if not isinstance(dyn, bool):
            raise ctx.fail(f"{p}.dynamic", f"must be true or false, got {dyn!r}")
        n = _num(ctx, g, f"{p}.max_count", None, lo=0, integer=True)
        count = _choice(ctx, g, f"{p}.count", "curriculum", ("curriculum", "max"))
        radius = height = 0.0
        sizes: tuple = ()
        radii: tuple = ()
        mesh_args: dict = {}
        if shape == "mesh":
            mesh, scale, roll, pitch, fp = _mesh_group(ctx, g, p, base_dir, band)
            mesh_args = {"mesh": mesh, "scale": scale, "roll": roll, "pitch": pitch}
            radius, height = fp.radius, fp.height  # the bounding circle, the top
            extent = 2.0 * fp.radius
        elif shape == "cylinder":
            if "sizes" in g:
                raise ctx.fail(f"{p}.sizes", "is for boxes; a cylinder takes radius and height")
            if "radii" in g:
                if "radius" in g:
                    raise ctx.fail(f"{p}.radii", "replaces radius; give one of them")
                r = g["radii"]
                if not isinstance(r, list) or not r:
                    raise ctx.fail(f"{p}.radii", f"must be a non-empty list of radii, got {r!r}")
                radii = tuple(_num(ctx, v, f"{p}.radii[{j}]", None, lo=0.0, lo_open=True)
                              for j, v in enumerate(r))  # fmt: skip
                radius = radii[0]
            else:
                radius = _num(ctx, g, f"{p}.radius", None, lo=0.0, lo_open=True)
            height = _num(ctx, g, f"{p}.height", None, lo=0.0, lo_open=True)
            extent = 2 * max(radii or (radius,))
        else:
            if "radii" in g:
                raise ctx.fail(f"{p}.radii", "is for cylinders; a box takes sizes [[x, y, z], ...]")
            for k in ("radius", "height"):
                if k in g:
                    raise ctx.fail(
                        f"{p}.{k}", "is for cylinders; a box takes sizes [[x, y, z], ...]"
                    )
            s = g.get("sizes")
            if not isinstance(s, list) or not s:
                raise ctx.fail(f"{p}.sizes", f"must be a non-empty list of [x, y, z], got {s!r}")
            sizes = tuple(_box_size(ctx, v, f"{p}.sizes[{j}]") for j, v in enumerate(s))
            extent = max(math.hypot(a, b) for a, b, _ in sizes)
        if extent >= min(zone[1] - zone[0], zone[3] - zone[2]):
            raise ctx.fail(p, f"an obstacle {extent:.2f} m across does not fit the obstacle zone")
        placement = _choice(ctx, g, f"{p}.placement", "uniform", ("uniform", "grid", "fixed"))
        grid, jitter, poses = _placement(ctx, g, p, placement, n, zone)
        out.append(ObstacleGroup(name, shape, dyn, n, radius, height, sizes, count, radii,
                                 placement, grid, jitter, poses, **mesh_args))  # fmt: skip
    return tuple(out)


def _placement(ctx, g, p, placement, n, zone):
    """(grid, jitter, poses) of a group, each checked against its placement mode."""
    for key, mode in (("grid", "grid"), ("jitter", "grid"), ("poses", "fixed")):
        if key in g and placement != mode:
            raise ctx.fail(f"{p}.{key}", f"goes with placement: {mode}, not {placement}")
    grid: tuple = ()
    jitter = 0.0
    poses: tuple = ()
    if placement == "grid":
        raw = g.get("grid")
        if not isinstance(raw, list) or len(raw) != 2:
            raise ctx.fail(f"{p}.grid", f"must be [rows, cols], got {raw!r}")
        grid = tuple(_num(ctx, v, f"{p}.grid[{k}]", None, lo=1, integer=True)
                     for k, v in enumerate(raw))  # fmt: skip
        if grid[0] * grid[1] < n:
            raise ctx.fail(f"{p}.grid", f"has {grid[0] * grid[1]} cells for {n} obstacles")
        jitter = _num(ctx, g, f"{p}.jitter", 0.0, lo=0.0)
    elif placement == "fixed":
        raw = g.get("poses")
        if not isinstance(raw, list) or len(raw) != n:
            raise ctx.fail(f"{p}.poses", f"must be a list of {n} [x, y, yaw] poses (max_count)")
        out = []
        for k, pose in enumerate(raw):
            if not isinstance(pose, list | tuple) or len(pose) != 3:
                raise ctx.fail(f"{p}.poses[{k}]", f"must be [x, y, yaw], got {pose!r}")
            x, y, yaw = (_num(ctx, v, f"{p}.poses[{k}][{j}]", None) for j, v in enumerate(pose))
            if not (zone[0] <= x <= zone[1] and zone[2] <= y <= zone[3]):
                raise ctx.fail(f"{p}.poses[{k}]", f"({x}, {y}) is outside the obstacle zone")
            out.append((x, y, yaw))
        poses = tuple(out)
    return grid, jitter, poses


def _box_size(ctx, v, path):
    if not isinstance(v, list | tuple) or len(v) != 3:
        raise ctx.fail(path, f"must be [x, y, z] full side lengths, got {v!r}")
    return tuple(_num(ctx, x, f"{path}[{k}]", None, lo=0.0, lo_open=True) for k, x in enumerate(v))


def _motion(ctx, raw, base_dir: Path) -> MotionConfig:
    d = MotionConfig()
    flat = {f.name for f in fields(MotionConfig)} - {"params"}
    sections = sorted(k for k, cls in MOTION_MODELS.items() if hasattr(cls, "params_type"))
    raw = _section(ctx, raw, "motion", flat | set(sections))
    smin = _num(ctx, raw, "motion.speed_min", d.speed_min, lo=0.0)
    smax = _num(ctx, raw, "motion.speed_max", d.speed_max, lo=0.0, lo_open=True)
    if smin > smax:
        raise ctx.fail("motion.speed_min", f"must be <= motion.speed_max ({smax}), got {smin}")
    model = _choice(ctx, raw, "motion.model", d.model, tuple(MOTION_MODELS))
    for key in sections:
        if key in raw and model != key:
            raise ctx.fail(f"motion.{key}", f"goes with motion.model: {key}, not {model}")
    cls: Any = MOTION_MODELS[model]  # its params_type / read_params, when it declares them
    params = None
    if hasattr(cls, "params_type"):  # the model reads its own section
        params = cls.read_params(Section(ctx, raw.get(model), f"motion.{model}",
                                         cls.params_type(), base_dir))  # fmt: skip
    return MotionConfig(
        model=model,
        speed_min=smin,
        speed_max=smax,
        change_interval=_num(ctx, raw, "motion.change_interval", d.change_interval, lo=1, integer=True),
        change_prob_per_level=_num(ctx, raw, "motion.change_prob_per_level", d.change_prob_per_level, lo=0.0, hi=1.0),
        halt_prob=_num(ctx, raw, "motion.halt_prob", d.halt_prob, lo=0.0, hi=1.0),
        halt_steps=_num(ctx, raw, "motion.halt_steps", d.halt_steps, lo=1, integer=True),
        params=params,
    )  # fmt: skip


def _curriculum(ctx, raw) -> CurriculumConfig:
    d = CurriculumConfig()
    raw = _section(ctx, raw, "curriculum", set(asdict(d)))
    levels = _num(ctx, raw, "curriculum.levels", d.levels, lo=1, integer=True)
    init = raw.get("initial_level", d.initial_level)
    if init != "uniform":
        init = _num(ctx, init, "curriculum.initial_level", None, lo=0, hi=levels - 1, integer=True)
    promote = _num(ctx, raw, "curriculum.promote_distance", d.promote_distance, lo=0.0)
    demote = _num(ctx, raw, "curriculum.demote_distance", d.demote_distance, lo=0.0)
    if demote < promote:
        raise ctx.fail("curriculum.demote_distance", f"must be >= promote_distance ({promote})")
    return CurriculumConfig(levels, init, promote, demote)


def _episode(ctx, raw) -> EpisodeConfig:
    d = EpisodeConfig()
    raw = _section(ctx, raw, "episode", set(asdict(d)))
    return EpisodeConfig(
        duration=_num(ctx, raw, "episode.duration", d.duration, lo=0.0, lo_open=True),
        goal_radius=_num(ctx, raw, "episode.goal_radius", d.goal_radius, lo=0.0, lo_open=True),
    )


def _robot(ctx, raw, base_dir: Path) -> RobotConfig:
    d = RobotConfig()
    raw = _section(ctx, raw, "robot", set(asdict(d)))
    mjcf = raw.get("mjcf", d.mjcf)
    if mjcf is not None:
        if not isinstance(mjcf, str):
            raise ctx.fail("robot.mjcf", f"must be a path to an MJCF file, got {mjcf!r}")
        p = Path(mjcf)
        p = p if p.is_absolute() else base_dir / p
        if not p.is_file():
            raise ctx.fail("robot.mjcf", f"no such file {p}")
        mjcf = str(p.resolve())
    base = raw.get("base_body", d.base_body)
    if not isinstance(base, str) or not base:
        raise ctx.fail("robot.base_body", f"must be a body name, got {base!r}")
    pos = dict(lo=0.0, lo_open=True)
    band = _vec(ctx, raw, "robot.height_band", list(d.height_band), 2, lo=0.0)
    if not band[0] < band[1]:
        raise ctx.fail(
            "robot.height_band", f"must be [z_lo, z_hi] with z_lo < z_hi, got {list(band)}"
        )
    return RobotConfig(
        mjcf=mjcf,
        base_body=base,
        radius=_num(ctx, raw, "robot.radius", d.radius, **pos),
        control_hz=_num(ctx, raw, "robot.control_hz", d.control_hz, **pos),
        substeps=_num(ctx, raw, "robot.substeps", d.substeps, lo=1, integer=True),
        max_speed=_num(ctx, raw, "robot.max_speed", d.max_speed, **pos),
        max_yaw_rate=_num(ctx, raw, "robot.max_yaw_rate", d.max_yaw_rate, **pos),
        max_accel=_num(ctx, raw, "robot.max_accel", d.max_accel, **pos),
        max_yaw_accel=_num(ctx, raw, "robot.max_yaw_accel", d.max_yaw_accel, **pos),
        height_band=band,
    )


def _lidar(ctx, raw) -> LidarConfig:
    d = LidarConfig()
    raw = _section(ctx, raw, "lidar", set(asdict(d)))
    rmin = _num(ctx, raw, "lidar.range_min", d.range_min, lo=0.0)
    rmax = _num(ctx, raw, "lidar.range_max", d.range_max, lo=0.0, lo_open=True)
    if rmin >= rmax:
        raise ctx.fail("lidar.range_min", f"must be < lidar.range_max ({rmax}), got {rmin}")
    return LidarConfig(
        beams=_num(ctx, raw, "lidar.beams", d.beams, lo=1, integer=True),
        range_min=rmin,
        range_max=rmax,
        mount_height=_num(ctx, raw, "lidar.mount_height", d.mount_height, lo=0.0, lo_open=True),
        noise_sigma=_num(ctx, raw, "lidar.noise_sigma", d.noise_sigma, lo=0.0),
        dropout=_num(ctx, raw, "lidar.dropout", d.dropout, lo=0.0, hi=1.0),
        no_return=_choice(ctx, raw, "lidar.no_return", d.no_return, ("inf", "max")),
    )


def _depth(ctx, raw) -> DepthConfig:
    d = DepthGeometry()
    raw = _section(ctx, raw, "depth", {"enabled", *asdict(d)})
    enabled = raw.get("enabled", False)
    if not isinstance(enabled, bool):
        raise ctx.fail("depth.enabled", f"must be true or false, got {enabled!r}")
    fov = {"lo": 0.0, "hi": 170.0, "lo_open": True}
    camera = DepthGeometry(
        rows=_num(ctx, raw, "depth.rows", d.rows, lo=1, integer=True),
        cols=_num(ctx, raw, "depth.cols", d.cols, lo=1, integer=True),
        hfov_deg=_num(ctx, raw, "depth.hfov_deg", d.hfov_deg, **fov),
        vfov_deg=_num(ctx, raw, "depth.vfov_deg", d.vfov_deg, **fov),
        mount_height=_num(ctx, raw, "depth.mount_height", d.mount_height, lo=0.0, lo_open=True),
        pitch_deg=_num(ctx, raw, "depth.pitch_deg", d.pitch_deg, lo=-90.0, hi=90.0),
        range_max=_num(ctx, raw, "depth.range_max", d.range_max, lo=0.0, lo_open=True),
    )
    return DepthConfig(enabled, camera)


def _driver(ctx, raw, base_dir: Path) -> DriverConfig:
    raw = _section(ctx, raw, "driver", {"kind", "path", "params"})
    kinds = ("basic", "torchscript", "callable", "policy", "vo")
    kind = _choice(ctx, raw, "driver.kind", "basic", kinds)
    path = raw.get("path")
    if kind in ("basic", "vo") and path is not None:
        raise ctx.fail("driver.path", f"is for torchscript and callable drivers, not {kind}")
    if kind not in ("basic", "vo"):
        if not isinstance(path, str) or not path:
            raise ctx.fail("driver.path", f"a {kind} driver needs a path, got {path!r}")
        if kind in ("torchscript", "policy"):
            p = Path(path)
            path = str((p if p.is_absolute() else base_dir / p).resolve())
        elif ":" not in path:
            raise ctx.fail("driver.path", f"must be 'module:function', got {path!r}")
    params = raw.get("params", {}) or {}
    if not isinstance(params, dict):
        raise ctx.fail("driver.params", f"must be a mapping, got {params!r}")
    if kind == "policy":
        unknown = sorted(set(params) - {"predictor"})
        if unknown:
            raise ctx.fail(f"driver.params.{unknown[0]}", "unknown field (allowed: predictor)")
        pred = params.get("predictor")
        if not isinstance(pred, str) or not pred:
            raise ctx.fail("driver.params.predictor", "a policy driver needs its VOP-Net export "
                           "(or gt, the exact region)")  # fmt: skip
        p = Path(pred)
        params = {"predictor": pred if pred == "gt" else
                  str((p if p.is_absolute() else base_dir / p).resolve())}  # fmt: skip
    if kind == "vo":
        params = _vo_params(ctx, params, base_dir)
    if kind == "basic":
        from vopdata.collectors.sim.drivers import BasicDriverParams

        allowed = set(asdict(BasicDriverParams()))
        for k, v in params.items():
            if k not in allowed:
                raise ctx.fail(
                    f"driver.params.{k}", f"unknown field (allowed: {', '.join(sorted(allowed))})"
                )
            _num(ctx, v, f"driver.params.{k}", None, lo=0.0)
        try:
            BasicDriverParams(**params)
        except ValueError as exc:
            raise ctx.fail("driver.params", str(exc)) from None
    return DriverConfig(kind, path, dict(params))


def _vo_params(ctx, params: dict, base_dir: Path) -> dict:
    """A ``vo`` driver's params, checked; a predictor file resolves against the recipe."""
    from vopdata.collectors.sim.drivers import VO_SOURCES, VODriverParams

    allowed = set(asdict(VODriverParams("gt")))
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ctx.fail(
            f"driver.params.{unknown[0]}", f"unknown field (allowed: {', '.join(sorted(allowed))})"
        )
    pred = params.get("predictor")
    if not isinstance(pred, str) or not pred:
        raise ctx.fail("driver.params.predictor", "a vo driver needs a checkpoint, an export, "
                       f"or one of {', '.join(VO_SOURCES)}")  # fmt: skip
    out = dict(params)
    if pred not in VO_SOURCES:
        if pred.startswith("baseline:"):
            raise ctx.fail("driver.params.predictor",
                           f"unknown baseline {pred!r}; known: baseline:static, baseline:cluster")  # fmt: skip
        p = Path(pred)
        out["predictor"] = str((p if p.is_absolute() else base_dir / p).resolve())
    for k in ("speed", "yaw_gain", "margin_deg"):
        if k in out:
            out[k] = _num(ctx, out[k], f"driver.params.{k}", None, lo=0.0,
                          lo_open=k != "margin_deg")  # fmt: skip
    try:
        VODriverParams(**out)
    except ValueError as exc:
        raise ctx.fail("driver.params", str(exc)) from None
    return out


def _collect(ctx, raw) -> CollectDefaults:
    d = CollectDefaults()
    raw = _section(ctx, raw, "collect", set(asdict(d)))
    return CollectDefaults(
        envs=_num(ctx, raw, "collect.envs", d.envs, lo=1, integer=True),
        steps=_num(ctx, raw, "collect.steps", d.steps, lo=1, integer=True),
        shards=_num(ctx, raw, "collect.shards", d.shards, lo=1, integer=True),
        chain_shards=_num(ctx, raw, "collect.chain_shards", d.chain_shards, lo=1, integer=True),
        warmup_steps=_num(ctx, raw, "collect.warmup_steps", d.warmup_steps, lo=0, integer=True),
    )


_TOP = {"name", "description", "arena", "obstacles", "motion", "curriculum", "episode", "robot",
        "lidar", "depth", "driver", "collect"}  # fmt: skip


def scenario_from_dict(raw: Any, source: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    """Validate a parsed recipe. ``source`` names it in errors; paths resolve against ``base_dir``."""
    ctx = _Ctx(source)
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    if not isinstance(raw, dict):
        raise ScenarioError(f"{source}: must hold a YAML mapping at the top level")
    unknown = sorted(set(raw) - _TOP)
    if unknown:
        raise ctx.fail(unknown[0], f"unknown field (allowed: {', '.join(sorted(_TOP))})")
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ctx.fail("name", f"must be a non-empty string, got {name!r}")
    arena = _arena(ctx, raw.get("arena"))
    robot = _robot(ctx, raw.get("robot"), base_dir)  # first: mesh footprints need its band
    groups = _groups(ctx, raw.get("obstacles", []), arena.obstacle_zone, base_dir,
                     robot.height_band)  # fmt: skip
    sc = Scenario(
        name=name,
        source=source,
        arena=arena,
        obstacles=groups,
        motion=_motion(ctx, raw.get("motion"), base_dir),
        curriculum=_curriculum(ctx, raw.get("curriculum")),
        episode=_episode(ctx, raw.get("episode")),
        robot=robot,
        lidar=_lidar(ctx, raw.get("lidar")),
        depth=_depth(ctx, raw.get("depth")),
        driver=_driver(ctx, raw.get("driver"), base_dir),
        collect=_collect(ctx, raw.get("collect")),
    )
    if sc.robot.radius * 2 >= min(arena.size):
        raise ctx.fail("robot.radius", "the robot does not fit the arena")
    if sc.lidar.mount_height >= min(
        [g.height for g in groups if g.shape in ("cylinder", "mesh")]
        + [s[2] for g in groups for s in g.sizes]
        + [arena.wall_height]
    ):
        raise ctx.fail(
            "lidar.mount_height",
            f"{sc.lidar.mount_height} m is not below every obstacle's top; the planar scan "
            "would miss the lower ones while their ground truth is logged",
        )
    if sc.episode_steps < 1:
        raise ctx.fail("episode.duration", "is shorter than one control step")
    return sc


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario recipe by name or path.

    Raises:
        ScenarioError: the file is missing, not YAML, or any field is invalid (one line, naming
            the file and the field).
    """
    path = resolve_scenario(name_or_path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ScenarioError(f"{path}: not valid YAML{where}") from None
    return scenario_from_dict(raw, source=str(path), base_dir=path.parent)
