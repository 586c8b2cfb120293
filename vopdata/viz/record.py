"""Build the rerun recording of one episode: world view, velocity space, scalars, blueprint.

Entity paths (all 2D; ``world`` and ``velocity`` carry a static 180-degree rotation about x so
rerun's y-down 2D views show y up, while the logged values stay in their true frames):

=============================  ==============  ============================================
path                           archetype       content
=============================  ==============  ============================================
world/robot/body               Ellipses2D      robot disk (label robot radius), world frame
world/robot/heading            Arrows2D        heading, 0.8 m
world/robot/velocity           Arrows2D        world-frame velocity (1 s of motion)
world/robot/path               LineStrips2D    whole trajectory (static)
world/goal                     Points2D        goal
world/lidar                    Points2D        valid returns in the world frame
world/obstacles/circles        Ellipses2D      CIRCLE obstacles (red moving, grey static)
world/obstacles/boxes          LineStrips2D    BOX obstacles, closed outlines
world/obstacles/polygons       LineStrips2D    POLYGON obstacles (mesh pieces), closed outlines;
                                               an object's pieces in a row, labelled once
world/walls                    LineStrips2D    SEGMENT obstacles
world/obstacles/velocity       Arrows2D        moving obstacles' velocities, one per object
velocity/gt                    LineStrips2D    ground truth: one radial v_lo..v_hi segment
                                               per non-empty direction (robot frame, m/s)
velocity/gt/boundary           LineStrips2D    its outer (v_hi) and inner (v_lo) boundary
velocity/pred[/boundary]       LineStrips2D    prediction, same layout
velocity/vo                    LineStrips2D    each obstacle's VO outline (``vo=True``)
velocity/robot                 Arrows2D        robot velocity in its own frame
velocity/v_max                 LineStrips2D    the v_max ring (static)
metrics/{iou,fs,fu,mse}        Scalars         per step, :mod:`vopdata.labels.metrics`
state/speed                    Scalars         robot speed, m/s
state/nearest_obstacle         Scalars         robot centre to nearest obstacle surface, m
=============================  ==============  ============================================

The obstacle layers are those of :data:`vopdata.kinds.KINDS`: one per kind that is drawn, at
its ``KindInfo.layer``, an ``Ellipses2D`` for ``draw="disk"`` and ``LineStrips2D`` otherwise.

Timelines: ``step`` (sequence, step within the episode) and ``time`` (the sample's log time:
a duration from 0 for sim data, a timestamp for bag data, i.e. when it is after 1973).
Temporal data is sent column-wise with ``send_columns`` (one call per entity).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from vopdata.io.outputs import write_bytes_atomic
from vopdata.kinds import KINDS, KindInfo
from vopdata.labels.metrics import per_sample_metrics
from vopdata.schema import ROBOT_VX, ROBOT_VY, ROBOT_X, ROBOT_Y, ROBOT_YAW
from vopdata.viz import geometry as geo
from vopdata.viz.episode import Episode, describe

__all__ = [
    "APPLICATION_ID",
    "COLORS",
    "Layer",
    "RecordResult",
    "TIMELINE_STEP",
    "TIMELINE_TIME",
    "build_blueprint",
    "build_layers",
    "record_episode",
    "send_layers",
    "static_entities",
    "step_metrics",
    "world_bounds",
]

APPLICATION_ID = "vopdata_viz"
TIMELINE_STEP = "step"
TIMELINE_TIME = "time"
# Log times after this (ns since the epoch, 1973) are wall-clock bag times, else sim durations.
_TIMESTAMP_AFTER_NS = 10**17

# RGBA colours, shared with the stills (as BGR there).
COLORS = {
    "robot": (52, 120, 246, 255),
    "heading": (20, 60, 180, 255),
    "velocity": (0, 170, 255, 255),
    "path": (120, 160, 230, 255),
    "goal": (220, 40, 200, 255),
    "lidar": (230, 180, 0, 255),
    "dynamic": (230, 60, 50, 255),
    "static": (130, 130, 130, 255),
    "wall": (70, 70, 70, 255),
    "gt": (46, 180, 90, 255),
    "pred": (255, 140, 0, 255),
    "pred_fill": (255, 140, 0, 170),
    "vo": (200, 60, 60, 255),
    "ring": (110, 110, 110, 255),
    "iou": (46, 180, 90, 255),
    "fs": (230, 60, 50, 255),
    "fu": (52, 120, 246, 255),
    "mse": (150, 80, 200, 255),
    "speed": (0, 170, 255, 255),
    "nearest_obstacle": (230, 60, 50, 255),
}


class _Archetype(Protocol):
    """A rerun archetype class (``rr.Points2D``, ...) as a layer uses it: called on one row's
    fields (the per-row baseline) or turned into columns; each has its own keywords."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any: ...

    def columns(self, *args: Any, **kwargs: Any) -> Any: ...


