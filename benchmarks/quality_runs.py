"""Running the labellers of the label-quality benchmark (``benchmarks/quality.py``).

Each scene of a suite is generated (synthetic) or located (the shared real sample), then labelled
by the baselines (``python -m splatlabel.baselines``) and by SplatLabel through the pipeline users
run (``jobs/label_sequence.py``), all from the suite's one 2D source. A labeller that cannot run
keeps its reason as its status; scoring is ``quality_scoring``'s job.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from suites import REPO_ROOT, AblationVariant, SceneSpec, Suite, shared_data_dir

from splatlabel.errors import DataError
from splatlabel.eval.verdicts import SPLATLABEL

JOB_SCRIPT = REPO_ROOT / "jobs" / "label_sequence.py"
LOG_TAIL_CHARS = 400  # characters of a failed command's output quoted in the report
SCENE_DONE = ".generated"  # marker written once a synthetic scene is completely generated
BASELINE_DONE = ".done"  # marker (its wall seconds) written into a baseline's finished output
FULL = SPLATLABEL  # row name of the full SplatLabel run (training seed = the suite's first)


@dataclass
class LabellerRun:
    """One labeller run on one scene, and its scores (None until evaluated)."""

    labeller: str  # a LABELLERS name: projection | voting | views+completion | splatlabel
    name: str  # row name: the labeller, "splatlabel seed 1", "splatlabel −gated mask", ...
    pred_dir: Path  # prediction directory (predictions/, confidence/, voxels/)
    status: str = "ok"  # "ok", or why there are no numbers ("not available: ...", "failed: ...")
    role: str = "main"  # main (a table row) | seed (extra training seed) | ablation
    seed: int | None = None  # SplatLabel training seed
    variant: str | None = None  # ablation variant name
    seconds: float = 0.0  # wall time of the labelling command
    frames: int = 0  # frames labelled
    stages: dict[str, float] = field(default_factory=dict)  # stage -> summed seconds (pipeline)
    points: dict | None = None  # JSON of `eval points`
    occupancy: dict | None = None  # JSON of `eval occupancy`
    trails: dict | None = None  # splatlabel.eval.trails.sequence_trails result

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class SceneResult:
    """Every run on one scene."""

    spec: SceneSpec  # the scene
    seq_dir: Path  # its sequence directory
    generate_seconds: float  # time to generate it (0 when cached or real)
    runs: list[LabellerRun] = field(default_factory=list)  # main rows, extra seeds, ablations
    figures: list[str] = field(default_factory=list)  # figure paths relative to the report

    def run(self, name: str) -> LabellerRun | None:
        return next((r for r in self.runs if r.name == name), None)


@dataclass(frozen=True)
class CommandResult:
    """A finished subprocess."""

    rc: int  # exit status
    seconds: float  # wall time
    output: str  # stdout + stderr

    def tail(self) -> str:
        return " ".join(self.output[-LOG_TAIL_CHARS:].split())


def run_python(args: list[str], log: Path | None = None,
               env: dict[str, str] | None = None) -> CommandResult:
    """Run `python ARGS` from the repository root, with `env` over this process's environment;
    keep its output in `log`."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, *args], cwd=REPO_ROOT, capture_output=True, text=True,
                          env=None if env is None else {**os.environ, **env})
    result = CommandResult(proc.returncode, time.perf_counter() - start, proc.stdout + proc.stderr)
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(f"$ python {' '.join(args)}\n{result.output}")
    return result


def prepare_scene(spec: SceneSpec, work: Path) -> tuple[Path, float]:
    """The scene's sequence directory (generated once) and the seconds generation took."""
    if spec.shared is not None:
        path = shared_data_dir() / spec.shared
        if not (path / "velodyne").is_dir():
            raise DataError(path, "shared sequence not found (set SPLATLABEL_SHARED_DATA)")
        return path, 0.0
    from splatlabel.data.synthetic import generate_sequence

    root = work / "scenes" / spec.name
    seq_dir = root / "sequences" / "00"
    if (root / SCENE_DONE).is_file():
        return seq_dir, 0.0
    start = time.perf_counter()
    shutil.rmtree(root, ignore_errors=True)
    generate_sequence(root, preset=spec.preset, seed=spec.seed, frames=spec.frames)
    (root / SCENE_DONE).write_text("complete\n")
    return seq_dir, time.perf_counter() - start


def run_baseline(labeller: str, seq_dir: Path, out: Path, suite: Suite, frames: int) -> LabellerRun:
    """A baseline (projection, voting, views+completion) through its command line; with
    `keep_stores`, a run that finished before (its BASELINE_DONE marker) is reused."""
    marker = out / BASELINE_DONE
    if suite.splatlabel.keep_stores and marker.is_file():
        seconds = float(marker.read_text())
        return LabellerRun(labeller, labeller, out, seconds=seconds, frames=frames,
                           stages={labeller: seconds})
    shutil.rmtree(out, ignore_errors=True)
    result = run_python(["-m", "splatlabel.baselines", labeller, "--sequence", str(seq_dir),
                         "--out", str(out), *suite.semantics.flags()],
                        out.parent / f"{out.name}.log")
    run = LabellerRun(labeller, labeller, out, seconds=result.seconds, frames=frames,
                      stages={labeller: result.seconds})
    if result.rc != 0:
        run.status = f"failed: exit {result.rc}: {result.tail()}"
    else:
        marker.write_text(f"{result.seconds:.3f}\n")
    return run


