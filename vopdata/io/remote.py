"""Datasets where they live: fsspec URLs (``s3://``, ``gs://``, ``file://``, ...) for shards and folders.

A remote folder is listed (``*.mcap``) and its ``manifest.json`` read without downloading the
shards. A shard is fetched whole, when it is first read, into a local cache with a size cap,
and then read like any local shard (its decoded-array cache sits beside it in the same cache
entry, so both are evicted together). Nothing else is downloaded up front, so a streamed
training run holds only the shards its workers are reading plus what the cap keeps.

Settings come from the environment:

* ``VOPDATA_REMOTE_CACHE_DIR``: where fetched shards are kept (default
  ``~/.cache/vopdata/remote``);
* ``VOPDATA_REMOTE_CACHE_GB``: the cap (default 50); the least recently used entries are
  evicted to make room for a new shard;
* ``VOPDATA_REMOTE_RETRIES`` (default 3) and ``VOPDATA_REMOTE_BACKOFF_S`` (default 1.0): a failed
  read is retried that many times, after 1, 2, 4 ... times the backoff; then one line.

Credentials and endpoints are the filesystem libraries' own (for s3fs the AWS environment
variables, ``~/.aws`` and ``AWS_ENDPOINT_URL_S3``; for gcsfs ``GOOGLE_APPLICATION_CREDENTIALS``
and gcloud's config); vopdata passes none and prints none.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from vopdata.errors import DatasetError, ShardError

__all__ = [
    "is_remote",
    "localize",
    "shard_urls",
    "read_text",
    "fetch",
    "sizes",
    "url_name",
    "url_parent",
    "cache_root",
    "clear_cache",
]

BLOCK = 4 << 20  # bytes per read while fetching
URL_FILE = ".url"  # in each cache entry: the URL it holds (entries are keyed by a hash)
_T = TypeVar("_T")


def _protocol(p: object) -> str | None:
    s = str(p)
    return s.split("://", 1)[0].lower() if "://" in s else None


def is_remote(p: object) -> bool:
    """Whether ``p`` is a URL that fsspec reads (anything with a scheme but ``file://``)."""
    return _protocol(p) not in (None, "file")


def localize(p: Any) -> Any:
    """``file://`` URLs as local paths; other paths and URLs unchanged."""
    return Path(str(p)[len("file://") :]) if _protocol(p) == "file" else p


def url_name(url: str) -> str:
    return str(url).rstrip("/").rpartition("/")[2]


def url_parent(url: str) -> str:
    return str(url).rstrip("/").rpartition("/")[0]


def _fs(url: str) -> tuple[Any, str]:
    """The fsspec filesystem (untyped: fsspec has no stubs) and the path within it."""
    try:
        import fsspec
    except ImportError:  # pragma: no cover - fsspec comes with the remote extras
        raise DatasetError(
            f"{url}: reading URLs needs fsspec; pip install 'vopdata[remote]'"
        ) from None
    try:
        return fsspec.core.url_to_fs(str(url))
    except (ImportError, ValueError) as exc:
        proto = _protocol(url)
        extra = {"s3": "s3fs", "gs": "gcsfs", "gcs": "gcsfs"}.get(proto or "", f"fsspec's {proto}")
        raise DatasetError(f"{url}: cannot read {proto}:// URLs ({type(exc).__name__}); install "
                           f"{extra} (pip install 'vopdata[remote]')") from None  # fmt: skip


def _fail(url: str, exc: BaseException, tries: int) -> ShardError:
    what = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    return ShardError(f"{url}: read failed after {tries} tr{'y' if tries == 1 else 'ies'} ({what}); "
                      "check the endpoint, network and credentials and rerun (a training run "
                      "resumes from last.pt)")  # fmt: skip


def _retrying(url: str, fn: Callable[[], _T]) -> _T:
    """``fn()`` retried on transport errors; a missing object or refused access is not retried."""
    retries = int(os.environ.get("VOPDATA_REMOTE_RETRIES", "3"))
    backoff = float(os.environ.get("VOPDATA_REMOTE_BACKOFF_S", "1.0"))
    for attempt in range(retries + 1):
        try:
            return fn()
        except FileNotFoundError:
            raise DatasetError(f"{url}: no such object; check the URL") from None
        except PermissionError as exc:
            raise DatasetError(f"{url}: access denied ({type(exc).__name__}); check the "
                               "credentials the filesystem library uses") from None  # fmt: skip
        except (ShardError, DatasetError):
            raise
        except Exception as exc:  # transport errors of s3fs/gcsfs/aiohttp/botocore differ
            if attempt == retries:
                raise _fail(url, exc, attempt + 1) from None
            wait = backoff * 2**attempt
            print(f"vopdata: {url}: read failed ({type(exc).__name__}); retry {attempt + 1} of "
                  f"{retries} in {wait:g} s", file=sys.stderr, flush=True)  # fmt: skip
            time.sleep(wait)
    raise AssertionError("unreachable")  # pragma: no cover


def shard_urls(url: str) -> list[str]:
    """The shards at ``url``: the shard itself, or the folder's ``*.mcap``, sorted.

    Raises:
        DatasetError: nothing there.
    """
    fs, path = _fs(url)
    if str(url).endswith(".mcap"):
        info = _retrying(url, lambda: fs.info(path))
        if info.get("type") != "file":
            raise DatasetError(f"{url}: no such shard; pass a .mcap shard or a dataset folder")
        return [str(url)]
    found = _retrying(url, lambda: fs.glob(path.rstrip("/") + "/*.mcap"))
    if not found:
        raise DatasetError(f"{url}: no .mcap shards under this URL; check it, or upload some")
    return sorted(fs.unstrip_protocol(p) for p in found)


def sizes(urls: list[str]) -> list[int]:
    """Byte sizes of remote shards, from one listing per folder."""
    by_folder: dict[str, dict[str, int]] = {}
    out = []
    for u in urls:
        folder = url_parent(u)
        if folder not in by_folder:
            fs, path = _fs(folder)
            listing = _retrying(folder, functools.partial(fs.ls, path, detail=True))
            by_folder[folder] = {url_name(e["name"]): int(e.get("size") or 0) for e in listing}
        out.append(by_folder[folder].get(url_name(u), 0))
    return out


def read_text(url: str) -> str | None:
    """A small remote file's text (a manifest), or None when it does not exist."""
    fs, path = _fs(url)
    if not _retrying(url, lambda: fs.exists(path)):
        return None
    return _retrying(url, lambda: fs.cat_file(path)).decode("utf-8")


def cache_root() -> Path:
    root = os.environ.get("VOPDATA_REMOTE_CACHE_DIR")
    return Path(root) if root else Path.home() / ".cache" / "vopdata" / "remote"


def _cap_bytes() -> int:
    return int(float(os.environ.get("VOPDATA_REMOTE_CACHE_GB", "50")) * 1e9)


def tree_bytes(d: Path) -> int:
    """Bytes of the files under folder ``d`` (a cache entry, local or remote-shard)."""
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file())


