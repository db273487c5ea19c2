"""Steps run in order within one deadline (benchmarks/gpu_check.py's runner).

Each step gets a share of what is left (its maximum, less the minimum of the chosen steps after
it) and is interrupted past that share plus a grace; a step that fails, times out or is skipped
never stops the ones after it. Every outcome becomes a `StepResult`; the results are written as
JSON and as a markdown table (`write_summaries`). Child processes run in their own process group,
killed whole at their timeout (`run_logged`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
import traceback
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from splatlabel.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]
WRITE_RESERVE_S = 5.0  # kept back from the deadline to write the summaries
LOG_TAIL_CHARS = 3000  # characters of a failed command's output kept in the JSON
FIGURE_CHARS = 300  # characters of a failed step's one-line figure
STATUS_OK, STATUS_FAILED, STATUS_SKIPPED, STATUS_TIMEOUT = "ok", "failed", "skipped", "timeout"
STATUS_PENDING = "pending"  # in the JSON while the run is under way


class StepSkipped(Exception):
    """A step that cannot run here; the message says why."""


class StepTimeout(Exception):
    """A step interrupted at its time limit."""


class StepFailed(Exception):
    """A step that ran but whose check failed; keeps the figures it measured."""

    def __init__(self, message: str, figure: str, figures: dict):
        super().__init__(message)
        self.figure, self.figures = figure, figures


class RunContext(Protocol):
    """What the runner reads of the steps' shared context."""

    options: Any  # .only (step names, empty: all) and .alarm_grace_s (overrun allowed, s)
    sizes: Any  # passed to each Step.max_s
    device: torch.device  # its CUDA cache is emptied after each step

    def remaining(self) -> float:
        """Seconds left until the deadline."""


@dataclass(frozen=True)
class Step:
    """One step of the check."""

    name: str  # its key in the JSON
    run: Callable[[Any, float], tuple[str, dict]]  # (ctx, budget s) -> (figure, figures)
    min_s: float  # not started with less time than this left (skipped: deadline)
    max_s: Callable[[Any], float]  # most seconds it is given, from the context's sizes
    needs: tuple[str, ...] = ()  # steps whose outputs it uses (--only adds them)


@dataclass
class StepResult:
    """One step's outcome, as written to the JSON."""

    name: str  # step name
    status: str  # ok | failed | skipped | timeout (pending while the run is under way)
    seconds: float = 0.0  # wall time it took
    budget_s: float = 0.0  # wall time it was given
    figure: str = ""  # one line: its headline figure, or why it has none
    figures: dict = field(default_factory=dict)  # everything it measured (JSON values)
    reason: str | None = None  # failed / skipped / timeout: what happened


@dataclass
class Completed:
    """A child process's outcome."""

    rc: int | None  # exit status, None when it was killed at its timeout
    seconds: float  # wall time
    output: str  # stdout and stderr together

    @property
    def tail(self) -> str:
        return self.output[-LOG_TAIL_CHARS:]


def run_logged(cmd: list[str], timeout: float, env: dict[str, str] | None = None) -> Completed:
    """Run cmd in the checkout in its own process group; kill the whole group at the timeout
    (a JIT build's ninja and nvcc children too)."""
    start = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    rc = None
    try:
        output, _ = proc.communicate(timeout=max(timeout, 1.0))
        rc = proc.returncode
    except subprocess.TimeoutExpired:
        output = ""
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            leftover, _ = proc.communicate()
            output = leftover or ""
    return Completed(rc, time.perf_counter() - start, output)


def selected_steps(only: tuple[str, ...], steps: tuple[Step, ...]) -> set[str]:
    """The steps --only asks for, with every step they need; all steps when empty."""
    by_name = {s.name: s for s in steps}
    unknown = sorted(set(only) - set(by_name))
    if unknown:
        raise ConfigError(f"--only: unknown steps {unknown}; known: {', '.join(by_name)}")
    chosen, todo = set(), list(only or by_name)
    while todo:
        name = todo.pop()
        if name not in chosen:
            chosen.add(name)
            todo.extend(by_name[name].needs)
    return chosen


