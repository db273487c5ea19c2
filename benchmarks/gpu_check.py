"""The GPU lane: one unattended command that proves the CUDA path and measures it.

    python benchmarks/gpu_check.py [--out DIR] [--dry-run] [--deadline 540] [--bundle .gpu-bundle]
                                   [--sequence DIR] [--only STEP,...] [--train-steps N]
                                   [--train-budget S] [--work DIR]

On a CUDA machine, in this order (`STEPS`): report the machine; install the carried wheels
(`scripts/gpu_wheels.sh` fills `.gpu-bundle/`) into a scratch folder; JIT-build gsplat 1.5.x with
every core and time it; run the CUDA tests (`pytest -m cuda`: our relocation and tile renderer
against gsplat's kernels, tests/test_cuda_parity.py); time a forward+backward render pass of
gsplat and of our tile backend on the trainer-size scene (benchmarks/render_scene.py); load one
real chunk (sequence 00, both cameras, oracle 2D labels); train it with the paper-scale `default`
preset until a wall budget runs out (`timed_training` of benchmarks/train.py: steps/s, Gaussians
over time, peak GPU memory); extract point labels and occupancy per frame and score them
(mIoU-19, AUGRC); train the same config on the CPU for the GPU/CPU speed ratio over the same
first steps.

Without CUDA (or with --dry-run) every step runs on the CPU at tiny sizes (`DRY_SIZES`), so CI
proves the script; only the gsplat build is skipped there. The steps run within --deadline
(benchmarks/step_runner.py): a failing step never stops the later ones, a step whose input is
missing is skipped with the reason, a step past its share is interrupted. After every step
DIR/gpu_check.json and DIR/gpu_check.md are rewritten: each step's status, time and figure.
DIR: --out, else $OUT (the device tool's result folder), else runs/gpu_check.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, fields, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))  # the device machine runs from the checkout, not installed
sys.path.insert(0, str(Path(__file__).resolve().parent))  # the benchmarks beside this script

import numpy as np  # noqa: E402
import torch  # noqa: E402
from chunk_extract import (  # noqa: E402
    default_workers,
    extract_until,
    extraction_figures,
    prepare_chunk,
    score_predictions,
)
from extract import OCCUPANCY_TARGET_S, POINTS_TARGET_S  # noqa: E402  (the paper's A40 figures)
from gpu_setup import build_gsplat, describe_machine, install_wheels  # noqa: E402
from render_scene import (  # noqa: E402
    TRAINING_CHANNELS,
    TRAINING_GAUSSIANS,
    TRAINING_SIZE,
    seconds_per_pass,
    training_scene,
)
from step_runner import (  # noqa: E402
    STATUS_OK,
    STATUS_PENDING,
    STATUS_SKIPPED,
    WRITE_RESERVE_S,
    Step,
    StepFailed,
    StepResult,
    StepSkipped,
    run_check,
    run_logged,
    selected_steps,
    write_summaries,
)
from train import run_figures, timed_training  # noqa: E402

from splatlabel.errors import ConfigError, DataError  # noqa: E402
from splatlabel.utils.device import default_device  # noqa: E402

SCHEMA_VERSION = 1  # of gpu_check.json
JSON_NAME = "gpu_check.json"
MARKDOWN_NAME = "gpu_check.md"
TITLE = "GPU check"  # of gpu_check.md
DEFAULT_OUT = REPO_ROOT / "runs" / "gpu_check"
DEFAULT_BUNDLE = REPO_ROOT / ".gpu-bundle"
DEFAULT_DEADLINE_S = 540.0  # a device command may run 600 s, its start not counted
ALARM_GRACE_S = 15.0  # a step may overrun its budget by this much before it is interrupted
PAPER = {"points_s_per_frame": POINTS_TARGET_S, "occupancy_s_per_frame": OCCUPANCY_TARGET_S}
SEMANTICS = {"name": "oracle", "noise": "realistic", "seed": 0}  # 2D labels: no SAM 3 weights here
CUDA_TEST_MARK = "pytest.mark.cuda"  # test files holding this are the CUDA tests
PYTEST_NO_TESTS = 5  # pytest's exit status when it collected nothing
CUDA_RENDER_BACKENDS = ("gsplat", "torch")  # timed by render_speed: gsplat's kernels, then ours
DRY_RENDER_BACKENDS = ("torch", "torch-autograd")  # ...on the dry run: ours, plain autograd


@dataclass(frozen=True)
class Sizes:
    """How much work each step does: the CUDA run's, or the CPU dry run's tiny one."""

    preset: str  # training preset (`default` = the paper's 30k steps)
    cams: tuple[int, ...]  # cameras supervising training (those the sequence has)
    frames: int | None  # first frames of the sequence used as the chunk (None = all)
    train_steps: int | None  # schedule length (None = the preset's); cut by the budget
    train_budget_s: float  # wall budget of the main training run, initialisation included
    cpu_budget_s: float  # wall budget of the CPU run that gives the speed ratio
    finish_reserve_s: float  # of the training budget, kept to finish a cut model (lifting)
    compare_frames: int  # frames extracted again with the library's default worker count
    render_gaussians: int  # Gaussians of the render_speed scene
    render_size: tuple[int, int]  # (w, h) of its images
    render_repeats: int  # timed forward+backward passes per backend (after a warm-up)
    build_timeout_s: float  # most seconds the gsplat JIT build may take
    tests_timeout_s: float  # most seconds the CUDA tests may take


CUDA_SIZES = Sizes(preset="default", cams=(2, 3), frames=None, train_steps=None,
                   train_budget_s=240.0, cpu_budget_s=60.0, finish_reserve_s=15.0,
                   compare_frames=3, render_gaussians=TRAINING_GAUSSIANS,
                   render_size=TRAINING_SIZE, render_repeats=3, build_timeout_s=300.0,
                   tests_timeout_s=150.0)
DRY_SIZES = Sizes(preset="tiny", cams=(2, 3), frames=3, train_steps=None, train_budget_s=15.0,
                  cpu_budget_s=6.0, finish_reserve_s=5.0, compare_frames=1, render_gaussians=1500,
                  render_size=(64, 40), render_repeats=2, build_timeout_s=0.0,
                  tests_timeout_s=120.0)


@dataclass
class Options:
    """The command line."""

    out: Path  # where gpu_check.json / gpu_check.md are written
    dry_run: bool  # CPU at tiny sizes (also when CUDA is absent)
    deadline_s: float  # the whole run ends within this many seconds
    bundle: Path  # carried folder: wheels/*.whl and data/sequences/00
    sequence: Path | None  # sequence directory (None: the bundle's, the shared sample, synthetic)
    work: Path | None  # scratch folder (None: a fresh temporary one)
    only: tuple[str, ...] = ()  # run these steps and those they need (empty: all)
    train_steps: int | None = None  # overrides Sizes.train_steps
    train_budget_s: float | None = None  # overrides Sizes.train_budget_s
    alarm_grace_s: float = ALARM_GRACE_S  # overrun allowed before a step is interrupted


@dataclass
class Context:
    """What the steps share: options, sizes, device, scratch paths, artifacts of earlier steps."""

    options: Options  # the command line
    sizes: Sizes  # CUDA_SIZES or DRY_SIZES
    device: torch.device  # where the main training runs
    work: Path  # scratch folder
    deadline: float  # time.perf_counter() by which everything must be written
    artifacts: dict[str, Any] = field(default_factory=dict)  # step outputs by name
    gsplat_ready: bool = False  # gsplat built and loaded: the gsplat backend may be used

    @property
    def dry_run(self) -> bool:
        return self.options.dry_run

    @property
    def site(self) -> Path:
        """Where the carried wheels are installed (pip --target)."""
        return self.work / "site"

    def remaining(self) -> float:
        return self.deadline - time.perf_counter()

    def need(self, key: str) -> Any:
        """An earlier step's artifact, else StepSkipped naming the step that makes it."""
        if key not in self.artifacts:
            raise StepSkipped(f"needs {key!r} from step {ARTIFACT_SOURCES[key]}, which did not "
                              "produce it")
        return self.artifacts[key]

    def child_env(self, building: bool = False) -> dict[str, str]:
        """Environment of child processes: the checkout importable, and the installed wheels
        on the dry run, once gsplat is built, or for the build itself."""
        paths = [str(REPO_ROOT)]
        if self.site.is_dir() and (self.dry_run or self.gsplat_ready or building):
            paths.insert(0, str(self.site))
        old = os.environ.get("PYTHONPATH")
        return os.environ | {"PYTHONPATH": os.pathsep.join(paths + ([old] if old else []))}


