"""The MuJoCo model of an arena: walls, obstacle slots and a planar robot.

One compiled model serves every env of a shard through :class:`mujoco.batch.Batch`; envs differ
in their state (robot joints, obstacle mocap poses) and run on cached copies of the model that
differ only in geom sizes and visibility (:class:`ModelVariants`).

Layout:

* **walls** are static boxes of the world body. A wall is the segment ``(x0, y0, x1, y1)`` of the
  recipe; its box lies entirely on the side away from the arena centre, so its inner face is
  exactly the logged SEGMENT. Contacts use the box; rays see a plane rectangle on that face
  (one-sided: from outside the arena it is transparent), which is exact from inside the arena
  and much cheaper to intersect;
* **obstacle slots**: one mocap body per possible obstacle (``sum(max_count)`` of the recipe's
  groups), each with one cylinder or box geom. Obstacles are kinematic: their poses come from
  the motion model in :mod:`vopdata.collectors.sim.obstacles`; an inactive slot is parked far
  below the floor. Box slots are compiled at the largest size of their group, so the compiled
  bounding volumes cover every size the slot takes per episode;
* **mesh slots** (``shape: mesh``): a mocap body whose ray-visible mesh geom is the real,
  concave mesh and whose contacts go through contact-only convex prisms of its footprint
  pieces (MuJoCo collides with a mesh's convex hull), the walls' visible/contact split;
* **robot**: a base body with x/y slide joints and a yaw hinge, driven by velocity servos (see
  :mod:`vopdata.collectors.sim.robot`);
* **floor**: only with the optional depth camera, a plane at z = 0 that only its rays see
  (``DEPTH_ONLY_GROUP``); nothing else needs a floor.

Contacts: obstacle and wall geoms have ``contype=0, conaffinity=1`` and robot geoms
``contype=1, conaffinity=0``, so the only contacts MuJoCo makes are robot-vs-arena ones and
``ncon > 0`` is a collision. Rays ignore the robot through geom group 5.

Terrain roughness is not modelled: the base slides at a fixed height with its LiDAR at a fixed
mount height, so a rough floor would change neither what it senses nor how it moves; it only
matters for legged robots, whose locomotion this collector does not simulate.
"""

from __future__ import annotations

import copy
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import mujoco
import numpy as np

from vopdata.collectors.sim.robot import RobotHandles, add_robot
from vopdata.collectors.sim.scenario import Scenario
from vopdata.schema import ObstacleKind

__all__ = [
    "SHAPE_KINDS",
    "ROBOT_GROUP",
    "CONTACT_ONLY_GROUP",
    "DEPTH_ONLY_GROUP",
    "ARENA_GROUP",
    "PARK_Z",
    "RAY_GEOMGROUP",
    "DEPTH_GEOMGROUP",
    "SlotLayout",
    "ArenaModel",
    "ModelVariants",
    "slot_layout",
    "build_arena",
]

# The obstacle kind each recipe ``shape`` is logged (and labelled) as; a mesh is one POLYGON
# row per convex piece of its footprint, all naming the mesh's slot as their object.
SHAPE_KINDS = {"cylinder": ObstacleKind.CIRCLE, "box": ObstacleKind.BOX,
               "mesh": ObstacleKind.POLYGON}  # fmt: skip

ROBOT_GROUP = 5  # geom group of every robot geom; excluded from LiDAR rays
CONTACT_ONLY_GROUP = 4  # solids that collide but that rays ignore (walls: rays see their faces)
DEPTH_ONLY_GROUP = 3  # seen by the depth camera only: the floor, which the planar LiDAR never meets
ARENA_GROUP = 0
PARK_Z = -100.0  # where inactive obstacle slots wait: far below every ray and contact

#: geom group filter for LiDAR rays: every group but the robot's, contact-only and depth-only.
RAY_GEOMGROUP = np.array(
    [0 if g in (ROBOT_GROUP, CONTACT_ONLY_GROUP, DEPTH_ONLY_GROUP) else 1 for g in range(6)],
    dtype=np.uint8,
)
#: geom group filter for depth-camera rays: the LiDAR's and the floor.
DEPTH_GEOMGROUP = np.array(
    [0 if g in (ROBOT_GROUP, CONTACT_ONLY_GROUP) else 1 for g in range(6)], dtype=np.uint8
)


