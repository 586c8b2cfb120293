"""Datasets on S3: moto's S3 server on 127.0.0.1 (dummy credentials from the environment), a
dataset uploaded to it, `vopdata info`/`validate`/`train --stream`/`eval` on its ``s3://`` URL,
the size-capped shard cache, and a read that fails mid-shard: retried, then one line."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

from train.vopsynth import tiny_config, write_dataset  # noqa: E402

from vopdata.cli import main  # noqa: E402
from vopdata.errors import ShardError  # noqa: E402
from vopdata.io import remote  # noqa: E402

BUCKET = "vopdata-test"


def _env(mp: pytest.MonkeyPatch, endpoint: str, cache: Path) -> None:
    for k, v in {
        "AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_SESSION_TOKEN": "testing", "AWS_DEFAULT_REGION": "us-east-1",
        "AWS_ENDPOINT_URL_S3": endpoint, "AWS_MAX_ATTEMPTS": "1",
        # Never a real profile or credentials file of the machine.
        "AWS_CONFIG_FILE": str(cache / "no-aws-config"),
        "AWS_SHARED_CREDENTIALS_FILE": str(cache / "no-aws-credentials"),
        "VOPDATA_REMOTE_CACHE_DIR": str(cache / "remote"), "VOPDATA_REMOTE_BACKOFF_S": "0.05",
        "VOPDATA_REMOTE_RETRIES": "2",
    }.items():  # fmt: skip
        mp.setenv(k, v)


def _fresh_s3fs() -> None:
    # fsspec reuses filesystem instances; one from another server's test must not be reused.
    import s3fs

    s3fs.S3FileSystem.clear_instance_cache()


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """(s3:// URL of an uploaded 4-shard dataset, its local copy)."""
    import boto3

    tmp = tmp_path_factory.mktemp("s3")
    local = write_dataset(tmp / "ds", shards=4, unlabelled_every=7)
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0)
    server.start()
    host, port = server.get_host_and_port()
    with pytest.MonkeyPatch.context() as mp:
        _env(mp, f"http://{host}:{port}", tmp)
        _fresh_s3fs()
        client = boto3.client("s3", endpoint_url=f"http://{host}:{port}")
        client.create_bucket(Bucket=BUCKET)
        for f in sorted(local.iterdir()):
            if f.is_file():
                client.upload_file(str(f), BUCKET, f"ds/{f.name}")
        yield f"s3://{BUCKET}/ds", local
        _fresh_s3fs()
    server.stop()


def _cli(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_info_and_validate_read_s3_through_a_capped_cache(s3, capsys, monkeypatch):
    url, local = s3
    shard = max(f.stat().st_size for f in local.glob("*.mcap"))
    monkeypatch.setenv("VOPDATA_REMOTE_CACHE_GB", str(2.5 * shard / 1e9))  # room for 2 shards
    rc, out, _ = _cli(capsys, "info", url, "--json")
    assert rc == 0
    got = json.loads(out)
    rc, out, _ = _cli(capsys, "info", str(local), "--json")
    want = json.loads(out)
    for key in ("shards", "samples", "episodes", "label_sets", "bytes", "manifest", "generator"):
        assert got[key] == want[key], key
    cached = [p for p in remote.cache_root().rglob("*.mcap")]
    assert 1 <= len(cached) <= 2  # four shards read, at most two kept under the cap
    # validate finds what it finds in the local copy (the unlabelled samples), named alike.
    rc_local, want, _ = _cli(capsys, "validate", str(local))
    rc, out, _ = _cli(capsys, "validate", url)
    assert rc == rc_local == 1 and "20 samples have no label" in out
    assert out == want.replace(str(local), url)
    rc, _, err = _cli(capsys, "info", f"s3://{BUCKET}/nothing-here")
    assert rc == 2 and err.strip().endswith(
        "no .mcap shards under this URL; check it, or upload some"
    )


def test_file_urls_are_local_paths(s3, capsys):
    _, local = s3
    rc, out, _ = _cli(capsys, "info", f"file://{local}", "--json")
    got = json.loads(out)
    rc_local, want, _ = _cli(capsys, "info", str(local), "--json")
    assert rc == rc_local == 0 and got["samples"] == json.loads(want)["samples"] > 0
    assert got["cache_dirs"] == [str(local / ".vopdata-cache")]  # read in place, not fetched


def test_train_streams_from_s3_and_eval_reads_it(s3, capsys, tmp_path):
    url, _ = s3
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=4, eval_every=2).to_dict()}))
    run = tmp_path / "run"
    rc, out, err = _cli(capsys, "train", url, "--out", str(run), "--config", str(cfg), "--stream",
                        "--loader-workers", "2", "--shuffle-buffer", "64", "--json")  # fmt: skip
    assert rc == 0, err
    assert "loader: stream (--stream)" in out and "testing" not in out + err  # no credentials
    result = json.loads(out.strip().splitlines()[-1])
    assert result["step"] == 4
    from vopdata.models import read_checkpoint

    data = read_checkpoint(run / "last.pt")["data"]
    assert all(s.startswith(f"{url}/shard-") for s in data["train"] + data["val"])
    rc, out, err = _cli(capsys, "eval", str(run / "best.pt"), url, "--json")
    assert rc == 0, err
    assert json.loads(out)["samples"] > 0


