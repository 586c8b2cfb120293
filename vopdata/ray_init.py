"""Connecting to Ray for ``--ray [ADDRESS]``, with vopdata's one-line errors.

Collection and labelling run their shards as Ray tasks; this is only the connection, with
Ray's own messages (which name Ray's ``--address`` flag) turned into ones about ``--ray``.
"""

from __future__ import annotations

from vopdata.errors import ConfigError

__all__ = ["init_ray"]


def init_ray(address: str, **init_kwargs):
    """``ray.init`` for ``--ray ADDRESS`` (``auto``, ``HOST:PORT`` or ``local``); returns ``ray``.

    Raises:
        ConfigError: Ray is not installed, or no cluster answers at ``address``.
    """
    try:
        import ray
    except ModuleNotFoundError:
        raise ConfigError("--ray: Ray is not installed; pip install 'vopdata[ray]'") from None
    if not ray.is_initialized():
        try:
            ray.init(address=None if address == "local" else address, ignore_reinit_error=True,
                     **init_kwargs)  # fmt: skip
        except ConnectionError:
            raise ConfigError(
                f"--ray {address}: no running Ray cluster found there; start one with "
                "`ray start --head` and pass its address as --ray HOST:PORT, or pass --ray local "
                "to run one on this machine"
            ) from None
    return ray
