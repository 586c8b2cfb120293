"""The named models ``vopdata train --model NAME`` builds, and rebuilding one from its config.

A checkpoint and an export record the name (``model_name``) next to ``model_config``; a file
without it is the paper's ``vopnet``, so checkpoints written before the name existed load.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import nn

from vopdata.errors import ConfigError
from vopdata.model_names import DEFAULT_MODEL, MODEL_SUMMARIES

from .static_prior import StaticPriorConfig, StaticPriorVOPNet
from .vopnet import VOPNet, VOPNetConfig

__all__ = [
    "DEFAULT_MODEL",
    "MODELS",
    "ModelSpec",
    "build_named",
    "model_name_of",
    "model_spec",
    "rebuild",
]


@dataclass(frozen=True)
class ModelSpec:
    """One selectable model.

    Attributes:
        name: what ``--model`` takes.
        config_cls: its frozen config dataclass (``from_dict`` / ``to_dict``).
        module_cls: the module built from that config (a :class:`VOPNet`: runtime and export
            read its ``config`` as a :class:`VOPNetConfig`).
        label_fields: config fields filled from the label set (name in ``LabelMeta``).
        summary: one line for ``--help`` (from :data:`vopdata.model_names.MODEL_SUMMARIES`).
    """

    name: str
    config_cls: type[Any]  # a frozen config dataclass with from_dict / to_dict
    module_cls: type[VOPNet]
    label_fields: tuple[str, ...]
    summary: str


MODELS: dict[str, ModelSpec] = {
    spec.name: spec
    for spec in (
        ModelSpec(
            "vopnet",
            VOPNetConfig,
            VOPNet,
            (),
            MODEL_SUMMARIES["vopnet"],
        ),
        ModelSpec(
            "vopnet-static",
            StaticPriorConfig,
            StaticPriorVOPNet,
            ("robot_radius", "horizon"),
            MODEL_SUMMARIES["vopnet-static"],
        ),
    )
}


def model_spec(name: str | None, what: str = "model") -> ModelSpec:
    """The spec of ``name`` (None: the paper's vopnet); an unknown name is one ConfigError."""
    name = DEFAULT_MODEL if name is None else name
    if name not in MODELS:
        raise ConfigError(f"{what}: unknown model {name!r}; choose one of {', '.join(MODELS)}")
    return MODELS[name]


def build_named(name: str, *, label_meta: Any, **config: Any) -> VOPNet:
    """Builds model ``name``: ``config`` holds its config fields, ``label_meta`` the rest.

    Raises:
        ConfigError: unknown name or bad field (named).
    """
    spec = model_spec(name)
    values = dict(config)
    for field in spec.label_fields:
        values[field] = float(getattr(label_meta, field))
    return spec.module_cls(spec.config_cls.from_dict(values))


def rebuild(name: str | None, model_config: dict[str, Any]) -> VOPNet:
    """The module of a stored ``(model_name, model_config)`` pair (name None: ``vopnet``)."""
    spec = model_spec(name, "model_name")
    return spec.module_cls(spec.config_cls.from_dict(dict(model_config)))


def model_name_of(model: nn.Module) -> str:
    """The registered name of ``model``'s class (exact class match, so subclasses differ)."""
    for spec in MODELS.values():
        if type(model) is spec.module_cls:
            return spec.name
    raise ConfigError(f"{type(model).__name__}: not a model of vopdata.models.MODELS")
