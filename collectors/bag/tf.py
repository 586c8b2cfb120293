"""The sensor's mount on the robot, from a bag's ``/tf`` and ``/tf_static``.

Both ``tf2_msgs/msg/TFMessage`` and the legacy ROS 1 ``tf/msg/tfMessage`` (the same
``geometry_msgs/TransformStamped[] transforms``) are read. The transforms form a tree; the chain
from the base frame to the scan's frame is composed from the first transform seen of each edge:
the mount is taken as fixed (an edge whose later transforms move it by more than
``MOUNT_TOLERANCE_M`` / ``_RAD`` is counted in the provenance). Quaternions are ROS order x, y, z, w.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from vopdata.collectors.bag.cloud import quaternion_matrices

__all__ = ["TF_TYPES", "Mount", "read_mount"]

TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
MOUNT_TOLERANCE_M = 1e-3
MOUNT_TOLERANCE_RAD = 1e-3


class Mount:
    """A rigid transform: ``p_base = rotation @ p_sensor + translation`` (m, rad)."""

    def __init__(self, rotation: np.ndarray, translation: np.ndarray) -> None:
        self.rotation = np.asarray(rotation, np.float64)
        self.translation = np.asarray(translation, np.float64)

    @property
    def yaw(self) -> float:
        """The sensor's heading in the base frame, rad."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))

    def inverse(self) -> Mount:
        return Mount(self.rotation.T, -self.rotation.T @ self.translation)

    def __matmul__(self, other: Mount) -> Mount:
        return Mount(self.rotation @ other.rotation,
                     self.rotation @ other.translation + self.translation)  # fmt: skip

    def to_dict(self) -> dict:
        return {"translation_m": self.translation.round(6).tolist(),
                "yaw_rad": round(self.yaw, 6)}  # fmt: skip


def read_mount(reader, conns, base: str, sensor: str) -> tuple[Mount | None, dict]:
    """The mount of ``sensor`` in ``base`` from the tf messages of ``conns``.

    Returns:
        ``(mount, info)``: None when no chain links the two frames; ``info`` names the frames
        seen and counts the edges whose transform moved after its first message.
    """
    edges: dict[tuple[str, str], Mount] = {}
    moved: set[tuple[str, str]] = set()
    for conn, _, data in reader.messages(connections=conns):
        for tr in reader.deserialize(data, conn.msgtype).transforms:
            key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
            q, p = tr.transform.rotation, tr.transform.translation
            m = Mount(quaternion_matrices([q.x, q.y, q.z, q.w])[0], np.array([p.x, p.y, p.z]))
            first = edges.setdefault(key, m)
            if first is not m and key not in moved:
                d = np.abs(first.translation - m.translation).max()
                a = np.abs(first.rotation - m.rotation).max()
                if d > MOUNT_TOLERANCE_M or a > MOUNT_TOLERANCE_RAD:
                    moved.add(key)
    graph: dict[str, list[tuple[str, Mount]]] = {}
    for (parent, child), m in edges.items():  # m: p_parent = m @ p_child
        graph.setdefault(parent, []).append((child, m))
        graph.setdefault(child, []).append((parent, m.inverse()))
    frames = sorted(graph)
    info = {"frames": frames, "moving_edges": sorted(f"{a}->{b}" for a, b in moved)}
    # Breadth-first from the base: mount[f] maps frame f's points into the base frame.
    mount = {base: Mount(np.eye(3), np.zeros(3))}
    todo = deque([base])
    while todo:
        f = todo.popleft()
        for g, m in graph.get(f, []):
            if g not in mount:
                mount[g] = mount[f] @ m
                todo.append(g)
    return mount.get(sensor), info