@dataclass(frozen=True)
class SlotLayout:
    """Static description of the obstacle slots and walls (rows of the logged obstacle array).

    Row ``i < slots`` is obstacle slot ``i``; rows ``slots + k`` are the walls. A mesh slot's
    first footprint piece is its slot row; its further pieces follow the walls, in slot order
    (``extra_slot``, ``extra_piece``), so scenes without meshes keep their rows.
    """

    group: np.ndarray  # (S,) index into scenario.obstacles
    kind: np.ndarray  # (S,) int8 ObstacleKind of each slot's logged rows (SHAPE_KINDS)
    dynamic: np.ndarray  # (S,) bool
    radius: np.ndarray  # (S,) cylinder radius (0 for boxes; meshes: the footprint's bound)
    height: np.ndarray  # (S,) cylinder height (0 for boxes; meshes: the mesh top)
    walls: np.ndarray  # (W, 4) x0, y0, x1, y1
    # Per slot, its footprint's convex pieces ((k, 2) ccw, body frame); () unless a mesh.
    pieces: tuple = ()
    extra_slot: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (X,) slot
    extra_piece: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (X,) >= 1

    @property
    def slots(self) -> int:
        return int(self.group.shape[0])

    @property
    def is_mesh(self) -> np.ndarray:
        """(S,) bool: mesh slots."""
        return self.kind == ObstacleKind.POLYGON

    @property
    def rows(self) -> int:
        """Logged obstacle rows: slots, walls, then the mesh slots' further pieces."""
        return self.slots + self.walls.shape[0] + int(self.extra_slot.shape[0])

    @property
    def is_box(self) -> np.ndarray:
        """(S,) bool: box slots (the rest are cylinders)."""
        return self.kind == ObstacleKind.BOX


@dataclass(frozen=True)
class ArenaModel:
    """A compiled arena and the ids the env needs."""

    model: mujoco.MjModel
    layout: SlotLayout
    robot: RobotHandles
    slot_mocap: np.ndarray  # (S,) mocap index of each slot
    slot_geom: np.ndarray  # (S,) geom id of each slot
    wall_geom: np.ndarray  # (W,) geom id of each wall's ray-visible face
    geom_row: np.ndarray  # (ngeom,) obstacle row of a geom, -1 for robot geoms


class ModelVariants:
    """Per-episode copies of the arena model, one per (active slots, box sizes) combination.

    MuJoCo's batch runs each simulation on a model of its own (``Batch.set_models``) at full
    speed, whereas per-simulation fields (``Batch.expand``) slow its ray casts about threefold.
    So each env runs on a cached copy of the base model in which inactive slots are invisible
    (alpha 0: ``mj_ray`` skips them before any geometry) and box slots have this episode's
    size. ``key[s]`` is -1 for an inactive slot, else the index of its size in its group's
    ``sizes`` (0 for cylinders). Copies share nothing mutable with the base model.
    """

    def __init__(self, arena: ArenaModel, scenario: Scenario) -> None:
        self.arena = arena
        self._sizes = [np.array(g.sizes, dtype=np.float64) for g in scenario.obstacles]
        self._radii = [np.array(g.radii, dtype=np.float64) for g in scenario.obstacles]
        self._cache: OrderedDict[bytes, mujoco.MjModel] = OrderedDict()
        # Random radii or sizes per slot make most keys new: keep the cache bounded. Envs hold
        # their current model themselves, so an evicted one stays valid while in use.
        self.max_cached = 4096

    def get(self, key: np.ndarray) -> mujoco.MjModel:
        k = np.asarray(key, dtype=np.int8).tobytes()
        m = self._cache.get(k)
        if m is not None:
            self._cache.move_to_end(k)
        else:
            a = self.arena
            m = copy.copy(a.model)
            for s, choice in enumerate(np.asarray(key).tolist()):
                g = a.slot_geom[s]
                if choice < 0:
                    m.geom_rgba[g, 3] = 0.0
                elif a.layout.is_box[s]:
                    m.geom_size[g] = 0.5 * self._sizes[a.layout.group[s]][choice]
                elif len(self._radii[a.layout.group[s]]):
                    m.geom_size[g, 0] = self._radii[a.layout.group[s]][choice]
            self._cache[k] = m
            if len(self._cache) > self.max_cached:
                self._cache.popitem(last=False)
        return m


