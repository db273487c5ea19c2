"""The pipeline store on a local directory and on S3 (a moto server on 127.0.0.1)."""

from __future__ import annotations

import socket

import pyarrow.fs as pafs
import pytest

from pipeline.config import JobConfig, build_job, stage_config_hash
from pipeline.manifest import DONE, FAILED, SKIPPED, UnitResult, read_error, read_manifest
from pipeline.stages import StageSpec, run_unit
from pipeline.store import Store

BUCKET = "splatlabel-test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server():
    moto_server = pytest.importorskip("moto.server")
    port = free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    fs = pafs.S3FileSystem(endpoint_override=f"http://127.0.0.1:{port}", access_key="test",
                           secret_key="test", region="us-east-1", allow_bucket_creation=True)
    fs.create_dir(BUCKET)
    yield fs
    server.stop()


@pytest.fixture(params=["local", "s3"])
def store(request, tmp_path):
    if request.param == "local":
        return Store(str(tmp_path / "store"))
    fs = request.getfixturevalue("s3_server")
    prefix = f"{BUCKET}/{request.node.name.replace('[', '-').replace(']', '')}"
    return Store(f"s3://{prefix}", filesystem=fs, root=prefix)


def test_write_read_list_delete(store, tmp_path):
    store.write_bytes("work/a/x.bin", b"abc")
    local = tmp_path / "src.bin"
    local.write_bytes(b"12345")
    store.put_file(local, "work/a/sub/y.bin")
    assert store.read_bytes("work/a/x.bin") == b"abc"
    assert [(e.path, e.size) for e in store.list_files("work/a")] == [
        ("work/a/sub/y.bin", 5), ("work/a/x.bin", 3)]
    assert store.list_dirs("work") == ["a"]
    assert store.get_file("work/a/sub/y.bin", tmp_path / "back.bin").read_bytes() == b"12345"
    store.delete("work/a")
    assert not store.exists("work/a/x.bin")
    assert store.list_files("work/a") == []


def test_local_write_leaves_no_temporary_files(tmp_path):
    store = Store(str(tmp_path / "s"))
    for i in range(3):
        store.write_bytes("d/f.txt", str(i).encode())
    assert [e.path for e in store.list_files("d")] == ["d/f.txt"]
    assert store.read_bytes("d/f.txt") == b"2"


def test_missing_file_is_a_data_error(store):
    from splatlabel.errors import DataError

    with pytest.raises(DataError, match="missing.bin"):
        store.read_bytes("missing.bin")


CALLS: list[str] = []


def write_stage(ctx, inputs):
    """Test double: writes one file whose content depends on the semantics seed."""
    CALLS.append(ctx.unit)
    ctx.output(f"work/{ctx.seq}/fake/{ctx.unit}/out.txt").write_text(
        f"seed={ctx.config.semantics.seed}")
    return {"n": 1}


def broken_stage(ctx, inputs):
    """Test double: writes a file, then fails before the commit."""
    ctx.output(f"work/{ctx.seq}/fake/{ctx.unit}/out.txt").write_text("partial")
    raise ValueError("boom")


def ctx_args(store: Store, cfg: JobConfig) -> dict:
    return {"config": cfg, "store": store, "seq": "00", "unit": "u0", "params": {}}


def job(seed: int = 0) -> JobConfig:
    return build_job({"sequence": "/nowhere/00", "store": "unused", "semantics.source": "oracle",
                      "semantics.seed": seed})


def test_commit_then_skip_then_redo_on_changed_config(store):
    spec = StageSpec("precompute", write_stage)
    CALLS.clear()
    first = run_unit(spec, ctx_args(store, job(0)))
    assert first.status == DONE
    manifest = read_manifest(store, "00", "precompute", "u0")
    assert manifest is not None and manifest.digest == first.manifest.digest
    assert manifest.config_hash == stage_config_hash(job(0), "precompute")
    assert list(manifest.files) == ["work/00/fake/u0/out.txt"]
    again = run_unit(spec, ctx_args(store, job(0)))
    assert again.status == SKIPPED and CALLS == ["u0"]
    changed = run_unit(spec, ctx_args(store, job(1)))
    assert changed.status == DONE and CALLS == ["u0", "u0"]
    assert store.read_bytes("work/00/fake/u0/out.txt") == b"seed=1"


