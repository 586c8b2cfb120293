"""The names of the models ``vopdata train --model NAME`` builds, with their one-line summaries.

Plain text, with no torch: ``vopdata train --help`` lists them without importing the models.
:data:`vopdata.models.MODELS` builds its specs from this table (a test checks that both name
the same models), so a summary is written once.
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_MODEL",
    "MODEL_SUMMARIES",
    "RECOMMENDED",
    "RECOMMENDED_FLAGS",
    "RECOMMENDED_MODEL",
]

DEFAULT_MODEL = "vopnet"  # `vopdata train`'s default: the paper's model, for reproduction
RECOMMENDED_MODEL = "vopnet-static"  # what `vopdata demo` trains, with --ego-motion
RECOMMENDED_FLAGS = ("--model", RECOMMENDED_MODEL, "--ego-motion")  # as `vopdata train` flags
RECOMMENDED = " ".join(RECOMMENDED_FLAGS)

MODEL_SUMMARIES: dict[str, str] = {
    "vopnet": "the paper's VOP-Net (the reproduction)",
    "vopnet-static": "VOP-Net correcting the static-world region of the newest scan (baseline 3), "
    "computed inside the network",
}