@dataclass
class Layer:
    """One temporal entity: per-instance fields, ``lengths`` instances per row.

    Attributes:
        entity: entity path.
        archetype: the rerun archetype class (``rr.Points2D``, ...).
        fields: archetype field -> (K, ...) per-instance array (K = lengths.sum()).
        lengths: (r,) instances per row; None for one scalar per row (``rr.Scalars``).
        rows: (r,) episode rows the layer's rows belong to (default: all rows).
    """

    entity: str
    archetype: _Archetype
    fields: dict[str, np.ndarray]
    lengths: np.ndarray | None = None
    rows: np.ndarray | None = None


@dataclass(frozen=True)
class RecordResult:
    """What :func:`record_episode` wrote."""

    path: Path
    bytes: int
    seconds: float
    entities: tuple[str, ...] = field(default_factory=tuple)


def _ones_where(ok: npt.ArrayLike) -> np.ndarray:
    return np.asarray(ok, np.int64)


def _rgba(name: str) -> np.ndarray:
    return np.asarray(COLORS[name], np.uint8)


def _is_bag_time(ep: Episode) -> bool:
    return bool(len(ep)) and int(ep.time_ns[0]) > _TIMESTAMP_AFTER_NS


def step_metrics(ep: Episode) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Per-step IoU, FS, FU, MSE of prediction vs ground truth.

    Returns:
        ``(rows, {"iou": (r,), "fs": ..., "fu": ..., "mse": ...})`` over the rows whose label
        is finite; empty when there is no ground truth or no prediction.
    """
    names = ("iou", "fs", "fu", "mse")
    if not ep.metrics_ok:
        return np.zeros(0, np.int64), {k: np.zeros(0) for k in names}
    assert ep.labels is not None and ep.pred is not None  # metrics_ok says both are there
    rows = np.flatnonzero(np.isfinite(ep.labels).all(axis=(1, 2)))
    return rows, per_sample_metrics(ep.pred[rows], ep.labels[rows])


def _kind_layer(shapes: geo.KindShapes) -> Layer:
    """The world-view layer of one kind (``KindInfo.layer``), drawn as its ``draw`` says."""
    rr, info = _rr(), shapes.info
    layer = info.layer
    assert layer is not None  # a drawn kind has one (KindInfo.__post_init__)
    colors = np.where(shapes.dynamic[:, None], _rgba("dynamic"), _rgba("static")).astype(np.uint8)
    if info.draw == "disk":
        fields = {"centers": shapes.centers, "half_sizes": np.repeat(shapes.radii[:, None], 2, 1),
                  "colors": colors}  # fmt: skip
        return Layer(layer, rr.Ellipses2D, fields, shapes.lengths)
    if info.draw == "wall":  # one colour for all walls, set with the style
        return Layer(layer, rr.LineStrips2D, {"strips": shapes.strips}, shapes.lengths)
    fields = {"strips": shapes.strips, "colors": colors}
    if (shapes.labels != "").any():  # one label per object of several pieces (a mesh)
        fields["labels"] = shapes.labels
    return Layer(layer, rr.LineStrips2D, fields, shapes.lengths)


def _kind_style(info: KindInfo) -> object:
    """The static style of a kind's layer (a static component would shadow a temporal one,
    so none of these is also logged over time)."""
    rr = _rr()
    if info.draw == "disk":
        return rr.Ellipses2D.from_fields(line_radii=[0.03], draw_order=[20.0])
    if info.draw == "wall":
        return rr.LineStrips2D.from_fields(colors=[COLORS["wall"]], radii=[0.05], draw_order=[19.0])
    return rr.LineStrips2D.from_fields(radii=[0.03], draw_order=[20.0])


def build_layers(ep: Episode, *, vo: bool = False) -> list[Layer]:
    """Every temporal entity of the recording, as flat columns."""
    n = len(ep)
    pose = ep.robot[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]].astype(np.float64)  # (n, 3)
    ok = np.isfinite(pose).all(axis=1)  # (n,)
    r_a = ep.robot_radius
    xy = pose[ok, :2].astype(np.float32)
    heading = 0.8 * np.stack([np.cos(pose[ok, 2]), np.sin(pose[ok, 2])], axis=-1)
    vel = ep.robot[ok][:, [ROBOT_VX, ROBOT_VY]]
    layers = [
        Layer(
            "world/robot/body",
            _rr().Ellipses2D,
            {"centers": xy, "half_sizes": np.full((len(xy), 2), r_a, np.float32)},
            _ones_where(ok),
        ),
        Layer(
            "world/robot/heading",
            _rr().Arrows2D,
            {"origins": xy, "vectors": heading.astype(np.float32)},
            _ones_where(ok),
        ),
        Layer(
            "world/robot/velocity",
            _rr().Arrows2D,
            {"origins": xy, "vectors": np.nan_to_num(vel).astype(np.float32)},
            _ones_where(ok),
        ),
    ]
    goal_ok = np.isfinite(ep.goal).all(axis=1)
    layers.append(
        Layer("world/goal", _rr().Points2D, {"positions": ep.goal[goal_ok]}, _ones_where(goal_ok))
    )
    pts, lens = geo.lidar_points_world(ep.scans, ep.robot, ep.geometry)
    layers.append(Layer("world/lidar", _rr().Points2D, {"positions": pts}, lens))

    if ep.obstacles is not None:
        ob = ep.obstacles
        for shapes in geo.obstacle_shapes(ob, ep.footprints):  # one layer per drawn kind
            layers.append(_kind_layer(shapes))
        origins, vectors, lens = geo.obstacle_velocity_arrows(ob)
        layers.append(
            Layer(
                "world/obstacles/velocity",
                _rr().Arrows2D,
                {"origins": origins, "vectors": vectors},
                lens,
            )
        )
        if vo:
            strips, lens = geo.vo_outlines(ep.robot, ob, r_a, ep.horizon, reach=1.5 * ep.v_max)
            layers.append(Layer("velocity/vo", _rr().LineStrips2D, {"strips": strips}, lens))

    for name, lab in (("gt", ep.labels), ("pred", ep.pred)):
        if lab is not None:
            segs, lens = geo.interval_segments(lab)
            # Spokes as wide as a direction's arc at 0.6 v_max, so together they read as wedges.
            width = float(np.clip(0.6 * ep.v_max * np.pi / lab.shape[1], 0.015, 0.08))
            layers.append(
                Layer(
                    f"velocity/{name}",
                    _rr().LineStrips2D,
                    {"strips": segs, "radii": np.full(len(segs), width, np.float32)},
                    lens,
                )
            )
            edges, lens = geo.region_boundaries(lab)
            layers.append(
                Layer(f"velocity/{name}/boundary", _rr().LineStrips2D, {"strips": edges}, lens)
            )
    own = geo.robot_velocity_in_robot_frame(ep.robot)  # (n, 2)
    own_ok = np.isfinite(own).all(axis=1)
    layers.append(
        Layer("velocity/robot", _rr().Arrows2D, {"vectors": own[own_ok]}, _ones_where(own_ok))
    )

    rows, metrics = step_metrics(ep)
    for k, v in metrics.items():
        if len(rows):
            layers.append(Layer(f"metrics/{k}", _rr().Scalars, {"scalars": v}, rows=rows))
    speed = np.hypot(ep.robot[:, ROBOT_VX], ep.robot[:, ROBOT_VY]).astype(np.float64)
    srows = np.flatnonzero(np.isfinite(speed))
    layers.append(Layer("state/speed", _rr().Scalars, {"scalars": speed[srows]}, rows=srows))
    if ep.obstacles is not None:
        near = geo.nearest_obstacle_distance(ep.robot, ep.obstacles, ep.footprints)  # (n,)
        nrows = np.flatnonzero(np.isfinite(near))
        if len(nrows):
            layers.append(
                Layer("state/nearest_obstacle", _rr().Scalars, {"scalars": near[nrows]}, rows=nrows)
            )
    assert all(ly.lengths is None or len(ly.lengths) == n for ly in layers)
    return layers


def _rr():
    import rerun as rr

    return rr


def static_entities(ep: Episode, present: set[str]) -> list[tuple[str, object]]:
    """Static data: the y-up flips, the trajectory, the v_max ring, and the styles (colours,
    radii, draw order, series names) of the temporal entities in ``present``."""
    rr = _rr()
    flip = rr.Transform3D(rotation=rr.RotationAxisAngle(axis=[1.0, 0.0, 0.0], degrees=180.0))
    path = ep.robot[:, [ROBOT_X, ROBOT_Y]]
    path = path[np.isfinite(path).all(axis=1)].astype(np.float32)
    out: list[tuple[str, object]] = [
        ("world", flip),
        ("velocity", flip),
        (
            "world/robot/path",
            rr.LineStrips2D([path], colors=[COLORS["path"]], radii=[0.02], draw_order=[5.0]),
        ),
        (
            "velocity/v_max",
            rr.LineStrips2D(
                [geo.ring(ep.v_max)],
                colors=[COLORS["ring"]],
                radii=[-1.5],
                draw_order=[1.0],
            ),
        ),
        # Styles, static: none of these components is also logged over time on its entity
        # (a static component would shadow a temporal one).
        ("world/robot/body", rr.Ellipses2D.from_fields(colors=[COLORS["robot"]], line_radii=[0.04], draw_order=[40.0])),
        ("world/robot/heading", rr.Arrows2D.from_fields(colors=[COLORS["heading"]], radii=[0.04], draw_order=[41.0])),
        ("world/robot/velocity", rr.Arrows2D.from_fields(colors=[COLORS["velocity"]], radii=[0.03], draw_order=[42.0])),
        ("world/goal", rr.Points2D.from_fields(colors=[COLORS["goal"]], radii=[0.15], draw_order=[30.0])),
        ("world/lidar", rr.Points2D.from_fields(colors=[COLORS["lidar"]], radii=[0.04], draw_order=[10.0])),
        # (a drawn kind always has a layer: KindInfo.__post_init__ checks it)
        *((info.layer, _kind_style(info)) for info in KINDS.values() if info.draw and info.layer),
        ("world/obstacles/velocity", rr.Arrows2D.from_fields(colors=[COLORS["dynamic"]], radii=[0.025], draw_order=[21.0])),
        ("velocity/gt", rr.LineStrips2D.from_fields(colors=[COLORS["gt"]], draw_order=[10.0])),
        ("velocity/gt/boundary", rr.LineStrips2D.from_fields(colors=[COLORS["gt"]], radii=[-1.5], draw_order=[11.0])),
        ("velocity/pred", rr.LineStrips2D.from_fields(colors=[COLORS["pred_fill"]], draw_order=[20.0])),
        ("velocity/pred/boundary", rr.LineStrips2D.from_fields(colors=[COLORS["pred"]], radii=[-2.0], draw_order=[21.0])),
        ("velocity/vo", rr.LineStrips2D.from_fields(colors=[COLORS["vo"]], radii=[-1.0], draw_order=[5.0])),
        ("velocity/robot", rr.Arrows2D.from_fields(colors=[COLORS["robot"]], radii=[0.04], draw_order=[30.0])),
    ]  # fmt: skip
    names = {"iou": "IoU", "fs": "FS", "fu": "FU", "mse": "MSE (m/s)^2"}
    for k, label in names.items():
        out.append((f"metrics/{k}", rr.SeriesLines(colors=[COLORS[k]], names=[label])))
    out.append(("state/speed", rr.SeriesLines(colors=[COLORS["speed"]], names=["speed m/s"])))
    out.append(
        (
            "state/nearest_obstacle",
            rr.SeriesLines(colors=[COLORS["nearest_obstacle"]], names=["nearest obstacle m"]),
        )
    )
    always = {"world", "velocity", "world/robot/path", "velocity/v_max"}
    return [(e, a) for e, a in out if e in always or e in present]


def world_bounds(ep: Episode, margin: float = 1.0) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max), world frame: a square around the trajectory and goal,
    widened by what the LiDAR sees (at most 5 m) plus ``margin``."""
    xs = [ep.robot[:, ROBOT_X], ep.goal[:, 0]]
    ys = [ep.robot[:, ROBOT_Y], ep.goal[:, 1]]
    x = np.concatenate([np.asarray(v, np.float64).ravel() for v in xs])
    y = np.concatenate([np.asarray(v, np.float64).ravel() for v in ys])
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    if not len(x):
        return (-5.0, 5.0, -5.0, 5.0)
    lo_x, hi_x, lo_y, hi_y = x.min(), x.max(), y.min(), y.max()
    reach = ep.geometry.range_max  # what the LiDAR sees around the path
    half = max(hi_x - lo_x, hi_y - lo_y, 2.0) / 2 + min(reach, 5.0) + margin
    cx, cy = (lo_x + hi_x) / 2, (lo_y + hi_y) / 2
    return (cx - half, cx + half, cy - half, cy + half)


