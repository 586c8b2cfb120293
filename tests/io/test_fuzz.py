"""The readers under random damage (hypothesis): salvage every complete chunk before it, or refuse.

A tiny real shard (many small chunks, one label set) and its manifest are truncated, flipped,
zeroed or extended with garbage. ``info``, ``validate``, ``label`` and ``load_samples`` must then
return, or raise one :class:`VopdataError` line; nothing else, and never hang. What they return
is checked against the intact file: a truncated shard yields exactly the samples of the chunks
that end before the cut (found with the ``mcap`` package's own reader), a shard with garbage
appended yields all of them, and no damage ever yields a sample that differs from the intact one.
"""

from __future__ import annotations

import faulthandler
import shutil
import signal
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from synthetic import write_synthetic

from vopdata.cli import main
from vopdata.errors import VopdataError
from vopdata.io import load_samples, open_raw
from vopdata.io.dataset import MANIFEST, read_manifest
from vopdata.io.info import dataset_info
from vopdata.io.validate import validate
from vopdata.labels import LabelConfig
from vopdata.labels.dataset import label_dataset

SHARD = "shard-00000.mcap"
CALL_LIMIT_S = 30  # generous: each call takes milliseconds; a hang fails instead of hanging CI
SAMPLE_KINDS = ("scan", "robot", "info", "obstacles")  # a sample needs all of them (not labels)
# Outcomes per damaged file, printed at the end (pytest -s): loaded with the damage noted, loaded
# with nothing to note (the damage hit no byte that is read), or refused with one line.
COUNTS = {t: {"noted": 0, "clean": 0, "refused": 0} for t in ("shard", "manifest")}


def _records(data: bytes):
    """(offset, opcode, length) of every top-level record of an intact file, framed by hand."""
    pos, out = 8, []
    while pos + 9 <= len(data) - 8:
        op, ln = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, ln))
        pos += 9 + ln
    return out


def _chunk_map(path: Path) -> tuple[list[int], list[set], int]:
    """File offset where each chunk record ends, the (env, time, kind) of the per-sample
    messages in each, and the offset of the DataEnd record.

    Independent of vopdata's reader: record framing by :func:`_records`, chunk contents by
    the ``mcap`` package.
    """
    from mcap.reader import breakup_chunk
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader

    records = _records(path.read_bytes())
    ends = [pos + 9 + ln for pos, op, ln in records if op == 0x06]
    data_end = next(pos for pos, op, _ in records if op == 0x0F)  # DataEnd: the summary follows
    topics, samples = {}, []
    for rec in StreamReader(str(path), emit_chunks=True).records:
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Chunk):
            parts = set()  # (env, time, kind) of the per-sample messages in this chunk
            for m in breakup_chunk(rec, validate_crc=True):
                if isinstance(m, Channel):
                    topics[m.id] = m.topic
                elif isinstance(m, Message):
                    _, env, kind = topics[m.channel_id].split("/", 2)
                    if kind in SAMPLE_KINDS:
                        parts.add((int(env[4:]), m.log_time, kind))
            samples.append(parts)
    assert len(ends) == len(samples) > 5
    return ends, samples, data_end


class _Intact(SimpleNamespace):
    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing example
        return f"<intact shard of {len(self.shard)} bytes, {len(self.ends)} chunks>"


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    """One labelled shard of 2 envs x 12 steps in ~1.5 kB chunks, its manifest and chunk map."""
    import vopdata.io.shard as shard_mod

    root = tmp_path_factory.mktemp("fuzz")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("VOPDATA_CACHE", "off")  # every read decodes the damaged bytes themselves
        mp.setattr(shard_mod, "CHUNK_SIZE", 1500)
        ds = write_synthetic(root / "intact", shards=1, envs=2, steps=12, beams=16, m=3)
        label_dataset(ds, config=LabelConfig(directions=8), progress=False)
        a = load_samples(ds, history=1, cache=False)
        ends, samples, data_end = _chunk_map(ds / SHARD)
        yield _Intact(
            shard=(ds / SHARD).read_bytes(),
            manifest=(ds / MANIFEST).read_bytes(),
            ends=ends,
            chunk_samples=samples,
            data_end=data_end,
            rows={
                (int(e), int(t)): i for i, (e, t) in enumerate(zip(a.env, a.time_ns, strict=True))
            },
            arrays=a,
            work=root / "work",
        )
    for target, c in COUNTS.items():
        print(f"\nfuzz {target}: {sum(c.values())} corruptions: {c['noted']} loaded with the "
              f"damage noted, {c['clean']} loaded with nothing to note, {c['refused']} refused")  # fmt: skip


