"""The one configuration of the labelling stage."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from numbers import Integral, Real
from typing import Any

from vopdata.errors import ConfigError
from vopdata.records import LabelMeta

__all__ = ["BOX_MODELS", "LabelConfig"]

BOX_MODELS = ("exact", "corners")


@dataclass(frozen=True)
class LabelConfig:
    """How safe-velocity labels are computed. Validated on construction.

    Attributes:
        directions: number of directions ``d``; direction ``j`` points at
            ``-pi + j * 2*pi / d`` in the robot frame (x forward, y left). 360 as in the paper.
        v_max: largest speed a label may allow, m/s. 4.5 m/s as in the paper.
        horizon: the VO horizon ``tau`` in seconds: a velocity is unsafe if it leads to contact
            within ``[0, tau]``. ASSUMPTION: 1.0 s, which the paper's figures imply (obstacle
            positions and velocities are drawn in one plot).
        robot_radius: radius ``r_A`` of the disk that stands for the robot, metres.
            ASSUMPTION: 0.35 m, a Go2-sized disk.
        box_model: ``"exact"`` (boxes as their exact Minkowski sum with the robot disk, a rounded
            rectangle) or ``"corners"`` (the paper's approximation: a box is four point obstacles
            at its corners, each inflated by ``robot_radius``; it misses the box edges).
    """

    directions: int = 360
    v_max: float = 4.5
    horizon: float = 1.0
    robot_radius: float = 0.35
    box_model: str = "exact"

    def __post_init__(self) -> None:
        d = self.directions
        if isinstance(d, bool) or not isinstance(d, Integral) or d < 1:
            raise ConfigError(f"LabelConfig.directions must be an integer >= 1, got {d!r}")
        object.__setattr__(self, "directions", int(d))
        for name in ("v_max", "horizon", "robot_radius"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Real):
                raise ConfigError(f"LabelConfig.{name} must be a number, got {value!r}")
            value = float(value)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"LabelConfig.{name} must be finite and > 0, got {value!r}")
            object.__setattr__(self, name, value)
        if self.box_model not in BOX_MODELS:
            raise ConfigError(
                f"LabelConfig.box_model must be one of {BOX_MODELS}, got {self.box_model!r}"
            )

    @property
    def config_id(self) -> str:
        """A short deterministic id, e.g. ``"d360_v4.5_h1.0_r0.35_exact"``.

        Floats are written with ``repr`` (the shortest string that round-trips), so two configs
        have the same id exactly when they are equal.
        """
        return (
            f"d{self.directions}_v{self.v_max!r}_h{self.horizon!r}"
            f"_r{self.robot_radius!r}_{self.box_model}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (JSON/YAML friendly)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LabelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        unknown = set(data) - {"directions", "v_max", "horizon", "robot_radius", "box_model"}
        if unknown:
            raise ConfigError(f"LabelConfig got unknown fields {', '.join(sorted(unknown))}")
        return cls(**data)

    @classmethod
    def from_meta(cls, meta: LabelMeta) -> LabelConfig:
        """The config a label set with this :class:`LabelMeta` was computed with."""
        return cls(
            directions=meta.directions,
            v_max=meta.v_max,
            horizon=meta.horizon,
            robot_radius=meta.robot_radius,
            box_model=meta.box_model,
        )

    def to_meta(self) -> LabelMeta:
        """The :class:`vopdata.records.LabelMeta` that goes with labels of this config."""
        return LabelMeta(config_id=self.config_id, **self.to_dict())