@contextmanager
def alarm(seconds: float):
    """Raise StepTimeout in the main thread after `seconds` (no-op elsewhere)."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield
        return

    def interrupt(signum, frame):
        raise StepTimeout(f"interrupted after {seconds:.0f} s")

    previous = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, max(seconds, 0.01))
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def step_budget(ctx: RunContext, index: int, steps: tuple[Step, ...], chosen: set[str]) -> float:
    """Seconds step `index` may use: its maximum, less what the chosen later steps need at
    least, never below its own minimum nor above what is left; 0 when less than its minimum."""
    step = steps[index]
    left = ctx.remaining() - WRITE_RESERVE_S
    if left < step.min_s:
        return 0.0
    later = sum(s.min_s for s in steps[index + 1:] if s.name in chosen)
    return min(left, max(step.min_s, min(step.max_s(ctx.sizes), left - later)))


def run_step(ctx: RunContext, step: Step, budget: float) -> StepResult:
    """Run one step within budget (+ grace); every outcome becomes a StepResult."""
    start = time.perf_counter()
    result = StepResult(step.name, STATUS_OK, budget_s=round(budget, 1))
    try:
        with alarm(min(budget + ctx.options.alarm_grace_s, ctx.remaining())):
            result.figure, result.figures = step.run(ctx, budget)
    except StepSkipped as e:
        result.status, result.reason, result.figure = STATUS_SKIPPED, str(e), f"skipped: {e}"
    except StepTimeout as e:
        result.status, result.reason = STATUS_TIMEOUT, str(e)
        result.figure = f"timed out after {time.perf_counter() - start:.0f} s"
    except StepFailed as e:
        result.status, result.reason = STATUS_FAILED, str(e)[-LOG_TAIL_CHARS:]
        result.figure, result.figures = e.figure, e.figures
    except Exception as e:  # noqa: BLE001  (a failing step must never stop the later ones)
        result.status = STATUS_FAILED
        result.reason = traceback.format_exc()[-LOG_TAIL_CHARS:]
        result.figure = f"failed: {type(e).__name__}: {e}"[:FIGURE_CHARS]
    finally:
        if ctx.device.type == "cuda":
            torch.cuda.empty_cache()
    result.seconds = round(time.perf_counter() - start, 2)
    return result


def run_check(ctx: RunContext, steps: tuple[Step, ...],
              on_result: Callable[[list[StepResult]], None] | None = None,
              label: str = "gpu_check") -> list[StepResult]:
    """Every step in order; a step that fails, times out or is skipped never stops the next.
    on_result(results so far) is called after each step; label prefixes the printed lines."""
    chosen = selected_steps(ctx.options.only, steps)
    results = [StepResult(s.name, STATUS_PENDING) for s in steps]
    for index, step in enumerate(steps):
        if step.name not in chosen:
            results[index] = StepResult(step.name, STATUS_SKIPPED, reason="not selected (--only)",
                                        figure="skipped: not selected (--only)")
        else:
            budget = step_budget(ctx, index, steps, chosen)
            results[index] = run_step(ctx, step, budget) if budget > 0 else StepResult(
                step.name, STATUS_SKIPPED, reason=f"deadline: {ctx.remaining():.0f} s left",
                figure="skipped: deadline")
        print(f"[{label}] {step.name}: {results[index].status} "
              f"({results[index].seconds:.1f} s) {results[index].figure}", flush=True)
        if on_result is not None:
            on_result(results)
    return results


def markdown(report: dict, title: str) -> str:
    """A summary (keys mode, device, started_utc, wall_s, deadline_s, finished, steps) as a
    markdown table, one row per step, then the reason of each failed or timed-out step."""
    lines = [f"# {title} ({report['mode']}, {report['device']})", "",
             f"Started {report['started_utc']}; {report['wall_s']} s of a "
             f"{report['deadline_s']:.0f} s deadline; finished: {report['finished']}.", "",
             "| step | status | seconds | figure |", "|---|---|---:|---|"]
    for step in report["steps"]:
        figure = step["figure"].replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {step['name']} | {step['status']} | {step['seconds']:.1f} | {figure} |")
    problems = [s for s in report["steps"] if s["status"] in (STATUS_FAILED, STATUS_TIMEOUT)]
    for step in problems:
        lines += ["", f"## {step['name']}: {step['status']}", "", "```", step["reason"] or "",
                  "```"]
    return "\n".join(lines) + "\n"


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def json_value(value: Any) -> Any:
    """numpy scalars and arrays as JSON numbers and lists; anything else as its text."""
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    return str(value)


def write_summaries(json_path: Path, markdown_path: Path, report: dict, title: str) -> None:
    """The report as JSON and as markdown (`markdown`), each written atomically."""
    json_path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(json_path, json.dumps(report, indent=2, default=json_value) + "\n")
    write_atomic(markdown_path, markdown(report, title))
