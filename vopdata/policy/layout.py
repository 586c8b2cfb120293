"""The observation layout a saved policy was trained on, recorded in its TorchScript file.

A policy file is a bare ``forward(Tensor (E, n)) -> Tensor (E, 3)``: nothing in it says which
``n`` it expects, so a driver fed the wrong observation (most often: the policy was trained on
the VOP-Net-wrapped observation and the run has no ``--predictor``) fails deep in torch. The
trainer records the layout in the file's extra files (``torch.jit.save(..., _extra_files=...)``,
under :data:`LAYOUT_FILE`) and the driver checks it before the first step.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from vopdata.errors import ConfigError

__all__ = ["LAYOUT_FILE", "ObservationLayout"]

LAYOUT_FILE = "vopdata_observation_layout.json"  # the extra file's name inside the zip


@dataclass(frozen=True)
class ObservationLayout:
    """What a policy's input vector holds (the table in :mod:`vopdata.policy`).

    Attributes:
        beams: N, the LiDAR beams of the sim's vector (its length is ``N + 5``).
        directions: d of the region appended after the sim's vector (``2d`` values); 0 for none.
        region: who gave the region: ``"vopnet"`` (a VOP-Net predictor, ``--predictor``),
            ``"gt"`` (the exact labels, the GT ablation) or ``"none"``.
    """

    beams: int
    directions: int = 0
    region: str = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.beams, int) or self.beams < 1:
            raise ConfigError(f"layout.beams: needs a positive int, got {self.beams!r}")
        if not isinstance(self.directions, int) or self.directions < 0:
            raise ConfigError(f"layout.directions: needs an int >= 0, got {self.directions!r}")
        if self.region not in ("vopnet", "gt", "none"):
            raise ConfigError(f"layout.region: vopnet, gt or none, got {self.region!r}")
        if (self.region == "none") != (self.directions == 0):
            raise ConfigError("layout: a region needs directions > 0, and no region none")

    @property
    def size(self) -> int:
        """Length of the input vector."""
        return self.beams + 5 + 2 * self.directions

    def describe(self) -> str:
        """The layout in words, for a message."""
        base = f"base {self.beams + 5}: {self.beams} beams + 5"
        if self.region == "none":
            return f"{base}, no region"
        who = "a VOP-Net predictor" if self.region == "vopnet" else "the exact labels"
        return f"{base}, then a {2 * self.directions}-value region of {self.directions} directions from {who}"  # fmt: skip

    def extra_files(self) -> dict[str, str]:
        """The ``_extra_files`` entry that records this layout in a TorchScript file."""
        fields = {"beams": self.beams, "directions": self.directions, "region": self.region}
        return {LAYOUT_FILE: json.dumps({"version": 1, **fields}, sort_keys=True)}

    @classmethod
    def from_extra_files(cls, extra: dict, path: str) -> ObservationLayout | None:
        """The layout read back from ``torch.jit.load``'s extra files; None if not recorded."""
        raw = extra.get(LAYOUT_FILE)
        if not raw:
            return None  # a file saved before layouts were recorded
        try:
            d = json.loads(raw)
            return cls(beams=d["beams"], directions=d["directions"], region=d["region"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ConfigError(
                f"{path}: its recorded observation layout ({LAYOUT_FILE}) is unreadable ({exc}); "
                "save the policy again"
            ) from None
