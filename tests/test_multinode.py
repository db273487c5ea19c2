"""The multi-node lane: a Ray cluster of a CPU-only head and two worker nodes with a logical GPU
each, started as separate raylets on this machine (`ray.cluster_utils.Cluster`), with the input
sequence and the store on S3 (a moto server) and every node its own cache and scratch directory
($SPLATLABEL_CACHE, $TMPDIR), so that no unit can lean on a disk another node wrote.

* fake stages (test doubles of tests/test_pipeline.py, slowed down), the driver in this
  process: where each unit ran (State API), the progress counters on the nodes' Prometheus
  endpoints while the job runs, a GPU node killed mid-training, outputs byte-identical to the
  same job on one node;
* the real job through `ray job submit`: the training node killed after a checkpoint was
  copied into the store; the retry on the other GPU node resumes from that step and ends with
  the model of an uninterrupted run.

Isolated from any other Ray on the machine: its own HOME (token), temp dirs and ports; torn
down with the cluster's own shutdown, never a machine-wide `ray stop`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import shutil
import socket
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from pipeline.manifest import DONE
from pipeline.stages import CACHE_ENV, StageSpec
from pipeline.store import Store

ray = pytest.importorskip("ray")
pytest.importorskip("moto.server")
from ray.cluster_utils import Cluster  # noqa: E402
from ray.util.state import list_actors, list_tasks  # noqa: E402
from test_pipeline import FAKE_STAGES, FRAMES, job, outputs  # noqa: E402

ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
HEAD_CPUS, GPU_NODE_CPUS = 3, 2  # a head larger than its GPU workers, as in cluster.yaml
BUCKET = "lane"
METRICS_INTERVAL_MS = "1000"  # Ray exports metrics every 10 s by default: too slow to see a run
CPU_STAGE_S = 0.5  # each fake CPU unit's work: long enough that parallel units spread
TRAIN_S = 6  # each fake training, one progress event per second
JOB_TIMEOUT_S = 600  # a job on the loaded 2-core machine
REAL_STEPS, CHECKPOINT_EVERY = 60, 10  # the real job's training
AGENT_NOT_READY = "No available agent to submit job"  # the head's answer while it starts


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Lane:
    """The running cluster and what the tests need to reach it."""

    cluster: Cluster  # ray.cluster_utils.Cluster
    base: Path  # private directory: per-node caches and scratch, the Ray temp dir
    dashboard: str  # http address of the head's dashboard (job submission)
    token: str  # the cluster's auth token (Prometheus endpoints ask for it)
    head_id: str  # the head's node id
    gpu_nodes: dict[str, object] = field(default_factory=dict)  # node id -> Node
    metrics_ports: list[int] = field(default_factory=list)  # every node's Prometheus port
    added: int = 0  # worker nodes started so far (names their directories)

    def node_args(self, name: str, **resources) -> dict:
        own = self.base / name
        (own / "tmp").mkdir(parents=True, exist_ok=True)
        port = free_port()
        self.metrics_ports.append(port)
        return dict(env_vars={CACHE_ENV: str(own / "cache"), "TMPDIR": str(own / "tmp")},
                    metrics_export_port=port, metrics_agent_port=free_port(),
                    dashboard_agent_listen_port=free_port(), runtime_env_agent_port=free_port(),
                    **resources)

    def add_gpu_node(self) -> str:
        self.added += 1
        name = f"gpu{self.added}"
        # its own Ray temp dir: nodes sharing one would also share the unpacked working_dir
        # of a submitted job, and one node's runtime-env agent replaced it under another's driver
        node = self.cluster.add_node(**self.node_args(name, num_cpus=GPU_NODE_CPUS, num_gpus=1,
                                                      temp_dir=str(self.base / name / "ray")))
        self.gpu_nodes[node.node_id] = node
        return node.node_id

    def kill(self, node_id: str) -> None:
        """A reclaimed spot worker: every process of the node killed at once."""
        self.cluster.remove_node(self.gpu_nodes.pop(node_id), allow_graceful=False)


@pytest.fixture(scope="module")
def lane():
    base = Path(tempfile.mkdtemp(prefix="mnl"))  # short: Ray's unix sockets live below it
    (base / "ray").mkdir()  # Cluster writes the head's address under $TMPDIR/ray
    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # moto's log line per request
    with pytest.MonkeyPatch.context() as env:
        from moto.server import ThreadedMotoServer

        port = free_port()
        server = ThreadedMotoServer(ip_address="127.0.0.1", port=port)
        server.start()
        for key, value in {"HOME": str(base), "TMPDIR": str(base), "RAY_ADDRESS": None,
                           "RAY_metrics_report_interval_ms": METRICS_INTERVAL_MS,
                           "SPLATLABEL_S3_ENDPOINT": f"http://127.0.0.1:{port}",
                           "AWS_ACCESS_KEY_ID": "lane", "AWS_SECRET_ACCESS_KEY": "lane",
                           "AWS_DEFAULT_REGION": "us-east-1"}.items():
            env.delenv(key, raising=False) if value is None else env.setenv(key, value)
        env.setattr(tempfile, "tempdir", None)  # re-read $TMPDIR
        create_bucket(port)
        running = start_lane(base)
        try:
            yield running
        finally:
            ray.shutdown()
            running.cluster.shutdown()
            server.stop()
            shutil.rmtree(base, ignore_errors=True)


def create_bucket(port: int) -> None:
    import pyarrow.fs as pafs

    pafs.S3FileSystem(endpoint_override=f"http://127.0.0.1:{port}",
                      allow_bucket_creation=True).create_dir(BUCKET)


def start_lane(base: Path) -> Lane:
    dashboard_port = free_port()
    lane = Lane(cluster=None, base=base, dashboard=f"http://127.0.0.1:{dashboard_port}",
                token="", head_id="")
    head_args = lane.node_args("head", num_cpus=HEAD_CPUS, num_gpus=0, include_dashboard=True,
                               dashboard_host="127.0.0.1", dashboard_port=dashboard_port,
                               temp_dir=str(base / "ray"))
    lane.cluster = Cluster(initialize_head=True, head_node_args=head_args)
    lane.head_id = lane.cluster.head_node.node_id
    lane.token = (base / ".ray" / "auth_token").read_text().strip()
    lane.add_gpu_node()
    lane.add_gpu_node()
    ray.init(address=lane.cluster.address, log_to_driver=False)
    assert ray.get_runtime_context().get_node_id() == lane.head_id  # a driver never on a GPU node
    return lane


def ensure_gpu_nodes(lane: Lane, count: int) -> None:
    while len(lane.gpu_nodes) < count:
        lane.add_gpu_node()
    lane.cluster.wait_for_nodes()


def upload_sequence(local: Path, prefix: str) -> str:
    """The sequence's files in the bucket; its URI."""
    uri = f"s3://{BUCKET}/{prefix}/sequences/00"
    store = Store(uri)
    for path in sorted(p for p in local.rglob("*") if p.is_file()):
        store.put_file(path, path.relative_to(local).as_posix())
    return uri


