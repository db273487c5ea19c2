"""Scale benchmark of the driver: the real DAG, driver, store, manifests, `status` and resume
for many chunks, with every stage replaced by a timed no-op.

    python -m pipeline.bench --scale [--chunks 1000] [--frames-per-chunk 50] [--work-ms 10]
        [--num-cpus 8] [--bytes-scale 0.001] [--s3] [--json FILE]

`NOOP_STAGES`, the stage table of this mode, is defined here and nowhere else: the job
(jobs/label_sequence.py) always runs pipeline.library.STAGES and none of its flags reaches this
module. Each no-op sleeps `--work-ms` and writes the files its real stage writes: the real names
and count (per frame for the labelling units), with the sizes of the real KITTI sample's units
(small preset) times `--bytes-scale`. The count is what the driver, the listings and `status` pay
for; at full size 1,000 chunks of 50 frames would be about 250 GB. The no-op training keeps its
worker process (a real one starts a fresh process per chunk: seconds against hours of training,
and the workers' cost, not the driver's).

In one run: a baseline of as many bare Ray tasks as the job has units (same sleep, no store), the
job on an embedded Ray (driver CPU per unit, units dispatched per second, time to the first
dispatched unit, the driver's peak RSS), `status` on the finished store (its table, and -v), and
a re-run of the finished job (every unit skipped: the resume). `--s3` puts the store on a local
moto S3 server (the input sequence stays local).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import io
import json
import os
import resource
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from splatlabel.data.chunks import ChunkConfig

from .config import JobConfig, build_job
from .files import (
    COMPLETION_LABELS_FILE,
    COMPLETION_PROBABILITY_FILE,
    EVAL_OCCUPANCY_FILE,
    EVAL_POINTS_FILE,
    GAUSSIANS_FILE,
    SEMANTICS_FILE,
    TRANSIENTS_FILE,
    VIEWS_FILE,
)
from .stages import StageContext, StageSpec
from .store import sequence_layout
from .units import unit_dir

FRAME_RATE_HZ = 10.0  # KITTI's LiDAR rate: frame times of the simulated sequence
FRAME_FILES = {  # labelling units, per frame (sequences/<seq>/...): bytes on the KITTI sample
    "predictions/{}.label": 491_060, "confidence/{}.bin": 491_060,
    "voxels/{}.label": 4_194_304, "voxels/{}.invalid": 262_144,
    "parquet/points/{}.parquet": 409_267, "parquet/voxels/{}.parquet": 36_583}
UNIT_FILES = {  # stage -> (file in the unit's directory, bytes, bytes are per frame of the chunk)
    "precompute": ((SEMANTICS_FILE, 1_367_031, True),),
    "train": ((GAUSSIANS_FILE, 3_568_040, False),),
    "views": ((VIEWS_FILE, 3_221, True), (COMPLETION_LABELS_FILE, 15_135, True),
              (COMPLETION_PROBABILITY_FILE, 126_900, True)),
    "transients": ((TRANSIENTS_FILE, 3_092, True),),
    "evaluate": ((EVAL_POINTS_FILE, 34_188, False), (EVAL_OCCUPANCY_FILE, 2_496, False)),
}
PICTURE_FILES = {"bev_a.png": 101_233, "bev_b.png": 111_769, "bev_c.png": 126_899,  # pictures
                 "occupancy.png": 303_248, "risk_coverage.png": 86_545, "index.json": 282}
TRAIN_EVENTS = 3  # progress events a no-op training sends (a real one: one per log_every steps)
RSS_SAMPLE_S = 0.2  # how often the driver's resident memory is sampled
TARGETS = {"driver_ms_per_unit": 10.0, "rss_gb": 2.0, "status_s": 5.0, "resume_s": 30.0}


@dataclass(frozen=True)
class NoopWork:
    """What every no-op unit does: sleep, then write its files at a fraction of their size."""

    work_s: float  # seconds each unit sleeps
    bytes_scale: float  # fraction of the real file sizes written


def fill(path: Path, size: int, seed: str) -> None:
    """`size` deterministic bytes: the same unit writes the same files (digests match)."""
    block = hashlib.sha256(seed.encode()).digest()
    path.write_bytes((block * (size // len(block) + 1))[:size])


def noop_split(ctx: StageContext) -> dict[str, Any]:
    """The real split's meta (chunk table, frame holders) from the sequence's times."""
    from splatlabel.data.chunks import split_chunks

    from .plan import frame_holders

    times = np.loadtxt(ctx.sequence_dir() / "times.txt", ndmin=1)
    chunks = split_chunks(times, ctx.config.chunking.length_s, ctx.config.chunking.overlap_frames)
    return {"frames": [f"{i:06d}" for i in range(len(times))], "cameras": [2, 3],
            "holders": frame_holders(chunks, len(times)), "has_gt": True,
            "chunks": [{"index": c.index, "start": c.start, "stop": c.stop} for c in chunks]}


def noop_labels(ctx: StageContext, work: NoopWork) -> dict[str, Any]:
    outputs = sequence_layout(ctx.seq)["outputs"]
    for i in ctx.params["frames"]:
        for pattern, size in FRAME_FILES.items():
            rel = f"{outputs}/{pattern.format(f'{i:06d}')}"
            fill(ctx.output(rel), int(size * work.bytes_scale), rel)
    ctx.report("frames", count=len(ctx.params["frames"]))
    return {"frames": ctx.params["frames"], "mean_confidence": [0.5] * len(ctx.params["frames"])}


def noop_stage(work: NoopWork, ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Sleep, then write the stage's files (names, count, scaled sizes) and its meta."""
    time.sleep(work.work_s)
    if ctx.stage == "split":
        return noop_split(ctx)
    if ctx.stage in ("extract", "stitch"):
        return noop_labels(ctx, work)
    frames = ctx.params.get("stop", 1) - ctx.params.get("start", 0)
    base = unit_dir(ctx.seq, ctx.stage, ctx.unit)
    files = UNIT_FILES.get(ctx.stage, ())
    if ctx.stage == "pictures":
        base = f"{sequence_layout(ctx.seq)['outputs']}/pictures"
        files = tuple((name, size, False) for name, size in PICTURE_FILES.items())
    for name, size, per_frame in files:
        fill(ctx.output(f"{base}/{name}"), int(size * (frames if per_frame else 1)
                                                * work.bytes_scale), f"{base}/{name}")
    for step in range(TRAIN_EVENTS if ctx.stage == "train" else 0):
        ctx.report("train", iteration=step, total=TRAIN_EVENTS, loss=1.0 / (step + 1))
    return {"frames": frames}


