"""Two label jobs sharing one machine's cores against one alone, for both CPU backends: the
train stage of a real 10-frame chunk (preset `small`, the kitti-real suite's 2D model) through
jobs/label_sequence.py with its embedded Ray.

    python benchmarks/shared_cores_job.py [--sequence 00] [--backends torch,native]
                                          [--unshared] [--json OUT]

Per backend ($SPLATLABEL_NATIVE_RENDER=off / on): one job alone, then two jobs started together,
each into its own store (the same chunk and seed, so the same work). Printed per training: the
train stage's seconds (its manifest's duration), the ratio to the lone training of the same
backend, and the fewest torch threads it was given (`cluster.share_cores`, on by default). With
--unshared, also the pair with `--cluster.share_cores false` (every training keeps its threads;
slow). The lone runs of both backends are the end-to-end training figure of the native backend:
same chunk, same run, same idle machine (`uptime` before and after is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quality_runs import job_args
from run_record import close_record, uptime
from suites import KITTI_REAL, shared_data_dir

from splatlabel.render.native import MODE_ENV

SEQUENCES = shared_data_dir() / "semantickitti-mini" / "sequences"
MODES = {"torch": "off", "native": "on"}  # backend -> its MODE_ENV value
SEED = 0
UNSHARED_FLAGS = ("--cluster.share_cores", "false")


def start_job(seq_dir: Path, store: Path, backend: str, flags: tuple[str, ...]):
    """A label job in the background (its output in store.log)."""
    env = os.environ | {MODE_ENV: MODES[backend]}
    args = job_args(seq_dir, store, KITTI_REAL, SEED, flags)
    with open(store.with_suffix(".log"), "w") as log:  # the child keeps its own copy
        return subprocess.Popen([sys.executable, *args], env=env, stdout=log,
                                stderr=subprocess.STDOUT)


def train_figures(store: Path, seq: str) -> dict:
    """The train stage's seconds and the fewest threads it was given (the one chunk's unit)."""
    (manifest,) = (store / "work" / seq / "train").glob("*/_manifest.json")
    timing = json.loads(manifest.read_text())["timing"]
    phases = timing["phases"]
    return {"train_s": timing["duration_s"], "steps_s": phases["steps"],
            "threads": phases["threads"], "threads_fewest": phases.get("threads_fewest")}


def run_together(seq_dir: Path, root: Path, name: str, backend: str, jobs: int,
                 flags: tuple[str, ...] = ()) -> list[dict]:
    """`jobs` label jobs started at once; each one's train figures."""
    stores = [root / f"{name}-{i}" for i in range(jobs)]
    procs = [start_job(seq_dir, store, backend, flags) for store in stores]
    for proc, store in zip(procs, stores, strict=True):
        if proc.wait() != 0:
            raise SystemExit(f"job into {store} failed: see {store.with_suffix('.log')}")
    return [train_figures(store, seq_dir.name) for store in stores]


def measure(seq_dir: Path, root: Path, backend: str, unshared: bool) -> dict:
    row = {"backend": backend, "alone": run_together(seq_dir, root, f"{backend}-alone",
                                                     backend, 1)[0]}
    row["pair"] = run_together(seq_dir, root, f"{backend}-pair", backend, 2)
    if unshared:
        row["pair_unshared"] = run_together(seq_dir, root, f"{backend}-unshared", backend, 2,
                                            UNSHARED_FLAGS)
    return row


def print_row(row: dict) -> None:
    alone = row["alone"]["train_s"]
    print(f"{row['backend']:>7}  alone {alone:7.1f} s ({row['alone']['threads']} threads)", end="")
    for key in ("pair", "pair_unshared"):
        if key in row:
            runs = ", ".join(f"{r['train_s']:.1f} s ({r['train_s'] / alone:.2f}x, "
                             f"{r['threads_fewest']} thr.)" for r in row[key])
            print(f"  |  {key}: {runs}", end="")
    print(flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sequence", default="00", help="shared real sequence")
    p.add_argument("--backends", default="torch,native", help="comma list of torch, native")
    p.add_argument("--unshared", action="store_true", help="also the pair without sharing")
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args()
    seq_dir = SEQUENCES / args.sequence
    result = {"sequence": args.sequence, "cores": os.cpu_count(), "uptime_before": uptime(),
              "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "rows": []}
    print(f"{result['started']}; sequence {args.sequence}, preset small, {result['cores']} "
          f"cores; uptime before: {result['uptime_before']}")
    with tempfile.TemporaryDirectory(prefix="shared-cores-") as tmp:
        for backend in args.backends.split(","):
            row = measure(seq_dir, Path(tmp), backend, args.unshared)
            result["rows"].append(row)
            print_row(row)
    close_record(result, args.json)


if __name__ == "__main__":
    main()
