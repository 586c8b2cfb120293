"""Checks of a shard or dataset folder (``vopdata validate``): one line per problem."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vopdata.errors import VopdataError

if TYPE_CHECKING:
    from vopdata.io.mcapraw import RawMessages
    from vopdata.io.reader import ShardColumns

__all__ = ["LABEL_TOLERANCE", "validate", "validate_shard"]

LABEL_TOLERANCE = 1e-4  # m/s of slack on label bounds (float32 storage)


def validate_shard(path: Path) -> list[str]:
    """Problems of one shard, each a one-line string naming the file."""
    from vopdata.io import open_raw
    from vopdata.io.reader import decode_shard
    from vopdata.schema import parse_topic

    try:
        raw = open_raw(path)
    except VopdataError as exc:
        return [str(exc)]
    out = []
    name = path.name
    if raw.damage:
        out.append(f"{name}: damaged ({raw.damage}); complete chunks before it are readable")
    elif not raw.complete:
        out.append(f"{name}: not finalised (no MCAP footer); re-collect this shard")
    # Per-env log times must increase, in file order.
    env_of = np.full(65536, -1, dtype=np.int64)  # channel id -> env, for scan channels
    for cid, ch in raw.channels.items():
        if (t := parse_topic(ch.topic)) and t.kind == "scan":
            env_of[cid] = t.env
    scan_rows = np.flatnonzero(env_of[raw.channel] >= 0)
    envs = env_of[raw.channel[scan_rows]]
    times = raw.log_time_ns[scan_rows]
    order = np.argsort(envs, kind="stable")  # per env, in file order
    e_s, t_s = envs[order], times[order]
    first = np.searchsorted(e_s, e_s)  # (n,) where each row's env begins
    bad = np.flatnonzero((e_s[1:] == e_s[:-1]) & (np.diff(t_s) <= 0))  # row i -> i + 1
    for e in np.unique(e_s[bad]).tolist():
        i = int(bad[e_s[bad] == e][0])
        out.append(f"{name}: env {e}: log time not increasing at scan {i + 1 - int(first[i])} "
                   f"({int(t_s[i])} -> {int(t_s[i + 1])} ns)")  # fmt: skip
    try:
        cols = decode_shard(path, raw)
    except VopdataError as exc:
        return out + [str(exc)]
    a = cols.arrays
    scans = a["scans"]
    # +inf means "no return" (REP 117); NaN, -inf and negative ranges are invalid, except that
    # beams outside a shard's scan_fov (1.2.0) must be NaN: unseen, not free.
    seen = np.ones(scans.shape[1], bool)
    if cols.scan_fov is not None:
        from vopdata.schema import fov_beam_mask

        seen = fov_beam_mask(*cols.scan_fov, scans.shape[1])  # (B,)
        not_nan = ~np.isnan(scans[:, ~seen])
        if not_nan.any():
            out.append(f"{name}: {int(not_nan.sum())} scan ranges outside scan_fov are not NaN "
                       "(policy: NaN marks an unseen beam); re-collect this shard")  # fmt: skip
    inside = scans[:, seen]
    for what, mask in (("NaN", np.isnan(inside)), ("-inf", np.isneginf(scans)),
                       ("negative", scans < 0)):  # fmt: skip
        if mask.any():
            out.append(f"{name}: {int(mask.sum())} {what} scan ranges (policy: finite >= 0, "
                       "or +inf for no return; NaN only outside scan_fov)")  # fmt: skip
    if a.get("obstacles") is not None and a["obstacles"].shape[1]:
        out.extend(_object_problems(name, np.asarray(a["obstacles"], np.float64)))
    for set_id, meta in cols.label_meta.items():
        lab = a[f"label/{set_id}"]
        if lab.shape[1] != meta.directions:
            out.append(f"{name}: label {set_id}: {lab.shape[1]} directions, config says "
                       f"{meta.directions}")  # fmt: skip
        missing = np.isnan(lab).any(axis=(1, 2))
        if missing.any():
            out.append(f"{name}: label {set_id}: {int(missing.sum())} samples have no label")
        lo, hi = lab[~missing, :, 0], lab[~missing, :, 1]
        tol = LABEL_TOLERANCE
        bad = (lo < -tol) | (lo > hi + tol) | (hi > meta.v_max + tol)
        if bad.any():
            out.append(f"{name}: label {set_id}: {int(bad.sum())} intervals outside "
                       f"0 <= v_lo <= v_hi <= v_max={meta.v_max}")  # fmt: skip
    out += _check_estimates(name, raw, cols)
    # Rows are sorted by (env, time): episode runs per env, without a loop over envs.
    env, ep, step = a["env"].astype(np.int64), a["episode"], a["step"]
    new_env = np.r_[True, env[1:] != env[:-1]]  # (n,)
    change = new_env | np.r_[True, ep[1:] != ep[:-1]]  # (n,) an episode run starts here
    envs_u, env_idx = np.unique(env, return_inverse=True)
    runs = np.bincount(env_idx[change], minlength=len(envs_u))  # episode runs per env
    pairs = np.unique(np.stack([env, ep.astype(np.int64)]), axis=1)  # distinct (env, episode)
    distinct = np.bincount(np.searchsorted(envs_u, pairs[0]), minlength=len(envs_u))
    # A shard is a window of a running sim: only its first episode per env may start late.
    late = np.bincount(env_idx[change & ~new_env & (step != 0)], minlength=len(envs_u))
    gap = np.r_[False, (~change[1:]) & (np.diff(step) != 1)]  # (n,) at the row after a gap
    gaps = np.bincount(env_idx[gap], minlength=len(envs_u))
    for k in np.flatnonzero((distinct != runs) | (late > 0) | (gaps > 0)).tolist():
        e = int(envs_u[k])
        if distinct[k] != runs[k]:
            out.append(f"{name}: env {e}: an episode id resumes after another episode")
        if late[k]:
            out.append(f"{name}: env {e}: {int(late[k])} episodes do not start at step 0")
        if gaps[k]:
            out.append(f"{name}: env {e}: {int(gaps[k])} step gaps inside episodes")
    return out


def _check_estimates(name: str, raw: RawMessages, cols: ShardColumns) -> list[str]:
    """Estimated obstacle states (``estimates/ID``, since 1.3.0): each set goes with its label
    set, every message is a sample's, every row a moving circle with finite state."""
    from vopdata.io.reader import decode_estimates
    from vopdata.schema import (
        OBS_DYNAMIC,
        OBS_KIND,
        OBS_SIZE_X,
        OBS_VX,
        OBS_VY,
        OBS_X,
        OBS_Y,
        ObstacleKind,
        parse_topic,
    )

    kinds = {k for k in (parse_topic(ch.topic) for ch in raw.channels.values()) if k}
    out = []
    for kind in sorted({k.kind for k in kinds if k.kind.startswith("estimates/")}):
        cid = kind.split("/", 1)[1]
        if cid not in cols.label_meta:
            out.append(f"{name}: {kind} has no label set {cid} beside it (estimates go with "
                       "the labels made from them); relabel with `vopdata label --hindsight "
                       "--replace`")  # fmt: skip
        est = decode_estimates(raw, cols, cid)
        if est.unmatched:
            out.append(f"{name}: {kind}: {est.unmatched} messages match no sample's env and time")
        o = est.obstacles
        row = ~np.isnan(o[..., OBS_X])
        state = o[..., [OBS_X, OBS_Y, OBS_VX, OBS_VY, OBS_SIZE_X]][row]
        bad = ~np.isfinite(state).all(axis=1) | (state[:, 4] <= 0)
        bad |= (o[..., OBS_DYNAMIC][row] != 1) | (o[..., OBS_KIND][row] != ObstacleKind.CIRCLE)
        if bad.any():
            out.append(f"{name}: {kind}: {int(bad.sum())} rows are not moving circles with "
                       "finite position, velocity and size > 0")  # fmt: skip
    return out