def noop_stages(work: NoopWork) -> dict[str, StageSpec]:
    """The real stage table's names and placement flags, each stage a timed no-op."""
    fn = functools.partial(noop_stage, work)
    names = ("split", "precompute", "train", "views", "transients", "extract", "stitch",
             "evaluate", "pictures")
    return {name: StageSpec(name, fn, uses_gpu=name == "train", shares_node=name == "train")
            for name in names}


def make_sequence(root: Path, frames: int) -> Path:
    """A sequence directory the no-op split reads (times.txt) with a scan and a label file per
    frame (empty), so the fingerprint lists as many files as a real sequence's scans."""
    seq = root / "sequences" / "00"
    for folder in ("velodyne", "labels"):
        (seq / folder).mkdir(parents=True, exist_ok=True)
    np.savetxt(seq / "times.txt", np.arange(frames) / FRAME_RATE_HZ, fmt="%.6f")
    for i in range(frames):
        (seq / "velodyne" / f"{i:06d}.bin").touch()
        (seq / "labels" / f"{i:06d}.label").touch()
    return seq


def job_config(seq: Path, store: str, frames_per_chunk: int, num_cpus: int) -> JobConfig:
    """The job: chunks of `frames_per_chunk` frames with the default overlap and batch size;
    --verify size, what `auto` checks on a full-size store (over 2 GiB, or on S3)."""
    return build_job({"sequence": str(seq), "store": store, "semantics.source": "oracle",
                      "chunking.length_s": (frames_per_chunk - 0.5) / FRAME_RATE_HZ,
                      "verify.mode": "size", "cluster.num_cpus": num_cpus})


class RssSampler:
    """The peak resident memory of this process while it runs (ru_maxrss keeps the peak of the
    whole process life, baseline included)."""

    def __init__(self):
        self.peak = 0
        self.running = True
        self.thread = threading.Thread(target=self.sample, daemon=True)
        self.thread.start()

    def sample(self) -> None:
        while self.running:
            self.peak = max(self.peak, current_rss())
            time.sleep(RSS_SAMPLE_S)

    def stop(self) -> int:
        self.running = False
        self.thread.join()
        return max(self.peak, current_rss())


