"""Benchmark of the generator: time per stage, total time for a sequence, disk size per frame.

``python -m splatlabel.data.synthetic.bench [--frames 200] [--preset urban]`` prints figures; the
baseline is the same sequence rendered in-process (1 worker) in the same run, and the target is
200 frames in under 60 s on 2 cores. CPU seconds are printed beside wall seconds because wall
time on a shared machine says more about the neighbours than about the generator.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .config import preset_config
from .generate import generate_sequence
from .occupancy import frame_occupancy
from .scene import build_scene
from .sensors import lidar_rays, render_camera, simulate_scan
from .writer import CAMERAS

TARGET_S_PER_200 = 60.0  # the generator's budget for 200 frames on 2 cores
STAGE_FRAMES = 5  # frames timed stage by stage


def stage_times(preset: str, frames: int) -> dict[str, float]:
    """Mean seconds per frame of each stage over STAGE_FRAMES frames."""
    start = time.perf_counter()
    scene = build_scene(preset_config(preset), 0, frames)
    totals = {"scene layout (once)": time.perf_counter() - start, "lidar": 0.0, "cameras": 0.0,
              "occupancy": 0.0}
    rays = lidar_rays(scene)
    for i in np.linspace(0, frames - 1, STAGE_FRAMES).astype(int):
        rng = np.random.default_rng(i)
        prims = scene.primitives(int(i))
        t0 = time.perf_counter()
        simulate_scan(scene, rays, int(i), prims, rng)
        t1 = time.perf_counter()
        for cam in CAMERAS:
            render_camera(scene, int(i), cam, prims, rng)
        t2 = time.perf_counter()
        frame_occupancy(scene, int(i), prims)
        t3 = time.perf_counter()
        totals["lidar"] += (t1 - t0) / STAGE_FRAMES
        totals["cameras"] += (t2 - t1) / STAGE_FRAMES
        totals["occupancy"] += (t3 - t2) / STAGE_FRAMES
    return totals


def timed_generation(root: Path, preset: str, frames: int,
                     workers: int) -> tuple[float, float, Path]:
    """Wall seconds, CPU seconds (this process and its finished children) and the sequence."""
    cpu0 = _cpu_seconds()
    start = time.perf_counter()
    seq_dir = generate_sequence(root, preset=preset, seed=0, frames=frames, workers=workers)
    return time.perf_counter() - start, _cpu_seconds() - cpu0, seq_dir


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def disk_per_frame(seq_dir: Path, frames: int) -> dict[str, float]:
    """MB per frame of each folder (voxels: per frame of the sequence, written every k-th)."""
    sizes = {}
    for folder in sorted(p for p in seq_dir.iterdir() if p.is_dir()):
        total = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
        sizes[folder.name] = total / frames / 1e6
    return sizes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--preset", default="urban")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    for name, seconds in stage_times(args.preset, args.frames).items():
        print(f"stage {name:22s} {seconds * 1e3:8.1f} ms")
    root = Path(tempfile.mkdtemp(prefix="synthetic_bench_"))
    try:
        base_s, base_cpu, _ = timed_generation(root / "one", args.preset, args.frames, 1)
        par_s, par_cpu, seq_dir = timed_generation(root / "par", args.preset, args.frames,
                                                   args.workers)
        print(f"{args.frames} frames, 1 worker : {base_s:6.1f} s wall, {base_cpu:6.1f} s CPU "
              "(baseline)")
        print(f"{args.frames} frames, {args.workers} workers: {par_s:6.1f} s wall, "
              f"{par_cpu:6.1f} s CPU "
              f"(x{base_s / par_s:.2f} vs baseline; "
              f"{par_s / (TARGET_S_PER_200 * args.frames / 200):.2f} of the 60 s / 200 target)")
        sizes = disk_per_frame(seq_dir, args.frames)
        print(f"disk per frame: {sum(sizes.values()):.2f} MB (" +
              ", ".join(f"{k} {v:.2f}" for k, v in sizes.items()) + ")")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