def _bounded(fn):
    """Run ``fn()``: its result or the one-line VopdataError message; anything else fails."""

    def alarm(*_):
        raise AssertionError(f"a call ran past {CALL_LIMIT_S} s (a loop on damaged input?)")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(CALL_LIMIT_S)
    # A loop inside compiled code never sees the alarm: this ends the process instead.
    faulthandler.dump_traceback_later(3 * CALL_LIMIT_S, exit=True)
    try:
        return fn(), None
    except VopdataError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg, repr(msg)
        return None, msg
    finally:
        faulthandler.cancel_dump_traceback_later()
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _write(intact, shard: bytes, manifest: bytes) -> Path:
    work = intact.work
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    (work / SHARD).write_bytes(shard)
    (work / MANIFEST).write_bytes(manifest)
    return work


def _check_samples(intact, a) -> set:
    """Every loaded sample exists in the intact shard with the same values; returns their keys."""
    keys = [(int(e), int(t)) for e, t in zip(a.env, a.time_ns, strict=True)]
    assert len(set(keys)) == len(keys), "a sample appears twice"
    full = intact.arrays
    idx = np.asarray([intact.rows.get(k, -1) for k in keys])
    assert (idx >= 0).all(), "a sample that the intact shard does not have"
    np.testing.assert_array_equal(a.scans, full.scans[idx])
    np.testing.assert_array_equal(a.robot, full.robot[idx])
    np.testing.assert_array_equal(a.episode, full.episode[idx])
    for k, lab in a.labels.items():
        have = ~np.isnan(lab).any(axis=(1, 2))  # labels of a lost chunk are missing, not wrong
        np.testing.assert_array_equal(lab[have], full.labels[k][idx][have])
    return set(keys)


def _expected_before(intact, offset: int) -> set:
    """The complete samples of the chunks that end at or before ``offset``: every one whose
    scan, robot, obstacle and episode messages all lie in those chunks."""
    parts = {p for end, c in zip(intact.ends, intact.chunk_samples, strict=True) if end <= offset
             for p in c}  # fmt: skip
    return {(e, t) for e, t, k in parts if k == "scan"
            if all((e, t, kind) in parts for kind in SAMPLE_KINDS)}  # fmt: skip


def _all_calls(intact, work: Path, shard: bytes, target: str | None = None) -> tuple:
    """info, validate, load and label on the damaged folder; returns load's outcome."""
    info, info_err = _bounded(lambda: dataset_info(str(work)))
    problems, _ = _bounded(lambda: validate(str(work)))
    if shard != intact.shard:
        assert problems, "damage that validate does not report"  # the manifest's sha256 at least
    # Without --skip-damaged the loader refuses damage in one line; with it, it salvages.
    strict, strict_err = _bounded(lambda: load_samples(work, history=1, cache=False))
    loaded, load_err = _bounded(
        lambda: load_samples(work, history=1, cache=False, skip_damaged=True)
    )
    if strict is None and loaded is not None:
        assert "--skip-damaged" in strict_err, strict_err  # refused as damaged, not otherwise
    raw, raw_err = _bounded(lambda: open_raw(work / SHARD))
    report, _ = _bounded(lambda: label_dataset(work, config=LabelConfig(directions=12),
                                               progress=False))  # fmt: skip
    if raw is not None and (raw.damage or not raw.complete):
        # A damaged shard is never rewritten into one that looks complete.
        assert (work / SHARD).read_bytes() == shard
        assert report is None or report.count("damaged") == 1
    if loaded is not None and info is not None:
        assert info["samples"] == len(loaded.time_ns)
    if target is not None:
        noted = info is not None and info["damaged"] or info_err is not None
        outcome = "refused" if loaded is None else "noted" if noted else "clean"
        COUNTS[target][outcome] += 1
    return loaded, load_err