def current_rss() -> int:
    """Resident bytes of this process (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def timed(fn, *args, **kwargs) -> tuple[Any, float, float]:
    """(result, wall seconds, CPU seconds of this process: every thread, Ray's included)."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn(*args, **kwargs)
    return result, time.perf_counter() - wall, time.process_time() - cpu


def bare_tasks(count: int, work_s: float) -> dict[str, float]:
    """The baseline: `count` bare Ray tasks that sleep `work_s`, submitted at once."""
    import ray

    @ray.remote(num_cpus=1)
    def bare(seconds: float) -> None:
        time.sleep(seconds)

    ray.get([bare.remote(0.0) for _ in range(16)])  # start the workers outside the timing
    _, wall, cpu = timed(lambda: ray.get([bare.remote(work_s) for _ in range(count)]))
    return {"tasks": count, "wall_s": wall, "driver_cpu_s": cpu,
            "driver_ms_per_task": 1e3 * cpu / count, "tasks_per_s": count / wall}


class DispatchClock:
    """Counts the driver's task submissions and the time of the first (wraps
    RayExecutor.submit while the job runs)."""

    def __init__(self):
        from .executors import RayExecutor

        self.patched, self.count, self.first = RayExecutor, 0, None
        self.original = RayExecutor.submit
        clock = self

        def submit(executor, *args, **kwargs):
            clock.count += 1
            clock.first = clock.first or time.perf_counter()
            return clock.original(executor, *args, **kwargs)

        RayExecutor.submit = submit

    def close(self) -> None:
        self.patched.submit = self.original


def run_job_measured(cfg: JobConfig, stages: dict[str, StageSpec]) -> dict[str, Any]:
    """The job on the connected Ray: wall, driver CPU, first dispatch, peak RSS, outcomes."""
    from .job import run_job

    clock, rss = DispatchClock(), RssSampler()
    start = time.perf_counter()
    try:
        report, wall, cpu = timed(run_job, cfg, stages=stages, executor="ray",
                                  stream=io.StringIO())
    finally:
        clock.close()
    peak = rss.stop()
    statuses = Counter(r.status for r in report.results.values())
    units = len(report.results)
    return {"units": units, "statuses": dict(statuses), "exit_code": report.exit_code,
            "wall_s": wall, "driver_cpu_s": cpu, "driver_ms_per_unit": 1e3 * cpu / units,
            "dispatched": clock.count, "units_per_s": units / wall,
            "first_dispatch_s": None if clock.first is None else clock.first - start,
            "peak_rss_gb": peak / 2**30}


def status_timed(store: str, verbose: bool) -> dict[str, Any]:
    from .status import main as status_main

    text = io.StringIO()
    code, wall, cpu = timed(status_main, ["--out", store] + (["-v"] if verbose else []), out=text)
    return {"wall_s": wall, "cpu_s": cpu, "exit_code": code, "lines": len(text.getvalue().split(
        "\n"))}


def start_moto() -> tuple[Any, str]:
    """A local S3 (moto) with a bucket; the environment pyarrow, boto3 and Ray workers read."""
    import pyarrow.fs as pafs
    from moto.server import ThreadedMotoServer

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    os.environ.update({"SPLATLABEL_S3_ENDPOINT": endpoint, "AWS_ACCESS_KEY_ID": "bench",
                       "AWS_SECRET_ACCESS_KEY": "bench", "AWS_DEFAULT_REGION": "us-east-1"})
    pafs.S3FileSystem(endpoint_override=endpoint, allow_bucket_creation=True).create_dir("bench")
    return server, "s3://bench/store"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m pipeline.bench --scale", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--chunks", type=int, default=1000, help="chunks of the simulated sequence")
    p.add_argument("--frames-per-chunk", type=int, default=50, help="frames per chunk (10 of "
                   "them shared with the next)")
    p.add_argument("--work-ms", type=float, default=10.0, help="milliseconds each no-op sleeps")
    p.add_argument("--num-cpus", type=int, default=8, help="CPUs of the embedded Ray")
    p.add_argument("--bytes-scale", type=float, default=0.001, help="fraction of the real file "
                   "sizes written")
    p.add_argument("--s3", action="store_true", help="the store on a local moto S3 server")
    p.add_argument("--root", help="working directory (default: a new temporary one)")
    p.add_argument("--json", help="also write the figures to this JSON file")
    return p.parse_args(argv)