def _object_problems(name: str, ob: np.ndarray) -> list[str]:
    """The obstacle rows' object ids (schema 1.3.0) against their messages: each row's object
    is a row of the same message, that row is its own object, and only POLYGON pieces share
    one, moving as one and seen as one (the same velocity, dynamic flag and visible_fraction).

    Args:
        ob: (n, M, OBSTACLE_FIELDS) one shard's decoded rows (1.2.0 shards read as one object
            per row, so they pass).
    """
    from vopdata.schema import (
        OBS_DYNAMIC,
        OBS_ID,
        OBS_KIND,
        OBS_OBJECT,
        OBS_VISIBLE,
        OBS_VX,
        OBS_VY,
        OBS_X,
        ObstacleKind,
        object_rows,
    )  # fmt: skip

    fix = "re-collect this shard, or fix its producer (schema/README.md: Obstacle.object_id)"
    present = ~np.isnan(ob[..., OBS_X])  # (n, M)
    first = object_rows(ob)  # (n, M) the row of each row's object, -1: not in the message
    out = []
    missing = present & (first < 0)
    if missing.any():
        out.append(f"{name}: {int(missing.sum())} obstacle rows name an object (object_id) that "
                   f"is not a row of their message; {fix}")  # fmt: skip
    ok = present & (first >= 0)
    n_idx = np.broadcast_to(np.arange(ob.shape[0])[:, None], first.shape)
    head = ob[n_idx, np.maximum(first, 0)]  # (n, M, F) each row's object's row
    alien = ok & (head[..., OBS_OBJECT] != head[..., OBS_ID])
    if alien.any():
        out.append(f"{name}: {int(alien.sum())} obstacle rows name as their object a row that "
                   f"belongs to another object; {fix}")  # fmt: skip
    count = np.zeros(first.shape, np.int64)
    np.add.at(count, (n_idx[ok], first[ok]), 1)
    multi = ok & (count[n_idx, np.maximum(first, 0)] > 1)  # rows of objects of several rows
    not_poly = multi & (ob[..., OBS_KIND] != ObstacleKind.POLYGON)
    if not_poly.any():
        out.append(f"{name}: {int(not_poly.sum())} rows of objects of several rows are not "
                   f"POLYGON (only a shape's convex pieces share an object); {fix}")  # fmt: skip
    cols = [OBS_VX, OBS_VY, OBS_DYNAMIC]
    apart = multi & (ob[..., cols] != head[..., cols]).any(-1)
    if apart.any():
        out.append(f"{name}: {int(apart.sum())} pieces move unlike their object's first row "
                   f"(vx, vy, dynamic differ); {fix}")  # fmt: skip
    vis, hvis = ob[..., OBS_VISIBLE], head[..., OBS_VISIBLE]
    unlike = multi & ~((vis == hvis) | (np.isnan(vis) & np.isnan(hvis)))
    if unlike.any():
        out.append(f"{name}: {int(unlike.sum())} pieces have a visible_fraction other than "
                   f"their object's; {fix}")  # fmt: skip
    return out