def slot_layout(scenario: Scenario) -> SlotLayout:
    from vopdata.collectors.sim.scenario import group_footprint

    group: list[int]
    group, kind, dyn, rad, hgt, pieces = [], [], [], [], [], []
    extra_slot, extra_piece = [], []
    for gi, g in enumerate(scenario.obstacles):
        fp = group_footprint(g, scenario.robot.height_band) if g.shape == "mesh" else None
        for _ in range(g.max_count):
            if fp is not None:
                extra_slot += [len(group)] * (len(fp.pieces) - 1)
                extra_piece += list(range(1, len(fp.pieces)))
            group.append(gi)
            kind.append(SHAPE_KINDS[g.shape])
            dyn.append(g.dynamic)
            rad.append(g.radius)
            hgt.append(g.height)
            pieces.append(fp.pieces if fp is not None else ())
    walls = np.array(scenario.arena.walls, dtype=np.float64).reshape(-1, 4)
    return SlotLayout(
        group=np.array(group, dtype=np.int64),
        kind=np.array(kind, dtype=np.int8),
        dynamic=np.array(dyn, dtype=bool),
        radius=np.array(rad, dtype=np.float64),
        height=np.array(hgt, dtype=np.float64),
        walls=walls,
        pieces=tuple(pieces),
        extra_slot=np.array(extra_slot, dtype=np.int64),
        extra_piece=np.array(extra_piece, dtype=np.int64),
    )


def _add_mesh_assets(spec, scenario: Scenario) -> dict[int, tuple[str, list[str]]]:
    """Per mesh group: its ray-visible mesh asset and one convex prism asset per footprint piece.

    The visible mesh is the placed one (scaled, rolled, pitched, on the floor) in the body frame
    of its slots; MuJoCo recentres a mesh on its inertial frame and compiles the geom's pose to
    match, so the mesh stays where its vertices say in the body frame, as the footprint does.
    MuJoCo collides with a mesh's convex hull, so contacts go through the pieces' prisms
    (floor to the band's top, or the mesh's if lower); rays see the real, concave mesh.
    """
    from vopdata.collectors.sim.scenario import group_footprint
    from vopdata.meshes import BUILTIN, builtin_mesh, load_mesh
    from vopdata.meshes.footprint import placed

    out = {}
    z_hi = scenario.robot.height_band[1]
    for gi, g in enumerate(scenario.obstacles):
        if g.shape != "mesh" or g.max_count == 0:
            continue
        fp = group_footprint(g, scenario.robot.height_band)
        src = builtin_mesh(g.mesh) if g.mesh in BUILTIN else load_mesh(g.mesh)
        m = placed(src, g.scale, g.roll, g.pitch)
        spec.add_mesh(
            name=f"mesh{gi}", uservert=m.vertices.ravel().tolist(),
            userface=m.faces.ravel().tolist(), inertia=mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL,
        )  # fmt: skip
        top = min(fp.height, z_hi)
        names = []
        for k, piece in enumerate(fp.pieces):
            prism = np.concatenate(
                [np.c_[piece, np.zeros(len(piece))], np.c_[piece, np.full(len(piece), top)]]
            )
            spec.add_mesh(name=f"mesh{gi}_piece{k}", uservert=prism.ravel().tolist())
            names.append(f"mesh{gi}_piece{k}")
        out[gi] = (f"mesh{gi}", names)
    return out


def _wall_box(seg, thickness: float, height: float):
    """Centre, yaw and half sizes of the box whose inner face is ``seg``, away from (0, 0)."""
    x0, y0, x1, y1 = seg
    length = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    nx, ny = -uy, ux  # left normal
    mx, my = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    if nx * (0 - mx) + ny * (0 - my) > 0:  # the normal points at the centre: flip it outwards
        nx, ny = -nx, -ny
    c = (mx + nx * 0.5 * thickness, my + ny * 0.5 * thickness, 0.5 * height)
    face = (mx, my, -nx, -ny)  # centre of the inner face and its normal, pointing inwards
    return c, math.atan2(uy, ux), (0.5 * length, 0.5 * thickness, 0.5 * height), face


def _face_quat(nx: float, ny: float) -> list[float]:
    """MuJoCo quaternion (w, x, y, z) of a wall face: local x along the wall, local y up, local z
    the inward normal ``(nx, ny, 0)``, so that the plane's size is (half length, half height).

    (A plain ``zaxis`` turns the plane by the shortest arc, which for a wall along y puts the
    plane's length upright: the LiDAR then saw only its middle metre.)
    """
    # Columns of the rotation: x (along the wall, x cross up = normal), y = up, z = normal.
    mat = np.array([[-ny, 0.0, nx], [nx, 0.0, ny], [0.0, 1.0, 0.0]], dtype=np.float64)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.ravel())
    return quat.tolist()


