"""Scheduling: the driver's loop over a plan. A unit is dispatched once its inputs are settled: a
unit whose input failed is BLOCKED without a task, a unit whose committed manifest still matches
(settings, inputs, files) is SKIPPED without a task, so a re-run of a finished job only reads
manifests; a committed unit whose files no longer match is recorded as damaged and recomputed.
The rest go to the executor (pipeline/executors.py), whose outcomes settle them.
"""

from __future__ import annotations

import heapq
import time
import traceback
from collections import defaultdict
from collections.abc import Container
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from splatlabel.errors import DataError

from .config import JobConfig, stable_hash, stage_config_hash
from .executors import Executor
from .faults import FaultPlan
from .frames import LEFT_OUT_KEY
from .lock import DriverLock
from .manifest import (
    BLOCKED,
    FAILED,
    SKIPPED,
    Manifest,
    UnitResult,
    files_problem,
    listed_sizes,
    manifest_path,
    read_manifest,
    record_error,
    settings_match,
)
from .plan import UnitPlan
from .progress import ProgressDisplay
from .settings import VerifyConfig
from .stages import StageSpec, missing_requirement, remote_options
from .store import Store, sequence_layout

MANIFEST_READERS = 16  # committed manifests read at once before the skip checks (S3: each
# read is a round trip, so reading them one after another makes a large resume slow)


class ReadyQueue:
    """The units of a plan whose inputs are all settled, handed out in plan order; a unit joins
    when its last input settles. Reverse edges, because scanning every waiting unit after each
    settled one would cost units x inputs per unit: quadratic in the plan's size."""

    def __init__(self, plan: list[UnitPlan], settled: Container[str]):
        self.plan = plan
        self.missing: dict[str, int] = {}  # key -> inputs not settled yet
        self.dependants: dict[str, list[int]] = defaultdict(list)  # key -> plan positions
        for position, unit in enumerate(plan):
            waiting = {key for key in unit.inputs if key not in settled}
            self.missing[unit.key] = len(waiting)
            for key in waiting:
                self.dependants[key].append(position)
        self.heap = [n for n, unit in enumerate(plan) if not self.missing[unit.key]]
        heapq.heapify(self.heap)

    def pop(self) -> UnitPlan | None:
        """The ready unit earliest in the plan, None when none is ready."""
        return self.plan[heapq.heappop(self.heap)] if self.heap else None

    def settle(self, key: str) -> None:
        for position in self.dependants.pop(key, ()):
            unit = self.plan[position]
            self.missing[unit.key] -= 1
            if not self.missing[unit.key]:
                heapq.heappush(self.heap, position)

    def never_ready(self) -> list[str]:
        return sorted(key for key, count in self.missing.items() if count)