position = st.integers(0, 1 << 30)  # taken modulo the file's length
corruption = st.one_of(
    st.tuples(st.just("truncate"), position),
    st.tuples(
        st.just("flip"), st.lists(st.tuples(position, st.integers(1, 255)), min_size=1, max_size=6)
    ),
    st.tuples(st.just("zero"), position, st.integers(1, 300)),
    st.tuples(st.just("append"), st.binary(min_size=1, max_size=300)),
)


def _apply(data: bytes, c) -> tuple[bytes, int, int]:
    """The damaged bytes, and the offsets of the first and the last byte changed."""
    b = bytearray(data)
    if c[0] == "truncate":
        cut = c[1] % len(b)
        return bytes(b[:cut]), cut, len(b) - 1
    if c[0] == "flip":
        at = [pos % len(b) for pos, _ in c[1]]
        for pos, (_, mask) in zip(at, c[1], strict=True):
            b[pos] ^= mask
        return bytes(b), min(at), max(at)
    if c[0] == "zero":
        start = c[1] % len(b)
        b[start : start + c[2]] = bytes(len(b[start : start + c[2]]))
        return bytes(b), start, min(start + c[2], len(b)) - 1
    return bytes(b) + c[1], len(b), len(b) + len(c[1]) - 1


_FUZZ = settings(deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture,
                                        HealthCheck.too_slow])  # fmt: skip


@settings(_FUZZ, max_examples=900)
@given(c=corruption)
def test_fuzzed_shard_salvages_or_refuses(intact, c):
    shard, first, last = _apply(intact.shard, c)
    work = _write(intact, shard, intact.manifest)
    loaded, err = _all_calls(intact, work, shard, "shard")
    got = _check_samples(intact, loaded) if loaded is not None else set()
    everything = _expected_before(intact, len(intact.shard))
    if c[0] == "truncate":
        # Exactly the chunks that end before the cut; none at all is a refusal.
        assert got == _expected_before(intact, first), err
        assert (loaded is None) == (not got)
    elif c[0] == "append":
        assert got == everything
    elif last < intact.data_end:
        # Damage inside the data section: at least every chunk that ends before it. (Damage
        # to the summary's copy of a schema or channel record drops the chunks after the
        # original: the reader cannot tell which of the two copies is the damaged one.)
        assert got >= _expected_before(intact, first), err


@settings(_FUZZ, max_examples=300)
@given(c=corruption)
def test_fuzzed_manifest_is_read_or_refused(intact, c):
    manifest, _, _ = _apply(intact.manifest, c)
    work = _write(intact, intact.shard, manifest)
    try:
        read_manifest(work)
    except VopdataError as exc:
        assert "manifest.json" in str(exc)
    loaded, _ = _all_calls(intact, work, intact.shard, "manifest")
    assert loaded is not None and len(_check_samples(intact, loaded)) == len(intact.rows)


def test_damage_through_the_cli(intact, capsys):
    """The CLI's side: a salvaged shard is reported, a refused one and an OSError are one line."""
    cut = intact.ends[2] + 5  # three chunks survive
    work = _write(intact, intact.shard[:cut], intact.manifest)
    assert main(["info", str(work)]) == 0
    out = capsys.readouterr().out
    n = len(_expected_before(intact, cut))
    assert f"samples         {n}" in out and f"damaged         {SHARD}: truncated" in out
    work = _write(intact, intact.shard[:40], intact.manifest)
    assert main(["info", str(work)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"vopdata info: error: {work / SHARD}: ")
    # An OSError (a disk read error, simulated: as root no permission can cause one) is one
    # line too.
    import errno

    import vopdata.io.mcapraw as mcapraw

    def eio(path, **_):
        raise OSError(errno.EIO, "Input/output error", str(path))

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mcapraw.np, "fromfile", eio)
        assert main(["validate", str(work)]) == 2
    err = capsys.readouterr().err
    assert err == f"vopdata validate: error: {work / SHARD}: input/output error\n"