def _one_shard_server(tmp_path, monkeypatch):
    """(a moto server holding one shard at s3://BUCKET/x/a.mcap, its port, the local shard)."""
    import boto3

    local = write_dataset(tmp_path / "ds", shards=1, steps=60, envs=4)
    shard = next(local.glob("*.mcap"))
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0)
    server.start()
    host, port = server.get_host_and_port()
    _env(monkeypatch, f"http://{host}:{port}", tmp_path)
    _fresh_s3fs()
    client = boto3.client("s3", endpoint_url=f"http://{host}:{port}")
    client.create_bucket(Bucket=BUCKET)
    client.upload_file(str(shard), BUCKET, "x/a.mcap")
    monkeypatch.setattr(remote, "BLOCK", 16 << 10)  # several reads per shard
    return server, port, shard


def test_a_read_failing_mid_shard_is_retried_then_one_line(tmp_path, monkeypatch, capsys):
    server, _, _ = _one_shard_server(tmp_path, monkeypatch)
    url = f"s3://{BUCKET}/x/a.mcap"
    seen = []

    def stop_after_first_block(done, total):
        seen.append(done)
        if len(seen) == 1:
            assert done < total  # the server goes away in the middle of the shard
            server.stop()

    try:
        with pytest.raises(ShardError) as exc:
            remote.fetch(url, progress=stop_after_first_block)
    finally:
        _fresh_s3fs()
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{url}: read failed after 3 tries (")
    assert msg.endswith("check the endpoint, network and credentials and rerun (a training run "
                        "resumes from last.pt)")  # fmt: skip
    err = capsys.readouterr().err
    assert "retry 1 of 2" in err and "retry 2 of 2" in err and "testing" not in err + msg
    # Nothing that looks like a complete shard was left in the cache.
    assert not [p for p in remote.cache_root().rglob("*") if p.is_file()]


def test_a_retry_after_the_server_returns_fetches_the_whole_shard(tmp_path, monkeypatch, capsys):
    import threading

    server, port, shard = _one_shard_server(tmp_path, monkeypatch)
    monkeypatch.setenv("VOPDATA_REMOTE_BACKOFF_S", "0.5")
    servers = [server]

    def restart():  # moto keeps its buckets in-process: a new server on the port serves them
        servers.append(moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port))
        servers[-1].start()

    def blip(done, total):
        if len(servers) == 1 and not hasattr(blip, "fired"):
            blip.fired = True
            server.stop()
            threading.Timer(0.2, restart).start()

    try:
        got = remote.fetch(f"s3://{BUCKET}/x/a.mcap", progress=blip)
    finally:
        _fresh_s3fs()
        for s in servers[1:]:
            s.stop()
    assert hashlib.sha256(got.read_bytes()).digest() == hashlib.sha256(shard.read_bytes()).digest()
    assert "read failed" in capsys.readouterr().err  # it was our retry that recovered


def test_clear_cache_on_a_url_clears_that_url_s_entries(s3, capsys):
    import os

    import boto3

    url, local = s3
    client = boto3.client("s3", endpoint_url=os.environ["AWS_ENDPOINT_URL_S3"])
    for f in sorted(local.glob("*.mcap")):  # a second dataset in the same bucket
        client.upload_file(str(f), BUCKET, f"other/{f.name}")
    other = f"s3://{BUCKET}/other"
    assert _cli(capsys, "info", url, "--json")[0] == 0
    assert _cli(capsys, "info", other, "--json")[0] == 0

    def held():  # the URL each cache entry records
        return sorted((e / remote.URL_FILE).read_text() for e in remote.cache_root().iterdir())

    names = sorted(f.name for f in local.glob("*.mcap"))
    assert held() == sorted([f"{other}/{n}" for n in names] + [f"{url}/{n}" for n in names])
    entry = {(e / remote.URL_FILE).read_text(): e for e in remote.cache_root().iterdir()}
    size = remote.tree_bytes(entry[f"{url}/{names[0]}"])  # the shard and its decoded arrays
    assert size > local.joinpath(names[0]).stat().st_size
    # One shard's URL: that entry only.
    rc, out, _ = _cli(capsys, "info", f"{other}/{names[0]}", "--clear-cache")
    assert rc == 0 and out.startswith("removed 1 cache entries (")
    assert f"{other}/{names[0]}" not in held() and len(held()) == 2 * len(names) - 1
    # The folder's URL (a trailing slash alike): its shards' entries, the other dataset's kept.
    freed = sum(remote.tree_bytes(e) for u, e in entry.items() if u.startswith(url + "/"))
    rc, out, _ = _cli(capsys, "info", url + "/", "--clear-cache")
    assert rc == 0 and out.strip() == (
        f"removed {len(names)} cache entries ({freed / 1e6:.1f} MB) from {remote.cache_root()}"
        if freed >= 100_000 else
        f"removed {len(names)} cache entries ({freed / 1e3:.0f} kB) from {remote.cache_root()}"
    )  # fmt: skip
    assert held() == [f"{other}/{n}" for n in names[1:]]
    rc, out, _ = _cli(capsys, "info", url, "--clear-cache")
    assert rc == 0 and out.strip() == "removed 0 cache entries (0 kB) from -"
    # Read again, the URL is fetched afresh and still summarised.
    rc, out, _ = _cli(capsys, "info", url, "--json")
    assert rc == 0 and json.loads(out)["shards"] == len(names)