def _zquat(yaw: float) -> list[float]:
    """MuJoCo quaternion (w, x, y, z) of a rotation by ``yaw`` about +z."""
    return [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]


def build_arena(scenario: Scenario) -> ArenaModel:
    """Compile the scenario's arena with its robot into one MuJoCo model."""
    sc = scenario
    spec = mujoco.MjSpec()
    spec.modelname = f"vopdata_{sc.name}"
    spec.option.timestep = sc.dt / sc.robot.substeps
    spec.option.gravity = [0.0, 0.0, 0.0]  # planar base: nothing falls
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # stiff velocity servos
    world = spec.worldbody
    layout = slot_layout(sc)

    for k, seg in enumerate(layout.walls):
        c, yaw, half, face = _wall_box(seg, sc.arena.wall_thickness, sc.arena.wall_height)
        # The solid box collides; the LiDAR sees the wall's inner face as a plane rectangle,
        # which MuJoCo intersects several times faster than a box.
        world.add_geom(
            name=f"wall{k}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), pos=list(c),
            quat=_zquat(yaw), contype=0, conaffinity=1, group=CONTACT_ONLY_GROUP,
            rgba=[0.6, 0.6, 0.65, 1.0],
        )  # fmt: skip
        world.add_geom(
            name=f"wall{k}_face", type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[half[0], half[2], 0.1], pos=[face[0], face[1], half[2]],
            quat=_face_quat(face[2], face[3]), contype=0, conaffinity=0, group=ARENA_GROUP,
            rgba=[0.6, 0.6, 0.65, 1.0],
        )  # fmt: skip

    if sc.depth.enabled:
        # Only with the camera on: every geom costs each LiDAR ray a check, even an excluded one.
        world.add_geom(
            name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.1],
            contype=0, conaffinity=0, group=DEPTH_ONLY_GROUP, rgba=[0.8, 0.8, 0.8, 1.0],
        )  # fmt: skip

    meshes = _add_mesh_assets(spec, sc)
    for i in range(layout.slots):
        g = sc.obstacles[layout.group[i]]
        body = world.add_body(name=f"obstacle{i}", mocap=True, pos=[0.0, 0.0, PARK_Z])
        if g.shape == "mesh":
            visible, pieces = meshes[int(layout.group[i])]
            body.add_geom(
                name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=visible,
                contype=0, conaffinity=0, group=ARENA_GROUP,
                rgba=[0.85, 0.35, 0.2, 1.0] if g.dynamic else [0.55, 0.45, 0.35, 1.0],
            )  # fmt: skip
            for k, piece in enumerate(pieces):
                body.add_geom(
                    name=f"obstacle{i}_piece{k}", type=mujoco.mjtGeom.mjGEOM_MESH,
                    meshname=piece, contype=0, conaffinity=1, group=CONTACT_ONLY_GROUP,
                    rgba=[0.55, 0.45, 0.35, 0.3],
                )  # fmt: skip
        elif g.shape == "cylinder":
            body.add_geom(
                name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[g.max_radius, 0.5 * g.height, 0.0], contype=0, conaffinity=1,
                group=ARENA_GROUP, rgba=[0.85, 0.35, 0.2, 1.0] if g.dynamic else [0.3, 0.3, 0.8, 1.0],
            )  # fmt: skip
        else:
            big = np.max(np.array(g.sizes), axis=0)  # the largest extent per axis
            body.add_geom(
                name=f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(0.5 * big),
                contype=0, conaffinity=1, group=ARENA_GROUP, rgba=[0.4, 0.6, 0.3, 1.0],
            )  # fmt: skip

    robot = add_robot(spec, sc.robot, ROBOT_GROUP)
    model = spec.compile()
    robot = robot.bind(model)

    slot_mocap = np.array([model.body_mocapid[model.body(f"obstacle{i}").id] for i in range(layout.slots)], dtype=np.int64)  # fmt: skip
    slot_geom = np.array(
        [model.geom(f"obstacle{i}").id for i in range(layout.slots)], dtype=np.int64
    )
    wall_geom = np.array(
        [model.geom(f"wall{k}_face").id for k in range(len(layout.walls))], dtype=np.int64
    )
    geom_row = np.full(model.ngeom, -1, dtype=np.int64)
    geom_row[slot_geom] = np.arange(layout.slots)
    geom_row[wall_geom] = layout.slots + np.arange(len(wall_geom))
    return ArenaModel(model, layout, robot, slot_mocap, slot_geom, wall_geom, geom_row)