def build_blueprint(ep: Episode):
    """The default layout: world view | velocity space (overlay and side-by-side) over plots."""
    import rerun.blueprint as rrb

    x0, x1, y0, y1 = world_bounds(ep)
    # View coordinates are those of the root, where ``world``/``velocity`` are y-flipped.
    world = rrb.Spatial2DView(
        name="World",
        origin="/",
        contents=["+ /world/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0]),
    )
    vb = 1.15 * ep.v_max
    bounds = rrb.VisualBounds2D(x_range=[-vb, vb], y_range=[-vb, vb])
    has_gt, has_pred = ep.labels is not None, ep.pred is not None
    if has_gt and has_pred:
        title = "Velocity space: ground truth (green) vs prediction (orange)"
    elif has_pred:
        title = "Velocity space: prediction (no labels)"
    else:
        title = "Velocity space: ground truth"
    title += f", v_max {ep.v_max:g} m/s"
    overlay = rrb.Spatial2DView(
        name=title, origin="/", contents=["+ /velocity/**"], visual_bounds=bounds
    )
    velocity: rrb.Container | rrb.View = overlay
    if has_gt and has_pred:
        gt = rrb.Spatial2DView(
            name="Ground truth", origin="/", contents=["+ /velocity/**", "- /velocity/pred/**"],
            visual_bounds=bounds,
        )  # fmt: skip
        pred = rrb.Spatial2DView(
            name="Prediction", origin="/", contents=["+ /velocity/**", "- /velocity/gt/**"],
            visual_bounds=bounds,
        )  # fmt: skip
        velocity = rrb.Tabs(overlay, rrb.Horizontal(gt, pred, name="Side by side"), active_tab=0)
    plots: list = []
    if ep.metrics_ok:
        plots.append(
            rrb.Horizontal(
                rrb.TimeSeriesView(name="IoU / FS / FU", origin="/metrics", contents=["+ /metrics/**", "- /metrics/mse"]),
                rrb.TimeSeriesView(name="MSE (m/s)^2", origin="/metrics/mse"),
                column_shares=[3, 2],
            )
        )  # fmt: skip
    plots.append(rrb.TimeSeriesView(name="Robot speed / nearest obstacle", origin="/state"))
    right = rrb.Vertical(velocity, *plots, row_shares=[3] + [1] * len(plots))
    return rrb.Blueprint(
        rrb.Horizontal(world, right, column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE_TIME),
        auto_views=False,
    )


def _time_columns(ep: Episode, rows: np.ndarray | None):
    rr = _rr()
    t = ep.time_ns if rows is None else ep.time_ns[rows]
    s = ep.step if rows is None else ep.step[rows]
    if _is_bag_time(ep):
        tc = rr.TimeColumn(TIMELINE_TIME, timestamp=t.astype("datetime64[ns]"))
    else:
        tc = rr.TimeColumn(TIMELINE_TIME, duration=t.astype("timedelta64[ns]"))
    return [rr.TimeColumn(TIMELINE_STEP, sequence=s.astype(np.int64)), tc]


def send_layers(rec, ep: Episode, layers: Iterable[Layer], *, columnar: bool = True) -> None:
    """Send temporal layers: one ``send_columns`` per entity, or (baseline) one log per row."""
    layers = list(layers)
    if columnar:
        for ly in layers:
            cols = ly.archetype.columns(**ly.fields)
            if ly.lengths is not None:
                cols = cols.partition(ly.lengths)
            rec.send_columns(ly.entity, indexes=_time_columns(ep, ly.rows), columns=cols)
        return
    # The slow obvious path, kept as the benchmark's baseline: per-row rr.log calls.
    rr = _rr()
    rr.set_log_time_enabled(False, recording=rec)
    rr.set_log_tick_enabled(False, recording=rec)
    bag = _is_bag_time(ep)
    plan = []  # per layer: row -> (start, stop)
    for ly in layers:
        rows = np.arange(len(ep)) if ly.rows is None else ly.rows
        lens = np.ones(len(rows), np.int64) if ly.lengths is None else ly.lengths
        ends = np.cumsum(lens)
        plan.append(
            {int(r): (int(e - c), int(e)) for r, e, c in zip(rows, ends, lens, strict=True)}
        )
    for i in range(len(ep)):
        rec.set_time(TIMELINE_STEP, sequence=int(ep.step[i]))
        t = np.int64(ep.time_ns[i])
        if bag:
            rec.set_time(TIMELINE_TIME, timestamp=t.astype("datetime64[ns]"))
        else:
            rec.set_time(TIMELINE_TIME, duration=t.astype("timedelta64[ns]"))
        for ly, spans in zip(layers, plan, strict=True):
            if i not in spans:
                continue
            a, b = spans[i]
            if ly.lengths is None:
                rec.log(ly.entity, ly.archetype(**{k: v[a] for k, v in ly.fields.items()}))
            else:
                rec.log(ly.entity, ly.archetype(**{k: v[a:b] for k, v in ly.fields.items()}))


def _recording_id(ep: Episode) -> str:
    return f"{Path(ep.shard_path).stem}-env{ep.env}-ep{ep.episode}"


def record_episode(
    ep: Episode, out: str | os.PathLike, *, vo: bool = False, columnar: bool = True
) -> RecordResult:
    """Write the recording of ``ep`` to ``out`` (an ``.rrd``), with its blueprint.

    The recording is built in memory and written through a temporary file that is renamed
    when complete, so a crash never leaves a truncated recording at ``out``, and a failed write
    (a full disk) is one error naming ``out``. rerun's own file sink is not used: on a failed
    write it logs, and sometimes hangs, instead of raising.

    Args:
        ep: the episode (with ``labels`` and/or ``pred``).
        out: the ``.rrd`` path.
        vo: also draw each obstacle's VO outline in velocity space.
        columnar: ``send_columns`` per entity (fast); False logs row by row (the baseline).
    """
    rr = _rr()
    out = Path(out)
    t0 = time.perf_counter()
    layers = build_layers(ep, vo=vo)
    statics = static_entities(ep, {ly.entity for ly in layers})
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=_recording_id(ep))
    memory = rec.memory_recording()
    rec.send_blueprint(build_blueprint(ep), make_active=False, make_default=True)
    d = describe(ep)
    rec.send_recording_name(f"{d['shard']} env {d['env']} episode {d['episode']}")
    for entity, arch in statics:
        rec.log(entity, arch, static=True)
    send_layers(rec, ep, layers, columnar=columnar)
    rec.flush()
    data = memory.drain_as_bytes()
    rec.disconnect()
    write_bytes_atomic(out, data)
    seconds = time.perf_counter() - t0
    entities = tuple(sorted({e for e, _ in statics} | {ly.entity for ly in layers}))
    return RecordResult(out, out.stat().st_size, seconds, entities)
