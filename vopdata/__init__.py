"""vopdata: a data-centric toolkit for learning safe, agile navigation in crowds."""

__version__ = "0.1.0"

__all__ = ["__version__"]
