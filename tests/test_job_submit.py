"""A real `ray job submit` of `jobs/label_sequence.py --demo` to a `ray start --head` cluster.

Isolated from any other Ray on the machine: its own HOME (so its own ~/.ray/auth_token), its own
temp dir and ports; torn down by killing the processes this test started (by pid), never with a
machine-wide `ray stop`.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"
START_TIMEOUT_S = 90  # ray start --head (measured about 6 s on an idle machine)
JOB_TIMEOUT_S = 1500  # the demo trains 3 tiny chunks; generous for a loaded 2-core machine
AGENT_NOT_READY = "No available agent to submit job"  # the head's answer while it starts
DEMO_STEPS = "40"  # optimisation steps per chunk: the test checks the plumbing, not quality

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(cmd: list[str], env: dict, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def processes_under(marker: str) -> list[int]:
    """Pids whose command line mentions `marker` (this test's private temp dir)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if marker in cmdline and int(entry.name) != os.getpid():
                pids.append(int(entry.name))
    return pids


def stop_cluster(head: subprocess.Popen, temp_dir: str) -> None:
    """Stop the head this test started: its process group, then anything left under temp_dir."""
    try:
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=30)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass
    for pid in processes_under(temp_dir):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


@pytest.fixture(scope="module")
def ray_head():
    """A `ray start --head` cluster of this module (own HOME, temp dir and ports): (the
    dashboard address, the environment to submit with)."""
    home = tempfile.mkdtemp(prefix="rjh")  # short paths: Ray's unix sockets live below these
    temp_dir = tempfile.mkdtemp(prefix="rjt")
    env = dict(os.environ, HOME=home, RAY_AUTH_MODE="token",
               PATH=f"{RAY.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop("RAY_ADDRESS", None)
    token = run([str(RAY), "get-auth-token", "--generate"], env, 60)
    assert token.returncode == 0, token.stderr
    assert (Path(home) / ".ray" / "auth_token").is_file()
    port, dash = free_port(), free_port()
    # every port Ray would otherwise take at a fixed default (another Ray on the machine holds
    # those: its dashboard agent on 52365 would leave this head without a job agent)
    ports = [f"--{name}={free_port()}" for name in (
        "dashboard-agent-listen-port", "dashboard-agent-grpc-port", "metrics-export-port",
        "runtime-env-agent-port", "ray-client-server-port")]
    head = subprocess.Popen(
        [str(RAY), "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
         "--port", str(port), "--num-cpus", "2", "--include-dashboard", "true",
         "--dashboard-host", "127.0.0.1", "--dashboard-port", str(dash), *ports,
         "--temp-dir", temp_dir, "--disable-usage-stats"],
        env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    try:
        address = f"http://127.0.0.1:{dash}"
        wait_for_dashboard(address, env)
        yield address, env
    finally:
        stop_cluster(head, temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)
        shutil.rmtree(home, ignore_errors=True)


def test_ray_job_submit_demo(ray_head, tmp_path):
    address, env = ray_head
    out = tmp_path / "store"
    # point labels only: occupancy runs the same way through the in-process job tests
    job = submit(address, env, [sys.executable, "jobs/label_sequence.py", "--demo",
                                "--out", str(out), "--iterations", DEMO_STEPS,
                                "--outputs", "points"])
    assert job.returncode == 0, job.stdout[-3000:] + job.stderr[-3000:]
    assert "joined the Ray cluster" in job.stdout  # not an embedded Ray of its own
    assert "frames labelled: 30" in job.stdout
    predictions = sorted((out / "sequences" / "00" / "predictions").glob("*.label"))
    assert len(predictions) == 30
    assert (out / "work" / "00" / "evaluate" / "all" / "_manifest.json").is_file()


def test_ray_job_submit_real_sequence_with_the_real_segmenter(ray_head, kitti_mini,
                                                              segmenter_model, tmp_path):
    """The real sample labelled through `ray job submit` from a real 2D model's soft labels."""
    address, env = ray_head
    out = tmp_path / "store"
    job = submit(address, env, [sys.executable, "jobs/label_sequence.py", "--sequence",
                                str(kitti_mini), "--out", str(out), "--preset", "tiny",
                                "--iterations", DEMO_STEPS, "--outputs", "points",
                                "--semantics", "segmenter", "--segmenter-model",
                                str(segmenter_model)])
    assert job.returncode == 0, job.stdout[-3000:] + job.stderr[-3000:]
    assert "joined the Ray cluster" in job.stdout
    assert "2D semantics: segmenter (model deeplab_" in job.stdout
    assert "frames labelled: 10" in job.stdout
    note = json.loads((out / "sequences" / "00" / "semantics.json").read_text())
    points = json.loads((out / "work" / "00" / "evaluate" / "all" / "points.json").read_text())
    assert points["semantics"]["settings"]["model_sha256"] == note["settings"]["model_sha256"]
    assert points["sets"]["semantickitti19"]["labelled"] == 100.0


def submit(address: str, env: dict, entrypoint: list[str]) -> subprocess.CompletedProcess:
    """`ray job submit`, retried while the head's job agent is still starting (a loaded machine
    answers `ray job list` before the agent accepts jobs)."""
    deadline = time.time() + START_TIMEOUT_S
    while True:
        job = run([str(RAY), "job", "submit", "--address", address, "--working-dir", ".", "--",
                   *entrypoint], env, JOB_TIMEOUT_S)
        if AGENT_NOT_READY not in job.stderr or time.time() > deadline:
            return job
        time.sleep(2)


def wait_for_dashboard(address: str, env: dict) -> None:
    deadline = time.time() + START_TIMEOUT_S
    while time.time() < deadline:
        probe = run([str(RAY), "job", "list", "--address", address], env, 60)
        if probe.returncode == 0:
            return
        time.sleep(2)
    raise AssertionError(f"the Ray head did not answer at {address}: {probe.stderr[-2000:]}")
