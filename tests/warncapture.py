"""A context manager that records every warning and every WARNING log record of a block.

torch and torch.export log through their own handlers and do not propagate to the root, so
their loggers get the handler too. Imported as ``warncapture`` (``tests/`` is on ``sys.path``).
"""

from __future__ import annotations

import contextlib
import logging
import warnings


@contextlib.contextmanager
def captured():
    """Yields ``(warnings, records)``: lists filled while the block runs."""
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append
    loggers = [logging.getLogger(name) for name in ("", "torch", "torch.export")]
    for logger in loggers:
        logger.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield caught, records
    finally:
        for logger in loggers:
            logger.removeHandler(handler)