ARTIFACT_SOURCES = {"sequence": "data", "chunk": "data", "chunk_data": "data", "semantics": "data",
                    "model": "train", "train_step_ends": "train", "predictions": "extract"}


# --- steps: machine, wheels, build, tests ----------------------------------------------------


def step_environment(ctx: Context, budget: float) -> tuple[str, dict]:
    return describe_machine(ctx.device, ctx.dry_run)


def step_install(ctx: Context, budget: float) -> tuple[str, dict]:
    return install_wheels(ctx.options.bundle / "wheels", ctx.site, budget)


def step_gsplat_build(ctx: Context, budget: float) -> tuple[str, dict]:
    if ctx.dry_run:
        raise StepSkipped("dry run: the gsplat JIT build needs nvcc and a CUDA GPU")
    result = build_gsplat(ctx.device, ctx.work, ctx.child_env(building=True), budget)
    ctx.gsplat_ready = True
    return result


def cuda_test_files() -> list[str]:
    """The test files that hold CUDA tests (collecting the others would import ray, moto...)."""
    return sorted(str(p.relative_to(REPO_ROOT)) for p in (REPO_ROOT / "tests").glob("test_*.py")
                  if CUDA_TEST_MARK in p.read_text())


def junit_counts(path: Path) -> dict[str, int]:
    """tests / failures / errors / skipped / passed summed over a JUnit XML report's suites."""
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == "testsuite" else root.findall("testsuite")
    counts = {key: sum(int(s.get(key, 0)) for s in suites)
              for key in ("tests", "failures", "errors", "skipped")}
    counts["passed"] = counts["tests"] - counts["failures"] - counts["errors"] - counts["skipped"]
    return counts


