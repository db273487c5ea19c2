"""Pipeline overhead benchmark: the same job in-process and on Ray, plus a re-run of a finished job.

    python -m pipeline.bench [--frames 30] [--iterations 20] [--num-cpus 1]
    python -m pipeline.bench --scale [...]    # the driver at 1,000 chunks (pipeline/bench_scale.py)

Ray runs with `--num-cpus` CPUs (1 = the same serial order of work as in-process, so the difference
is Ray's overhead: start, worker processes, a fresh process per training task, transfers). Prints
wall times, the overhead ratio and whether both runs wrote byte-identical labels.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import sys
import tempfile
import time
from pathlib import Path

from .config import JobConfig, tiny_job


def label_digest(store: Path, seq: str = "00") -> str:
    """sha256 over every label/confidence/voxel file the job wrote (names and bytes)."""
    h = hashlib.sha256()
    root = store / "sequences" / seq
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "parquet" not in p.parts):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def job(seq: str, store: Path, iterations: int | None, num_cpus: int) -> JobConfig:
    steps = {} if iterations is None else {"train.optim.steps": iterations}
    return tiny_job(seq, str(store), steps | {"cluster.num_cpus": num_cpus})


def timed(cfg: JobConfig, executor: str) -> tuple[float, object]:
    from .job import run_job

    start = time.perf_counter()
    report = run_job(cfg, executor=executor, stream=io.StringIO())
    return time.perf_counter() - start, report


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--scale"]:  # its own options: python -m pipeline.bench --scale --help
        from .bench_scale import main as scale_main

        sys.exit(scale_main(argv[1:]))
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30, help="synthetic frames")
    parser.add_argument("--iterations", type=int, default=None,
                        help="training steps per chunk (default: the tiny preset's)")
    parser.add_argument("--num-cpus", type=int, default=1, help="CPUs of the embedded Ray")
    parser.add_argument("--ray-first", action="store_true", help="run the Ray job first")
    args = parser.parse_args(argv)
    import ray

    from splatlabel.data.synthetic import generate_sequence

    from .job import connect_ray

    root = Path(tempfile.mkdtemp(prefix="splatlabel-bench-"))
    seq = str(generate_sequence(root / "input", preset="urban", seed=0, frames=args.frames))
    in_process = job(seq, root / "inline", args.iterations, args.num_cpus)
    if not args.ray_first:
        inline_s, inline = timed(in_process, "inline")
    start = time.perf_counter()
    cfg = job(seq, root / "ray", args.iterations, args.num_cpus)
    connect_ray(cfg)
    init_s = time.perf_counter() - start
    ray_s, on_ray = timed(cfg, "ray")
    rerun_s, rerun = timed(cfg, "ray")
    ray.shutdown()
    if args.ray_first:  # the machine's load drifts: run both orders to see its size
        inline_s, inline = timed(in_process, "inline")
    same = label_digest(root / "inline") == label_digest(root / "ray")
    print(f"frames {args.frames}, chunks {inline.counts().get('train', {})}, "
          f"iterations {args.iterations or 'preset'}, Ray CPUs {args.num_cpus}")
    print(f"in-process wall        {inline_s:8.1f} s  (exit {inline.exit_code})")
    print(f"Ray wall (+init)       {ray_s:8.1f} s  (+{init_s:.1f} s ray.init, exit "
          f"{on_ray.exit_code})")
    print(f"Ray overhead           {100 * (ray_s + init_s - inline_s) / inline_s:8.1f} % "
          f"(incl. init; {100 * (ray_s - inline_s) / inline_s:.1f} % without)")
    print(f"re-run of finished job {rerun_s:8.2f} s  ({rerun.counts()})")
    print(f"labels byte-identical in-process vs Ray: {same}")
    print(f"stores under {root}")


if __name__ == "__main__":
    main()
