"""Executors: where a dispatched unit runs. `Executor` is the interface the driver holds;
`InlineExecutor` runs units in this process, `RayExecutor` as Ray tasks."""

from __future__ import annotations

import time
from collections import Counter, deque
from typing import Any, Protocol

from .manifest import UnitResult
from .progress import start_progress_actor
from .stages import StageSpec, run_unit, run_unit_in_task

INLINE_ARG_BYTES = 100 * 1024  # Ray's max_direct_call_object_size: larger values go through
# the object store
REPORT_EVERY_S = 0.5  # the longest the progress actor's unit counters lag while units settle

Outcome = tuple[str, UnitResult | BaseException]  # a unit key and its result, or what
# ended its task (a crash under Ray, an exception in-process)


class Executor(Protocol):
    """Runs the units the scheduler submits and hands their outcomes back.

    The scheduler calls `submit`, `wait_some`, `has_pending`, `report`, `flush` and
    `cluster_gpus` and reads `eager` and `progress`; the job entry calls `node_cpus` when it
    sizes the training tasks and `close` at the end.
    """

    eager: bool  # True: submit() has already run the unit, wait_some() returns at once
    progress: Any  # the progress actor the units report to (a Ray handle), None in-process

    def submit(self, key: str, spec: StageSpec, options: dict[str, Any],
               ctx_args: dict[str, Any], inputs: list[UnitResult]) -> None:
        """Start unit `key` of stage `spec` (its Ray `options`, the StageContext fields
        `ctx_args`) on its input units' settled results."""

    def has_pending(self) -> bool:
        """Whether a submitted unit's outcome has not been handed back yet."""

    def wait_some(self) -> list[Outcome]:
        """The outcomes of submitted units that have finished: an eager executor returns them
        at once, a lazy one blocks until at least one has (it is asked only while
        `has_pending()`)."""

    def report(self, result: UnitResult) -> None:
        """Count a settled unit for the progress display."""

    def flush(self) -> None:
        """Send on the counts `report` has gathered (before the driver blocks, and once a plan
        is settled)."""

    def cluster_gpus(self) -> float:
        """The GPUs the cluster had at start (what the units' GPU requests follow)."""

    def node_cpus(self, gpu: bool = False) -> int:
        """The CPUs one task can take at most: of the largest node (with `gpu`, with a GPU)."""

    def close(self) -> None:
        """Release what the executor holds (the progress actor)."""


class InlineExecutor:
    """Runs each unit in this process at submission (tests, Ray-overhead baseline)."""

    eager = True  # submit() has already run the unit

    def __init__(self):
        self.finished: deque[Outcome] = deque()
        self.progress = None

    def submit(self, key: str, spec: StageSpec, options: dict[str, Any],
               ctx_args: dict[str, Any], inputs: list[UnitResult]) -> None:
        try:
            self.finished.append((key, run_unit(spec, ctx_args, *inputs)))
        except Exception as exc:  # what a crashed task would be under Ray
            self.finished.append((key, exc))

    def has_pending(self) -> bool:
        return bool(self.finished)

    def wait_some(self) -> list[Outcome]:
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

    eager = False  # submit() returns at once; results arrive through wait_some()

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

    def wait_some(self) -> list[Outcome]:
        """The outcomes of every finished task, at least one (blocks until one is): one wait
        over the pending refs per batch, not one per unit."""
        pending = list(self.pending)
        done, _ = self.ray.wait(pending, num_returns=len(pending), timeout=0)
        if not done:
            self.flush()  # about to block, maybe for hours: the dashboard shows what settled
            self.ray.wait(pending, num_returns=1)
            done, _ = self.ray.wait(pending, num_returns=len(pending), timeout=0)
        return [self.outcome(ref) for ref in done]

    def outcome(self, ref: Any) -> Outcome:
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


def make_executor(kind: str, seq: str) -> Executor:
    """The executor a job names: "inline" runs units in this process, anything else on Ray."""
    return InlineExecutor() if kind == "inline" else RayExecutor(seq)