def step_cuda_tests(ctx: Context, budget: float) -> tuple[str, dict]:
    if not ctx.dry_run and not ctx.gsplat_ready:
        raise StepSkipped("needs gsplat built (step gsplat_build): they compare it with ours")
    report = ctx.work / "cuda_tests.xml"
    files = cuda_test_files()
    done = run_logged([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m",
                       "cuda", f"--junitxml={report}", f"--basetemp={ctx.work / 'pytest'}",
                       *files], timeout=budget, env=ctx.child_env())
    counts = junit_counts(report) if report.is_file() else {}
    figures = {"files": files, "rc": done.rc, "seconds": round(done.seconds, 1), **counts}
    figure = (f"{counts.get('passed', 0)} passed, {counts.get('failures', 0)} failed, "
              f"{counts.get('errors', 0)} errors, {counts.get('skipped', 0)} skipped")
    bad = done.rc not in (0, PYTEST_NO_TESTS) or counts.get("failures", 0) or \
        counts.get("errors", 0)
    if bad:
        raise StepFailed(f"pytest -m cuda: rc {done.rc}: {done.tail}", figure, figures)
    if not ctx.dry_run and counts.get("passed", 0) == 0:
        raise StepFailed(f"every CUDA test was skipped: {done.tail}", figure, figures)
    return figure, figures


def step_render_speed(ctx: Context, budget: float) -> tuple[str, dict]:
    if not ctx.dry_run and not ctx.gsplat_ready:
        raise StepSkipped("needs gsplat built (step gsplat_build): it times gsplat's kernels")
    backends = DRY_RENDER_BACKENDS if ctx.dry_run else CUDA_RENDER_BACKENDS
    sizes = ctx.sizes
    scene = training_scene(ctx.device, sizes.render_gaussians, sizes.render_size,
                           TRAINING_CHANNELS)
    ms = {b: round(1e3 * seconds_per_pass(scene, sizes.render_size, b, sizes.render_repeats), 2)
          for b in backends}
    w, h = sizes.render_size
    figures = {"backends": list(backends), "gaussians": sizes.render_gaussians, "size": [w, h],
               "channels": TRAINING_CHANNELS, "ms_forward_backward": ms}
    timings = ", ".join(f"{b} {t:.1f} ms" for b, t in ms.items())
    return f"{sizes.render_gaussians} Gaussians at {w}x{h}: fwd+bwd {timings}", figures


