"""The end-of-job summary: units per stage, failures with their reason, outputs, evaluation."""

from __future__ import annotations

import os
import sys
from typing import TextIO

from splatlabel.semantics.base import describe_line

from .frames import left_out_lines
from .manifest import BLOCKED, DONE, FAILED, SKIPPED
from .report import JobReport
from .status import STAGE_ORDER

STATUS_ORDER = (DONE, SKIPPED, FAILED, BLOCKED)
BLOCKED_SHOWN = 6  # blocked unit keys listed by name before ", ..."
DATA_ERROR = "DataError:"  # how a unit's error starts when an input file is unreadable


def print_summary(report: JobReport, out: TextIO) -> None:
    counts = report.counts()
    print(f"\nSplatLabel job: sequence {report.seq}, {report.wall_s:.1f} s", file=out)
    if report.semantics is not None:
        print(f"2D semantics: {describe_line(report.semantics)}", file=out)
    print(f"  {'stage':<11}" + "".join(f"{s:>9}" for s in STATUS_ORDER), file=out)
    for stage in STAGE_ORDER:
        if stage in counts:
            row = "".join(f"{counts[stage].get(s, 0):>9}" for s in STATUS_ORDER)
            print(f"  {stage:<11}{row}", file=out)
    chunks = counts.get("train", {})
    print(f"chunks: {chunks.get(DONE, 0)} done, {chunks.get(SKIPPED, 0)} skipped, "
          f"{chunks.get(FAILED, 0) + chunks.get(BLOCKED, 0)} failed", file=out)
    print(f"frames labelled: {report.frames_labelled()}", file=out)
    print(f"outputs: {report.outputs}", file=out)
    print_store_repairs(report, out)
    for r in report.failed:
        if r.status == FAILED:
            print(f"FAILED {r.key}: {r.error}", file=out)
    if any(r.status == FAILED and (r.error or "").startswith(DATA_ERROR) for r in report.failed):
        print("a DataError names an unreadable or inconsistent input file: repair it, or re-run "
              "with --skip-bad-frames to label the other frames (those left out are listed)",
              file=out)
    blocked = [r.key for r in report.failed if r.status == BLOCKED]
    if blocked:
        listed = ", ".join(blocked[:BLOCKED_SHOWN])
        more = ", ..." if len(blocked) > BLOCKED_SHOWN else ""
        print(f"blocked by those failures: {len(blocked)} units ({listed}{more})", file=out)
    table = report.evaluation()
    if table:
        print("evaluation against ground truth:", file=out)
        for name, value in table.items():
            shown = "n/a" if value is None else f"{value:.2f}"
            print(f"  {name:<34}{shown:>8}", file=out)
    if report.failed:
        print(f"job incomplete: {len(report.failed_chunks())} failed unit(s); re-run the same "
              "command to retry them (tracebacks: status -v, or work/<seq>/<stage>/<unit>/"
              "_error.json)", file=out)
    print_pictures(report, out)


def print_store_repairs(report: JobReport, out: TextIO) -> None:
    """The frames the run left out and the units it found damaged in the store (recomputed)."""
    left_out = report.left_out()
    if left_out:
        print(f"frames left out (--skip-bad-frames): {len(left_out)}", file=out)
        for line in left_out_lines(left_out):
            print(line, file=out)
    if report.damaged:
        print(f"damaged in the store, recomputed: {len(report.damaged)} unit(s)", file=out)
        for key, problem in report.damaged.items():
            print(f"  {key}: {problem}", file=out)


def print_pictures(report: JobReport, out: TextIO) -> None:
    """Where the run's pictures are and the command that records the labels for the viewer."""
    result = report.sequence_result("pictures")
    if result is None or not result.ok:
        return
    print(f"pictures: {report.outputs}/pictures/", file=out)
    if "://" in report.store:
        return  # the viewer reads a local store
    split = report.sequence_result("split")
    source = result.manifest.meta.get("input")
    labelled = split is not None and split.ok and split.manifest.meta.get("has_gt")
    gt = f" --gt {source}" if labelled and source and "://" not in source else ""
    print(f"see the labels over time (Rerun viewer): {python_command()} -m splatlabel.view "
          f"--store {report.store} --sequence {report.seq}{gt}", file=out)


def python_command() -> str:
    """This interpreter as a user can type it: relative when it lies below the working directory
    (.venv/bin/python), else its full path."""
    relative = os.path.relpath(sys.executable)
    return relative if not relative.startswith("..") else sys.executable
