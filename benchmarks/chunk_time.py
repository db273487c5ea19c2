"""Where a chunk's training time goes, on a real and a synthetic chunk side by side.

    python benchmarks/chunk_time.py [--preset small] [--steps 150] [--threads 1,2]
                                    [--real SEQ_DIR] [--synthetic-frames 40] [--json OUT]

For each chunk (the first real shared sequence, 10 frames; a generated synthetic urban chunk),
each training resolution (the preset as it is, and, where the preset caps the width, the preset
without its `max_width` cap: the baseline, measured in the same run) and each thread count, one
`train_chunk` with the oracle's soft labels (cheap, so the 2D source does not enter the figures)
and `--steps` steps. Printed per run: the phases' seconds (loading, views, initialisation with
motion detection, steps, lifting, from `splatlabel.train.trainer.PhaseClock`), seconds per step,
the training image size, and seconds per chunk-frame with the steps scaled to the preset's full
count (so a short run still says what a full chunk costs; the scaling is stated in the output).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import torch
from suites import shared_data_dir

from splatlabel.data import open_sequence
from splatlabel.data.chunks import split_chunks
from splatlabel.data.synthetic import generate_sequence
from splatlabel.semantics import get_source
from splatlabel.train import get_preset, load_chunk_data, train_chunk
from splatlabel.train.trainer import PhaseClock

SHARED = shared_data_dir() / "semantickitti-mini"  # $SPLATLABEL_SHARED_DATA or ../shared/data
REAL_DEFAULT = SHARED / "sequences" / "00"
PHASES = ("views", "init", "steps", "lift")


def one_chunk(seq_dir: Path):
    """The sequence and its whole length as one chunk."""
    seq = open_sequence(seq_dir)
    (chunk,) = split_chunks(seq.times, seq.times[-1] - seq.times[0] + 1.0, 0)
    return seq, chunk


def timed_run(seq, chunk, config, threads: int) -> dict:
    """Phase seconds of one training of the chunk at `threads` torch threads."""
    torch.set_num_threads(threads)
    start = time.perf_counter()
    scale = config.data.scale_for(seq.camera(config.data.cams[0]).width)
    data = load_chunk_data(seq, chunk, get_source("oracle"), cams=tuple(config.data.cams),
                           image_scale=scale, lidar_stride=config.data.lidar_stride)
    loaded = time.perf_counter() - start
    clock = PhaseClock()
    model = train_chunk(data, None, config, clock=clock)
    return {"load": loaded, **clock.seconds, "gaussians": len(model), "frames": len(chunk),
            "image_size": list(data.size), "steps_run": clock.steps,
            "steps_s": clock.seconds["steps"] / max(clock.steps, 1), "threads": threads}


def per_frame(run: dict, full_steps: int) -> float:
    """Seconds per chunk-frame with the steps phase scaled to `full_steps` steps."""
    fixed = sum(run[p] for p in ("load", "views", "init", "lift"))
    return (fixed + run["steps_s"] * full_steps) / run["frames"]


def report_line(name: str, run: dict, full_steps: int) -> str:
    phases = "  ".join(f"{p} {run[p]:6.1f}" for p in ("load", *PHASES))
    return (f"{name:<34} {run['image_size'][0]:>4}x{run['image_size'][1]:<4} {phases}  "
            f"{run['steps_s']:.3f} s/step  {per_frame(run, full_steps):6.1f} s/chunk-frame")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="small")
    p.add_argument("--steps", type=int, default=150, help="steps run (scaled to the preset's)")
    p.add_argument("--threads", default="1,2", help="comma list of torch thread counts")
    p.add_argument("--real", type=Path, default=REAL_DEFAULT, help="a real sequence directory")
    p.add_argument("--synthetic-frames", type=int, default=40)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    preset = get_preset(args.preset)
    full_steps = preset.optim.steps
    short = dataclasses.replace(preset, optim=dataclasses.replace(preset.optim, steps=args.steps))
    uncapped = dataclasses.replace(short, data=dataclasses.replace(short.data, max_width=None))
    # the uncapped baseline only where the preset caps the width (else it is the same run)
    variants = [("preset", short)] + ([("no max_width", uncapped)]
                                      if short.data.max_width is not None else [])
    with tempfile.TemporaryDirectory() as tmp:
        synthetic = generate_sequence(Path(tmp), preset="urban", seed=0,
                                      frames=args.synthetic_frames)
        chunks = {"real": one_chunk(args.real), "synthetic": one_chunk(synthetic)}
        results = {}
        print(f"preset {args.preset}: {args.steps} steps run, s/chunk-frame scaled to "
              f"{full_steps} steps")
        for threads in (int(t) for t in args.threads.split(",")):
            for kind, (seq, chunk) in chunks.items():
                for label, config in variants:
                    run = timed_run(seq, chunk, config, threads)
                    run["per_chunk_frame_s"] = per_frame(run, full_steps)
                    name = f"{kind}, {label}, {threads} thread(s)"
                    results[name] = run
                    print(report_line(name, run, full_steps), flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"preset": args.preset, "steps_run": args.steps,
                                         "full_steps": full_steps, "runs": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