# --- steps: data and training ----------------------------------------------------------------


def shared_sequence() -> Path:
    """The shared real sample's sequence 00 ($SPLATLABEL_SHARED_DATA or ../shared/data)."""
    root = os.environ.get("SPLATLABEL_SHARED_DATA")
    base = Path(root) if root else REPO_ROOT.parent / "shared" / "data"
    return base / "semantickitti-mini" / "sequences" / "00"


def locate_sequence(ctx: Context) -> tuple[Path, str]:
    """(sequence directory, where it came from): --sequence, the bundle's, the shared sample,
    else on the dry run a generated synthetic one."""
    if ctx.options.sequence is not None:
        return ctx.options.sequence, "given"
    for path, origin in ((ctx.options.bundle / "data" / "sequences" / "00", "bundle"),
                         (shared_sequence(), "shared")):
        if (path / "velodyne").is_dir():
            return path, origin
    if not ctx.dry_run:
        raise DataError(ctx.options.bundle / "data",
                        "no real sequence (run scripts/gpu_wheels.sh and carry .gpu-bundle)")
    from splatlabel.data.synthetic import generate_sequence

    frames = ctx.sizes.frames or 1
    return generate_sequence(ctx.work / "synthetic", preset="tiny", seed=0, frames=frames,
                             workers=1), "synthetic"


def training_config(ctx: Context, cams: tuple[int, ...], device: torch.device, backend: str):
    """The preset with the check's cameras, schedule length, device and backend."""
    from splatlabel.train import get_preset

    config = get_preset(ctx.sizes.preset)
    config.data.cams = cams
    steps = ctx.options.train_steps or ctx.sizes.train_steps
    if steps:
        config.optim.steps = steps
    config.device, config.backend = str(device), backend
    return config


def step_data(ctx: Context, budget: float) -> tuple[str, dict]:
    from splatlabel.data import open_sequence
    from splatlabel.data.chunks import Chunk
    from splatlabel.semantics import get_source
    from splatlabel.train import load_chunk_data

    path, origin = locate_sequence(ctx)
    seq = open_sequence(path)
    count = len(seq) if ctx.sizes.frames is None else min(ctx.sizes.frames, len(seq))
    chunk = Chunk(0, 0, count, np.asarray(seq.times[:count], dtype=np.float64))
    cams = tuple(c for c in ctx.sizes.cams if c in seq.cameras)
    if not cams:
        raise DataError(path, f"none of the cameras {ctx.sizes.cams} (has {seq.cameras})")
    semantics = get_source(SEMANTICS["name"], noise=SEMANTICS["noise"], seed=SEMANTICS["seed"])
    preset = training_config(ctx, cams, ctx.device, "torch")
    data = load_chunk_data(seq, chunk, semantics, cams=cams, image_scale=preset.data.image_scale,
                           lidar_stride=preset.data.lidar_stride)
    ctx.artifacts.update(sequence=seq, chunk=chunk, chunk_data=data, semantics=semantics)
    points = int(sum(len(s) for s in data.sweeps))
    figures = {"sequence": str(path), "origin": origin, "frames": count, "cams": list(cams),
               "image_size": list(data.size), "lidar_points": points, "semantics": SEMANTICS}
    figure = (f"{origin} sequence {seq.name}, frames 0-{count - 1}, cameras {cams}, "
              f"{data.size[0]}x{data.size[1]}, {points} LiDAR points, oracle 2D labels")
    return figure, figures


def step_train(ctx: Context, budget: float) -> tuple[str, dict]:
    backend = "gsplat" if ctx.gsplat_ready else "torch"
    limit = min(budget, ctx.options.train_budget_s or ctx.sizes.train_budget_s)
    data = ctx.need("chunk_data")
    config = training_config(ctx, tuple(data.cams), ctx.device, backend)
    run = timed_training(data, config, limit, ctx.sizes.finish_reserve_s)
    ctx.artifacts.update(model=run.model, train_step_ends=run.step_ends)
    figures = run_figures(run, ctx.device, backend) | {"preset": ctx.sizes.preset,
                                                        "budget_s": round(limit, 1)}
    memory = "" if run.peak_gpu_mib is None else f", peak GPU {run.peak_gpu_mib:.0f} MiB"
    figure = (f"{ctx.sizes.preset} preset on {ctx.device} ({backend}): {run.steps_done} of "
              f"{run.schedule_steps} steps in {run.seconds_steps:.0f} s "
              f"({figures['steps_per_s']:.2f} steps/s), Gaussians {figures['gaussians_start']} "
              f"-> {figures['gaussians_end']}{memory}")
    return figure, figures