@dataclass
class Scheduler:
    """Dispatches units as their inputs finish and collects the outcomes."""

    cfg: JobConfig  # the job
    seq: str  # sequence name
    store: Store  # output store
    stages: dict[str, StageSpec]  # stage table
    executor: Executor  # where the dispatched units run
    display: ProgressDisplay | None = None  # driver progress
    faults: FaultPlan = field(default_factory=FaultPlan)  # injected faults (tests)
    extra_inputs: dict[str, str] = field(default_factory=dict)  # e.g. the sequence fingerprint
    results: dict[str, UnitResult] = field(default_factory=dict)  # key -> outcome
    shared_cpus: int = 1  # CPUs of each `shares_node` task (set per plan by share_cpus)
    sizes: dict[str, int] | None = None  # store file sizes listed at the first skip check
    hash_files: bool = False  # skip checks compare sha256 too (set with the listing)
    damaged: dict[str, str] = field(default_factory=dict)  # key -> what did not match
    lock: DriverLock | None = None  # this driver's lock, checked before each dispatch
    queue: ReadyQueue | None = None  # the units of the plan being run that are ready
    manifests: dict[str, Manifest | DataError | None] = field(default_factory=dict)  # key ->
    # its committed manifest (None: none; DataError: unreadable), read ahead of the skip checks
    config_hashes: dict[str, str] = field(default_factory=dict)  # stage -> stage_config_hash

    def run(self, plan: list[UnitPlan]) -> dict[str, UnitResult]:
        """Dispatch every unit of `plan` once its inputs are settled, the ready ones in plan
        order (training before the units that could take its CPUs), until all are settled."""
        self.queue = ReadyQueue(plan, self.results)
        self.prefetch(plan)
        by_key = {u.key: u for u in plan}
        while True:
            while (unit := self.queue.pop()) is not None:
                self.dispatch(unit)
                for key, outcome in self.executor.wait_some() if self.executor.eager else ():
                    self.finish(by_key[key], outcome)  # reported as it happens
            if not self.executor.has_pending():
                break
            for key, outcome in self.executor.wait_some():
                self.finish(by_key[key], outcome)
        self.executor.flush()
        stuck = self.queue.never_ready()
        if stuck:  # inputs outside the plan that never settle: a planning bug
            raise RuntimeError(f"units can never run: {stuck}")
        return self.results

    def prefetch(self, plan: list[UnitPlan]) -> None:
        """Read the committed manifests of a plan's units ahead of their skip checks: which
        exist comes from one listing of the sequence's folders (no request for a unit that was
        never committed), and they are read MANIFEST_READERS at a time."""
        if self.cfg.force:
            return
        listed = self.listing()
        self.manifests.update({u.key: None for u in plan})
        present = [u for u in plan if manifest_path(self.seq, u.stage, u.unit) in listed]
        with ThreadPoolExecutor(MANIFEST_READERS) as pool:
            for unit, manifest in zip(present, pool.map(self.read_committed, present),
                                      strict=True):
                self.manifests[unit.key] = manifest

    def read_committed(self, unit: UnitPlan) -> Manifest | DataError | None:
        try:
            return read_manifest(self.store, self.seq, unit.stage, unit.unit)
        except DataError as exc:  # unreadable: damage, recorded at its skip check
            return exc

    def listing(self) -> dict[str, int]:
        """Store path -> size of every file in the sequence's folders, listed once (S3: one
        request per thousand files instead of one per file)."""
        if self.sizes is None:
            layout = sequence_layout(self.seq)
            self.sizes = listed_sizes(self.store, [layout["outputs"], layout["work"]])
            self.hash_files = hashes_files(self.cfg.verify, self.store, self.sizes)
        return self.sizes

    def config_hash(self, stage: str) -> str:
        """stage_config_hash, once per stage (resolving the library configs costs ms)."""
        if stage not in self.config_hashes:
            self.config_hashes[stage] = stage_config_hash(self.cfg, stage)
        return self.config_hashes[stage]

    def dispatch(self, unit: UnitPlan) -> None:
        if self.lock is not None:
            self.lock.check()  # taken over while this driver stalled: dispatch nothing more
        inputs = [self.results[i] for i in unit.inputs]
        spec = self.stages.get(unit.stage)
        if spec is None:
            return self.settle(UnitResult(unit.stage, unit.unit, FAILED, error="no such stage"))
        bad = [r.key for r in inputs if not r.ok]
        if bad:
            return self.settle(UnitResult(unit.stage, unit.unit, BLOCKED,
                                          error=f"inputs not available: {', '.join(bad)}"))
        problem = missing_requirement(spec.requires)
        if problem:
            return self.fail(unit, f"stage {unit.stage} not available: {problem}", "")
        skipped = self.committed(unit, inputs)
        if skipped is not None:
            return self.settle(skipped)
        ctx_args = {"config": self.cfg, "store": self.store, "seq": self.seq, "unit": unit.unit,
                    "params": unit.params, "faults": self.faults,
                    "progress": self.executor.progress,
                    "extra_inputs": self.unit_extra_inputs(unit),
                    "config_hash": self.config_hash(unit.stage)}
        options = remote_options(spec, self.seq, unit.unit, self.cfg, self.executor.cluster_gpus(),
                                 self.shared_cpus)
        self.executor.submit(unit.key, spec, options, ctx_args, inputs)

    def committed(self, unit: UnitPlan, inputs: list[UnitResult]) -> UnitResult | None:
        """A SKIPPED result when the committed manifest matches its settings and inputs and its
        files match it (checked here: no task); a damaged unit is recorded and recomputed."""
        if self.cfg.force:
            return None
        digests = {r.key: r.manifest.digest for r in inputs} | self.unit_extra_inputs(unit)
        existing = (self.manifests.pop(unit.key) if unit.key in self.manifests else
                    self.read_committed(unit))
        if isinstance(existing, DataError):
            return self.damage(unit, existing.problem)
        if not settings_match(existing, self.config_hash(unit.stage), digests):
            return None  # new settings or inputs: recomputed, nothing damaged
        problem = files_problem(existing, self.listing().get,
                                self.store.sha256 if self.hash_files else None)
        if problem:
            return self.damage(unit, problem)
        return UnitResult(unit.stage, unit.unit, SKIPPED, manifest=existing)

    def take_committed(self, units: list[UnitPlan]) -> None:
        """Units outside --only-chunks count as their committed manifest, or block their
        dependants."""
        for u in units:
            m = read_manifest(self.store, self.seq, u.stage, u.unit)
            ok = m is not None and m.config_hash == self.config_hash(u.stage)
            self.results[u.key] = (UnitResult(u.stage, u.unit, SKIPPED, manifest=m) if ok else
                                   UnitResult(u.stage, u.unit, BLOCKED,
                                              error="not committed and not in --only-chunks"))

    def unit_extra_inputs(self, unit: UnitPlan) -> dict[str, str]:
        """What a unit depends on besides its input units: split, the sequence fingerprint;
        every unit of a run that left frames out, that set. Positions shift with it, and some
        units' files are keyed by position (views, transients) while their inputs' bytes (soft
        labels, keyed by frame id) may stay the same."""
        if unit.stage == "split":
            return self.extra_inputs
        left_out = unit.params.get(LEFT_OUT_KEY)
        return {LEFT_OUT_KEY: stable_hash(left_out)} if left_out else {}

    def damage(self, unit: UnitPlan, problem: str) -> None:
        """Record a committed unit whose files (or manifest) no longer match, and uncommit it so
        that nothing damaged counts as done while it is recomputed."""
        self.damaged[unit.key] = problem
        self.store.delete(manifest_path(self.seq, unit.stage, unit.unit))

    def finish(self, unit: UnitPlan, outcome: UnitResult | BaseException) -> None:
        if isinstance(outcome, UnitResult):
            return self.settle(outcome)
        text = "".join(traceback.format_exception(outcome))
        self.fail(unit, f"task lost: {type(outcome).__name__}: {str(outcome).splitlines()[0]}",
                  text)

    def fail(self, unit: UnitPlan, message: str, text: str) -> None:
        record_error(self.store, self.seq, unit.stage, unit.unit,
                     {"error": message, "traceback": text, "time": time.time()})
        self.settle(UnitResult(unit.stage, unit.unit, FAILED, error=message))

    def settle(self, result: UnitResult) -> None:
        self.results[result.key] = result
        if self.queue is not None:
            self.queue.settle(result.key)
        self.executor.report(result)
        if self.display is not None:
            self.display.update(result)


def hashes_files(verify: VerifyConfig, store: Store, sizes: dict[str, int]) -> bool:
    """Whether skip checks compare content hashes: always for "sha256", never for "size", and
    for "auto" on a local store of at most hash_limit_bytes (on S3 a hash is a download)."""
    if verify.mode != "auto":
        return verify.mode == "sha256"
    return store.is_local and sum(sizes.values()) <= verify.hash_limit_bytes
