"""One driver per store and sequence: a second one refuses naming the first (or waits for it),
a dead driver's lock is taken over, and two drivers started together compute each unit once."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_pipeline import FRAMES, outputs

from pipeline.lock import (
    Claim,
    DriverBusy,
    DriverLock,
    DriverLockLost,
    boot_id,
    claim_path,
    current_driver,
    read_claims,
)
from pipeline.settings import LockConfig
from pipeline.store import Store

REPO = Path(__file__).resolve().parents[1]
DRIVER_TIMEOUT_S = 300  # one fake-stage driver (imports included) on a loaded 2-core machine
FAST = LockConfig(lease_s=60.0, poll_s=0.1)  # a waiting driver looks again every 0.1 s


def write_claim(store: Store, claim: Claim) -> None:
    store.write_bytes(claim_path("00", claim.generation), json.dumps(dataclasses.asdict(claim))
                      .encode())


def dead_pid() -> int:
    """The pid of a process of this host that has ended (and been reaped)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_second_driver_refuses_naming_the_first_then_takes_the_freed_lock(tmp_path):
    store = Store(str(tmp_path / "store"))
    first = DriverLock(store, "00", FAST, io.StringIO())
    first.acquire()
    with pytest.raises(DriverBusy) as busy:
        DriverLock(store, "00", FAST, io.StringIO()).acquire()
    text = str(busy.value)
    assert f"pid {os.getpid()} on {socket.gethostname()}, started " in text
    assert "--wait-for-driver" in text and f"sequence 00 of store {store.uri}" in text
    assert current_driver(store, "00", FAST.lease_s).pid == os.getpid()
    first.release()
    assert current_driver(store, "00", FAST.lease_s) is None
    with DriverLock(store, "00", FAST, io.StringIO()):
        assert [c.generation for c in read_claims(store, "00")] == [1]  # the old one pruned
    assert read_claims(store, "00")[-1].released


def test_dead_driver_of_this_host_is_taken_over_at_once(tmp_path):
    store = Store(str(tmp_path / "store"))
    now = time.time()
    write_claim(store, Claim(4, socket.gethostname(), boot_id(), dead_pid(), now, now))
    said = io.StringIO()
    with DriverLock(store, "00", FAST, said) as lock:
        assert lock.claim.generation == 5
    assert "took over the lock of a dead driver" in said.getvalue()
    assert "on this host is gone" in said.getvalue()


def test_silent_driver_elsewhere_holds_until_its_lease_expires(tmp_path):
    store = Store(str(tmp_path / "store"))
    now = time.time()
    write_claim(store, Claim(0, "elsewhere", "other-boot", 1, now - 30, now - 10))
    with pytest.raises(DriverBusy, match="pid 1 on elsewhere"):
        DriverLock(store, "00", FAST, io.StringIO()).acquire()
    write_claim(store, Claim(0, "elsewhere", "other-boot", 1, now - 90, now - FAST.lease_s - 1))
    said = io.StringIO()
    with DriverLock(store, "00", FAST, said):
        assert "no heartbeat for 61 s (lease 60 s)" in said.getvalue()


def test_damaged_claim_file_counts_as_a_dead_driver(tmp_path):
    store = Store(str(tmp_path / "store"))
    store.write_bytes(claim_path("00", 2), b"{not json")
    with DriverLock(store, "00", FAST, io.StringIO()) as lock:
        assert lock.claim.generation == 3


def test_heartbeat_keeps_the_lock_and_a_takeover_is_noticed(tmp_path):
    store = Store(str(tmp_path / "store"))
    short = LockConfig(lease_s=0.4, poll_s=0.05)
    lock = DriverLock(store, "00", short, io.StringIO())
    lock.acquire()
    time.sleep(1.0)  # 2.5 leases: alive only through its heartbeats
    assert current_driver(store, "00", short.lease_s).pid == os.getpid()
    lock.check()
    now = time.time()  # another driver judged this one dead and took the next generation
    write_claim(store, Claim(1, "elsewhere", "b", 2, now, now + 60))
    deadline = time.time() + 5
    while lock.lost is None and time.time() < deadline:
        time.sleep(0.05)
    with pytest.raises(DriverLockLost, match="taken over by pid 2 on elsewhere"):
        lock.check()
    lock.release()
    assert not read_claims(store, "00")[0].released  # a lost lock is not written any more


def test_a_waiting_driver_starts_when_the_first_ends(tmp_path):
    store = Store(str(tmp_path / "store"))
    first = DriverLock(store, "00", FAST, io.StringIO())
    first.acquire()
    said, got = io.StringIO(), []
    waiter = threading.Thread(target=lambda: got.append(
        DriverLock(store, "00", dataclasses.replace(FAST, wait=True), said).acquire()))
    waiter.start()
    time.sleep(0.5)
    assert not got and "waiting for the running driver" in said.getvalue()
    first.release()
    waiter.join(timeout=10)
    assert got == [None] and read_claims(store, "00")[-1].generation == 1