def step_train_cpu_ratio(ctx: Context, budget: float) -> tuple[str, dict]:
    cpu = torch.device("cpu")
    data = ctx.need("chunk_data")
    config = training_config(ctx, tuple(data.cams), cpu, "torch")
    config.lift = replace(config.lift, enabled=False)  # only the steps' time is compared
    threads = torch.get_num_threads()
    if not ctx.dry_run:
        torch.set_num_threads(os.cpu_count() or threads)  # the GPU machine's whole CPU
    try:
        run = timed_training(data, config, min(budget, ctx.sizes.cpu_budget_s))
    finally:
        torch.set_num_threads(threads)
    figures = run_figures(run, cpu, "torch")
    main_ends = ctx.artifacts.get("train_step_ends") or []
    k = min(run.steps_done, len(main_ends))
    ratio = run.step_ends[k - 1] / main_ends[k - 1] if k and main_ends[k - 1] > 0 else None
    figures |= {"compared_steps": k, "cpu_over_main_ratio": ratio,
                "main_seconds_same_steps": main_ends[k - 1] if k else None}
    figure = (f"CPU ({figures['torch_threads']} threads, torch backend): {run.steps_done} steps "
              f"in {run.seconds_steps:.1f} s")
    if ratio is not None:
        figure += (f"; the {ctx.device} run took {main_ends[k - 1]:.1f} s for its first {k}: "
                   f"CPU/{ctx.device.type} time ratio {ratio:.1f}x")
    return figure, figures


# --- steps: extraction and quality -----------------------------------------------------------


def step_extract(ctx: Context, budget: float) -> tuple[str, dict]:
    start = time.perf_counter()
    model, seq, chunk = ctx.need("model"), ctx.need("sequence"), ctx.need("chunk")
    prepared = prepare_chunk(seq, chunk, ctx.need("chunk_data"), ctx.need("semantics"), model,
                             os.cpu_count() or 1)
    frames = list(chunk.frames)
    compare_frames = frames[:ctx.sizes.compare_frames]
    # leave the comparison pass about its share of the budget
    share = len(compare_frames) / (len(frames) + len(compare_frames))
    out = ctx.work / "predictions" / "sequences" / seq.name
    done = extract_until(prepared, prepared.config, out, frames, start + budget * (1.0 - share))
    ctx.artifacts["predictions"] = (out, frames[:len(done)])
    again = extract_until(prepared, default_workers(prepared.config),
                          ctx.work / "predictions_default", compare_frames, start + budget)
    return extraction_figures(prepared, len(model), done, again)


def step_quality(ctx: Context, budget: float) -> tuple[str, dict]:
    pred_dir, frames = ctx.need("predictions")
    return score_predictions(ctx.need("sequence"), pred_dir, frames, SEMANTICS)


# --- running the steps -----------------------------------------------------------------------

# In priority order: later steps are the first cut when time runs short. Minimum and maximum
# seconds are sized for the CUDA run (the dry run needs far less): the JIT build ~1.5-5 min,
# extraction ~30 s of preparation (views, carried LiDAR) plus a few seconds per frame.
STEPS = (
    Step("environment", step_environment, 1.0, lambda s: 30.0),
    Step("install", step_install, 2.0, lambda s: 90.0),
    Step("gsplat_build", step_gsplat_build, 10.0, lambda s: s.build_timeout_s, ("install",)),
    Step("cuda_tests", step_cuda_tests, 5.0, lambda s: s.tests_timeout_s, ("gsplat_build",)),
    Step("render_speed", step_render_speed, 5.0, lambda s: 60.0, ("gsplat_build",)),
    Step("data", step_data, 5.0, lambda s: 120.0),
    Step("train", step_train, 20.0, lambda s: s.train_budget_s, ("gsplat_build", "data")),
    Step("extract", step_extract, 60.0, lambda s: 180.0, ("train",)),
    Step("quality", step_quality, 10.0, lambda s: 60.0, ("extract",)),
    Step("train_cpu_ratio", step_train_cpu_ratio, 25.0, lambda s: s.cpu_budget_s,
         ("data", "train")),
)
STEP_NAMES = tuple(step.name for step in STEPS)