def job_args(seq_dir: Path, store: Path, suite: Suite, seed: int,
             flags: tuple[str, ...]) -> list[str]:
    """Command line of jobs/label_sequence.py for one SplatLabel run."""
    s = suite.splatlabel
    args = [str(JOB_SCRIPT), "--sequence", str(seq_dir), "--out", str(store), "--preset", s.preset,
            *suite.semantics.flags(), "--seed", str(seed), "--no-evaluate"]
    optional = {"--chunk-length": s.chunk_length_s, "--chunk-overlap": s.chunk_overlap,
                "--iterations": s.iterations, "--num-cpus": None if s.inline else s.num_cpus,
                "--train-cpus": s.train_cpus}
    for flag, value in optional.items():
        if value is not None:
            args += [flag, str(value)]
    args += ["--inline"] if s.inline else []
    return (args + (["--keep-probabilities"] if s.keep_probabilities else []) + list(s.job_flags)
            + list(flags))


def stage_seconds(store: Path, seq_name: str,
                  copied_from: Path | None = None) -> dict[str, float]:
    """Seconds per pipeline stage, summed over its units' manifests (timing.duration_s); units
    whose manifest is still the one copied from `copied_from` (resumed, not run) do not count."""
    totals: dict[str, float] = {}
    for manifest in sorted((store / "work" / seq_name).glob("*/*/_manifest.json")):
        if copied_from is not None:
            source = copied_from / manifest.relative_to(store)
            if source.is_file() and source.read_bytes() == manifest.read_bytes():
                continue
        stage = manifest.parent.parent.name
        timing = json.loads(manifest.read_text()).get("timing", {})
        totals[stage] = totals.get(stage, 0.0) + float(timing.get("duration_s", 0.0))
    return totals


def run_splatlabel(run: LabellerRun, seq_dir: Path, store: Path, suite: Suite,
                   flags: tuple[str, ...] = (), trained: Path | None = None) -> LabellerRun:
    """SplatLabel through jobs/label_sequence.py; its labels land in STORE/sequences/<seq>/.

    With `trained` (the store of a run that differs from this one only after training), the
    store starts as a copy of its work units: the job's resume skips the stages whose settings
    are unchanged (training) and redoes the rest.
    """
    run.pred_dir = store / "sequences" / seq_dir.name
    if not JOB_SCRIPT.is_file():
        run.status = f"not available: {JOB_SCRIPT} is missing"
        return run
    if not suite.splatlabel.keep_stores:
        shutil.rmtree(store, ignore_errors=True)
    if trained is not None and not store.exists() and (trained / "work").is_dir():
        shutil.copytree(trained / "work", store / "work")
    result = run_python(job_args(seq_dir, store, suite, run.seed, flags),
                        store.parent / f"{store.name}.log")
    run.seconds, run.stages = result.seconds, stage_seconds(store, seq_dir.name, trained)
    if result.rc != 0 or not (run.pred_dir / "predictions").is_dir():
        run.status = f"failed: job exit {result.rc}: {result.tail()}"
    return run


def splatlabel_runs(scene: SceneResult, suite: Suite, out: Path, frames: int,
                    variants: tuple[AblationVariant, ...]) -> None:
    """The full run and the extra training seeds, then the ablation variants on the first seed
    (a variant that changes only extraction starts from the full run's trained store)."""
    seeds = suite.splatlabel.seeds
    for n, seed in enumerate(seeds):
        run = LabellerRun("splatlabel", FULL if n == 0 else f"splatlabel seed {seed}", out,
                          role="main" if n == 0 else "seed", seed=seed, frames=frames)
        scene.runs.append(run_splatlabel(run, scene.seq_dir, out / f"store-seed{seed}", suite))
    for k, variant in enumerate(variants):
        run = LabellerRun("splatlabel", f"splatlabel {variant.name}", out, role="ablation",
                          seed=seeds[0], variant=variant.name, frames=frames)
        trained = None if variant.retrains else out / f"store-seed{seeds[0]}"
        scene.runs.append(run_splatlabel(run, scene.seq_dir, out / f"store-ablation{k}", suite,
                                         variant.flags, trained))


def label_scene(spec: SceneSpec, suite: Suite, labellers: tuple[str, ...], work: Path,
                variants: tuple[AblationVariant, ...]) -> SceneResult:
    """Generate / locate the scene and run every labeller on it (+ seeds, + ablations)."""
    from splatlabel.data import open_sequence

    seq_dir, generated = prepare_scene(spec, work)
    frames = len(open_sequence(seq_dir))
    scene = SceneResult(spec, seq_dir, generated)
    out = work / spec.name
    for labeller in labellers:
        if labeller == "splatlabel":
            splatlabel_runs(scene, suite, out, frames, variants)
        else:
            scene.runs.append(run_baseline(labeller, seq_dir, out / labeller, suite, frames))
    return scene
