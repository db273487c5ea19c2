"""A stale Ray address never hangs a job: with no address named or inherited the job starts an
embedded Ray whatever Ray's address file says, and an address that does not answer ends the job
within its connect timeout, naming the address and where it came from.

Each test points TMPDIR (where Ray keeps `ray/ray_current_cluster`) at its own folder holding the
address of a dead head, as a `ray start` whose processes were killed leaves it."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from pipeline.cluster import ray_address_file, resolve_address
from pipeline.settings import ClusterConfig

REPO = Path(__file__).resolve().parents[1]
EMBEDDED_TIMEOUT_S = 240  # an embedded ray.init on a loaded 2-core machine (about 10 s idle)
FAIL_WITHIN_S = 60  # a stale address must end the job this fast (imports included)
RAY_VARIABLES = ("RAY_ADDRESS", "RAY_JOB_ID", "RAY_TMPDIR")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def stale_cluster(monkeypatch):
    """(temp dir with a stale address file, that address); TMPDIR points at the temp dir."""
    temp = Path(tempfile.mkdtemp(prefix="rst"))  # short: an embedded Ray's sockets go below it
    address = f"127.0.0.1:{free_port()}"  # nothing listens there: the head is gone
    (temp / "ray").mkdir()
    (temp / "ray" / "ray_current_cluster").write_text(address + "\n")
    for name in RAY_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("TMPDIR", str(temp))
    yield temp, address
    shutil.rmtree(temp, ignore_errors=True)


def test_address_file_is_where_ray_keeps_it(stale_cluster):
    from ray._common.utils import get_ray_address_file

    assert ray_address_file() == Path(get_ray_address_file(None))
    assert ray_address_file().read_text().strip() == stale_cluster[1]


def test_where_the_address_comes_from(stale_cluster, monkeypatch):
    temp, address = stale_cluster
    assert resolve_address(ClusterConfig()) is None  # the stale file alone is never joined
    monkeypatch.setenv("RAY_JOB_ID", "02000000")  # under `ray job submit` without RAY_ADDRESS
    found = resolve_address(ClusterConfig())
    assert found.address == address and str(temp / "ray" / "ray_current_cluster") in found.source
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.5:6379")  # what `ray job submit` sets
    found = resolve_address(ClusterConfig())
    assert (found.address, found.source) == ("10.0.0.5:6379", "RAY_ADDRESS, set by `ray job "
                                                              "submit`")
    found = resolve_address(ClusterConfig(address="10.0.0.9:6379"))
    assert (found.address, found.source) == ("10.0.0.9:6379", "--address")


def run_job_cli(args: list[str], env: dict) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    done = subprocess.run([sys.executable, "jobs/label_sequence.py", "--sequence", "/nowhere/00",
                           "--out", "/nowhere/store", "--semantics", "oracle", *args], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=FAIL_WITHIN_S * 3)
    return done, time.monotonic() - started


@pytest.mark.parametrize("how", ["address file", "--address"])
def test_a_dead_address_ends_the_job_quickly_naming_it(stale_cluster, how):
    temp, address = stale_cluster
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if how == "address file":  # `ray job submit` that gave no RAY_ADDRESS: Ray's file decides
        done, took = run_job_cli(["--connect-timeout", "2"], dict(env, RAY_JOB_ID="02000000"))
        where = f"Ray's address file {temp / 'ray' / 'ray_current_cluster'}"
    else:
        done, took = run_job_cli(["--address", address, "--connect-timeout", "2"], env)
        where = "--address"
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"the Ray cluster at {address} (from {where}" in done.stderr
    assert "did not answer within 2 s" in done.stderr and "--connect-timeout" in done.stderr
    assert ("ray stop" in done.stderr) == (how == "address file")
    assert took < FAIL_WITHIN_S


SCRIPT = """
import sys, time
sys.path.insert(0, {repo!r})
import ray
from pipeline.config import build_job
from pipeline.job import connect_ray
cfg = build_job({{"sequence": "s", "store": "o", "semantics.source": "oracle",
                  "cluster.num_cpus": 1}})
started = time.monotonic()
print(connect_ray(cfg), ray.get_runtime_context().gcs_address, flush=True)
ray.shutdown()
"""


def test_no_address_starts_an_embedded_ray_despite_the_stale_file(stale_cluster):
    temp, address = stale_cluster
    done = subprocess.run([sys.executable, "-c", SCRIPT.format(repo=str(REPO))], cwd=REPO,
                          env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True,
                          text=True, timeout=EMBEDDED_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-3000:]
    said, gcs = done.stdout.split()[:-1], done.stdout.split()[-1]
    assert " ".join(said) == "started an embedded local Ray" and gcs != address
    assert any((temp / "ray").glob("session_*"))  # its session lives under this test's TMPDIR
