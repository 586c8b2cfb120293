"""The planar robot: a base body on x/y slide joints and a yaw hinge, tracking velocity commands.

Any MJCF file with a named base body can be plugged in (``robot.mjcf`` and ``robot.base_body``
in a recipe): the base body's own joints (typically a free joint) are replaced by the planar
joints, its x/y position is zeroed (its height is kept), and the whole subtree is attached to
the arena under the name prefix ``robot/``. Every robot geom is put in the ray-excluded group and
made to collide with the arena only. Joints below the base are left as they are; nothing drives
them (this collector does not simulate legged locomotion).

The built-in robot is a sphere of radius ``robot.radius`` whose equator (the disk the labels
use) lies 0.25 m above the floor, inside the height range of every obstacle, so MuJoCo's
sphere contacts are exactly the planar disk's.

Velocity tracking: commands ``(vx, vy, wz)`` in the robot frame (x forward, y left) are clipped
to the speed limits, turned into the world frame, and followed by a reference velocity whose
change per control step is limited by ``max_accel`` (norm of the planar acceleration, m/s^2) and
``max_yaw_accel`` (rad/s^2) — the acceleration limits of a quadruped, so motion is never a
jump. Stiff velocity servos (integrated implicitly) make the joints follow the reference.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np

from vopdata.collectors.sim.scenario import RobotConfig
from vopdata.errors import ScenarioError

__all__ = [
    "PREFIX",
    "RobotHandles",
    "SERVO_RATE",
    "VelocityTracker",
    "add_robot",
    "builtin_robot_xml",
]

SERVO_RATE = 200.0  # 1/s: servo gain per unit effective mass (h * rate = 4 at 20 ms)
_JOINTS = ("robot/planar_x", "robot/planar_y", "robot/planar_yaw")
PREFIX = "robot/"


def builtin_robot_xml(radius: float) -> str:
    """The default robot: a sphere whose equator is the robot disk, plus a heading marker."""
    return f"""<mujoco model="planar_base">
  <worldbody>
    <body name="base">
      <geom name="disk" type="sphere" size="{radius}" pos="0 0 0.25" mass="15"/>
      <geom name="heading" type="box" size="0.12 0.03 0.02" pos="{0.6 * radius} 0 {0.27 + radius}"
            contype="0" conaffinity="0" mass="0.01" rgba="0.1 0.1 0.1 1"/>
    </body>
  </worldbody>
