"""Where the verbs write: checked before any work, written atomically, failures in one line.

Every verb that writes calls :func:`check_output` on each output path before it starts (so an
hour of collection never ends on "permission denied"), writes files through
:func:`write_bytes_atomic` or its own temp-and-rename, and lets :func:`explain_os_error` turn
any :class:`OSError` left into one line that names the file and what to do.
"""

from __future__ import annotations

import errno
import os
import sys
import tempfile
from pathlib import Path
from typing import IO

from vopdata.errors import OutputError

__all__ = ["NativeStderr", "check_output", "explain_os_error", "write_bytes_atomic"]

_FULL = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}
_DENIED = {errno.EACCES, errno.EPERM, errno.EROFS}


def _file_ancestor(path: Path) -> Path | None:
    """The first component of ``path`` that exists as something other than a folder."""
    for p in (path, *path.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


def explain_os_error(exc: OSError, path: str | os.PathLike[str] | None = None) -> str:
    """One line for a failed read or write: the file, what went wrong, what to do."""
    where = exc.filename if exc.filename is not None else path
    name = f"{where}: " if where is not None else ""
    what = (exc.strerror or str(exc)).lower()
    if exc.errno in _FULL:
        return f"{name}cannot write: {what}; free some space or write elsewhere"
    if exc.errno in _DENIED:
        return f"{name}cannot write: {what}; choose a location you can write to"
    if exc.errno == errno.ENOTDIR and where is not None:
        blocker = _file_ancestor(Path(where))
        if blocker is not None:
            return f"{where}: {blocker} is a file, not a folder; choose another location"
    if exc.errno == errno.EEXIST and where is not None and not Path(where).is_dir():
        return f"{where}: exists and is a file, not a folder; choose another location"
    if exc.errno == errno.EISDIR:
        return f"{name}is a folder; name a file instead"
    if exc.errno == errno.ENOENT:
        return f"{name}no such file or folder"
    return f"{name}{what}"


def check_output(path: str | os.PathLike[str], *, flag: str, kind: str = "file") -> Path:
    """Refuse an output path that cannot be written, before any work starts.

    Nothing is created: a refused command leaves nothing behind.

    Args:
        path: the file or folder to be written.
        flag: the option that named it (``--out``), for the message.
        kind: ``"file"`` or ``"folder"``: what the path must be.

    Raises:
        OutputError: the path is a folder where a file goes (or the reverse), a component of it
            is a file, or its nearest existing folder is not writable.
    """
    p = Path(path)
    if kind == "file" and p.is_dir():
        raise OutputError(f"{flag} {p}: is a folder; name the file to write")
    if kind == "folder" and p.exists() and not p.is_dir():
        raise OutputError(f"{flag} {p}: exists and is a file, not a folder; choose another path")
    blocker = _file_ancestor(p.parent)
    if blocker is not None:
        raise OutputError(f"{flag} {p}: {blocker} is a file, not a folder; choose another path")
    base = p if kind == "folder" and p.is_dir() else p.parent
    while not base.exists():
        base = base.parent
    try:  # permission bits alone do not tell (root, ACLs, read-only mounts): try it
        fd, probe = tempfile.mkstemp(prefix=".vopdata-probe-", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{flag} {p}: cannot write in {base} ({(exc.strerror or '').lower()}); "
                          "choose a location you can write to") from None  # fmt: skip
    return p


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temp file, fsync and rename.

    A failure (a full disk included) removes the temp file and leaves ``path`` as it was.

    Raises:
        OutputError: the write failed; the message names ``path``.
    """
    path = Path(path)
    # Keep the suffix last: some readers (torch.export.load) insist on it.
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        # Name the file the user asked for, not the temp file beside it.
        raise OutputError(explain_os_error(OSError(exc.errno, exc.strerror), path)) from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


class NativeStderr:
    """Holds back what native code (rerun's Rust logger, OpenCV's ffmpeg) writes to stderr, so
    that a failed write is reported in one line; on success the caller replays it."""

    def __init__(self) -> None:
        self._saved: int | None = None
        self._buf: IO[bytes] | None = None

    def __enter__(self) -> NativeStderr:
        sys.stderr.flush()
        self._buf = tempfile.TemporaryFile()
        self._saved = os.dup(2)
        os.dup2(self._buf.fileno(), 2)
        return self

    def release(self, *, replay: bool) -> bytes:
        """Stop holding; write what was held to stderr if ``replay``; return it."""
        if self._saved is None:
            return b""
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._saved = None
        assert self._buf is not None  # set with _saved in __enter__
        self._buf.seek(0)
        held = self._buf.read()
        self._buf.close()
        if replay and held:
            os.write(2, held)
        return held
