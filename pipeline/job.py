"""The job entry: run (or resume) one sequence's DAG under its driver lock, on Ray or in-process.

`run_job` takes the lock, records the run's settings, runs split, plans the chunks' units from
its table (pipeline/plan.py) and has the scheduler (pipeline/scheduler.py) run them; it returns
the JobReport (pipeline/report.py). `connect_ray` joins or starts the cluster the job runs on.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from typing import Any, TextIO

from splatlabel.errors import DataError
from splatlabel.eval.predictions import SEMANTICS_NOTE  # beside the labels: the 2D source

from .config import JobConfig, dump_job, stable_hash, stage_hashes
from .executors import make_executor
from .faults import FaultPlan
from .files import CONFIG_FILE, PLAN_FILE
from .frames import LEFT_OUT_KEY, remove_frame_outputs
from .lock import DriverLock
from .plan import (
    SPLIT_KEY,
    UnitPlan,
    plan_chunk_units,
    select_chunks,
    sequence_name,
    split_plan,
)
from .progress import ProgressDisplay
from .report import JobReport
from .scheduler import Scheduler
from .stages import StageSpec, task_gpus
from .store import Store, sequence_layout

FINGERPRINT_FILES = ("times.txt", "poses.txt", "calib.txt")  # the input sequence's small files
# whose contents (not only sizes) enter its fingerprint


def sequence_fingerprint(uri: str) -> str:
    """A digest of the input sequence: file names and sizes, plus times/poses/calib contents."""
    seq_store = Store(uri)
    listing = [(e.path, e.size) for e in seq_store.list_files("")]
    if not listing:
        raise DataError(uri, "sequence directory is empty or missing")
    small = {name: seq_store.read_bytes(name).decode(errors="replace")
             for name in FINGERPRINT_FILES if seq_store.exists(name)}
    return stable_hash({"files": listing, "small": small})


def share_cpus(cfg: JobConfig, node_cpus: int, units: list[UnitPlan],
               stages: dict[str, StageSpec]) -> int:
    """CPUs per `shares_node` task: --train-cpus, else the node's CPUs shared among the units
    of such stages in the plan (at least 1)."""
    if cfg.cluster.train_cpus is not None:
        return cfg.cluster.train_cpus
    sharing = sum(1 for u in units if u.stage in stages and stages[u.stage].shares_node)
    return max(1, min(node_cpus, node_cpus // max(sharing, 1)))


def sharing_needs_gpu(cfg: JobConfig, stages: dict[str, StageSpec], cluster_gpus: float) -> bool:
    """Whether the tasks that take a share of a node's CPUs (training) also ask for a GPU: then
    the share is of a GPU node's CPUs."""
    return any(spec.shares_node and task_gpus(spec, cfg, cluster_gpus) > 0
               for spec in stages.values())


def run_job(cfg: JobConfig, stages: dict[str, StageSpec] | None = None, executor: str = "ray",
            stream: TextIO | None = None) -> JobReport:
    """Run (or resume) the whole DAG of one sequence; never raises for a failing chunk. One
    driver at a time per store and sequence (pipeline.lock): another one raises DriverBusy, or
    is waited for with LockConfig.wait."""
    semantics = None
    if stages is None:
        from .library import STAGES as stages
        from .sources import describe_semantics

        semantics = describe_semantics(cfg.semantics)  # a bad model fails before any write
    started = time.time()
    seq = sequence_name(cfg.sequence)
    with DriverLock(Store(cfg.store), seq, cfg.lock, stream or sys.stdout) as lock:
        report = run_locked(cfg, stages, executor, stream or sys.stdout, semantics, lock)
    return dataclasses.replace(report, wall_s=time.time() - started)


def write_run_records(cfg: JobConfig, store: Store, seq: str, hashes: dict[str, str],
                      semantics: dict[str, Any] | None) -> None:
    """The run's resolved settings with its stage hashes and, with the real stages, the 2D
    source's description beside the labels."""
    store.write_bytes(f"{sequence_layout(seq)['work']}/{CONFIG_FILE}",
                      dump_job(cfg, hashes).encode())
    if semantics is not None:
        store.write_bytes(f"{sequence_layout(seq)['outputs']}/{SEMANTICS_NOTE}",
                          json.dumps(semantics, sort_keys=True, indent=1).encode())


def run_locked(cfg: JobConfig, stages: dict[str, StageSpec], executor: str, stream: TextIO,
               semantics: dict[str, Any] | None, lock: DriverLock) -> JobReport:
    """The run of `run_job` once this driver holds the store's lock of the sequence."""
    seq, store = lock.seq, lock.store
    hashes = stage_hashes(cfg, tuple(stages))  # recorded with the config, used by the skip checks
    write_run_records(cfg, store, seq, hashes, semantics)
    execu = make_executor(executor, seq)
    sched = Scheduler(cfg, seq, store, stages, execu, faults=FaultPlan.from_env(),
                      extra_inputs={"sequence": sequence_fingerprint(cfg.sequence)}, lock=lock,
                      config_hashes=hashes)
    sched.display = ProgressDisplay(total=1, stream=stream)
    sched.run(split_plan())
    split = sched.results[SPLIT_KEY]
    if split.ok:
        run_chunks(sched, split.manifest.meta, stream)
    sched.display.close()
    execu.close()
    return JobReport(seq, cfg.store, sched.results, semantics=semantics, damaged=sched.damaged)


def run_chunks(sched: Scheduler, split_meta: dict[str, Any], stream: TextIO) -> None:
    """Plan every unit after split from its chunk table, record the plan and run the units of
    the chosen chunks (the others are taken from the store)."""
    cfg, store, seq, stages, execu = (sched.cfg, sched.store, sched.seq, sched.stages,
                                      sched.executor)
    left_out = split_meta.get(LEFT_OUT_KEY)
    if left_out:  # an earlier run may have labelled them before they went bad
        remove_frame_outputs(store, seq, [r["frame"] for r in left_out])
        sched.sizes = None  # listed before they were removed
    plan = plan_chunk_units(split_meta, cfg)
    store.write_bytes(f"{sequence_layout(seq)['work']}/{PLAN_FILE}",
                      json.dumps([u.key for u in plan]).encode())
    run_units, outside = select_chunks(plan, cfg.only_chunks)
    sched.take_committed(outside)
    sched.shared_cpus = share_cpus(cfg, execu.node_cpus(sharing_needs_gpu(
        cfg, stages, execu.cluster_gpus())), run_units, stages)
    sched.display.close()
    sched.display = ProgressDisplay(total=len(run_units), stream=stream)
    sched.run(run_units)


def connect_ray(cfg: JobConfig) -> str:
    """Join the cluster the job names or inherits, else start an embedded local Ray (never a
    stale address: pipeline.cluster); says which."""
    from .cluster import connect

    return connect(cfg.cluster)
