"""How much of the moving actors' LiDAR the motion initialisation finds.

    python benchmarks/motion.py --sequence SEQ [--start 0] [--frames 40] [--stride 2]
                                [--min-free-frames 3] [--min-speed 0.05]

Runs `splatlabel.train.motion.find_moving` on one chunk of a labelled sequence (synthetic, or the
real SemanticKITTI sample) as the `small` preset's initialisation would see it (every stride-th
return), and prints, per raw moving class (252-259), the share of its points put into tracks and
the instances with at least half of their points found; then the static points taken, the
tracks and their speeds, and the time. The ground truth is used only to score.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from splatlabel.classes import MOVING_TO_STATIC, RAW_NAMES, is_moving_raw
from splatlabel.data import open_sequence
from splatlabel.eval.tables import markdown_table
from splatlabel.extract.carry import sweep_returns
from splatlabel.train.motion import MotionInitConfig, find_moving, frame_step


def chunk_lidar(seq, start: int, frames: int, stride: int):
    """(world points [P, 3], frame int [P], raw label [P], instance [P], sweeps, poses [F, 4, 4],
    normalised times [F]) of frames start .. start + frames − 1, every stride-th return."""
    index = range(start, min(start + frames, len(seq)))
    sweeps = [np.ascontiguousarray(seq.scan(i)[::stride, :3]) for i in index]
    poses = np.asarray(seq.poses[index.start:index.stop])
    points = np.concatenate(sweep_returns(sweeps, poses, 1))  # float32, as the trainer's
    frame = np.concatenate([np.full(len(s), f) for f, s in enumerate(sweeps)])
    raw = np.concatenate([seq.semantic(i)[::stride] for i in index])
    instance = np.concatenate([seq.instance(i)[::stride] for i in index])
    t = np.asarray(seq.times[index.start:index.stop])
    times = (t - t[0]) / max(t[-1] - t[0], 1e-9)
    return points, frame, raw, instance, sweeps, poses, times


def class_rows(found: np.ndarray, raw: np.ndarray, instance: np.ndarray) -> list[list[str]]:
    """Per moving raw class present: points, share found, instances at least half found."""
    rows = []
    for cls in sorted(MOVING_TO_STATIC):
        of_class = raw == cls
        if not of_class.any():
            continue
        ids = np.unique(instance[of_class])
        half = sum(found[of_class & (instance == k)].mean() >= 0.5 for k in ids)
        rows.append([RAW_NAMES[cls], str(int(of_class.sum())), f"{found[of_class].mean():.2f}",
                     f"{half} / {len(ids)}"])
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sequence", required=True, help="a labelled sequence directory")
    p.add_argument("--start", type=int, default=0, help="first frame of the chunk")
    p.add_argument("--frames", type=int, default=40, help="frames of the chunk")
    p.add_argument("--stride", type=int, default=2, help="every n-th return (small preset: 2)")
    p.add_argument("--min-free-frames", type=int, help="override MotionInitConfig's")
    p.add_argument("--min-speed", type=float, help="override MotionInitConfig's (m per frame)")
    args = p.parse_args(argv)
    config = MotionInitConfig(enabled=True)
    overrides = {"min_free_frames": args.min_free_frames, "min_speed": args.min_speed}
    config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    points, frame, raw, instance, sweeps, poses, times = chunk_lidar(
        open_sequence(args.sequence), args.start, args.frames, args.stride)
    start = time.perf_counter()
    tracks, members = find_moving(points, frame, sweeps, poses, times, config)
    seconds = time.perf_counter() - start
    found = np.zeros(len(points), dtype=bool)
    for m in members:
        found[m] = True
    print(markdown_table(["moving class", "points", "found", "instances ≥ half found"],
                         class_rows(found, raw, instance)))
    speeds = sorted(float(np.linalg.norm(t.path[0, :2])) * frame_step(times) for t in tracks)
    static = int((found & ~is_moving_raw(raw)).sum())
    print(f"\nstatic points taken: {static}; tracks: {len(tracks)}, speeds (m/frame): "
          + ", ".join(f"{v:.2f}" for v in speeds) + f"; find_moving {seconds:.1f} s "
          f"({len(points)} points, {len(sweeps)} sweeps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
