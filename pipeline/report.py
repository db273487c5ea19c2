"""The job report: what one run of a sequence did, unit by unit, as the summary prints it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .frames import LEFT_OUT_KEY
from .manifest import BLOCKED, FAILED, UnitResult
from .plan import LABELLING_STAGES
from .store import sequence_layout
from .units import SEQUENCE_UNIT, unit_key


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
                   if r.stage in LABELLING_STAGES and r.ok)

    def sequence_result(self, stage: str) -> UnitResult | None:
        """The outcome of the stage's one unit per sequence (split, evaluate, pictures), None
        when it did not run."""
        return self.results.get(unit_key(stage, SEQUENCE_UNIT))

    def left_out(self) -> list[dict[str, str]]:
        """The frames split left out (--skip-bad-frames): frame, file, reason."""
        r = self.sequence_result("split")
        return r.manifest.meta.get(LEFT_OUT_KEY, []) if r is not None and r.ok else []

    def evaluation(self) -> dict[str, Any] | None:
        r = self.sequence_result("evaluate")
        return r.manifest.meta.get("table") if r is not None and r.ok else None

    @property
    def outputs(self) -> str:
        return f"{self.store.rstrip('/')}/{sequence_layout(self.seq)['outputs']}"
