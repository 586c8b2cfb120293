"""VOP-Net: a LiDAR history in, one safe-speed interval per direction out.

The network of VOP-Nav Stage 2 (Wu et al.), in torchvision's shape: a block class
(:class:`InvertedResidual`), the backbone as a small table (:data:`DEFAULT_ARCH`) and a
keyword-only builder (:func:`vopnet`).

Input and output::

    scans (B, T, N) float32 ranges in metres, oldest frame first, current frame last;
        +inf / NaN / values >= range_max mean "no return". With a history stride K > 1 the
        input is (B, (T - 1) * K + 1, N), consecutive samples, and the network takes every
        K-th (``model.history`` is that input length, ``model.frames`` is T).
    odom  (B, T, 3) world-frame robot poses (x, y, yaw) per frame; only with ego_motion=True.
    ->    (B, d, 2) float32 (v_lo, v_hi) per direction, 0 <= v_lo <= v_hi <= v_max exactly.

Beam ``j`` of N points at ``-pi + j * 2*pi/N`` (robot frame, counter-clockwise); direction
``k`` of d at ``-pi + k * 2*pi/d`` (the LaserScan convention of :mod:`vopdata.records`).
N and d are independent: the decoder is an MLP over the whole feature map.

Layers, in order (everything below runs inside the module, so exports carry it):

1. **Preprocessing** into 3 channels on a (T, N) grid: range ``clip(r, 0, range_max) / range_max``
   (no return -> 1); tangential difference ``r[j] - r[j-1 mod N]`` (wraps around); temporal
   difference ``clip(g * (r[t] - r[t-1]), -1, 1)`` of the normalised ranges (0 at t = 0, so
   T = 1 gives an all-zero channel; the gain ``g = temporal_gain`` is 1 in the paper's model,
   where the clip changes nothing, see :func:`preprocess_scans`). With
   ``ego_motion=True`` the previous frames are first warped into the current robot frame by
   odometry (:func:`warp_scans_to_current`), and the temporal channel differences the warped
   frames; the range and tangential channels always show the scans as measured.
2. **Backbone**: a stem conv then MobileNetV2 inverted-residual blocks over (B, C, T, N),
   circular padding along the angular axis N and zero padding along time T; strides only
   along N, so every frame keeps its own feature row.
3. **Orthogonal attention** (:class:`OrthogonalAttention`): mean over time -> a weight per
   (channel, angular sector); mean over angle -> a weight per (channel, frame); the feature map
   is multiplied by both.
4. **Head**: mean over time, a 1x1 conv, flatten, MLP to d x 2 logits ``(a, b)``;
   ``v_hi = v_max * sigmoid(b)`` and ``v_lo = v_hi * sigmoid(a)``. sigmoid is in [0, 1] in
   floating point and multiplying by a factor <= 1 never rounds above the other operand, so
   the ordering holds exactly in fp32 and fp16, eager and exported.

Size of the default ``vopnet()`` (N = 360, T = 5, d = 360), measured with
``torch.utils.flop_counter.FlopCounterMode`` (a multiply-add counts as 2 FLOPs; convs and
matmuls only, elementwise ops not counted) by ``python bench/bench_model_step.py --size``:
**193,784 parameters, 9.13 MFLOPs per sample**
(T = 1: 2.13 MFLOPs; most parameters sit in the decoder MLP, 93k of them in its last layer).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any, cast

import torch
from torch import nn

from vopdata.errors import ConfigError

__all__ = [
    "DEFAULT_ARCH",
    "VOPNetConfig",
    "VOPNet",
    "InvertedResidual",
    "ConvBNAct",
    "OrthogonalAttention",
    "preprocess_scans",
    "warp_scans_to_current",
    "vopnet",
]

# The backbone table: one row per stage, (expand ratio, out channels, repeats, stride along N).
# The stem (stride 4 along N by default) comes first; a stage's first block carries its stride.
# Small on purpose: at batch 1 each depthwise conv costs a fixed ~50 us in PyTorch's CPU
# kernels, and in training the cost is memory traffic, so the stem already strides 4 along N
# and the wide (early) stages expand by 3 only. Shapes for N = 360 (stem: (B, 16, T, 90)):
DEFAULT_ARCH: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1),  # (B, 16, T, 90)
    (3, 24, 1, 2),  # (B, 24, T, 45)
    (3, 32, 1, 2),  # (B, 32, T, 23)
    (4, 48, 1, 2),  # (B, 48, T, 12)
    (4, 64, 1, 1),  # (B, 64, T, 12)
)


def _make_divisible(value: float, divisor: int = 8) -> int:
    """Rounds a channel count to a multiple of ``divisor``, never below 90% of ``value``."""
    out = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if out < 0.9 * value:
        out += divisor
    return out


@dataclass(frozen=True)
class VOPNetConfig:
    """Everything needed to rebuild a :class:`VOPNet` (stored in checkpoints and exports).

    Attributes:
        beams: N, beams per scan (input width).
        history: T, frames the network sees, the current one included.
        history_stride: K, samples between the frames it sees. The input then holds
            ``span = (T - 1) * K + 1`` consecutive samples and the network takes every K-th,
            ending at the current one: T = 5, K = 4 at 50 Hz spans 320 ms instead of 80 ms,
            so a walker's motion shows (1.3 m/s moves 42 cm, not 10 cm).
        directions: d, directions of the output.
        v_max: upper bound of every output speed, m/s.
        range_max: LiDAR range in metres; ranges are clipped to it and divided by it.
        ego_motion: warp previous frames into the current frame by odometry before the
            temporal difference; ``forward`` then needs ``odom``.
        width: channel multiplier of the stem and the backbone table.
        stem_channels: stem output channels before ``width``.
        stem_stride: stride of the stem along N (1, 2 or 4); its kernel along N is
            ``max(3, 2 * stem_stride - 1)``, so every beam reaches an output.
        arch: backbone table, rows of (expand, out_channels, repeats, stride along N).
        temporal_kernel: kernel size along T of the stem and the depthwise convs (odd).
        attention_reduction: channel reduction of the attention MLPs.
        head_channels: channels of the 1x1 conv before the flatten.
        hidden: width of the decoder MLP's hidden layer.
        dropout: dropout before the last linear layer (training only).
        temporal_gain: gain of the temporal-difference channel, clipped to [-1, 1] after it
            (1 = the paper's channel; see :func:`preprocess_scans`).
    """

    beams: int = 360
    history: int = 5
    directions: int = 360
    v_max: float = 4.5
    range_max: float = 10.0
    ego_motion: bool = False
    history_stride: int = 1
    width: float = 1.0
    stem_channels: int = 16
    stem_stride: int = 4
    arch: tuple[tuple[int, int, int, int], ...] = DEFAULT_ARCH
    temporal_kernel: int = 3
    attention_reduction: int = 4
    head_channels: int = 32
    hidden: int = 128
    dropout: float = 0.0
    temporal_gain: float = 1.0

    def __post_init__(self) -> None:
        # Normalise the table to tuples so configs read back from JSON compare equal.
        try:
            arch = tuple(tuple(int(v) for v in row) for row in self.arch)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"arch: rows must be 4 integers, got {self.arch!r}") from exc
        object.__setattr__(self, "arch", arch)
        self.validate()

    def validate(self) -> None:
        """Raises :class:`ConfigError` naming the first invalid field."""
        for name in ("beams", "history", "history_stride", "directions", "stem_channels",
                     "head_channels", "hidden"):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name}: must be a positive integer, got {value!r}")
        if self.beams < 3:
            raise ConfigError(f"beams: must be >= 3, got {self.beams}")
        for name in ("v_max", "range_max", "width", "temporal_gain"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name}: must be a finite number > 0, got {value!r}")
        if self.stem_stride not in (1, 2, 4):
            raise ConfigError(f"stem_stride: must be 1, 2 or 4, got {self.stem_stride!r}")
        if not isinstance(self.ego_motion, bool):
            raise ConfigError(f"ego_motion: must be a bool, got {self.ego_motion!r}")
        if self.temporal_kernel < 1 or self.temporal_kernel % 2 == 0:
            raise ConfigError(f"temporal_kernel: must be odd and >= 1, got {self.temporal_kernel}")
        if self.attention_reduction < 1:
            raise ConfigError(f"attention_reduction: must be >= 1, got {self.attention_reduction}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"dropout: must be in [0, 1), got {self.dropout}")
        if not self.arch:
            raise ConfigError("arch: needs at least one row")
        for row in self.arch:
            if len(row) != 4:
                raise ConfigError(f"arch: rows are (expand, out, repeats, stride), got {row}")
            expand, out, repeats, stride = row
            if expand < 1 or out < 1 or repeats < 1 or stride not in (1, 2):
                raise ConfigError(
                    f"arch: row {row} needs expand >= 1, out >= 1, repeats >= 1, stride 1 or 2"
                )

    @property
    def span(self) -> int:
        """Consecutive samples per input: ``(history - 1) * history_stride + 1``."""
        return (self.history - 1) * self.history_stride + 1

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (the table as lists)."""
        out = asdict(self)
        out["arch"] = [list(row) for row in self.arch]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VOPNetConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f"model_config: expected a dict, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"model_config: unknown field(s) {', '.join(unknown)}")
        return cls(**data)


# --------------------------------------------------------------------------- preprocessing


def warp_scans_to_current(
    ranges: torch.Tensor, odom: torch.Tensor, valid: torch.Tensor, range_max: float
) -> torch.Tensor:
    """Re-expresses every frame of a scan history in the current (last) robot frame.

    Each beam's point is moved by the relative pose into the current frame and re-binned to
    the nearest beam; the nearest point wins a bin (occlusion). A bin that receives no point
    takes the nearer of its two neighbours, else "no return". No-return beams are moved like
    points at ``range_max`` only to mark their bins as seen; they stay "no return".

    The bin offset is computed in index space relative to the beam's own direction, so a
    pure rotation by a whole number of beams is an exact roll (ranges bit-identical) and the
    current frame maps onto itself exactly.

    Args:
        ranges: (B, T, N) ranges in metres, already in [0, range_max].
        odom: (B, T, 3) world-frame poses (x, y, yaw) of the robot per frame.
        valid: (B, T, N) bool, False for no-return beams.
        range_max: LiDAR range, metres.

    Returns:
        (B, T, N) ranges in [0, range_max] as seen from the current pose.
    """
    n = ranges.shape[-1]
    inc = 2.0 * math.pi / n
    dtype = ranges.dtype
    odom = odom.to(dtype)
    beam_idx = torch.arange(n, device=ranges.device)  # (N,)
    theta = beam_idx.to(dtype) * inc - math.pi  # (N,) beam angles, robot frame
    cur = odom[:, -1:, :]  # (B, 1, 3) current pose
    dyaw = odom[..., 2] - cur[..., 2]  # (B, T) yaw of frame t in the current frame
    dx = odom[..., 0] - cur[..., 0]  # (B, T) world-frame offset of frame t's origin
    dy = odom[..., 1] - cur[..., 1]
    c = torch.cos(cur[..., 2])
    s = torch.sin(cur[..., 2])
    tx = (c * dx + s * dy).unsqueeze(-1)  # (B, T, 1) origin of frame t, current frame
    ty = (-s * dx + c * dy).unsqueeze(-1)
    phi = theta + dyaw.unsqueeze(-1)  # (B, T, N) ray directions in the current frame
    cos_p = torch.cos(phi)
    sin_p = torch.sin(phi)
    # Point = r * u + t with u = (cos phi, sin phi); in the ray's own axes (along u, across u).
    along = ranges + tx * cos_p + ty * sin_p  # (B, T, N)
    across = -tx * sin_p + ty * cos_p  # (B, T, N)
    new_r = torch.sqrt(torch.clamp(along * along + across * across, min=0.0))
    offset = (dyaw.unsqueeze(-1) + torch.atan2(across, along)) / inc  # (B, T, N) in beams
    bins = torch.remainder(beam_idx + torch.round(offset).to(torch.long), n)  # (B, T, N)
    values = torch.where(
        valid, torch.clamp(new_r, max=range_max), torch.full_like(new_r, range_max)
    )
    # +inf marks bins no point fell into; amin keeps the nearest point per bin.
    empty = torch.full_like(ranges, float("inf"))
    out = empty.scatter_reduce(-1, bins, values, reduce="amin", include_self=True)
    neighbours = torch.minimum(torch.roll(out, 1, -1), torch.roll(out, -1, -1))
    out = torch.where(torch.isinf(out), neighbours, out)
    return torch.where(torch.isinf(out), torch.full_like(out, range_max), out)


def preprocess_scans(
    scans: torch.Tensor,
    range_max: float,
    odom: torch.Tensor | None = None,
    temporal_gain: float = 1.0,
) -> torch.Tensor:
    """Turns raw ranges into the network's 3 input channels.

    Why a gain: at 50 Hz a pedestrian walking at 1 m/s moves 2 cm between frames, so with a
    10 m range the paper's temporal channel reads 0.002 beside range and tangential channels
    of order 0.1 to 1. A gain of ``range_max / (v_max * frame period)`` (100 at 10 m, 4.5 m/s,
    50 Hz) reads a range rate in units of v_max instead; the clip keeps occlusion edges, where
    the range jumps by metres, at +-1. With the gain at 1 the clip is exact: both frames lie
    in [0, 1], so their difference already does.

    Args:
        scans: (B, T, N) ranges in metres, oldest first; inf/NaN/>= range_max = no return.
        range_max: LiDAR range, metres.
        odom: (B, T, 3) world-frame poses; when given, the temporal channel differences the
            frames warped into the current robot frame.
        temporal_gain: g of the temporal channel (dimensionless, > 0).

    Returns:
        (B, 3, T, N): range / range_max in [0, 1]; tangential difference
        ``x[..., j] - x[..., j-1 mod N]``; temporal difference
        ``clip(g * (x[:, t] - x[:, t-1]), -1, 1)`` (0 at t = 0).
    """
    scans = scans.to(torch.float32)
    finite = torch.isfinite(scans)
    # No return (inf/NaN) reads as range_max; negative ranges are sensor garbage -> 0.
    r = torch.where(finite, scans, torch.full_like(scans, range_max))
    r = torch.clamp(r, min=0.0, max=range_max)  # (B, T, N) metres
    x = r / range_max  # (B, T, N) in [0, 1]
    tangential = x - torch.roll(x, 1, -1)  # (B, T, N), wraps around the scan
    if odom is not None:
        warped = warp_scans_to_current(r, odom, finite & (scans < range_max), range_max)
        moving = warped / range_max  # (B, T, N)
    else:
        moving = x
    step = torch.clamp(temporal_gain * (moving[:, 1:] - moving[:, :-1]), -1.0, 1.0)  # (B, T-1, N)
    temporal = torch.cat([torch.zeros_like(moving[:, :1]), step], dim=1)  # (B, T, N)
    return torch.stack([x, tangential, temporal], dim=1)  # (B, 3, T, N)


# --------------------------------------------------------------------------- layers


class ConvBNAct(nn.Sequential):
    """Conv2d + BatchNorm + ReLU6 over (B, C, T, N), circular along N, zero-padded along T.

    Args:
        in_ch, out_ch: channels.
        kernel: (kernel along T, kernel along N), both odd.
        stride: stride along N (never along T).
        groups: conv groups (``in_ch`` for depthwise).
        act: append ReLU6.
    """

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        kernel: tuple[int, int] = (3, 3),
        stride: int = 1,
        groups: int = 1,
        act: bool = True,
    ) -> None:
        kt, kn = kernel
        layers: list[nn.Module] = []
        if kn > 1:
            layers.append(CircularPadN(kn // 2))
        layers.append(
            nn.Conv2d(
                in_ch,
                out_ch,
                (kt, kn),
                stride=(1, stride),
                padding=(kt // 2, 0),
                groups=groups,
                bias=False,
            )
        )
        layers.append(nn.BatchNorm2d(out_ch))
        if act:
            layers.append(nn.ReLU6(inplace=True))
        super().__init__(*layers)


class CircularPadN(nn.Module):
    """Pads the last (angular) axis of (B, C, T, N) circularly by ``pad`` on both sides."""

    def __init__(self, pad: int) -> None:
        super().__init__()
        self.pad = pad

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = x.shape[-1]
        return torch.cat([x[..., n - self.pad :], x, x[..., : self.pad]], dim=-1)


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expand, depthwise (kt x 3) with circular N padding, 1x1 project.

    The residual connection is used when the stride is 1 and the channels match.
    """

    def __init__(
        self, in_ch: int, out_ch: int, stride: int, expand: int, temporal_kernel: int = 3
    ) -> None:
        super().__init__()
        hidden = in_ch * expand
        self.use_residual = stride == 1 and in_ch == out_ch
        layers: list[nn.Module] = []
        if expand != 1:
            layers.append(ConvBNAct(in_ch, hidden, kernel=(1, 1)))
        layers.append(
            ConvBNAct(hidden, hidden, kernel=(temporal_kernel, 3), stride=stride, groups=hidden)
        )
        layers.append(ConvBNAct(hidden, out_ch, kernel=(1, 1), act=False))
        self.conv = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.use_residual:
            return x + self.conv(x)
        return self.conv(x)


class OrthogonalAttention(nn.Module):
    """Multiplies (B, C, T, N) features by per-sector and per-frame weights.

    Mean over time gives (B, C, N): a 1x1 MLP + sigmoid makes a weight per channel and
    angular sector. Mean over angle gives (B, C, T): the same kind of MLP makes a weight per
    channel and frame. The output is ``x * w_sector * w_frame``.
    """

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        mid = max(4, channels // reduction)
        self.sector = nn.Sequential(
            nn.Conv1d(channels, mid, 1), nn.ReLU(inplace=True), nn.Conv1d(mid, channels, 1)
        )
        self.frame = nn.Sequential(
            nn.Conv1d(channels, mid, 1), nn.ReLU(inplace=True), nn.Conv1d(mid, channels, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w_sector = torch.sigmoid(self.sector(x.mean(dim=2)))  # (B, C, N)
        w_frame = torch.sigmoid(self.frame(x.mean(dim=3)))  # (B, C, T)
        return x * w_sector.unsqueeze(2) * w_frame.unsqueeze(3)


def _stride_out(n: int, stride: int) -> int:
    """Output width of a circularly padded 3-wide conv with this stride."""
    return (n - 1) // stride + 1


class VOPNet(nn.Module):
    """The VOP-Net model; build it with :func:`vopnet`. See the module docstring.

    Args:
        config: the :class:`VOPNetConfig`.
    """

    def __init__(self, config: VOPNetConfig) -> None:
        super().__init__()
        self.config = config  # validated when it was built
        # Plain attributes the scripted forward reads (TorchScript cannot read a dataclass).
        self.beams = config.beams
        # history: samples per input (what callers pass); frames: the T of them it looks at.
        self.history = config.span
        self.frames = config.history
        self.history_stride = config.history_stride
        self.directions = config.directions
        self.v_max = float(config.v_max)
        self.range_max = float(config.range_max)
        self.ego_motion = config.ego_motion
        self.temporal_gain = float(config.temporal_gain)

        kt = config.temporal_kernel
        ch = _make_divisible(config.stem_channels * config.width)
        ss = config.stem_stride
        n = _stride_out(config.beams, ss)
        layers: list[nn.Module] = [ConvBNAct(3, ch, kernel=(kt, max(3, 2 * ss - 1)), stride=ss)]
        for expand, out, repeats, stride in config.arch:
            out_ch = _make_divisible(out * config.width)
            for i in range(repeats):
                s = stride if i == 0 else 1
                layers.append(InvertedResidual(ch, out_ch, s, expand, temporal_kernel=kt))
                ch = out_ch
                n = _stride_out(n, s)
        self.features = nn.Sequential(*layers)
        self.attention = OrthogonalAttention(ch, config.attention_reduction)
        self.reduce = nn.Sequential(
            nn.Conv1d(ch, config.head_channels, 1, bias=False),
            nn.BatchNorm1d(config.head_channels),
            nn.ReLU(inplace=True),
        )
        self.decoder = nn.Sequential(
            nn.Linear(config.head_channels * n, config.hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(config.dropout),
            nn.Linear(config.hidden, 2 * config.directions),
        )
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv1d)):
                nn.init.kaiming_normal_(m.weight, mode="fan_out")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm1d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0.0, 0.01)
                nn.init.zeros_(m.bias)

    def forward(self, scans: torch.Tensor, odom: torch.Tensor | None = None) -> torch.Tensor:
        """Predicts safe-speed intervals.

        Args:
            scans: (B, span, N) ranges in metres, oldest frame first (span = T when the
                history stride is 1; :attr:`history` is span).
            odom: (B, span, 3) world-frame poses, required iff the model has ``ego_motion``.

        Returns:
            (B, d, 2) float32 (v_lo, v_hi) with 0 <= v_lo <= v_hi <= v_max.
        """
        logits = self.logits(scans, odom)  # (B, d, 2)
        v_hi = self.v_max * torch.sigmoid(logits[..., 1])  # (B, d) in [0, v_max]
        v_lo = v_hi * torch.sigmoid(logits[..., 0])  # (B, d) in [0, v_hi]
        return torch.stack([v_lo, v_hi], dim=-1).to(torch.float32)  # (B, d, 2)

    def logits(self, scans: torch.Tensor, odom: torch.Tensor | None = None) -> torch.Tensor:
        """The decoder's raw (a, b) per direction, before the bounded output (shared by variants).

        Args:
            scans: (B, span, N) ranges in metres, oldest frame first (span = T when the
                history stride is 1).
            odom: (B, span, 3) world-frame poses, required iff the model has ``ego_motion``.

        Returns:
            (B, d, 2) logits in the weights' dtype.
        """
        if scans.dim() != 3 or scans.shape[1] != self.history or scans.shape[2] != self.beams:
            raise ValueError(
                f"scans: expected shape (B, {self.history}, {self.beams}), got {list(scans.shape)}"
            )
        if self.ego_motion:
            if odom is None:
                raise ValueError("odom: this model was built with ego_motion=True and needs odom")
            if (
                odom.dim() != 3
                or odom.shape[0] != scans.shape[0]
                or odom.shape[1] != self.history
                or odom.shape[2] != 3
            ):
                raise ValueError(
                    f"odom: expected shape (B, {self.history}, 3), got {list(odom.shape)}"
                )
        elif odom is not None:
            raise ValueError("odom: this model was built with ego_motion=False; pass no odom")
        if self.history_stride > 1:  # every K-th sample, ending at the current one
            scans = scans[:, :: self.history_stride]  # (B, T, N)
            if odom is not None:
                odom = odom[:, :: self.history_stride]  # (B, T, 3)
        x = preprocess_scans(scans, self.range_max, odom, self.temporal_gain)  # (B, 3, T, N)
        # Weights may be fp16 (exported with --half); preprocessing stays fp32.
        # decoder[0] is the nn.Linear, but nn.Sequential's indexing is typed Module; TorchScript
        # scripts this line (no cast), and reads an ignore comment only at the end of the line.
        x = x.to(self.decoder[0].weight.dtype)  # (B, 3, T, N)  # type: ignore[arg-type]
        # channels_last: PyTorch's CPU depthwise convs run ~15% faster in it at batch 1.
        x = self.features(x.contiguous(memory_format=torch.channels_last))  # (B, C, T, N')
        x = self.attention(x)  # (B, C, T, N')
        x = self.reduce(x.mean(dim=2))  # (B, head_channels, N') after temporal pooling
        logits = self.decoder(torch.flatten(x, 1))  # (B, 2d)
        return logits.reshape(logits.shape[0], self.directions, 2)  # (B, d, 2)


def vopnet(
    *,
    beams: int = 360,
    history: int = 5,
    directions: int = 360,
    v_max: float = 4.5,
    range_max: float = 10.0,
    ego_motion: bool = False,
    width: float = 1.0,
    arch: Sequence[Sequence[int]] = DEFAULT_ARCH,
    **kwargs: Any,
) -> VOPNet:
    """Builds a VOP-Net. Keyword-only; extra keywords are :class:`VOPNetConfig` fields.

    Args:
        beams: N, beams per scan.
        history: T, frames per sample (1 = the single-frame baseline).
        directions: d, output directions.
        v_max: upper bound of every output speed, m/s.
        range_max: LiDAR range, metres.
        ego_motion: warp previous frames by odometry; ``forward`` then needs ``odom``.
        width: channel multiplier.
        arch: backbone table, rows of (expand, out_channels, repeats, stride).
        **kwargs: other :class:`VOPNetConfig` fields (``head_channels``, ``hidden``, ...).

    Returns:
        A :class:`VOPNet` in training mode.

    Raises:
        ConfigError: an argument is out of range; the message names it.
    """
    names = {f.name for f in fields(VOPNetConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise ConfigError(f"vopnet: unknown argument(s) {', '.join(unknown)}")
    config = VOPNetConfig(
        beams=beams,
        history=history,
        directions=directions,
        v_max=v_max,
        range_max=range_max,
        ego_motion=ego_motion,
        width=width,
        # Rows of 4 ints: VOPNetConfig.__post_init__ checks it (one ConfigError otherwise).
        arch=cast("tuple[tuple[int, int, int, int], ...]", tuple(tuple(row) for row in arch)),
        **kwargs,
    )
    return VOPNet(config)