def _first(data: bytes, op: int, after: int = 0) -> int:
    return next(p for p, o, _ in _records(data) if o == op and p >= after)


def _channel_record(data: bytes, cid: int, after: int) -> int:
    return next(p for p, o, _ in _records(data)
                if o == 0x04 and p >= after and struct.unpack_from("<H", data, p + 9)[0] == cid)  # fmt: skip


def _set(data: bytes, at: int, new: bytes) -> bytes:
    return data[:at] + new + data[at + len(new) :]


# Each distinct failure the fuzzer found, pinned (the fuzzer's examples vary with the code).
FOUND = {
    # The manifest is not UTF-8: UnicodeDecodeError from read_text.
    "manifest not utf-8": ("manifest", lambda d, _: d[:20] + b"\xff" + d[21:],
                           "manifest.json: not UTF-8 text (byte 20)"),
    # A string of a top-level record is not UTF-8: UnicodeDecodeError in the record scanner.
    "topic not utf-8": ("shard", lambda d, _: _set(d, d.index(b"/env_0001/scan") + 1, b"\xff"),
                        None),
    # The metadata's geometry JSON is broken: JSONDecodeError in decode_shard.
    "metadata json": ("shard", lambda d, _: _set(d, d.index(b'{"beams"') + 1, b"\x00"),
                      "its vopdata metadata is damaged (geometry:"),
    # A chunk's uncompressed size has a flipped high byte: MemoryError (a 1.69 EiB array).
    "chunk size": ("shard", lambda d, _: _set(d, _first(d, 0x06) + 9 + 16 + 7, b"\x1b"),
                   "differs from the zstd frame's"),
    # The summary's copy of channel 9 says 5: channel 5's messages were decoded as another
    # message type, and decode_messages looped for ever.
    "channel id": ("shard", lambda d, i: _set(d, _channel_record(d, 9, i.data_end) + 9, b"\x05"),
                   "declared twice, differently"),
    # A message index's opcode became a message's: a made-up message, the shard refused.
    "top-level message": ("shard", lambda d, _: _set(d, _first(d, 0x07), b"\x05"),
                          "a message record outside the file's chunks"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(FOUND))
def test_each_failure_the_fuzzer_found_stays_fixed(intact, case):
    target, damage, expect = FOUND[case]
    shard, manifest = intact.shard, intact.manifest
    if target == "shard":
        shard = damage(shard, intact)
    else:
        manifest = damage(manifest, intact)
    work = _write(intact, shard, manifest)
    loaded, err = _all_calls(intact, work, shard)
    if loaded is not None:
        _check_samples(intact, loaded)
    if expect is not None:
        raw, raw_err = _bounded(lambda: open_raw(work / SHARD))
        said = " ".join(filter(None, [err, raw_err, raw and raw.damage]))
        if target == "manifest":
            said = _bounded(lambda: read_manifest(work))[1]
        assert expect in said, said


def test_a_cut_between_a_samples_messages_drops_that_sample(intact):
    """A chunk boundary between an instant's scan and its episode message: no made-up episode."""
    cut = next(e for e, c in zip(intact.ends, intact.chunk_samples, strict=True)
               if any(k == "scan" for *_, k in c))  # fmt: skip
    work = _write(intact, intact.shard[: cut + 3], intact.manifest)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("VOPDATA_CACHE", "off")
        a = load_samples(work, history=1, cache=False, skip_damaged=True)
    keys = _check_samples(intact, a)  # episodes and steps as written, none filled in
    assert keys == _expected_before(intact, cut + 3)
    info = dataset_info(str(work))
    assert info["damaged"] and "incomplete samples dropped" in info["damaged"][0]


@pytest.mark.parametrize("at", [-28, -20])  # the footer's summary start, summary offset start
def test_a_damaged_footer_is_no_summary(intact, at):
    """A flipped high byte in the footer made the summary reader ask for exabytes (MemoryError,
    from `vopdata label`'s manifest update)."""
    from vopdata.io.mcapraw import read_summary

    work = _write(intact, _set(intact.shard, len(intact.shard) + at + 7, b"\x40"), intact.manifest)
    assert read_summary(work / SHARD) is None
