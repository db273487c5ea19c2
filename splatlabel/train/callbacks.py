"""Step callbacks of ``train_chunk``: called after every optimisation step, they may stop it.

A stopped training finishes as a full one does (sharpness of the schedule at the step reached,
semantic lifting), so the model it returns is usable; ``PhaseClock.steps`` says how many steps
ran. ``WallBudget`` stops at a wall-clock deadline; a benchmark composes its own callback to
time steps as well (benchmarks/train.py).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol


class StepCallback(Protocol):
    """What ``train_chunk(on_step=...)`` calls after each step."""

    def __call__(self, step: int, total: int, summary: dict[str, float] | None) -> bool:
        """step: the step just run (0-based); total: the schedule's length
        (``config.optim.steps``); summary: on logged steps (every ``config.log_every`` and the
        last) the loss terms, "total", "gaussians" and "sharpness", else None. Returns True to
        stop training after this step."""


@dataclass
class WallBudget:
    """Stops training after the first step that ends at or past ``deadline``."""

    deadline: float  # time.perf_counter() at which training stops

    def __call__(self, step: int, total: int, summary: dict[str, float] | None) -> bool:
        return time.perf_counter() >= self.deadline
