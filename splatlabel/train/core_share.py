"""Trainings that share one machine's cores take their share of them, not more.

Two trainings that each run as many torch threads as the machine has cores do not each run at
half speed: OpenMP's waiting threads spin on the cores the other process needs, and both slow
down many times over (docs/DECISIONS.md). `CoreShare` is a step callback that keeps the machine's
threads within its cores: each training registers in a machine-wide directory (one file per
training holding the threads it asked for, flock-ed while it runs, so a killed training's file is
recognised as stale) and, every `check_every` steps, sets its torch threads to its share:

    threads = max(1, min(asked, cores * asked // sum of what the live trainings asked))

A training alone (or with others that together ask for no more than the cores) keeps the
threads it asked for, so its results are those of a training with a fixed thread count; only an
oversubscribed machine changes thread counts, and torch's reductions then round differently.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

REGISTRY_ENV = "SPLATLABEL_CORE_REGISTRY"  # directory of the machine's running trainings
REGISTRY_PREFIX = "splatlabel-trainings"  # default: <tmp>/splatlabel-trainings-<uid>
ENTRY_SUFFIX = ".threads"
CHECK_EVERY = 10  # steps between looks at the registry (a step takes 0.05-1 s on CPU)


def default_registry() -> Path:
    if os.environ.get(REGISTRY_ENV):
        return Path(os.environ[REGISTRY_ENV])
    return Path(tempfile.gettempdir()) / f"{REGISTRY_PREFIX}-{os.getuid()}"


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no affinity call on this platform
        return max(1, os.cpu_count() or 1)


def fair_share(asked: int, cores: int, asked_by_all: int) -> int:
    """Threads for a training that asked for `asked` when the live trainings (it included)
    asked for `asked_by_all` on `cores` cores."""
    if asked_by_all <= cores:
        return asked
    return max(1, min(asked, cores * asked // asked_by_all))


def live_requests(registry: Path) -> list[int]:
    """The threads asked for by the trainings registered in `registry` whose process still holds
    its entry's lock (a held lock refuses a second one, from this process too). Entries nobody
    holds are removed."""
    asked = []
    for entry in sorted(registry.glob(f"*{ENTRY_SUFFIX}")):
        try:
            with open(entry) as handle:
                try:
                    fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except BlockingIOError:  # held: a running training
                    asked.append(read_request(entry))
                    continue
                entry.unlink(missing_ok=True)  # nobody holds it: its training is gone
        except FileNotFoundError:  # removed by its training or another reader meanwhile
            continue
    return asked


def read_request(entry: Path) -> int:
    try:
        return max(1, int(entry.read_text().strip() or 1))
    except (OSError, ValueError):
        return 1


@dataclass
class CoreShare:
    """A `StepCallback` (and context manager) that keeps this training's torch threads at its
    share of the machine's cores; see the module docstring. Never stops training."""

    asked: int  # the torch threads this training would run alone
    cores: int = field(default_factory=machine_cores)  # the machine's cores
    registry: Path = field(default_factory=default_registry)
    check_every: int = CHECK_EVERY  # steps between looks at the registry
    threads: int = 0  # the thread count set last (0: not yet)
    fewest: int = 0  # the fewest threads this training was given (0: not yet registered)
    entry: Path | None = None
    handle: IO[str] | None = None

    def __enter__(self) -> CoreShare:
        self.registry.mkdir(parents=True, exist_ok=True)
        name = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        # written and locked under a name readers ignore, then renamed: a reader never finds
        # the entry unlocked and takes it for a dead training's
        draft = self.registry / f"{name}.draft"
        draft.write_text(f"{self.asked}\n")
        self.handle = open(draft)
        fcntl.flock(self.handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self.entry = draft.rename(self.registry / f"{name}{ENTRY_SUFFIX}")
        self.adjust()
        return self

    def __exit__(self, *exc) -> None:
        if self.entry is not None:
            self.entry.unlink(missing_ok=True)
        if self.handle is not None:
            with contextlib.suppress(OSError):
                self.handle.close()
        self.entry = self.handle = None
        self.set_threads(self.asked)

    def adjust(self) -> int:
        """Sets and returns this training's share now."""
        # its own entry is among the live ones, unless someone removed the file
        asked_by_all = max(sum(live_requests(self.registry)), self.asked)
        self.set_threads(fair_share(self.asked, self.cores, asked_by_all))
        return self.threads

    def set_threads(self, threads: int) -> None:
        import torch

        if threads != self.threads:
            torch.set_num_threads(threads)
            self.threads = threads
        self.fewest = min(self.fewest or threads, threads)

    def __call__(self, step: int, total: int, summary: dict[str, float] | None) -> bool:
        if step % self.check_every == 0:
            self.adjust()
        return False


def cores_shared(share: bool, threads: int):
    """A `CoreShare` for a training of `threads` threads when `share`, else a context manager
    that gives None (no step callback)."""
    return CoreShare(threads) if share else contextlib.nullcontext()