def _make_room(root: Path, incoming: int, keep: Path) -> None:
    """Evict the least recently used entries until ``incoming`` more bytes fit under the cap."""
    entries = [e for e in root.iterdir() if e.is_dir() and e != keep and not e.name.startswith(".")]
    sized = sorted(((e.stat().st_mtime, tree_bytes(e), e) for e in entries), key=lambda t: t[0])
    total = sum(b for _, b, _ in sized)
    cap = _cap_bytes()
    for _, b, e in sized:
        if total + incoming <= cap:
            break
        shutil.rmtree(e, ignore_errors=True)  # open readers keep their file (POSIX unlink)
        total -= b


def fetch(url: str, *, progress: Callable[[int, int], None] | None = None) -> Path:
    """The local copy of remote shard ``url``, downloaded into the capped cache if not there.

    The entry is keyed by the URL and the object's ETag/size, so a changed object is fetched
    again. The download goes to a temp file that is renamed only when complete.

    Args:
        progress: called with (bytes so far, total) after each block.

    Raises:
        ShardError: the read failed after the retries (one line).
        DatasetError: no such object, or access denied.
    """
    fs, path = _fs(url)
    info = _retrying(url, lambda: fs.info(path))
    size = int(info.get("size") or 0)
    tag = str(
        info.get("ETag") or info.get("etag") or info.get("md5Hash") or info.get("mtime") or ""
    )
    key = hashlib.sha1(f"{url}\0{tag}\0{size}".encode()).hexdigest()[:24]
    root = cache_root()
    entry = root / key
    local = entry / url_name(url)
    if local.is_file() and local.stat().st_size == size:
        os.utime(entry)  # most recently used
        _record_url(entry, url)  # an entry fetched before entries recorded their URL
        return local
    entry.mkdir(parents=True, exist_ok=True)
    _make_room(root, size, keep=entry)

    def download() -> Path:
        fd, tmp = tempfile.mkstemp(prefix=f".{local.name}.", dir=entry)
        try:
            with os.fdopen(fd, "wb") as out, fs.open(path, "rb", block_size=BLOCK) as f:
                done = 0
                while block := f.read(BLOCK):
                    out.write(block)
                    done += len(block)
                    if progress is not None:
                        progress(done, size)
                out.flush()
                os.fsync(out.fileno())
            if done != size:
                raise OSError(f"got {done} of {size} bytes")
            os.replace(tmp, local)
            _record_url(entry, url)  # only beside a complete shard
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return local

    return _retrying(url, download)


def _record_url(entry: Path, url: str) -> None:
    """Write ``url`` into the entry (temp file + rename: a reader never sees half of it)."""
    dest = entry / URL_FILE
    if dest.is_file():
        return
    fd, tmp = tempfile.mkstemp(prefix=f"{URL_FILE}.", dir=entry)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(str(url))
    os.replace(tmp, dest)


def clear_cache(url: str) -> tuple[int, int, list[str]]:
    """Delete the cache entries of remote ``url``: the shard's, or those of the shards directly
    under the folder (the ones :func:`shard_urls` lists). Other URLs' entries stay. Needs no
    network: each entry records its URL when fetched.

    Returns:
        (entries removed, bytes freed, the cache folder if any was removed).
    """
    root = cache_root()
    target = str(url).rstrip("/")
    entries = []
    for e in sorted(root.iterdir()) if root.is_dir() else ():
        f = e / URL_FILE
        if e.is_dir() and f.is_file():
            held = f.read_text(encoding="utf-8").strip()
            if held == target or url_parent(held) == target:
                entries.append(e)
    freed = sum(map(tree_bytes, entries))
    for e in entries:
        shutil.rmtree(e, ignore_errors=True)
    return len(entries), freed, [str(root)] if entries else []
