"""The one error hierarchy of vopdata.

Every error a user can cause is a :class:`VopdataError`; the CLI prints its message on one
line and exits non-zero, without a traceback. Messages name the file (or argument) and the fix.
"""

from __future__ import annotations

__all__ = [
    "VopdataError",
    "ConfigError",
    "SchemaVersionError",
    "ShardError",
    "CdrError",
    "DamagedShardError",
    "DatasetError",
    "DamagedDataError",
    "OutputError",
    "ScenarioError",
    "CheckpointError",
    "MeshError",
]


class VopdataError(Exception):
    """Base of every error vopdata raises on purpose."""


class ConfigError(VopdataError, ValueError):
    """A configuration value is invalid. The message names the field and the allowed range."""


class SchemaVersionError(VopdataError):
    """A shard was written with a schema version this vopdata cannot read."""


class ShardError(VopdataError):
    """A shard file is unreadable: wrong kind of file, truncated or corrupt."""


class CdrError(ShardError, ValueError):
    """Bytes that cannot be a CDR message of the given type (a length runs past the end).

    Raised by :mod:`vopdata.io.cdr`, which does not know the file: the shard reader catches it
    and names the shard. Still a ``ValueError``, as it was before it joined the hierarchy.
    """


class DamagedShardError(ShardError):
    """Nothing usable survives in a damaged shard (``damage`` says where it broke)."""

    def __init__(self, message: str, damage: str):
        super().__init__(message)
        self.damage = damage


class DatasetError(VopdataError):
    """A dataset folder or manifest is inconsistent."""


class DamagedDataError(DatasetError):
    """Shards to be used failed their checks, and ``--skip-damaged`` was not given (or nothing
    readable is left). ``damage`` lists the :class:`~vopdata.records.ShardDamage` found."""

    def __init__(self, message: str, damage=()):
        super().__init__(message)
        self.damage = tuple(damage)


class OutputError(VopdataError):
    """An output cannot be written: the message names the path and what to do."""


class ScenarioError(ConfigError):
    """A scenario recipe file is invalid."""


class CheckpointError(VopdataError):
    """A checkpoint or exported model cannot be used."""


class MeshError(ConfigError):
    """A mesh file cannot be used as an obstacle: unreadable, empty, or nothing in the band."""