def measure(args: argparse.Namespace) -> dict[str, Any]:
    import ray

    from .job import connect_ray

    root = Path(args.root or tempfile.mkdtemp(prefix="splatlabel-scale-"))
    overlap = ChunkConfig.overlap_frames  # the default overlap the job uses
    frames = args.chunks * (args.frames_per_chunk - overlap) + overlap
    seq = make_sequence(root / "input", frames)
    server, store = start_moto() if args.s3 else (None, str(root / "store"))
    cfg = job_config(seq, store, args.frames_per_chunk, args.num_cpus)
    stages = noop_stages(NoopWork(args.work_ms / 1e3, args.bytes_scale))
    figures: dict[str, Any] = {"chunks": args.chunks, "frames": frames, "store": store,
                               "work_ms": args.work_ms, "num_cpus": args.num_cpus,
                               "bytes_scale": args.bytes_scale, "load_before": os.getloadavg()}
    _, figures["ray_init_s"], _ = timed(connect_ray, cfg)
    try:
        figures["job"] = run_job_measured(cfg, stages)
        figures["baseline"] = bare_tasks(figures["job"]["units"], args.work_ms / 1e3)
        figures["status"] = status_timed(store, verbose=False)
        figures["status_verbose"] = status_timed(store, verbose=True)
        figures["resume"] = run_job_measured(cfg, stages)
    finally:
        ray.shutdown()
        if server is not None:
            server.stop()
    figures["load_after"] = os.getloadavg()
    return figures


def verdicts(figures: dict[str, Any]) -> dict[str, tuple[float, float, bool]]:
    """target name -> (measured, target, met)."""
    measured = {"driver_ms_per_unit": figures["job"]["driver_ms_per_unit"],
                "rss_gb": figures["job"]["peak_rss_gb"],
                "status_s": figures["status"]["wall_s"], "resume_s": figures["resume"]["wall_s"]}
    return {name: (value, TARGETS[name], value <= TARGETS[name])
            for name, value in measured.items()}


def print_figures(figures: dict[str, Any], out=sys.stdout) -> None:
    job, base, resume = figures["job"], figures["baseline"], figures["resume"]
    print(f"{figures['chunks']} chunks, {figures['frames']} frames, {job['units']} units, store "
          f"{figures['store']}, no-op {figures['work_ms']:g} ms, Ray CPUs {figures['num_cpus']}, "
          f"load {figures['load_before'][0]:.1f} -> {figures['load_after'][0]:.1f}", file=out)
    print(f"ray.init                    {figures['ray_init_s']:8.1f} s", file=out)
    print(f"baseline: {base['tasks']} bare tasks  {base['wall_s']:8.1f} s wall, "
          f"{base['tasks_per_s']:.0f} tasks/s, driver {base['driver_ms_per_task']:.2f} ms CPU "
          "per task", file=out)
    print(f"job                         {job['wall_s']:8.1f} s wall, {job['units_per_s']:.0f} "
          f"units/s, driver {job['driver_ms_per_unit']:.2f} ms CPU per unit, first dispatch "
          f"after {job['first_dispatch_s']:.2f} s, peak RSS {job['peak_rss_gb']:.2f} GB, "
          f"{job['statuses']}", file=out)
    print(f"status (table / -v)         {figures['status']['wall_s']:8.2f} s / "
          f"{figures['status_verbose']['wall_s']:.2f} s", file=out)
    print(f"resume of the finished job  {resume['wall_s']:8.2f} s wall, driver "
          f"{resume['driver_cpu_s']:.1f} s CPU, {resume['statuses']}", file=out)
    for name, (value, target, met) in verdicts(figures).items():
        print(f"target {name:<20} {value:8.2f} <= {target:g}: {'met' if met else 'MISSED'}",
              file=out)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    figures = measure(args)
    print_figures(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1, sort_keys=True))
    return 0 if figures["job"]["exit_code"] == 0 and figures["resume"]["exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