</mujoco>"""


def _per_joint(f: Callable[[str], Any]) -> tuple[int, int, int]:
    """``int(f(name))`` of the planar x, y and yaw joints, in that order."""
    x, y, yaw = (int(f(j)) for j in _JOINTS)
    return x, y, yaw


@dataclass(frozen=True)
class RobotHandles:
    """Ids of the robot in a compiled model (``bind`` fills them in)."""

    base_body: int = -1
    qpos_adr: tuple[int, int, int] = (-1, -1, -1)
    dof_adr: tuple[int, int, int] = (-1, -1, -1)
    actuators: tuple[int, int, int] = (-1, -1, -1)
    base_name: str = ""

    def bind(self, model: mujoco.MjModel) -> RobotHandles:
        """Resolve ids and set the servo gains from the effective masses of the planar dofs."""
        qadr = _per_joint(lambda j: model.jnt_qposadr[model.joint(j).id])
        dadr = _per_joint(lambda j: model.jnt_dofadr[model.joint(j).id])
        acts = _per_joint(lambda j: model.actuator(f"{j}_servo").id)
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        for a, d in zip(acts, dadr, strict=True):
            kv = SERVO_RATE * max(float(full[d, d]), 1e-6)
            model.actuator_gainprm[a, 0] = kv
            model.actuator_biasprm[a, :3] = (0.0, 0.0, -kv)
        return replace(
            self,
            base_body=int(model.body(self.base_name).id),
            qpos_adr=qadr,
            dof_adr=dadr,
            actuators=acts,
        )


def _robot_spec(cfg: RobotConfig) -> mujoco.MjSpec:
    if cfg.mjcf is None:
        return mujoco.MjSpec.from_string(builtin_robot_xml(cfg.radius))
    try:
        return mujoco.MjSpec.from_file(cfg.mjcf)
    except ValueError as exc:  # MuJoCo's parse errors
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else "unreadable"
        raise ScenarioError(f"robot.mjcf: {cfg.mjcf}: not a loadable MJCF ({msg})") from None


def add_robot(spec: mujoco.MjSpec, cfg: RobotConfig, group: int) -> RobotHandles:
    """Attach the robot of ``cfg`` to ``spec``'s world body with planar joints and servos."""
    rspec = _robot_spec(cfg)
    base = rspec.body(cfg.base_body)
    if base is None:
        names = [b.name for b in rspec.bodies if b.name][:8]
        raise ScenarioError(
            f"robot.base_body: no body {cfg.base_body!r} in {cfg.mjcf or 'the built-in robot'} "
            f"(bodies: {names})"
        )
    for j in list(base.joints):
        rspec.delete(j)
    base.pos = [0.0, 0.0, float(base.pos[2])]
    base.quat = [1.0, 0.0, 0.0, 0.0]
    frame = spec.worldbody.add_frame()
    new = frame.attach_body(base, PREFIX, "")
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    new.add_joint(name=_JOINTS[0], type=slide, axis=[1, 0, 0])
    new.add_joint(name=_JOINTS[1], type=slide, axis=[0, 1, 0])
    new.add_joint(name=_JOINTS[2], type=hinge, axis=[0, 0, 1])
    for g in new.find_all(mujoco.mjtObj.mjOBJ_GEOM):
        g.group = group
        if g.contype or g.conaffinity:
            g.contype, g.conaffinity = 1, 0
    for j in _JOINTS:
        spec.add_actuator(
            name=f"{j}_servo", target=j, trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED, gainprm=[1.0] + [0.0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0.0, 0.0, -1.0] + [0.0] * 7,
        )  # fmt: skip
    return RobotHandles(base_name=new.name)


class VelocityTracker:
    """Acceleration-limited reference velocities for ``E`` robots (vectorized).

    ``ref`` is (E, 3): world-frame vx, vy (m/s) and wz (rad/s).
    """

    def __init__(self, cfg: RobotConfig, dt: float, envs: int) -> None:
        self.cfg = cfg
        self.dt = float(dt)
        self.ref = np.zeros((envs, 3))

    def reset(self, mask: np.ndarray) -> None:
        self.ref[mask] = 0.0

    def clip_command(self, cmd: np.ndarray) -> np.ndarray:
        """Commands (E, 3) robot frame, clipped to the speed and yaw-rate limits."""
        cmd = np.nan_to_num(np.asarray(cmd, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        cmd = cmd.copy()
        sp = np.hypot(cmd[:, 0], cmd[:, 1])  # (E,)
        scale = np.minimum(1.0, self.cfg.max_speed / np.maximum(sp, 1e-12))
        cmd[:, :2] *= scale[:, None]
        np.clip(cmd[:, 2], -self.cfg.max_yaw_rate, self.cfg.max_yaw_rate, out=cmd[:, 2])
        return cmd

    def update(self, cmd: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Advance the references one control step towards clipped commands; returns ``ref``."""
        c, s = np.cos(yaw), np.sin(yaw)
        tx = c * cmd[:, 0] - s * cmd[:, 1]  # robot -> world frame
        ty = s * cmd[:, 0] + c * cmd[:, 1]
        dx, dy = tx - self.ref[:, 0], ty - self.ref[:, 1]
        step = np.hypot(dx, dy)
        lim = self.cfg.max_accel * self.dt
        k = np.minimum(1.0, lim / np.maximum(step, 1e-12))
        self.ref[:, 0] += dx * k
        self.ref[:, 1] += dy * k
        lim_w = self.cfg.max_yaw_accel * self.dt
        self.ref[:, 2] += np.clip(cmd[:, 2] - self.ref[:, 2], -lim_w, lim_w)
        return self.ref