def summary(ctx: Context, results: list[StepResult], started_utc: str, wall_s: float) -> dict:
    finished = all(r.status != STATUS_PENDING for r in results)
    return {"schema": SCHEMA_VERSION, "check": "benchmarks/gpu_check.py",
            "mode": "dry-run" if ctx.dry_run else "cuda", "device": str(ctx.device),
            "command": " ".join(sys.argv), "started_utc": started_utc,
            "deadline_s": ctx.options.deadline_s, "wall_s": round(wall_s, 1),
            "finished": finished, "within_deadline": wall_s <= ctx.options.deadline_s,
            "paper": PAPER, "sizes": {f.name: getattr(ctx.sizes, f.name) for f in fields(Sizes)},
            "steps": [vars(r) for r in results]}


# --- command line ----------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> Options:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=None, help="summary folder (default $OUT, "
                        f"else {DEFAULT_OUT.relative_to(REPO_ROOT)})")
    parser.add_argument("--dry-run", action="store_true", help="CPU, tiny sizes (automatic "
                        "without CUDA)")
    parser.add_argument("--deadline", type=float, default=DEFAULT_DEADLINE_S,
                        help="seconds the whole run may take")
    parser.add_argument("--bundle", type=Path, default=DEFAULT_BUNDLE,
                        help="carried folder with wheels/ and data/ (scripts/gpu_wheels.sh)")
    parser.add_argument("--sequence", type=Path, default=None, help="sequence directory")
    parser.add_argument("--work", type=Path, default=None, help="scratch folder")
    parser.add_argument("--only", default="", help=f"comma list of steps: {','.join(STEP_NAMES)}")
    parser.add_argument("--train-steps", type=int, default=None, help="schedule length")
    parser.add_argument("--train-budget", type=float, default=None, help="training wall budget")
    args = parser.parse_args(argv)
    out = args.out or (Path(os.environ["OUT"]) if os.environ.get("OUT") else DEFAULT_OUT)
    if args.deadline <= WRITE_RESERVE_S:
        raise ConfigError(f"--deadline must exceed {WRITE_RESERVE_S} s, got {args.deadline}")

    def absolute(path: Path | None) -> Path | None:  # child processes run in the checkout
        return None if path is None else path.resolve()

    return Options(out=absolute(out), dry_run=args.dry_run or not torch.cuda.is_available(),
                   deadline_s=args.deadline, bundle=absolute(args.bundle),
                   sequence=absolute(args.sequence), work=absolute(args.work),
                   only=tuple(s for s in args.only.split(",") if s),
                   train_steps=args.train_steps, train_budget_s=args.train_budget)


def make_context(options: Options, started: float) -> Context:
    work = options.work or Path(tempfile.mkdtemp(prefix="gpu_check_"))
    work.mkdir(parents=True, exist_ok=True)
    device = torch.device("cpu") if options.dry_run else default_device()
    sizes = DRY_SIZES if options.dry_run else CUDA_SIZES
    return Context(options, sizes, device, work.resolve(), started + options.deadline_s)


def main(argv: list[str] | None = None) -> int:
    """Run the check; 0 when no step failed or timed out."""
    started, started_utc = time.perf_counter(), datetime.now(timezone.utc).isoformat()
    options = parse_args(argv)
    selected_steps(options.only, STEPS)  # unknown names fail before anything runs
    ctx = make_context(options, started)

    def write(results: list[StepResult]) -> None:
        report = summary(ctx, results, started_utc, time.perf_counter() - started)
        write_summaries(options.out / JSON_NAME, options.out / MARKDOWN_NAME, report, TITLE)

    results = run_check(ctx, STEPS, on_result=write)
    print(f"[gpu_check] summaries in {options.out}", flush=True)
    return 0 if all(r.status in (STATUS_OK, STATUS_SKIPPED) for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