def validate(path: str) -> list[str]:
    """Problems of a shard or dataset folder (empty when valid)."""
    from vopdata.io import list_shards, read_manifest, remote

    url = remote.is_remote(path)
    root = path if url else Path(remote.localize(path))
    try:
        found = list_shards(root)
        folder = not str(path).endswith(".mcap") if url else Path(root).is_dir()
        manifest = read_manifest(root) if folder else None
        # Remote shards (URL strings) are fetched one at a time through the capped cache and
        # named as on the server; local ones are Paths already.
        files = [_Fetched(str(u)) if url else Path(u) for u in found]
    except VopdataError as exc:
        return [str(exc)]
    out: list[str] = []
    if manifest is not None:
        listed = {s["path"]: s for s in manifest.get("shards", [])}
        for f in files:
            entry = listed.pop(f.name, None)
            if entry is None:
                out.append(f"{f.name}: not in manifest.json; run `vopdata label` or re-collect "
                           "to rebuild it")  # fmt: skip
            else:
                out.extend(_against_manifest(f.name, _local(f), entry))
        for missing in listed:
            out.append(f"{missing}: listed in manifest.json but missing from the folder")
    for f in files:
        try:
            out.extend(validate_shard(_local(f)))
        except VopdataError as exc:  # a fetch that failed after its retries
            out.append(str(exc))
    return out


def _against_manifest(name: str, path: Path, entry: dict[str, Any]) -> list[str]:
    """One line per way a shard differs from its manifest entry: sha256, sample count, label
    sets (the last two from the shard's MCAP summary; a shard without one, unfinalised or
    damaged, is reported by :func:`validate_shard` instead)."""
    from vopdata.io.dataset import shard_summary
    from vopdata.io.mcapraw import read_summary

    have = shard_summary(path)
    out = []
    if have["sha256"] != entry.get("sha256"):
        out.append(f"{name}: sha256 differs from manifest.json (modified or damaged)")
    if read_summary(path) is None:
        return out
    fix = "run `vopdata label` or re-collect to rebuild it"
    if have["samples"] != entry.get("samples"):
        out.append(f"{name}: manifest.json says {entry.get('samples')} samples, the shard holds "
                   f"{have['samples']}; {fix}")  # fmt: skip
    listed = sorted(entry.get("label_sets") or [])
    if have["label_sets"] != listed:
        out.append(f"{name}: manifest.json lists label sets [{', '.join(listed)}], the shard "
                   f"holds [{', '.join(have['label_sets'])}]; {fix}")  # fmt: skip
    return out


class _Fetched:
    """A remote shard: its name on the server, its local copy fetched on first use."""

    def __init__(self, url: str) -> None:
        from vopdata.io.remote import url_name

        self.url, self.name = url, url_name(url)
        self.path: Path | None = None


def _local(f: Path | _Fetched) -> Path:
    if isinstance(f, _Fetched):
        from vopdata.io.remote import fetch

        if f.path is None or not f.path.is_file():  # fetched once, unless the cap evicted it
            f.path = fetch(f.url)
        return f.path
    return f
