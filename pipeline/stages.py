"""Stage machinery: a stage is a plain function `(ctx, inputs) -> meta`, run by one wrapper.

The wrapper (`run_unit`) does what every stage needs: skip when the committed manifest matches,
give the function a local scratch directory, commit its files and then the manifest into the store,
and turn an exception into a recorded failure so the other chunks go on. `remote_options` gives the
Ray options per stage (GPU for training, `max_calls=1`, task names `stage/seq/unit`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import logging
import os
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from splatlabel.errors import SplatLabelError

from .config import JobConfig, stage_config_hash
from .faults import FaultPlan, maybe_inject
from .files import FAULT_MARKERS
from .manifest import (
    BLOCKED,
    DONE,
    FAILED,
    SKIPPED,
    Manifest,
    UnitResult,
    commit_manifest,
    manifest_matches,
    manifest_path,
    read_manifest,
    record_error,
    running_path,
)
from .store import Store, scratch_dir, sequence_layout
from .units import task_name

HASH_BUFFER_BYTES = 4 << 20  # read size when hashing local output files
LOG = logging.getLogger("splatlabel.pipeline")
CACHE_ENV = "SPLATLABEL_CACHE"  # local cache directory for inputs fetched from remote stores
DEFAULT_CACHE = (".cache", "splatlabel")  # under the home directory, where CACHE_ENV is unset


def cache_dir(*parts: str) -> Path:
    """A directory of this node's cache ($SPLATLABEL_CACHE, else ~/.cache/splatlabel; both read
    at each call, as a task's environment may set them)."""
    root = os.environ.get(CACHE_ENV, Path.home().joinpath(*DEFAULT_CACHE))
    return Path(root).joinpath(*parts)


class StageUnavailable(SplatLabelError):
    """A stage's library module is not installed or lacks the function the stage calls."""


StageInputs = dict[str, Manifest]  # what a stage function gets: input unit key -> its manifest
StageMeta = dict[str, Any]  # what it returns: the manifest's meta (PHASES_KEY: its timing)


@dataclass(frozen=True)
class StageSpec:
    """One stage of the DAG."""

    name: str  # stage name: split, precompute, train, views, transients, extract, stitch, evaluate
    fn: Callable[[StageContext, StageInputs], StageMeta]  # (ctx, inputs) -> meta
    requires: tuple[str, ...] = ()  # "module" or "module:attr" the function needs
    uses_gpu: bool | Callable[[JobConfig], bool] = False  # asks for a GPU when the cluster has
    # one; a function decides per job (e.g. only when the 2D source is SAM 3)
    fresh_process: bool = False  # max_calls=1: release GPU memory after each task
    shares_node: bool = False  # takes a share of a node's CPUs (threads), not one CPU
    after_commit: Callable[[StageContext], None] | None = None  # clean-up once the unit is
    # committed (e.g. delete its training checkpoints from the store)


@dataclass
class StageContext:
    """What a stage function gets besides its inputs."""

    config: JobConfig  # the job configuration
    seq: str  # sequence name
    stage: str  # stage name
    unit: str  # unit name
    params: dict[str, Any]  # unit parameters (chunk index, frames of a batch, ...)
    store: Store  # the output store
    workdir: Path  # local scratch directory of this attempt (deleted afterwards)
    progress: Any = None  # progress actor handle or None
    outputs: dict[str, Path] = field(default_factory=dict)  # store path -> local file written

    def output(self, rel: str) -> Path:
        """A local path to write; it is committed to store path `rel` when the stage returns."""
        local = self.workdir / "out" / rel
        local.parent.mkdir(parents=True, exist_ok=True)
        self.outputs[rel] = local
        return local

    def output_dir(self, rel: str) -> Path:
        """A local directory for a library that writes many files; `collect` commits them."""
        local = self.workdir / "out" / rel
        local.mkdir(parents=True, exist_ok=True)
        return local

    def collect(self, rel: str) -> list[str]:
        """Register every file written under output_dir(rel) for the commit; their store paths."""
        base = self.workdir / "out"
        found = sorted(p for p in (base / rel).rglob("*") if p.is_file())
        for path in found:
            self.outputs[path.relative_to(base).as_posix()] = path
        return [path.relative_to(base).as_posix() for path in found]

    def fetch(self, rel: str) -> Path:
        """A local file with the content of store file `rel` (no copy for a local store)."""
        local = self.store.local_path(rel)
        return local if local is not None else self.store.get_file(rel, self.workdir / "in" / rel)

    def sequence_dir(self) -> Path:
        """The input sequence as a local directory (remote sequences are cached locally)."""
        seq_store = Store(self.config.sequence)
        return seq_store.fetch_dir("", cache_dir("sequences"))

    def report(self, kind: str, **values: Any) -> None:
        """Forward a progress event (training iteration/loss, frames extracted) to the actor."""
        if self.progress is not None:
            self.progress.record.remote(kind, self.stage, self.unit, values)