@pytest.fixture
def s3_env(monkeypatch, tmp_path):
    """A moto S3 server with a bucket; the environment boto3 and pyarrow read."""
    moto_server = pytest.importorskip("moto.server")
    pytest.importorskip("boto3")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    for key, value in {"SPLATLABEL_S3_ENDPOINT": f"http://127.0.0.1:{port}",
                       "AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
                       "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(key, value)
    import pyarrow.fs as pafs

    pafs.S3FileSystem(endpoint_override=f"http://127.0.0.1:{port}",
                      allow_bucket_creation=True).create_dir("lock-bucket")
    yield "s3://lock-bucket/store"
    server.stop()


def test_exclusive_create_and_the_lock_on_s3(s3_env):
    store = Store(s3_env)
    results = []
    racers = [threading.Thread(target=lambda: results.append(
        store.create_exclusive("work/race.json", b"x"))) for _ in range(8)]
    for racer in racers:
        racer.start()
    for racer in racers:
        racer.join()
    assert sorted(results) == [False] * 7 + [True]  # exactly one conditional PUT won
    started = time.perf_counter()
    first = DriverLock(store, "00", FAST, io.StringIO())
    first.acquire()
    acquire_s = time.perf_counter() - started
    with pytest.raises(DriverBusy, match=f"pid {os.getpid()}"):
        DriverLock(store, "00", FAST, io.StringIO()).acquire()
    first.release()
    with DriverLock(store, "00", FAST, io.StringIO()) as again:
        assert again.claim.generation == 1
    print(f"S3 (moto) lock acquire {acquire_s * 1e3:.0f} ms")


DRIVER = """
import dataclasses, os, sys, time
from pathlib import Path
sys.path[:0] = [{repo!r}, {tests!r}]
import test_pipeline as tp
from pipeline.settings import LockConfig
from pipeline.job import run_job
from pipeline.lock import DriverBusy

seq, store, log, wait = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4] == "wait"
gate = os.environ.get("DRIVER_GATE")

def logged(spec):
    def run(ctx, inputs):
        with open(log, "a") as f:  # one short O_APPEND write per unit: whole lines
            f.write(f"{{os.getpid()}} {{spec.name}}/{{ctx.unit}}\\n")
        while gate and os.path.exists(gate):  # held (lock taken) until the test opens the gate
            time.sleep(0.05)
        time.sleep(0.05)  # long enough for the two drivers to overlap
        return spec.fn(ctx, inputs)
    return dataclasses.replace(spec, fn=run)

stages = {{name: logged(spec) for name, spec in tp.FAKE_STAGES.items()}}
cfg = tp.job(seq, store, lock=LockConfig(wait=wait, poll_s=0.1))
try:
    report = run_job(cfg, stages, executor="inline")
except DriverBusy as exc:
    print(exc)
    sys.exit(3)
sys.exit(report.exit_code)
"""


@pytest.fixture(scope="module")
def driver_script(tmp_path_factory) -> tuple[Path, Path]:
    """A driver of test_pipeline's fake stages that logs every unit it computes; a sequence."""
    root = tmp_path_factory.mktemp("drivers")
    script = root / "driver.py"
    script.write_text(textwrap.dedent(DRIVER.format(repo=str(REPO), tests=str(REPO / "tests"))))
    seq = root / "sequences" / "00"
    seq.mkdir(parents=True)
    np.savetxt(seq / "times.txt", np.arange(FRAMES) * 0.1, fmt="%.6f")
    return script, seq


def start_driver(script: Path, seq: Path, store: Path, log: Path, mode: str,
                 gate: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1") | ({"DRIVER_GATE": str(gate)} if gate else {})
    return subprocess.Popen([sys.executable, str(script), str(seq), str(store), str(log), mode],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def test_two_drivers_started_together_compute_each_unit_once(driver_script, tmp_path):
    script, seq = driver_script
    alone = start_driver(script, seq, tmp_path / "alone", tmp_path / "alone.log", "wait")
    assert alone.wait(DRIVER_TIMEOUT_S) == 0, alone.stdout.read()
    log = tmp_path / "units.log"
    both = [start_driver(script, seq, tmp_path / "shared", log, "wait") for _ in range(2)]
    assert [d.wait(DRIVER_TIMEOUT_S) for d in both] == [0, 0], [d.stdout.read() for d in both]
    computed = [line.split() for line in log.read_text().splitlines()]
    units = [unit for _, unit in computed]
    assert len(units) == len(set(units)) == len((tmp_path / "alone.log").read_text().splitlines())
    assert len({pid for pid, _ in computed}) == 1  # the other driver waited, then skipped all
    assert outputs(tmp_path / "shared") == outputs(tmp_path / "alone")
    assert len(outputs(tmp_path / "shared")) == FRAMES


def test_a_second_driver_without_wait_refuses_and_changes_nothing(driver_script, tmp_path):
    script, seq = driver_script
    store, log, gate = tmp_path / "store", tmp_path / "units.log", tmp_path / "gate"
    gate.touch()
    first = start_driver(script, seq, store, log, "wait", gate)
    try:
        deadline = time.time() + DRIVER_TIMEOUT_S
        while not log.exists():  # the first holds the lock and waits in its first unit
            assert time.time() < deadline and first.poll() is None
            time.sleep(0.05)
        second = start_driver(script, seq, store, tmp_path / "second.log", "refuse")
        assert second.wait(DRIVER_TIMEOUT_S) == 3
        message = second.stdout.read()
        assert f"another driver is running sequence 00 of store {store}" in message
        assert f"pid {first.pid} on {socket.gethostname()}" in message
        assert not (tmp_path / "second.log").exists()  # it computed nothing
        gate.unlink()
        assert first.wait(DRIVER_TIMEOUT_S) == 0
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
