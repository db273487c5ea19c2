"""Build and run the stage DAG of one sequence.

split (one unit) runs first; its chunk table gives the rest of the plan:
precompute/<c> -> train/<c>, (with the view check) precompute/<c> -> views/<c> and (with LiDAR
occupancy carved by free space) split -> transients/<c>, then
extract/<c>-b<k> (frames of one chunk; from train/<c>, views/<c> and transients/<c>) and
stitch/<c>-<c+1>-b<k> (overlap frames, from both chunks' models and transients and the first
chunk's views) -> evaluate/all -> pictures/all (PNGs of the labels).
The driver dispatches a unit once its inputs are finished: a unit whose input failed is BLOCKED
without a task, a unit whose committed manifest still matches is SKIPPED without a task (so a re-run
of a finished job only reads manifests), and the rest become Ray tasks that get their inputs as
object refs of small UnitResults.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import sys
import time
import traceback
from collections import Counter, defaultdict, deque
from collections.abc import Container, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TextIO

from splatlabel.errors import DataError

from .config import (
    JobConfig,
    dump_job,
    stable_hash,
    stage_config_hash,
    stage_hashes,
    transients_enabled,
    views_enabled,
)
from .faults import FaultPlan
from .frames import LEFT_OUT_KEY, remove_frame_outputs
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
from .progress import ProgressDisplay, start_progress_actor
from .settings import VerifyConfig
from .stages import (
    StageSpec,
    missing_requirement,
    remote_options,
    run_unit,
    run_unit_in_task,
    task_gpus,
)
from .status import (
    CONFIG_FILE,  # the run's resolved settings and stage hashes, under work/<seq>/
    PLAN_FILE,  # written under work/<seq>/ once the chunks are known
    SEMANTICS_NOTE,  # the 2D source's description, beside the labels
)
from .store import Store, sequence_layout

SPLIT_UNIT = "all"  # unit name of the single split, evaluate and pictures units
MANIFEST_READERS = 16  # committed manifests read at once before the skip checks (S3: each
# read is a round trip, so reading them one after another makes a large resume slow)
INLINE_ARG_BYTES = 100 * 1024  # Ray's max_direct_call_object_size: larger values go through
# the object store
REPORT_EVERY_S = 0.5  # the longest the progress actor's unit counters lag while units settle


@dataclass(frozen=True)
class UnitPlan:
    """One unit to run: which stage, its name, parameters and the units it reads."""

    stage: str  # stage name
    unit: str  # unit name
    params: dict[str, Any]  # given to the stage function as ctx.params
    inputs: tuple[str, ...] = ()  # keys "stage/unit" of its input units
    chunks: tuple[int, ...] = ()  # chunks it belongs to (for --only-chunks)

    @property
    def key(self) -> str:
        return f"{self.stage}/{self.unit}"


def sequence_name(uri: str) -> str:
    """The sequence name: the last component of its directory or URI."""
    return uri.rstrip("/").rsplit("/", 1)[-1]


def chunk_name(index: int) -> str:
    return f"{index:03d}"


def frame_groups(split_meta: dict[str, Any]) -> dict[tuple[int, ...], list[int]]:
    """Frames grouped by the chunks that hold them: one chunk (interior) or several (overlap)."""
    groups: dict[tuple[int, ...], list[int]] = {}
    for i, holders in enumerate(split_meta["holders"]):
        groups.setdefault(tuple(holders), []).append(i)
    return groups


def plan_chunk_units(split_meta: dict[str, Any], cfg: JobConfig) -> list[UnitPlan]:
    """Every unit after split, in dependency order, from split's chunk table (pure).

    Frames held by one chunk are labelled by `extract` from that chunk's model alone; frames in an
    overlap are labelled by `stitch` from the models of all chunks holding them (aligned and
    blended by splatlabel.extract.StitchedStates), so a failed chunk blocks only its own frames.
    """
    chunks = {c["index"]: c for c in split_meta["chunks"]}
    views, transients = views_enabled(cfg), transients_enabled(cfg)
    units = [u for c in chunks.values() for u in chunk_units(c, views, transients)]
    labelling = labelling_units(split_meta, chunks, cfg.outputs.frames_per_batch, views,
                                transients)
    units += labelling
    if split_meta.get("has_gt") and cfg.evaluate and cfg.only_chunks is None:
        units.append(UnitPlan("evaluate", SPLIT_UNIT, {}, tuple(u.key for u in labelling)))
    if cfg.pictures and cfg.only_chunks is None:  # they show the whole sequence's labels
        scored = tuple(u.key for u in units[-1:] if u.stage == "evaluate")  # risk-coverage
        units.append(UnitPlan("pictures", SPLIT_UNIT, {}, tuple(u.key for u in labelling) + scored))
    return with_left_out(units, split_meta.get(LEFT_OUT_KEY))


def with_left_out(units: list[UnitPlan], left_out: list[dict[str, str]] | None) -> list[UnitPlan]:
    """The units with the frames split left out in their params (their stages open the
    sequence without them; evaluation lists them); unchanged when none was."""
    if not left_out:
        return units
    return [dataclasses.replace(u, params={**u.params, LEFT_OUT_KEY: left_out}) for u in units]


def chunk_units(chunk: dict[str, int], views: bool, transients: bool) -> list[UnitPlan]:
    """precompute, train, (when `views`) the view check and (when `transients`) the free-space
    count of one chunk. Both span all the chunk's frames, so they run once here, not once per
    extract batch. The view check comes after train in the plan so that training, the longest
    unit, is handed a CPU first; the count needs no model, only split, so it runs beside
    precompute and training."""
    name, own = chunk_name(chunk["index"]), (chunk["index"],)
    params = {"chunk": chunk["index"], "start": chunk["start"], "stop": chunk["stop"]}
    units = [UnitPlan("precompute", name, params, (f"split/{SPLIT_UNIT}",), own),
             UnitPlan("train", name, params, (f"precompute/{name}",), own)]
    if views:  # the views vote with the soft labels the chunk was trained on
        units.append(UnitPlan("views", name, params, (f"precompute/{name}",), own))
    if transients:  # the chunk's scans and poses only
        units.append(UnitPlan("transients", name, params, (f"split/{SPLIT_UNIT}",), own))
    return units


def labelling_units(split_meta: dict[str, Any], chunks: dict[int, dict[str, int]], batch: int,
                    views: bool, transients: bool) -> list[UnitPlan]:
    """extract / stitch units in batches of `batch` frames. Their inputs are the models of the
    chunks holding the frames, with the view check the views of the first of them (whose
    labels cross-check the point confidence of a stitch too) and, with free-space carving, the
    transient counts of every one of them (each chunk part carries its own chunk's returns), so
    nothing else blocks them."""
    units = []
    for holders, frames in frame_groups(split_meta).items():
        stage = "extract" if len(holders) == 1 else "stitch"
        base = "-".join(chunk_name(h) for h in holders)
        inputs = tuple(f"train/{chunk_name(h)}" for h in holders)
        if views:
            inputs += (f"views/{chunk_name(holders[0])}",)
        if transients:
            inputs += tuple(f"transients/{chunk_name(h)}" for h in holders)
        for k in range(0, len(frames), batch):
            units.append(UnitPlan(
                stage, f"{base}-b{k // batch:03d}",
                {"chunk": holders[0], "chunks": [chunks[h] for h in holders],
                 "frames": frames[k:k + batch]}, inputs, holders))
    return sorted(units, key=lambda u: (u.chunks, u.stage, u.unit))


@dataclass
class JobReport:
    """What a run did; `exit_code` is non-zero when any unit failed or was blocked."""

    seq: str  # sequence name
    store: str  # store URI
    results: dict[str, UnitResult]  # key -> outcome, in completion order
    wall_s: float = 0.0  # driver wall time
    notes: list[str] = field(default_factory=list)  # messages for the summary
    semantics: dict[str, Any] | None = None  # the 2D source (SemanticSource.describe())
    damaged: dict[str, str] = field(default_factory=dict)  # key -> the file that did not match
    # its manifest (the unit was recomputed)

    @property
    def failed(self) -> list[UnitResult]:
        return [r for r in self.results.values() if r.status in (FAILED, BLOCKED)]

    @property
    def exit_code(self) -> int:
        return 1 if self.failed else 0

    def counts(self) -> dict[str, dict[str, int]]:
        """stage -> status -> units."""
        out: dict[str, dict[str, int]] = {}
        for r in self.results.values():
            out.setdefault(r.stage, {}).setdefault(r.status, 0)
            out[r.stage][r.status] += 1
        return out

    def failed_chunks(self) -> list[str]:
        return sorted({r.key for r in self.failed if r.status == FAILED})

    def frames_labelled(self) -> int:
        return sum(len(r.manifest.meta.get("frames", [])) for r in self.results.values()
                   if r.stage in ("extract", "stitch") and r.ok)

    def left_out(self) -> list[dict[str, str]]:
        """The frames split left out (--skip-bad-frames): frame, file, reason."""
        r = self.results.get(f"split/{SPLIT_UNIT}")
        return r.manifest.meta.get(LEFT_OUT_KEY, []) if r is not None and r.ok else []

    def evaluation(self) -> dict[str, Any] | None:
        r = self.results.get(f"evaluate/{SPLIT_UNIT}")
        return r.manifest.meta.get("table") if r is not None and r.ok else None

    @property
    def outputs(self) -> str:
        return f"{self.store.rstrip('/')}/{sequence_layout(self.seq)['outputs']}"


class InlineExecutor:
    """Runs each unit in this process at submission (tests, Ray-overhead baseline)."""

    eager = True  # submit() has already run the unit

    def __init__(self):
        self.finished: deque = deque()
        self.progress = None

    def submit(self, key: str, spec: StageSpec, options: dict[str, Any],
               ctx_args: dict[str, Any], inputs: list[UnitResult]) -> None:
        try:
            self.finished.append((key, run_unit(spec, ctx_args, *inputs)))
        except Exception as exc:  # what a crashed task would be under Ray
            self.finished.append((key, exc))

    def has_pending(self) -> bool:
        return bool(self.finished)

    def wait_some(self) -> list[tuple[str, UnitResult | BaseException]]:
        done = list(self.finished)
        self.finished.clear()
        return done

    def report(self, result: UnitResult) -> None:
        pass

    def flush(self) -> None:
        pass

    def cluster_gpus(self) -> float:
        return 0.0

    def node_cpus(self, gpu: bool = False) -> int:
        return 1  # in-process units keep this process's threads

    def close(self) -> None:
        pass


class RayExecutor:
    """Runs units as Ray tasks; inputs are passed as the object refs of finished units."""

    eager = False  # submit() returns at once; results arrive through wait_one()

    def __init__(self, seq: str):
        import ray

        self.ray = ray
        # max_calls can only be set where the remote function is made, not in .options()
        self.remote = {False: ray.remote(run_unit_in_task),
                       True: ray.remote(max_calls=1)(run_unit_in_task)}
        self.refs: dict[str, Any] = {}  # key -> a settled result, or the ref of its put copy
        self.pending: dict[Any, str] = {}  # task ref -> key
        self.unreported: Counter = Counter()  # (done|failed, stage) -> units not yet reported
        self.reported_at = time.monotonic()  # when the progress actor last heard of units
        self.progress = start_progress_actor(seq)
        self.gpus = float(ray.cluster_resources().get("GPU", 0.0))  # at start: see --train-gpus

    def submit(self, key: str, spec: StageSpec, options: dict[str, Any],
               ctx_args: dict[str, Any], inputs: list[UnitResult]) -> None:
        args = [self.arg(r) for r in inputs]
        options = dict(options)
        fresh = options.pop("max_calls", None) == 1
        ref = self.remote[fresh].options(**options).remote(spec, ctx_args, *args)
        self.pending[ref] = key

    def arg(self, result: UnitResult) -> Any:
        """How a settled result travels to its dependants: small ones as the value (Ray
        inlines it into each task), larger ones put once by the driver, so they live on the
        driver's node. A task's own return ref of that size lives on the node that ran it, and
        when that node goes away Ray re-runs the finished task to rebuild it."""
        if result.key not in self.refs:
            large = len(self.ray.cloudpickle.dumps(result)) > INLINE_ARG_BYTES
            self.refs[result.key] = self.ray.put(result) if large else result
        return self.refs[result.key]

    def has_pending(self) -> bool:
        return bool(self.pending)

    def wait_some(self) -> list[tuple[str, UnitResult | BaseException]]:
        """The outcomes of every finished task, at least one (blocks until one is): one wait
        over the pending refs per batch, not one per unit."""
        pending = list(self.pending)
        done, _ = self.ray.wait(pending, num_returns=len(pending), timeout=0)
        if not done:
            self.flush()  # about to block, maybe for hours: the dashboard shows what settled
            self.ray.wait(pending, num_returns=1)
            done, _ = self.ray.wait(pending, num_returns=len(pending), timeout=0)
        return [self.outcome(ref) for ref in done]

    def outcome(self, ref: Any) -> tuple[str, UnitResult | BaseException]:
        key = self.pending.pop(ref)
        try:
            return key, self.ray.get(ref)
        except Exception as exc:  # the worker died more often than max_retries allows
            return key, exc

    def report(self, result: UnitResult) -> None:
        """Count the outcome for the progress actor; sent in batches (an actor call per unit
        costs the driver time on every unit), at least every REPORT_EVERY_S while units settle
        and whenever the driver is about to wait."""
        self.unreported[("done" if result.ok else "failed", result.stage)] += 1
        if time.monotonic() - self.reported_at >= REPORT_EVERY_S:
            self.flush()

    def flush(self) -> None:
        if self.unreported:
            self.progress.record_units.remote(dict(self.unreported))
            self.unreported.clear()
        self.reported_at = time.monotonic()

    def cluster_gpus(self) -> float:
        return self.gpus

    def node_cpus(self, gpu: bool = False) -> int:
        """CPUs of the largest alive node (a task cannot take more than one node has); with
        `gpu`, of the largest node with a GPU, 1 while none has joined (autoscaled GPU workers
        start on demand). A CPU head larger than its GPU workers would otherwise make a lone
        chunk's training ask for more CPUs than any GPU node has: it would never be scheduled."""
        nodes = [n.get("Resources", {}) for n in self.ray.nodes() if n.get("Alive")]
        if gpu:
            nodes = [r for r in nodes if r.get("GPU", 0) > 0]
        return max([int(r.get("CPU", 1)) for r in nodes] or [1])

    def close(self) -> None:
        """End the progress actor (its metrics were exported while it ran)."""
        self.flush()
        self.ray.kill(self.progress)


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
    executor: Any  # InlineExecutor or RayExecutor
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


def sequence_fingerprint(uri: str) -> str:
    """A digest of the input sequence: file names and sizes, plus times/poses/calib contents."""
    from .config import stable_hash

    seq_store = Store(uri)
    listing = [(e.path, e.size) for e in seq_store.list_files("")]
    if not listing:
        from splatlabel.errors import DataError

        raise DataError(uri, "sequence directory is empty or missing")
    small = {name: seq_store.read_bytes(name).decode(errors="replace")
             for name in ("times.txt", "poses.txt", "calib.txt") if seq_store.exists(name)}
    return stable_hash({"files": listing, "small": small})


def select_chunks(plan: list[UnitPlan], only: Iterable[int] | None) -> tuple[list, list]:
    """Split a plan into the units to run and those (of other chunks) to take from the store."""
    if only is None:
        return plan, []
    chosen = set(only)
    run = [u for u in plan if set(u.chunks) & chosen]
    return run, [u for u in plan if not set(u.chunks) & chosen]


def take_committed(sched: Scheduler, units: list[UnitPlan]) -> None:
    """Units outside --only-chunks count as their committed manifest, or block their dependants."""
    for u in units:
        m = read_manifest(sched.store, sched.seq, u.stage, u.unit)
        ok = m is not None and m.config_hash == sched.config_hash(u.stage)
        sched.results[u.key] = (UnitResult(u.stage, u.unit, SKIPPED, manifest=m) if ok else
                                UnitResult(u.stage, u.unit, BLOCKED,
                                           error="not committed and not in --only-chunks"))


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
        from .library import describe_semantics

        semantics = describe_semantics(cfg.semantics)  # a bad model fails before any write
    started = time.time()
    seq = sequence_name(cfg.sequence)
    with DriverLock(Store(cfg.store), seq, cfg.lock, stream or sys.stdout) as lock:
        report = run_locked(cfg, stages, executor, stream or sys.stdout, semantics, lock)
    return dataclasses.replace(report, wall_s=time.time() - started)


def run_locked(cfg: JobConfig, stages: dict[str, StageSpec], executor: str, stream: TextIO,
               semantics: dict[str, Any] | None, lock: DriverLock) -> JobReport:
    """The run of `run_job` once this driver holds the store's lock of the sequence."""
    seq, store = lock.seq, lock.store
    hashes = stage_hashes(cfg, tuple(stages))  # recorded with the config, used by the skip checks
    store.write_bytes(f"{sequence_layout(seq)['work']}/{CONFIG_FILE}",
                      dump_job(cfg, hashes).encode())
    if semantics is not None:
        store.write_bytes(f"{sequence_layout(seq)['outputs']}/{SEMANTICS_NOTE}",
                          json.dumps(semantics, sort_keys=True, indent=1).encode())
    execu = InlineExecutor() if executor == "inline" else RayExecutor(seq)
    sched = Scheduler(cfg, seq, store, stages, execu, faults=FaultPlan.from_env(),
                      extra_inputs={"sequence": sequence_fingerprint(cfg.sequence)}, lock=lock,
                      config_hashes=hashes)
    sched.display = ProgressDisplay(total=1, stream=stream)
    sched.run([UnitPlan("split", SPLIT_UNIT, {})])
    split = sched.results[f"split/{SPLIT_UNIT}"]
    if split.ok:
        left_out = split.manifest.meta.get(LEFT_OUT_KEY)
        if left_out:  # an earlier run may have labelled them before they went bad
            remove_frame_outputs(store, seq, [r["frame"] for r in left_out])
            sched.sizes = None  # listed before they were removed
        plan = plan_chunk_units(split.manifest.meta, cfg)
        store.write_bytes(f"{sequence_layout(seq)['work']}/{PLAN_FILE}",
                          json.dumps([u.key for u in plan]).encode())
        run_units, outside = select_chunks(plan, cfg.only_chunks)
        take_committed(sched, outside)
        sched.shared_cpus = share_cpus(cfg, execu.node_cpus(sharing_needs_gpu(
            cfg, stages, execu.cluster_gpus())), run_units, stages)
        sched.display.close()
        sched.display = ProgressDisplay(total=len(run_units), stream=stream)
        sched.run(run_units)
    sched.display.close()
    execu.close()
    return JobReport(seq, cfg.store, sched.results, semantics=semantics, damaged=sched.damaged)


def connect_ray(cfg: JobConfig) -> str:
    """Join the cluster the job names or inherits, else start an embedded local Ray (never a
    stale address: pipeline.cluster); says which."""
    from .cluster import connect

    return connect(cfg.cluster)
