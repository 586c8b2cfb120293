"""One writer per dataset folder: an advisory lock that writing verbs take on their folder.

``vopdata label`` and ``vopdata collect`` hold :data:`LOCK_FILE` in the dataset folder for the
whole run, with ``fcntl.flock``. The kernel drops the lock when the holder's file descriptor
closes, so a killed holder (even by SIGKILL) never leaves the folder locked and no stale-lock
cleanup is needed. The file records the holder's pid, host and command, for the message a
second writer prints. Readers (info, validate, train, eval) do not lock.

The lock file is hidden and not a ``*.mcap``, so it is never a shard, never in the manifest and
never part of a dataset's bytes; it is removed when the holder finishes normally. ``flock`` is
per host on most network filesystems: two writers on different hosts are not kept apart.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from vopdata.errors import ConfigError, DatasetError, OutputError
from vopdata.io.outputs import check_output, explain_os_error

__all__ = ["LOCK_FILE", "add_lock_timeout", "dataset_lock"]

LOCK_FILE = ".vopdata.lock"
_POLL_S = 0.1


def add_lock_timeout(parser) -> None:
    """Add ``--lock-timeout`` to a writing verb's parser (see :func:`dataset_lock`)."""
    parser.add_argument(
        "--lock-timeout", type=float, default=0.0, metavar="SECONDS",
        help="when another run is writing the same dataset folder, wait up to SECONDS for it "
        "to finish (default 0: refuse at once, naming its pid)",
    )  # fmt: skip


def _holder(path: Path) -> str:
    """Who holds the lock, as 'pid N (command)', from the lock file the holder wrote."""
    deadline = time.monotonic() + 1.0  # the holder writes its record right after locking
    while True:
        try:
            rec = json.loads(path.read_text())
            host = "" if rec["host"] == socket.gethostname() else f" on {rec['host']}"
            return f"pid {int(rec['pid'])}{host} ({rec['command']})"
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() > deadline:
                return "another process"
            time.sleep(0.02)


def _try_lock(path: Path) -> int | None:
    """The open, flock-ed descriptor of ``path``, or None when another process holds it."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        except BaseException:
            os.close(fd)
            raise
        # A holder unlinks the file before it unlocks: a lock won on that unlinked file would
        # exclude nobody, so check that the name still leads to the locked file.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def dataset_lock(folder: str | os.PathLike, *, timeout: float = 0.0, command: str | None = None,
                 verb: str = "vopdata", flag: str = "--out") -> Iterator[Path]:  # fmt: skip
    """Hold the dataset folder's write lock for the duration of the block.

    Args:
        folder: the dataset folder; created when missing (and removed again on exit if the
            block left nothing in it, so a refused or failed run leaves no empty folder).
        timeout: seconds to wait for another holder (0: refuse at once; ``inf``: no limit).
        command: recorded for the message another writer prints (default: this command line).
        verb: prefix of the one "waiting" line printed on stderr.
        flag: the option that named ``folder``, for the messages.

    Yields:
        the lock file's path.

    Raises:
        DatasetError: another process holds the lock (at once, or after ``timeout`` s).
        OutputError: ``folder`` is not a folder, or cannot be created or written.
        ConfigError: ``timeout`` is negative or NaN.
    """
    if not timeout >= 0:
        raise ConfigError(f"--lock-timeout: must be >= 0 seconds, got {timeout}")
    # The same checks, and the same messages, as every other output of the verbs.
    folder = check_output(folder, flag=flag, kind="folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(explain_os_error(exc, folder)) from None
    path = folder / LOCK_FILE
    try:
        fd = _try_lock(path)
        if fd is None:
            who = _holder(path)
            if timeout == 0:
                raise DatasetError(
                    f"{folder}: locked by {who}, which is writing this dataset; wait for it to "
                    "finish, or pass --lock-timeout SECONDS to wait for it"
                )
            print(f"{verb}: {folder} is locked by {who}; waiting up to {timeout:g} s "
                  "(--lock-timeout)", file=sys.stderr, flush=True)  # fmt: skip
            deadline = time.monotonic() + timeout
            while fd is None:
                if time.monotonic() >= deadline:
                    raise DatasetError(
                        f"{folder}: still locked by {_holder(path)} after {timeout:g} s; wait "
                        "for it to finish, or pass a longer --lock-timeout"
                    )
                time.sleep(_POLL_S)
                fd = _try_lock(path)
    except OSError as exc:
        _remove_if_empty(folder, created)
        raise DatasetError(f"{path}: cannot create the lock file ({exc.strerror}); pass a "
                           "writable dataset folder") from None  # fmt: skip
    except BaseException:
        _remove_if_empty(folder, created)
        raise
    try:
        rec = {"pid": os.getpid(), "host": socket.gethostname(),
               "command": command or " ".join(["vopdata", *sys.argv[1:]])}  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(rec).encode())
        yield path
    finally:
        # Unlink while still holding the lock (see _try_lock), then unlock by closing.
        path.unlink(missing_ok=True)
        os.close(fd)
        _remove_if_empty(folder, created)


def _remove_if_empty(folder: Path, created: bool) -> None:
    if created:
        with contextlib.suppress(OSError):
            folder.rmdir()  # only succeeds when empty
