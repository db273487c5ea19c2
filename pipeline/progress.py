"""Progress: a bar (terminal) or log lines on the driver, and dashboard metrics from one actor.

Metrics from short-lived tasks can be lost before Ray's exporter scrapes them, so tasks send their
events to one long-lived actor (`ProgressActor`) that owns every `ray.util.metrics` object; the
driver reports unit outcomes to it too.
"""

from __future__ import annotations

import logging
import sys
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, TextIO

from .manifest import DONE, FAILED, SKIPPED, UnitResult

LOG = logging.getLogger("splatlabel.pipeline")
METRIC_PREFIX = "splatlabel_"  # prefix of every exported metric name


class ProgressActor:
    """Owns the job's Ray metrics; tasks call `record.remote(kind, stage, unit, values)`."""

    def __init__(self, seq: str):
        from ray.util import metrics  # only inside Ray: the library never imports ray

        self.seq = seq
        tags = ("seq", "stage")
        self.units_done = metrics.Counter(f"{METRIC_PREFIX}units_done",
                                          "stage units committed (done or skipped)", tags)
        self.units_failed = metrics.Counter(f"{METRIC_PREFIX}units_failed",
                                            "stage units failed or blocked", tags)
        self.iteration = metrics.Gauge(f"{METRIC_PREFIX}train_iteration",
                                       "current training iteration per chunk", ("seq", "chunk"))
        self.loss = metrics.Gauge(f"{METRIC_PREFIX}train_loss", "latest training loss per chunk",
                                  ("seq", "chunk"))
        self.frames = metrics.Counter(f"{METRIC_PREFIX}frames_extracted",
                                      "frames whose labels were written", ("seq",))
        self.kind_counts: Counter = Counter()  # events by kind (bounded memory, unlike a log)
        self.latest_train: dict[str, dict[str, Any]] = {}  # chunk unit -> last train values

    def record(self, kind: str, stage: str, unit: str, values: dict[str, Any]) -> None:
        """One event a running unit sends: kind is "train" or "frames" (unit outcomes come
        from the driver, in batches: record_units)."""
        self.kind_counts[kind] += 1
        if kind == "train":
            self.latest_train[unit] = dict(values)
            tags = {"seq": self.seq, "chunk": unit}
            self.iteration.set(float(values.get("iteration", 0)), tags)
            if values.get("loss") is not None:
                self.loss.set(float(values["loss"]), tags)
        elif kind == "frames":
            self.frames.inc(float(values.get("count", 0)), {"seq": self.seq})

    def record_units(self, counts: dict[tuple[str, str], int]) -> None:
        """Unit outcomes the driver reports in batches: ("done" | "failed", stage) -> units."""
        for (kind, stage), units in counts.items():
            self.kind_counts[kind] += units
            counter = self.units_done if kind == "done" else self.units_failed
            counter.inc(float(units), {"seq": self.seq, "stage": stage})

    def summary(self) -> dict[str, int]:
        """Event counts by kind (tests and the end-of-job summary read it)."""
        return dict(self.kind_counts)

    def last_training(self) -> dict[str, dict[str, Any]]:
        """Latest training values per chunk."""
        return dict(self.latest_train)


def start_progress_actor(seq: str):
    """A progress actor for this job (needs a connected Ray); it lives as long as the driver,
    on the driver's node: a worker node that goes away (a reclaimed spot instance) must not
    take the job's metrics with it."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    run = uuid.uuid4().hex[:8]  # a killed predecessor may still hold a fixed name for a moment
    here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
    return ray.remote(num_cpus=0)(ProgressActor).options(
        name=f"progress/{seq}/{run}", scheduling_strategy=here).remote(seq)


@dataclass
class ProgressDisplay:
    """Driver-side progress: a tqdm bar on a terminal, one log line per unit otherwise."""

    total: int  # units this run will report
    stream: TextIO = field(default_factory=lambda: sys.stdout)  # where to write
    counts: Counter = field(default_factory=Counter)  # (stage, status) -> units
    started: float = field(default_factory=time.time)  # wall clock at start
    bar: Any = None  # the tqdm bar when the stream is a terminal

    def __post_init__(self) -> None:
        if self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, unit="unit", file=self.stream, dynamic_ncols=True)

    def update(self, result: UnitResult) -> None:
        self.counts[(result.stage, result.status)] += 1
        done = sum(self.counts.values())
        if self.bar is not None:
            self.bar.set_description(f"{result.stage} {result.unit} {result.status}")
            self.bar.set_postfix_str(self.stage_line(), refresh=False)
            self.bar.update(1)
            return
        took = ""
        if result.status == DONE and result.manifest is not None:
            took = f" in {result.manifest.timing.get('duration_s', 0.0):.1f} s"
        reason = f" ({result.error})" if result.status not in (DONE, SKIPPED) else ""
        print(f"[{time.time() - self.started:7.1f} s] {result.key} "
              f"{result.status}{took}{reason} [{done}/{self.total}]", file=self.stream, flush=True)

    def stage_line(self) -> str:
        stages = dict.fromkeys(stage for stage, _ in self.counts)
        parts = []
        for stage in stages:
            ok = self.counts[(stage, DONE)] + self.counts[(stage, SKIPPED)]
            bad = sum(n for (s, st), n in self.counts.items() if s == stage and st not in
                      (DONE, SKIPPED))
            parts.append(f"{stage} {ok}" + (f"/{bad} {FAILED}" if bad else ""))
        return ", ".join(parts)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
