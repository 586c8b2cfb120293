"""Stills (PNG) and video (MP4) of an episode, drawn with OpenCV: for papers and reports.

Each frame has two square panels: the world around the robot (world frame, x right, y up,
robot-centred) and the robot's velocity space (robot frame: forward = right, left = up, m/s)
with the ground-truth safe region as filled green wedges, the prediction as translucent orange
wedges over it, the v_max ring, and the step's IoU / FS / FU when both are present.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vopdata.errors import ConfigError, OutputError, VopdataError
from vopdata.io.outputs import NativeStderr, write_bytes_atomic
from vopdata.schema import ROBOT_VX, ROBOT_VY, ROBOT_X, ROBOT_Y, ROBOT_YAW
from vopdata.viz import geometry as geo
from vopdata.viz.episode import Episode
from vopdata.viz.record import COLORS

__all__ = [
    "BACKGROUND",
    "GRID",
    "StillConfig",
    "TEXT",
    "default_fps",
    "default_still_steps",
    "render_frame",
    "still_title",
    "write_mp4",
    "write_pngs",
]

BACKGROUND = (250, 250, 250)
GRID = (228, 228, 228)
TEXT = (40, 40, 40)


def _bgr(name: str) -> tuple[int, int, int]:
    r, g, b, _ = COLORS[name]
    return (b, g, r)


@dataclass(frozen=True)
class StillConfig:
    """Frame layout.

    Attributes:
        size: panel side in pixels (the frame is ``size`` high and ``2 * size`` wide).
        world_half: half-width of the robot-centred world panel, metres.
        vo: draw each obstacle's VO outline in the velocity panel.
    """

    size: int = 640
    world_half: float = 6.0
    vo: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.size, int) or self.size < 160 or self.size % 2:
            raise ConfigError(f"StillConfig.size must be an even integer >= 160, got {self.size!r}")
        if not (np.isfinite(self.world_half) and self.world_half > 0):
            raise ConfigError(f"StillConfig.world_half must be > 0, got {self.world_half!r}")


class _Panel:
    """Maps metric coordinates (y up) to pixels of one square panel."""

    def __init__(self, size: int, center: tuple[float, float], half: float):
        self.size = size
        self.cx, self.cy = center
        self.scale = (size / 2 - 14) / half  # px per unit, a small margin for labels

    def px(self, pts) -> np.ndarray:
        p = np.asarray(pts, dtype=np.float64)
        u = self.size / 2 + (p[..., 0] - self.cx) * self.scale
        v = self.size / 2 - (p[..., 1] - self.cy) * self.scale  # y up on screen
        return np.stack([u, v], axis=-1).round().astype(np.int32)


def _grid(img, panel: _Panel, step: float, half: float) -> None:
    import cv2

    k = int(np.ceil(half / step)) + 1
    for i in range(-k, k + 1):
        x = np.floor(panel.cx / step) * step + i * step
        y = np.floor(panel.cy / step) * step + i * step
        a = panel.px([[x, panel.cy - 2 * half], [x, panel.cy + 2 * half]])
        b = panel.px([[panel.cx - 2 * half, y], [panel.cx + 2 * half, y]])
        cv2.line(img, tuple(a[0]), tuple(a[1]), GRID, 1)
        cv2.line(img, tuple(b[0]), tuple(b[1]), GRID, 1)


def _arrow(img, panel, origin, vector, color, thickness=2) -> None:
    import cv2

    if not np.isfinite(np.r_[origin, vector]).all() or np.hypot(*vector) < 1e-6:
        return
    a, b = panel.px([origin, np.asarray(origin) + np.asarray(vector)])
    cv2.arrowedLine(img, tuple(a), tuple(b), color, thickness, cv2.LINE_AA, tipLength=0.25)


def _world_panel(img, ep: Episode, i: int, cfg: StillConfig) -> None:
    import cv2

    s = cfg.size
    rb = ep.robot[i]
    center = (float(rb[ROBOT_X]), float(rb[ROBOT_Y])) if np.isfinite(rb[:2]).all() else (0.0, 0.0)
    panel = _Panel(s, center, cfg.world_half)
    _grid(img, panel, 1.0, cfg.world_half)
    path = ep.robot[: i + 1, [ROBOT_X, ROBOT_Y]]
    path = path[np.isfinite(path).all(axis=1)]
    if len(path) > 1:
        cv2.polylines(img, [panel.px(path)], False, _bgr("path"), 2, cv2.LINE_AA)
    if ep.obstacles is not None:
        ob = ep.obstacles[i : i + 1]  # (1, M, F)
        fp = None if ep.footprints is None else ep.footprints[i : i + 1]
        # Every drawn kind of vopdata.kinds.KINDS; walls first, under the obstacles.
        for shapes in sorted(geo.obstacle_shapes(ob, fp), key=lambda k: k.info.draw != "wall"):
            _draw_kind(img, panel, shapes)
        origins, vectors, _ = geo.obstacle_velocity_arrows(ob)
        for o, v in zip(origins, vectors, strict=True):
            _arrow(img, panel, o, v, _bgr("dynamic"), 2)
    pts, _ = geo.lidar_points_world(ep.scans[i : i + 1], ep.robot[i : i + 1], ep.geometry)
    uv = panel.px(pts)
    inside = (uv[:, 0] >= 2) & (uv[:, 0] < s - 2) & (uv[:, 1] >= 2) & (uv[:, 1] < s - 2)
    for du in (-1, 0, 1):  # 3x3 dots, painted directly: one cv2 call per point is slower
        for dv in (-1, 0, 1):
            img[uv[inside, 1] + dv, uv[inside, 0] + du] = _bgr("lidar")
    goal = ep.goal[i]
    if np.isfinite(goal).all():
        g = panel.px(goal)
        cv2.drawMarker(img, tuple(g), _bgr("goal"), cv2.MARKER_STAR, 18, 2, cv2.LINE_AA)
    if np.isfinite(rb[[ROBOT_X, ROBOT_Y, ROBOT_YAW]]).all():
        c = panel.px(rb[[ROBOT_X, ROBOT_Y]])
        r_px = max(int(round(ep.robot_radius * panel.scale)), 2)
        cv2.circle(img, tuple(c), r_px, _bgr("robot"), -1, cv2.LINE_AA)
        yaw = float(rb[ROBOT_YAW])
        _arrow(
            img,
            panel,
            rb[[ROBOT_X, ROBOT_Y]],
            0.8 * np.array([np.cos(yaw), np.sin(yaw)]),
            _bgr("heading"),
            3,
        )
        _arrow(img, panel, rb[[ROBOT_X, ROBOT_Y]], rb[[ROBOT_VX, ROBOT_VY]], _bgr("velocity"), 2)
    cv2.rectangle(img, (0, 0), (s - 1, s - 1), GRID, 1)
    _text(img, still_title(ep, i), (10, 22))
    _text(img, "world (x right, y up, 1 m grid)", (10, s - 12), 0.45)


def _draw_kind(img, panel: _Panel, shapes: geo.KindShapes) -> None:
    """One kind's rows, as its ``KindInfo.draw`` says (the rerun view's styles, in pixels)."""
    import cv2

    draw = shapes.info.draw
    if draw == "wall":
        for line in panel.px(shapes.strips):
            cv2.polylines(img, [line], False, _bgr("wall"), 4, cv2.LINE_AA)
        return
    colors = [_bgr("dynamic" if d else "static") for d in shapes.dynamic]
    if draw == "disk":
        for c, r, color in zip(panel.px(shapes.centers), shapes.radii, colors, strict=True):
            cv2.circle(img, tuple(c), max(int(round(r * panel.scale)), 1), color, 2, cv2.LINE_AA)
        return
    for poly, color in zip(panel.px(shapes.strips), colors, strict=True):
        cv2.polylines(img, [poly], True, color, 2, cv2.LINE_AA)


def still_title(ep, i: int) -> str:
    """The world panel's title of sample ``i``: its episode step, and that step's time.

    The time is counted from the episode's step 0 (step x control period), not from the
    first recorded sample, which may come later (episodes run on across shards)."""
    dt = float(np.median(np.diff(ep.time_ns))) / 1e9 if len(ep) > 1 else float("nan")
    step = int(ep.step[i])
    into = f"  ({step * dt:.2f} s into the episode)" if np.isfinite(dt) else ""
    return f"env {ep.env}  episode {ep.episode}  step {step}{into}"


def _text(img, text: str, org, scale: float = 0.55, color=TEXT) -> None:
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, 1, cv2.LINE_AA)


def _fill_wedges(img, panel: _Panel, labels_row: np.ndarray, color) -> None:
    import cv2

    quads = geo.wedge_polygons(labels_row)  # (K, 4, 2) m/s
    if len(quads):
        cv2.fillPoly(img, list(panel.px(quads)), color, cv2.LINE_AA)


def _velocity_panel(img, ep: Episode, i: int, cfg: StillConfig, metrics: dict | None) -> None:
    import cv2

    s = cfg.size
    vmax = ep.v_max
    panel = _Panel(s, (0.0, 0.0), 1.1 * vmax)
    for r in np.arange(1.0, vmax, 1.0):
        cv2.polylines(img, [panel.px(geo.ring(r))], True, GRID, 1, cv2.LINE_AA)
    ax = 1.1 * vmax
    for a, b in (([-ax, 0], [ax, 0]), ([0, -ax], [0, ax])):
        p = panel.px([a, b])
        cv2.line(img, tuple(p[0]), tuple(p[1]), GRID, 1)
    if cfg.vo and ep.obstacles is not None:
        strips, _ = geo.vo_outlines(
            ep.robot[i : i + 1], ep.obstacles[i : i + 1], ep.robot_radius, ep.horizon, 1.5 * vmax
        )
        for poly in panel.px(strips):
            cv2.polylines(img, [poly], False, _bgr("vo"), 1, cv2.LINE_AA)
    if ep.labels is not None and np.isfinite(ep.labels[i]).all():
        _fill_wedges(img, panel, ep.labels[i], _bgr("gt"))
    if ep.pred is not None:
        layer = img.copy()
        _fill_wedges(layer, panel, ep.pred[i], _bgr("pred"))
        alpha = 0.5 if ep.labels is not None else 0.9
        img[:] = cv2.addWeighted(layer, alpha, img, 1 - alpha, 0)
        # The predicted region's boundary (outer v_hi, inner v_lo), as the rerun view draws it.
        strips, _ = geo.region_boundaries(ep.pred[i : i + 1])  # (2, d + 1, 2) or none
        for edge in strips:
            cv2.polylines(img, [panel.px(edge)], True, (0, 100, 230), 2, cv2.LINE_AA)
    cv2.polylines(img, [panel.px(geo.ring(vmax))], True, _bgr("ring"), 2, cv2.LINE_AA)
    own = geo.robot_velocity_in_robot_frame(ep.robot[i : i + 1])[0]
    _arrow(img, panel, (0.0, 0.0), own, _bgr("robot"), 2)
    cv2.rectangle(img, (0, 0), (s - 1, s - 1), GRID, 1)
    _text(img, f"velocity space, robot frame (forward right), v_max {vmax:g} m/s", (10, 22))
    y = 46
    for name, label, show in (
        ("gt", "ground truth", ep.labels is not None),
        ("pred", "prediction", ep.pred is not None),
    ):
        if show:
            cv2.rectangle(img, (10, y - 11), (24, y + 1), _bgr(name), -1)
            _text(img, label, (30, y))
            y += 20
    if metrics:
        _text(img, "  ".join(f"{k.upper()} {v:.3f}" for k, v in metrics.items()), (10, s - 12))


def render_frame(
    ep: Episode, i: int, config: StillConfig | None = None, metrics=None
) -> np.ndarray:
    """Draw sample ``i`` of the episode.

    Args:
        ep: the episode.
        i: row within the episode (not the step number).
        config: layout; defaults to :class:`StillConfig`.
        metrics: optional ``{"iou": ..., "fs": ..., "fu": ...}`` printed in the velocity panel.

    Returns:
        (size, 2 * size, 3) uint8 BGR image.
    """
    cfg = config or StillConfig()
    # Each panel is drawn on its own image, so nothing drawn in one spills into the other.
    world = np.empty((cfg.size, cfg.size, 3), np.uint8)
    world[:] = np.asarray(BACKGROUND, np.uint8)
    velocity = world.copy()
    _world_panel(world, ep, i, cfg)
    _velocity_panel(velocity, ep, i, cfg, metrics)
    return np.hstack([world, velocity])  # (size, 2 * size, 3)


def _metrics_by_row(ep: Episode) -> dict[int, dict[str, float]]:
    from vopdata.viz.record import step_metrics

    rows, m = step_metrics(ep)
    return {int(r): {k: float(m[k][j]) for k in ("iou", "fs", "fu")} for j, r in enumerate(rows)}


def default_still_steps(ep: Episode, count: int = 3) -> list[int]:
    """``count`` steps spread evenly over the episode (first, ..., last)."""
    idx = np.unique(np.linspace(0, len(ep) - 1, count).round().astype(int))
    return [int(ep.step[i]) for i in idx]


def write_pngs(ep: Episode, out_dir, steps=None, config: StillConfig | None = None) -> list[Path]:
    """Write one PNG per step (default :func:`default_still_steps`); returns the paths.

    Raises:
        ConfigError: a step is not in the episode.
    """
    import cv2

    steps = default_still_steps(ep) if steps is None else list(steps)
    row_of = {int(s): i for i, s in enumerate(ep.step)}
    missing = [s for s in steps if s not in row_of]
    if missing:
        raise ConfigError(
            f"--png-steps: steps {', '.join(map(str, missing))} not in the selection (steps "
            f"{int(ep.step.min())}.."
            f"{int(ep.step.max())})"
        )
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = _metrics_by_row(ep)
    paths = []
    for s in steps:
        i = row_of[s]
        path = out_dir / f"env{ep.env}_ep{ep.episode}_step{s:05d}.png"
        ok, png = cv2.imencode(".png", render_frame(ep, i, config, metrics.get(i)))
        if not ok:
            raise VopdataError(f"{path}: OpenCV could not encode the PNG")
        paths.append(write_bytes_atomic(path, png.tobytes()))
    return paths


def default_fps(ep: Episode) -> float:
    """Real-time frame rate from the median sample spacing, clipped to 1..60 fps."""
    if len(ep) < 2:
        return 10.0
    dt = float(np.median(np.diff(ep.time_ns))) / 1e9
    return float(np.clip(1.0 / dt, 1.0, 60.0)) if dt > 0 else 10.0


def write_mp4(
    ep: Episode, path, *, fps: float | None = None, config: StillConfig | None = None
) -> Path:
    """Write the whole selection as an MP4 (OpenCV ``mp4v``), atomically.

    Raises:
        VopdataError: OpenCV cannot open an MP4 writer here.
    """
    import cv2

    cfg = config or StillConfig()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.mp4")
    fps = default_fps(ep) if fps is None else float(fps)
    fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]  # not in cv2's stubs
    writer = cv2.VideoWriter(str(tmp), fourcc, fps, (2 * cfg.size, cfg.size))
    try:
        if not writer.isOpened():
            raise VopdataError(f"{path}: OpenCV could not open an mp4v video writer")
        metrics = _metrics_by_row(ep)
        for i in range(len(ep)):
            writer.write(render_frame(ep, i, cfg, metrics.get(i)))
        writer.release()
        # OpenCV drops write errors (a full disk): read the file back before it takes the name.
        quiet = NativeStderr().__enter__()  # ffmpeg's own complaint about a cut file
        try:
            cap = cv2.VideoCapture(str(tmp))
            frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            cap.release()
        finally:
            quiet.release(replay=False)
        if frames != len(ep):
            raise OutputError(f"{path}: the video could not be written completely ({frames} of "
                              f"{len(ep)} frames readable); free some space or choose another "
                              "location")  # fmt: skip
        os.replace(tmp, path)
    finally:
        writer.release()
        if tmp.exists():
            tmp.unlink()
    return path
