"""What preemption-safe training costs: a real chunk's checkpoint size and its copy into the store.

    python benchmarks/checkpoint_cost.py [--sequence SEQ_DIR] [--preset small] [--steps 40]
                                         [--every 10] [--json OUT]

Trains the first chunk of a real sequence (default: the shared SemanticKITTI sample's 00) through
the pipeline's own split, precompute and train stages, in-process, with a checkpoint every
`--every` steps and every one copied into the store (`--checkpoint-upload-s 0`), once into a local
store and once into a local S3 server (moto). The oracle's soft labels keep the 2D model out of the
figures: a checkpoint's size depends on the Gaussians and the class count, not on the source.
Printed per store: Gaussians, checkpoint bytes, seconds per copy (run beside training) and the
training's own seconds per step for scale.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

from suites import shared_data_dir

from pipeline.bench_scale import start_moto
from pipeline.config import tiny_job
from pipeline.job import run_job
from pipeline.library import STAGES
from pipeline.stages import StageSpec
from splatlabel.train.config import get_preset

SHARED = shared_data_dir() / "semantickitti-mini"  # $SPLATLABEL_SHARED_DATA or ../shared/data
TRAIN_STAGES = ("split", "precompute", "train")  # what a checkpoint needs; labelling left out


def train_once(sequence: Path, store: str, args: argparse.Namespace) -> dict:
    """One checkpointed training of the sequence's first chunk into `store`: the train
    manifest's phases (checkpoint bytes, copy seconds, steps)."""
    cfg = tiny_job(str(sequence), store, {
        "train": get_preset(args.preset), "train.optim.steps": args.steps,
        "train.checkpoint_every": args.every, "checkpoints.upload_every_s": 0.0,
        "chunking.length_s": args.chunk_length, "outputs.kinds": ("points",),
        "extract.view_check.enabled": False, "extract.completion.enabled": False,
        "evaluate": False, "pictures": False})
    stages = {name: STAGES[name] for name in TRAIN_STAGES}
    stages["extract"] = StageSpec("extract", lambda ctx, inputs: {})
    report = run_job(cfg, stages, executor="inline")
    train = report.results.get("train/000")
    if train is None or not train.ok:
        raise SystemExit(f"training failed: {train.error if train else 'not run'}")
    return {"gaussians": train.manifest.meta["gaussians"]} | train.manifest.timing["phases"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequence", type=Path, default=SHARED / "sequences" / "00")
    p.add_argument("--preset", default="small", help="training preset (its Gaussian count)")
    p.add_argument("--steps", type=int, default=40, help="training steps")
    p.add_argument("--every", type=int, default=10, help="steps between checkpoints")
    p.add_argument("--chunk-length", type=float, default=20.0, help="chunk length, seconds")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if not args.sequence.is_dir():
        raise SystemExit(f"--sequence {args.sequence}: no such directory")
    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # moto's line per request
    root = Path(tempfile.mkdtemp(prefix="splatlabel-ckpt-"))
    server, s3_store = start_moto()
    try:
        figures = {"local": train_once(args.sequence, str(root / "store"), args),
                   "s3 (moto)": train_once(args.sequence, s3_store, args)}
    finally:
        server.stop()
    print(f"{args.sequence}, preset {args.preset}, {args.steps} steps, a checkpoint every "
          f"{args.every}")
    for name, f in figures.items():
        copies = f.get("checkpoint_upload_s", [])
        mean = sum(copies) / len(copies) if copies else float("nan")
        megabytes = f["checkpoint_bytes"] / 1e6
        print(f"{name:10} {f['gaussians']:7d} Gaussians, checkpoint {megabytes:.1f} MB, "
              f"{len(copies)} copies, {mean:.2f} s each (max {max(copies, default=0):.2f}), "
              f"training {f['steps'] / max(f['steps_run'], 1):.2f} s/step")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "figures": figures}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
