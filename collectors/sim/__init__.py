"""The MuJoCo sim collector (see ``collectors/sim/collect.py`` for ``vopdata collect sim``)."""

__all__: list[str] = []