def tasks_of(job_id: str, name_prefix: str = "") -> list:
    """Every task attempt of a Ray job whose name starts with `name_prefix` (State API)."""
    found = list_tasks(address=ray.get_runtime_context().gcs_address, limit=10_000,
                       filters=[("job_id", "=", job_id)], raise_on_missing_output=False)
    return [t for t in found if (t.name or "").startswith(name_prefix)]


def wait_running(job_id: str, name: str, ended=lambda: None, timeout_s: float = JOB_TIMEOUT_S):
    """The first running attempt of the task `name`; `ended()` says why the job stopped early
    (a submitted job's status and log tail), None while it runs."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        running = [t for t in tasks_of(job_id, name) if t.name == name and t.state == "RUNNING"]
        if running:
            return running[0]
        stopped = ended()
        assert stopped is None, f"the job ended before {name} ran: {stopped}"
        time.sleep(0.3)
    raise AssertionError(f"{name} never ran within {timeout_s} s: {ended()}")


METRIC_LINE = re.compile(r"^ray_(splatlabel_\w+)\{(.*)\} (\S+)$")
LABEL = re.compile(r'(\w+)="([^"]*)"')
COUNTERS = ("splatlabel_units_done", "splatlabel_units_failed", "splatlabel_frames_extracted")
# Ray 2.61 exports `ray_<name>_1` (the unit "1") and, for counters, `..._1_total`


def metric_name(exported: str) -> str | None:
    """The application's metric name of an exported series; None for a counter's gauge copy
    (older Ray exported both)."""
    counter = exported.endswith("_total")
    name = exported.removesuffix("_total").removesuffix("_1")
    return name if counter == (name in COUNTERS) else None


def scrape(lane: Lane) -> dict[tuple[str, str], float]:
    """(metric, stage or chunk) -> value, over every node's Prometheus endpoint (Ray's metrics
    export port; token auth as for every Ray endpoint)."""
    values: dict[tuple[str, str], float] = {}
    for port in lane.metrics_ports:
        request = urllib.request.Request(f"http://127.0.0.1:{port}/metrics",
                                          headers={"Authorization": f"Bearer {lane.token}"})
        try:
            text = urllib.request.urlopen(request, timeout=5).read().decode()
        except urllib.error.HTTPError:
            raise
        except OSError:  # a killed node's endpoint
            continue
        for line in text.splitlines():
            match = METRIC_LINE.match(line)
            name = match and metric_name(match.group(1))
            if name:
                labels = dict(LABEL.findall(match.group(2)))
                key = (name, labels.get("stage") or labels.get("chunk") or "")
                values[key] = values.get(key, 0.0) + float(match.group(3))
    return values


# ---- fake stages, slowed down so that units overlap and a node can be killed mid-training ---
def slowed(fn, seconds: float):
    def stage(ctx, inputs):
        time.sleep(seconds)
        return fn(ctx, inputs)
    return stage


def slow_train(ctx, inputs):
    for step in range(TRAIN_S):
        ctx.report("train", iteration=step + 1, loss=1.0)
        time.sleep(1.0)
    return FAKE_STAGES["train"].fn(ctx, inputs)


def lane_stages() -> dict[str, StageSpec]:
    stages = {name: StageSpec(name, slowed(spec.fn, CPU_STAGE_S)) for name, spec in
              FAKE_STAGES.items()}
    stages["train"] = StageSpec("train", slow_train, uses_gpu=True, fresh_process=True)
    return stages


def run_in_thread(fn, *args, **kwargs):
    """fn's result (or exception) in a list, while the test watches the cluster."""
    out: list = []

    def target():
        try:
            out.append(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            out.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, out


def test_units_spread_over_the_nodes_and_a_killed_gpu_node_costs_one_retry(lane, tmp_path):
    from pipeline.job import run_job

    ensure_gpu_nodes(lane, 2)
    gpu_ids = set(lane.gpu_nodes)
    seq = tmp_path / "sequences" / "00"
    seq.mkdir(parents=True)
    np.savetxt(seq / "times.txt", np.arange(FRAMES) * 0.1, fmt="%.6f")
    cfg = dataclasses.replace(job(seq, tmp_path), sequence=upload_sequence(seq, "fake-input"),
                              store=f"s3://{BUCKET}/fake-store")
    job_id = ray.get_runtime_context().get_job_id()  # this process drives the job
    thread, report = run_in_thread(run_job, cfg, lane_stages())
    victim = wait_running(job_id, "train/00/001")
    samples = []
    for _ in range(4):  # mid-training
        samples.append(scrape(lane))
        time.sleep(0.5)
    finished_before = {t.name for t in tasks_of(job_id) if t.state == "FINISHED"}
    lane.kill(victim.node_id)
    while thread.is_alive():
        samples.append(scrape(lane))
        thread.join(timeout=0.5)
    (report,) = report
    assert not isinstance(report, BaseException), report
    assert report.exit_code == 0 and report.frames_labelled() == FRAMES
    assert {r.status for r in report.results.values()} == {DONE}
    attempts = [t for t in tasks_of(job_id) if "/00/" in (t.name or "")]
    trains = [t for t in attempts if t.name.startswith("train/")]
    assert {t.node_id for t in trains} <= gpu_ids  # training only on GPU nodes
    retried = sorted((t.attempt_number, t.node_id, t.state) for t in trains
                     if t.name == "train/00/001")
    assert len(retried) == 2 and retried[0][1] == victim.node_id, retried
    assert retried[1][1] in gpu_ids - {victim.node_id} and retried[1][2] == "FINISHED"
    progress = list_actors(address=ray.get_runtime_context().gcs_address, filters=[
        ("class_name", "=", "ProgressActor"), ("job_id", "=", job_id)],
        raise_on_missing_output=False)
    assert {a.node_id for a in progress} == {lane.head_id}  # the metrics outlive a worker
    cpu_nodes = {t.node_id for t in attempts if not t.name.startswith("train/")}
    assert len(cpu_nodes) >= 2 and lane.head_id in cpu_nodes, cpu_nodes  # spread, head too
    for name in finished_before & {t.name for t in attempts}:  # finished: never run again
        assert [t.attempt_number for t in attempts if t.name == name] == [0], name
    one_node = run_job(job(seq, tmp_path / "one-node"), FAKE_STAGES, executor="inline")
    assert one_node.exit_code == 0
    store = Store(f"s3://{BUCKET}/fake-store")
    on_s3 = {e.path.split("/", 2)[2]: store.read_bytes(e.path)
             for e in store.list_files("sequences/00") if e.path.endswith(".label")}
    assert on_s3 == outputs(tmp_path / "one-node") and len(on_s3) == FRAMES
    check_progress_seen_while_running(samples, report)


def check_progress_seen_while_running(samples: list[dict], report) -> None:
    """The counters on the nodes' Prometheus endpoints moved while the job ran, not only at
    its end: a sample with training under way and units still to do, and one with frames
    labelled before the last unit finished."""
    units = len(report.results)
    done = [sum(v for (name, _), v in s.items() if name == "splatlabel_units_done")
            for s in samples]
    training = [max([v for (name, _), v in s.items() if name == "splatlabel_train_iteration"]
                    or [0.0]) for s in samples]
    frames = [s.get(("splatlabel_frames_extracted", ""), 0.0) for s in samples]
    assert any(0 < d < units and t > 0 for d, t in zip(done, training, strict=True)), done
    assert any(f > 0 and d < units for f, d in zip(frames, done, strict=True)), (frames, done)
    assert max(done) <= units and max(frames) <= FRAMES
    precompute = max(s.get(("splatlabel_units_done", "precompute"), 0.0) for s in samples)
    assert precompute == 3  # the per-stage counter of a stage that finished early


def ray_job_id(lane: Lane, submission_id: str) -> str:
    """The Ray job id of a submitted job, once its driver has started."""
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(lane.dashboard)
    deadline = time.time() + JOB_TIMEOUT_S
    while (info := client.get_job_info(submission_id)).job_id is None:
        assert time.time() < deadline and info.status in ("PENDING", "RUNNING"), info
        time.sleep(0.5)
    return info.job_id


def submit(lane: Lane, entrypoint: str) -> str:
    """`ray job submit` (the SDK), retried while the head's job agent starts."""
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(lane.dashboard)
    deadline = time.time() + 120
    while True:
        try:
            return client.submit_job(entrypoint=entrypoint,
                                     runtime_env={"working_dir": str(REPO)})
        except RuntimeError as exc:
            if AGENT_NOT_READY not in str(exc) or time.time() > deadline:
                raise
            time.sleep(2)


def wait_job(lane: Lane, job_id: str) -> tuple[str, str]:
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(lane.dashboard)
    deadline = time.time() + JOB_TIMEOUT_S
    while not (status := client.get_job_status(job_id)).is_terminal():
        assert time.time() < deadline, client.get_job_logs(job_id)[-3000:]
        time.sleep(1.0)
    return status, client.get_job_logs(job_id)


def job_ended(lane: Lane, submission_id: str) -> str | None:
    """A submitted job's final status and log tail, None while it has not ended."""
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(lane.dashboard)
    status = client.get_job_status(submission_id)
    if status.is_terminal():
        return f"{status}: {client.get_job_logs(submission_id)[-3000:]}"
    return None


def stored_checkpoint_step(store: Store) -> int | None:
    pointers = [e.path for e in store.list_files("work/00/train/000/_checkpoint")
                if e.path.endswith("latest.json")]
    return json.loads(store.read_bytes(pointers[0]))["step"] if pointers else None


def test_training_resumes_on_another_node_from_the_store_checkpoint(lane, tmp_path,
                                                                    monkeypatch):
    from splatlabel.data.synthetic import generate_sequence

    ensure_gpu_nodes(lane, 2)
    seq = generate_sequence(tmp_path / "input", preset="tiny", seed=0, frames=8)
    uri = upload_sequence(seq, "real-input")
    store = Store(f"s3://{BUCKET}/real-store")
    submission = submit(lane, f"{sys.executable} jobs/label_sequence.py --sequence {uri} --out "
                    f"{store.uri} --semantics oracle --preset tiny --iterations {REAL_STEPS} "
                    f"--checkpoint-every {CHECKPOINT_EVERY} --checkpoint-upload-s 0 "
                    "--chunk-length 100 --outputs points --no-view-check --no-completion "
                    "--no-evaluate")
    job_id = ray_job_id(lane, submission)
    training = wait_running(job_id, "train/00/000", lambda: job_ended(lane, submission))
    deadline = time.time() + JOB_TIMEOUT_S
    while stored_checkpoint_step(store) is None:
        assert time.time() < deadline, "no checkpoint reached the store"
        time.sleep(0.2)
    lane.kill(training.node_id)
    copied = stored_checkpoint_step(store)
    status, logs = wait_job(lane, submission)
    assert status == "SUCCEEDED", logs[-3000:]
    manifest = json.loads(store.read_bytes("work/00/train/000/_manifest.json"))
    phases = manifest["timing"]["phases"]
    # an upload the killed node had under way may still land: the retry resumes from the newest
    resumed = phases["resumed_from_step"]
    assert phases["resume_source"] == "store" and resumed >= copied > 0
    assert resumed % CHECKPOINT_EVERY == 0 and resumed < REAL_STEPS
    assert phases["steps_run"] == REAL_STEPS - resumed
    attempts = sorted((t.attempt_number, t.node_id) for t in tasks_of(job_id, "train/00/000"))
    assert [a for a, _ in attempts] == [0, 1] and attempts[0][1] == training.node_id
    assert attempts[1][1] in lane.gpu_nodes  # the other GPU node
    assert not store.list_files("work/00/train/000/_checkpoint")  # dropped once committed
    print(f"checkpoint {phases['checkpoint_bytes']} bytes, uploads "
          f"{phases['checkpoint_upload_s']} s, download {phases['checkpoint_download_s']} s, "
          f"resumed from step {copied}")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "reference-cache"))
    reference = uninterrupted_model(seq, tmp_path / "reference", phases["threads"])
    resumed, uninterrupted = (model_content(data) for data in (
        store.read_bytes("work/00/train/000/gaussians.parquet"), reference))
    assert resumed[0].equals(uninterrupted[0]) and resumed[1] == uninterrupted[1]