def missing_requirement(requires: tuple[str, ...]) -> str | None:
    """The first of "module" / "module:attr" that cannot be imported, else None."""
    for item in requires:
        module, _, attr = item.partition(":")
        try:
            if importlib.util.find_spec(module) is None:
                return f"module {module} missing"
        except ModuleNotFoundError:
            return f"module {module} missing"
        if attr:
            try:
                loaded = importlib.import_module(module)
            except Exception as exc:  # a module that fails to import is as missing as an absent one
                return f"module {module} fails to import ({type(exc).__name__}: {exc})"
            if not hasattr(loaded, attr):
                return f"{module}.{attr} missing"
    return None


def require(stage: str, requires: tuple[str, ...]) -> None:
    """Raise StageUnavailable naming the stage and the missing module."""
    problem = missing_requirement(requires)
    if problem:
        raise StageUnavailable(f"stage {stage} not available: {problem}")


def hash_local(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(HASH_BUFFER_BYTES):
            digest.update(block)
    return digest.hexdigest()


def commit_outputs(ctx: StageContext) -> dict[str, dict[str, Any]]:
    """Copy the stage's local outputs into the store; their sizes and hashes for the manifest."""
    files = {}
    for rel, local in sorted(ctx.outputs.items()):
        if not local.is_file():
            raise StageUnavailable(f"stage {ctx.stage} declared output {rel} but did not write it")
        files[rel] = {"size": local.stat().st_size, "sha256": hash_local(local)}
        ctx.store.put_file(local, rel)
    return files


def once_marker(store: Store, seq: str) -> Callable[[str], bool]:
    """A marker in the store that says "first time" exactly once (for the kill fault)."""
    def first_time(name: str) -> bool:
        rel = f"{sequence_layout(seq)['work']}/{FAULT_MARKERS}/{name}"
        if store.exists(rel):
            return False
        store.write_bytes(rel, b"1")
        return True
    return first_time


PHASES_KEY = "_phases"  # a stage's meta entry with its phases' seconds (moved to the timing)


def limit_threads_to_task_cpus() -> int:
    """Give torch as many threads as the Ray task holds CPUs, and return that number.

    Ray runs as many tasks on a node as it has CPUs. If each task takes every core (or inherits a
    larger OMP_NUM_THREADS), they wait on each other's threads and each runs many times slower
    than it would alone. torch is not imported here (a fresh worker would pay for it in stages
    that never use it): the variable sets a later import, set_num_threads an earlier one.
    """
    import ray

    cpus = max(1, int(ray.get_runtime_context().get_assigned_resources().get("CPU", 1)))
    os.environ["OMP_NUM_THREADS"] = str(cpus)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(cpus)
    return cpus


def run_unit_in_task(spec: StageSpec, ctx_args: dict[str, Any],
                     *input_results: UnitResult) -> UnitResult:
    """`run_unit` as a Ray task body: threads limited to the task's CPUs first."""
    limit_threads_to_task_cpus()
    return run_unit(spec, ctx_args, *input_results)


def run_unit(spec: StageSpec, ctx_args: dict[str, Any], *input_results: UnitResult) -> UnitResult:
    """Run one unit of a stage: skip, compute and commit, or record the failure. Never raises for
    an application error (the other chunks go on); a killed process is retried by Ray."""
    cfg: JobConfig = ctx_args["config"]
    store: Store = ctx_args["store"]
    seq, unit = ctx_args["seq"], ctx_args["unit"]
    bad = [r.key for r in input_results if not r.ok]
    if bad:
        return UnitResult(spec.name, unit, BLOCKED, error=f"inputs not available: {', '.join(bad)}")
    inputs = {r.key: r.manifest for r in input_results}
    digests = {k: m.digest for k, m in inputs.items()} | ctx_args.get("extra_inputs", {})
    # the driver's hash when it sent one: the one its skip checks compare, and computing it
    # here would import the library configs in every fresh worker
    config_hash = ctx_args.get("config_hash") or stage_config_hash(cfg, spec.name)
    existing = read_manifest(store, seq, spec.name, unit)
    if not cfg.force and manifest_matches(store, existing, config_hash, digests):
        return UnitResult(spec.name, unit, SKIPPED, manifest=existing)
    ctx = StageContext(config=cfg, seq=seq, stage=spec.name, unit=unit, params=ctx_args["params"],
                       store=store, workdir=scratch_dir(store, seq, spec.name, unit),
                       progress=ctx_args.get("progress"))
    started = time.time()
    running = running_path(seq, spec.name, unit)
    store.write_bytes(running, json.dumps({"start": started, "host": socket.gethostname(),
                                           "pid": os.getpid()}).encode())
    try:
        maybe_inject(ctx_args.get("faults", FaultPlan()), spec.name, ctx.params.get("chunk"),
                     once_marker(store, seq))
        require(spec.name, spec.requires)
        meta = spec.fn(ctx, inputs) or {}
        phases = meta.pop(PHASES_KEY, None)  # timing, not content: kept out of the digest
        files = commit_outputs(ctx)
        timing = {"start": started, "duration_s": time.time() - started,
                  "host": socket.gethostname()} | ({"phases": phases} if phases else {})
        manifest = Manifest(seq=seq, stage=spec.name, unit=unit, config_hash=config_hash,
                            inputs=digests, files=files, meta=meta, timing=timing)
        commit_manifest(store, manifest)
        run_after_commit(spec, ctx)
        return UnitResult(spec.name, unit, DONE, manifest=manifest)
    except Exception as exc:  # application errors are data: recorded, reported, never fatal
        message = f"{type(exc).__name__}: {exc}"
        store.delete(manifest_path(seq, spec.name, unit))  # a stale commit must not look valid
        record_error(store, seq, spec.name, unit, {
            "error": message, "traceback": traceback.format_exc(), "time": started,
            "host": socket.gethostname()})
        return UnitResult(spec.name, unit, FAILED, error=message)
    finally:
        store.delete(running)
        shutil.rmtree(ctx.workdir, ignore_errors=True)


def run_after_commit(spec: StageSpec, ctx: StageContext) -> None:
    """The stage's clean-up once its unit is committed; a failure there is logged and never
    uncommits the unit, whose files are complete."""
    if spec.after_commit is None:
        return
    try:
        spec.after_commit(ctx)
    except Exception as exc:  # leftovers cost space, not correctness
        LOG.warning("clean-up after %s/%s failed: %s: %s", spec.name, ctx.unit,
                    type(exc).__name__, exc)


def task_gpus(spec: StageSpec, cfg: JobConfig, cluster_gpus: float) -> float:
    """GPUs a unit's task asks for: --train-gpus for a stage that uses one, else 1 when the
    cluster had a GPU at start, else none."""
    if not (spec.uses_gpu(cfg) if callable(spec.uses_gpu) else spec.uses_gpu):
        return 0
    gpus = cfg.cluster.train_gpus
    return gpus if gpus is not None else (1 if cluster_gpus >= 1 else 0)


def remote_options(spec: StageSpec, seq: str, unit: str, cfg: JobConfig,
                   cluster_gpus: float, shared_cpus: int = 1) -> dict[str, Any]:
    """Ray task options of one unit: its dashboard name, resources and retry policy.

    shared_cpus: the CPUs a `shares_node` stage's task takes (its torch threads).
    """
    cpus = shared_cpus if spec.shares_node else 1
    options: dict[str, Any] = {"name": task_name(spec.name, seq, unit),
                               "max_retries": cfg.cluster.max_retries, "num_cpus": cpus}
    if spec.uses_gpu(cfg) if callable(spec.uses_gpu) else spec.uses_gpu:
        options["num_gpus"] = task_gpus(spec, cfg, cluster_gpus)
    if spec.fresh_process:
        options["max_calls"] = 1
    return options