def test_changed_input_digest_redoes_and_blocked_input_blocks(store):
    spec = StageSpec("precompute", write_stage)
    upstream = run_unit(spec, ctx_args(store, job(0)))
    down = StageSpec("train", write_stage)
    args = dict(ctx_args(store, job(0)), unit="d0")
    assert run_unit(down, args, upstream).status == DONE
    assert run_unit(down, args, upstream).status == SKIPPED
    other = run_unit(spec, dict(ctx_args(store, job(5)), unit="u1"))
    assert run_unit(down, args, other).status == DONE  # a different input manifest digest
    failed = UnitResult("precompute", "u2", FAILED, error="x")
    assert run_unit(down, args, failed).status == "blocked"


def test_failure_is_recorded_and_nothing_committed(store):
    result = run_unit(StageSpec("train", broken_stage), ctx_args(store, job(0)))
    assert result.status == FAILED and "ValueError: boom" in result.error
    assert read_manifest(store, "00", "train", "u0") is None
    assert not store.exists("work/00/fake/u0/out.txt")  # outputs are committed only on success
    error = read_error(store, "00", "train", "u0")
    assert "Traceback" in error["traceback"] and "boom" in error["traceback"]


def test_manifest_is_invalid_when_a_file_went_missing(store):
    spec = StageSpec("precompute", write_stage)
    run_unit(spec, ctx_args(store, job(0)))
    store.delete("work/00/fake/u0/out.txt")
    assert run_unit(spec, ctx_args(store, job(0))).status == DONE


def read_stage(ctx, inputs):
    """Test double: reads its input's file through ctx.fetch (a download on S3)."""
    (upstream,) = inputs.values()
    text = ctx.fetch(next(iter(upstream.files))).read_text()
    ctx.output(f"work/{ctx.seq}/fake/{ctx.unit}/copy.txt").write_text(text.upper())
    return {}


def test_downstream_reads_upstream_files_through_the_store(store, tmp_path):
    upstream = run_unit(StageSpec("precompute", write_stage), ctx_args(store, job(3)))
    down = run_unit(StageSpec("train", read_stage), dict(ctx_args(store, job(3)), unit="d"),
                    upstream)
    assert down.status == DONE, down.error
    assert store.read_bytes("work/00/fake/d/copy.txt") == b"SEED=3"
    local = store.fetch_dir("work/00/fake", tmp_path / "cache")
    assert sorted(p.name for p in local.rglob("*.txt")) == ["copy.txt", "out.txt"]
    assert local.name == "fake"  # a sequence keeps its name (splatlabel reads it from there)
    whole = store.fetch_dir("", tmp_path / "cache")  # the root (a sequence URI is fetched so)
    assert (whole / "work" / "00" / "fake" / "d" / "copy.txt").read_bytes() == b"SEED=3"


def constant_stage(ctx, inputs):
    """Test double: output independent of the settings."""
    ctx.output(f"work/{ctx.seq}/fake/{ctx.unit}/const.txt").write_text("same bytes")
    return {}


def test_identical_recomputed_output_keeps_dependants_valid(store):
    spec = StageSpec("precompute", constant_stage)
    first = run_unit(spec, ctx_args(store, job(0)))
    down = StageSpec("train", write_stage)
    args = dict(ctx_args(store, job(0)), unit="d0")
    assert run_unit(down, args, first).status == DONE
    recomputed = run_unit(spec, ctx_args(store, job(1)))  # new settings: recomputed ...
    assert recomputed.status == DONE and recomputed.manifest.digest == first.manifest.digest
    assert run_unit(down, args, recomputed).status == SKIPPED  # ... same bytes: nothing to redo