def model_content(data: bytes) -> tuple:
    """A model file's columns (bit for bit) and its meta, less where the input was read from:
    the retry read its node's cache copy of the S3 sequence, the reference a local path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(pa.BufferReader(data))
    meta = json.loads(table.schema.metadata[b"splatlabel"])
    meta["meta"].pop("sequence_path")
    return table.replace_schema_metadata(None), meta


def uninterrupted_model(seq: Path, store: Path, threads: int) -> bytes:
    """The same training on one node without a kill (in this process, with the retry's torch
    threads): its model's bytes."""
    import torch

    from pipeline.config import tiny_job
    from pipeline.job import run_job
    from pipeline.library import STAGES

    cfg = tiny_job(str(seq), str(store), {
        "train.optim.steps": REAL_STEPS, "train.checkpoint_every": CHECKPOINT_EVERY,
        "chunking.length_s": 100.0, "outputs.kinds": ("points",),
        "extract.view_check.enabled": False, "extract.completion.enabled": False},
        evaluate=False, pictures=False)
    stages = {name: STAGES[name] for name in ("split", "precompute", "train")}
    stages["extract"] = StageSpec("extract", lambda ctx, inputs: {})  # only the model matters
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        report = run_job(cfg, stages, executor="inline")
    finally:
        torch.set_num_threads(before)
    assert report.results["train/000"].status == DONE
    return (store / "work" / "00" / "train" / "000" / "gaussians.parquet").read_bytes()
