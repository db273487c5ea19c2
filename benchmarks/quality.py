"""Label quality of SplatLabel against the projection and voting baselines (issue 9).

    python benchmarks/quality.py --suite smoke|standard|kitti-mini --out DIR
                                 [--labellers projection,voting,splatlabel] [--ablations]
                                 [--seeds 0,1,2] [--iterations N] [--job-inline] [--max-scenes N]

For each scene of the suite (``benchmarks/suites.py``): generate it (synthetic) or locate it (the
shared real sample), label it with the baselines (``python -m splatlabel.baselines``) and with
SplatLabel through the pipeline users run (``jobs/label_sequence.py``), all from the same oracle 2D
soft labels; score every labeller with ``python -m splatlabel.eval points|occupancy --json`` and
the trail metric (:mod:`splatlabel.eval.trails`); write ``DIR/report.md`` + ``DIR/report.json``
with the tables, the targets of issue 9 next to the figures, and per-scene figures (risk–coverage
of all labellers, BEV and occupancy pictures, drawn with ``splatlabel.eval.report``).
A labeller that cannot run is reported with its reason; no number is ever made up.
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import re
import shutil
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # suites.py beside this script

from suites import (  # noqa: E402
    ABLATIONS,
    LABELLERS,
    REAL_TARGETS,
    REPO_ROOT,
    SUITES,
    TARGETS,
    AblationVariant,
    SceneSpec,
    Suite,
    shared_data_dir,
)

from splatlabel.errors import ConfigError, DataError  # noqa: E402

JOB_SCRIPT = REPO_ROOT / "jobs" / "label_sequence.py"
LOG_TAIL_CHARS = 400  # characters of a failed command's output quoted in the report
RECALLS = ("65.3", "47.32")  # recall levels of the tables (LeAP, UniLiPs), as the eval JSON keys
DOMAINS = ("all", "camera", "unoccluded", "own_view")  # spatial domains of the AUGRC columns
INPUT_ROW = "2D input"  # the 2D source's own labels: the projection run in the own_view domain
SCENE_DONE = ".generated"  # marker written once a synthetic scene is completely generated
FULL = "splatlabel"  # row name of the full SplatLabel run (training seed = the suite's first)


@dataclass
class LabellerRun:
    """One labeller run on one scene, and its scores (None until evaluated)."""

    labeller: str  # projection | voting | splatlabel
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


@dataclass(frozen=True)
class CommandResult:
    """A finished subprocess."""

    rc: int  # exit status
    seconds: float  # wall time
    output: str  # stdout + stderr

    def tail(self) -> str:
        return " ".join(self.output[-LOG_TAIL_CHARS:].split())


def run_python(args: list[str], log: Path | None = None) -> CommandResult:
    """Run `python ARGS` from the repository root; keep its output in `log`."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, *args], cwd=REPO_ROOT, capture_output=True, text=True)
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
    """Projection or voting baseline through its command line."""
    shutil.rmtree(out, ignore_errors=True)
    result = run_python(["-m", "splatlabel.baselines", labeller, "--sequence", str(seq_dir),
                         "--out", str(out), *suite.semantics.flags()],
                        out.parent / f"{out.name}.log")
    run = LabellerRun(labeller, labeller, out, seconds=result.seconds, frames=frames,
                      stages={labeller: result.seconds})
    if result.rc != 0:
        run.status = f"failed: exit {result.rc}: {result.tail()}"
    return run


@functools.cache
def job_help() -> CommandResult:
    return run_python([str(JOB_SCRIPT), "--help"])


def job_unavailable(flags: tuple[str, ...] = ()) -> str | None:
    """Why the pipeline job (with these extra flags) cannot run here, or None."""
    if not JOB_SCRIPT.is_file():
        return f"{JOB_SCRIPT} is missing"
    help_text = job_help()
    if help_text.rc != 0:
        return f"`label_sequence.py --help` failed: {help_text.tail()}"
    if flags and not re.search(rf"(?<![\w-]){re.escape(flags[0])}(?![\w-])", help_text.output):
        return f"the job offers no {flags[0]} option"
    return None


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
    return args + (["--inline"] if s.inline else []) + list(flags)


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
    reason = job_unavailable(flags)
    if reason is not None:
        run.status = f"not available: {reason}"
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


def gt_voxel_frames(seq) -> list[int]:
    """Frame positions with a ground-truth voxels/<frame>.label."""
    voxels = seq.path / "voxels"
    return [i for i, f in enumerate(seq.frame_ids) if (voxels / f"{f}.label").is_file()]


def strip_curves(points: dict) -> dict:
    """The points JSON without the risk–coverage curves (kept for the figures only)."""
    sets = {k: {n: v for n, v in s.items() if n != "curve"} for k, s in points["sets"].items()}
    return {**points, "sets": sets}


def evaluate_run(run: LabellerRun, seq, tracks, out: Path) -> None:
    """Score a finished run with the evaluation CLI (points, occupancy) and the trail metric."""
    from splatlabel.eval.trails import sequence_trails

    result = run_python(["-m", "splatlabel.eval", "points", "--gt", str(seq.path), "--pred",
                         str(run.pred_dir), "--json", str(out / "points.json")], out / "points.log")
    if result.rc != 0:
        run.status = f"failed: eval points exit {result.rc}: {result.tail()}"
        return
    run.points = json.loads((out / "points.json").read_text())
    voxel_frames = [i for i in gt_voxel_frames(seq)
                    if (run.pred_dir / "voxels" / f"{seq.frame_ids[i]}.label").is_file()]
    if not voxel_frames:
        return
    result = run_python(["-m", "splatlabel.eval", "occupancy", "--gt", str(seq.path), "--pred",
                         str(run.pred_dir), "--json", str(out / "occupancy.json")],
                        out / "occupancy.log")
    if result.rc == 0:
        run.occupancy = json.loads((out / "occupancy.json").read_text())
    else:
        print(f"[quality] {run.name}: eval occupancy failed: {result.tail()}", file=sys.stderr)
    if tracks is not None:
        run.trails = sequence_trails(seq, run.pred_dir, tracks, voxel_frames)


def scene_tracks(seq_dir: Path):
    """Actor tracks of a synthetic scene (None for a real sequence: no actor boxes)."""
    from splatlabel.data.synthetic import load_scene_info
    from splatlabel.eval.trails import tracks_from_actors

    if not (seq_dir / "synthetic" / "actors.json").is_file():
        return None
    return tracks_from_actors(load_scene_info(seq_dir).actors)


# ---------------------------------------------------------------------------------- running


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


def label_scene(spec: SceneSpec, suite: Suite, labellers: tuple[str, ...], work: Path,
                variants: tuple[AblationVariant, ...]) -> SceneResult:
    """Generate / locate the scene, run every labeller (+ seeds, + ablations) and score them."""
    from splatlabel.data import open_sequence

    seq_dir, generated = prepare_scene(spec, work)
    seq = open_sequence(seq_dir)
    scene = SceneResult(spec, seq_dir, generated)
    out = work / spec.name
    for labeller in labellers:
        if labeller != "splatlabel":
            scene.runs.append(run_baseline(labeller, seq_dir, out / labeller, suite, len(seq)))
            continue
        seeds = suite.splatlabel.seeds
        for n, seed in enumerate(seeds):
            run = LabellerRun("splatlabel", FULL if n == 0 else f"splatlabel seed {seed}", out,
                              role="main" if n == 0 else "seed", seed=seed, frames=len(seq))
            scene.runs.append(run_splatlabel(run, seq_dir, out / f"store-seed{seed}", suite))
        for k, variant in enumerate(variants):
            run = LabellerRun("splatlabel", f"splatlabel {variant.name}", out, role="ablation",
                              seed=seeds[0], variant=variant.name, frames=len(seq))
            trained = None if variant.retrains else out / f"store-seed{seeds[0]}"
            scene.runs.append(run_splatlabel(run, seq_dir, out / f"store-ablation{k}", suite,
                                             variant.flags, trained))
    tracks = scene_tracks(seq_dir)
    for k, run in enumerate(scene.runs):
        if run.ok:
            evaluate_run(run, seq, tracks, out / "eval" / f"{k:02d}-{run.labeller}")
        print(f"[quality] {spec.name}: {run.name}: {run.status}, {run.seconds:.1f} s", flush=True)
    return scene


def bev_frame(seq) -> int:
    """Frame of the pictures: the ground-truth voxel frame nearest the middle, else the middle."""
    middle = len(seq) // 2
    with_voxels = [i for i in gt_voxel_frames(seq) if seq.voxels(i).label is not None]
    return min(with_voxels, key=lambda i: abs(i - middle)) if with_voxels else middle


def scene_figures(scene: SceneResult, out: Path) -> None:
    """Risk–coverage of the main rows in one plot, and BEV / occupancy pictures of one frame."""
    from splatlabel.data import open_sequence
    from splatlabel.eval.report import ReportConfig, plot_bev, plot_occupancy, plot_risk_coverage

    seq = open_sequence(scene.seq_dir)
    main = [r for r in scene.runs if r.ok and r.points and r.role == "main"]
    if not main:
        return
    cfg = ReportConfig()
    (out / scene.spec.name).mkdir(parents=True, exist_ok=True)
    name = f"{scene.spec.name}/risk_coverage.png"
    plot_risk_coverage({r.name: r.points for r in main}, cfg.points.recalls, out / name, cfg.dpi)
    scene.figures.append(name)
    frame = bev_frame(seq)
    for r in main:
        name = f"{scene.spec.name}/bev_{r.name}.png"
        plot_bev(seq, frame, r.name, r.pred_dir, out / name, cfg)
        scene.figures.append(name)
        has_voxels = (r.pred_dir / "voxels" / f"{seq.frame_ids[frame]}.label").is_file()
        if r.occupancy is not None and has_voxels and frame in gt_voxel_frames(seq):
            name = f"{scene.spec.name}/occupancy_{r.name}.png"
            plot_occupancy(seq, frame, r.name, r.pred_dir, out / name, cfg)
            scene.figures.append(name)


# ---------------------------------------------------------------------------------- figures


def headline(run: LabellerRun) -> dict[str, float | None]:
    """The report's numbers of one run (percentages, AUGRC x 100); None where not measured."""
    values: dict[str, float | None] = {}
    if run.points is not None:
        k19, m11 = run.points["sets"]["semantickitti19"], run.points["sets"]["merged11"]
        values |= {"mIoU-19": k19["miou"], "mIoU-11": m11["miou"]}
        for r in RECALLS:
            values |= {f"mIoU-19@{r}": k19["at_recall"][r]["miou"],
                       f"mIoU-11@{r}": m11["at_recall"][r]["miou"],
                       f"recall@{r}": k19["at_recall"][r]["recall"]}
        values["cat. mIoU"] = run.points["sets"]["categories6"]["miou"]
        values |= {f"AUGRC {d}": run.points["domains"][d]["augrc"] for d in DOMAINS
                   if d in run.points["domains"]}
        values |= {f"mIoU-19 {d}": run.points["domains"][d]["miou"] for d in DOMAINS[1:]
                   if "miou" in run.points["domains"].get(d, {})}
    if run.occupancy is not None:
        acc = run.occupancy["accumulated"]
        values |= {"occ IoU": acc["iou"], "occ mIoU-19": acc["miou"], "occ mIoU-18": acc["miou18"]}
    if run.trails is not None:
        values |= {"trail vox/frame": run.trails["trail_voxels_per_frame"],
                   "trail fraction": run.trails["fraction"]}
    if run.ok and run.frames:
        values["s/frame"] = run.seconds / run.frames
    return values


POINT_COLUMNS = ("mIoU-19", "mIoU-11", "mIoU-19@65.3", "mIoU-11@65.3", "recall@65.3",
                 "mIoU-19@47.32", "mIoU-11@47.32", "recall@47.32", "cat. mIoU", "AUGRC all",
                 "AUGRC camera", "AUGRC unoccluded")
OCCUPANCY_COLUMNS = ("occ IoU", "occ mIoU-19", "occ mIoU-18", "trail vox/frame", "trail fraction")
# metrics an ablation is judged on, and whether higher is better
ABLATION_METRICS = {"mIoU-19": True, "mIoU-19@65.3": True, "AUGRC all": False,
                    "occ IoU": True, "occ mIoU-19": True, "trail fraction": False}
TRAIL_NOTE = ("Trails (`splatlabel.eval.trails`): occupied voxels that the ground truth holds "
              "empty, inside a moving actor's box at another frame's pose, outside every actor's "
              "current box; per frame, and as a fraction of the moving actors' current voxels.")
VARIANCE_METRICS = ("mIoU-19", "mIoU-19 camera", "mIoU-19@65.3", "AUGRC all", "occ IoU",
                    "occ mIoU-19", "trail fraction")


def fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def metric_table(runs: list[LabellerRun], columns: tuple[str, ...]) -> str:
    """One row per run; runs without numbers show their status."""
    from splatlabel.eval.tables import markdown_table

    rows = []
    for r in runs:
        if r.ok:
            values = headline(r)
            rows.append([r.name] + [fmt(values.get(c)) for c in columns])
        else:
            rows.append([r.name, r.status] + [""] * (len(columns) - 1))
    return markdown_table(["labeller", *columns], rows)


def time_table(runs: list[LabellerRun]) -> str:
    """Wall time per run, per frame and per stage."""
    from splatlabel.eval.tables import markdown_table

    rows = [[r.name, fmt(r.seconds, 1), fmt(r.seconds / max(r.frames, 1)),
             ", ".join(f"{k} {v:.1f}" for k, v in r.stages.items())] for r in runs if r.ok]
    return markdown_table(["labeller", "wall s", "s / frame", "stage seconds (summed over units)"],
                          rows)


def paired_means(scenes: list[SceneResult], metric: str, a: str = FULL,
                 b: str = "voting", metric_b: str | None = None
                 ) -> tuple[float | None, float | None]:
    """Means over the scenes where run `a` measured `metric` and run `b` measured `metric_b`
    (default: the same metric)."""
    pairs = []
    for s in scenes:
        ra, rb = s.run(a), s.run(b)
        if ra is not None and rb is not None and ra.ok and rb.ok:
            va, vb = headline(ra).get(metric), headline(rb).get(metric_b or metric)
            if va is not None and vb is not None:
                pairs.append((va, vb))
    if not pairs:
        return None, None
    return statistics.fmean(p[0] for p in pairs), statistics.fmean(p[1] for p in pairs)


def ablation_results(scenes: list[SceneResult],
                     variance: dict[str, dict[str, dict]] | None = None) -> list[dict]:
    """Per ablation run: its deltas to the full run of the same scene, what it degrades and,
    with the seed variance of the full runs, which of those degradations exceed the seed std."""
    rows = []
    variance = variance or {}
    for s in scenes:
        full = s.run(FULL)
        for r in (r for r in s.runs if r.role == "ablation"):
            row = {"scene": s.spec.name, "variant": r.variant, "status": r.status}
            if r.ok and full is not None and full.ok:
                mine, base = headline(r), headline(full)
                deltas = {m: (mine[m] - base[m] if mine.get(m) is not None
                              and base.get(m) is not None else None) for m in ABLATION_METRICS}
                row["deltas"] = deltas
                row["degraded"] = [m for m, higher_better in ABLATION_METRICS.items()
                                   if deltas[m] is not None and (-deltas[m] if higher_better
                                                                 else deltas[m])
                                   >= TARGETS.degrade_min]
                spread = variance.get(s.spec.name, {})
                row["beyond_seed_std"] = [m for m in row["degraded"] if m in spread
                                          and abs(deltas[m]) > spread[m]["std"]]
            elif r.ok:
                row["status"] = "no full run to compare with"
            rows.append(row)
    return rows


def ablation_table(rows: list[dict]) -> str:
    from splatlabel.eval.tables import markdown_table

    table = []
    for row in rows:
        if "deltas" in row:
            table.append([row["scene"], row["variant"]]
                         + [f"{row['deltas'][m]:+.2f}" if row["deltas"][m] is not None else "–"
                            for m in ABLATION_METRICS]
                         + [", ".join(m + ("*" if m in row.get("beyond_seed_std", ()) else "")
                                      for m in row["degraded"]) or "**none**"])
        else:
            table.append([row["scene"], row["variant"], row["status"]]
                         + [""] * len(ABLATION_METRICS))
    return markdown_table(["scene", "variant", *(f"Δ {m}" for m in ABLATION_METRICS),
                           "degrades"], table)


def seed_variance(scenes: list[SceneResult]) -> dict[str, dict[str, dict]]:
    """scene -> metric -> {mean, std, n} over SplatLabel's training seeds."""
    out: dict[str, dict[str, dict]] = {}
    for s in scenes:
        runs = [r for r in s.runs if r.ok and r.labeller == "splatlabel" and r.role != "ablation"]
        if len(runs) < 2:
            continue
        out[s.spec.name] = {}
        for m in VARIANCE_METRICS:
            values = [v for r in runs if (v := headline(r).get(m)) is not None]
            if len(values) >= 2:
                out[s.spec.name][m] = {"mean": statistics.fmean(values),
                                       "std": statistics.stdev(values), "n": len(values)}
    return out


def target_checks(scenes: list[SceneResult], ablations: list[dict]) -> list[dict]:
    """Issue 9's targets on suite means (SplatLabel full run vs the voting baseline)."""
    t = TARGETS
    checks = []
    sl, vote = paired_means(scenes, "AUGRC all")
    ok = None if sl is None else sl <= t.augrc_ratio_max * vote
    checks.append({"target": f"AUGRC(All) ≤ {t.augrc_ratio_max} × voting", "splatlabel": sl,
                   "voting": vote, "figure": None if sl is None else f"ratio {sl / vote:.2f}",
                   "met": ok})
    sl, vote = paired_means(scenes, "mIoU-19@65.3")
    checks.append({"target": f"mIoU@65.3 ≥ voting + {t.miou_gain_min:g}", "splatlabel": sl,
                   "voting": vote, "figure": None if sl is None else f"Δ {sl - vote:+.2f}",
                   "met": None if sl is None else sl - vote >= t.miou_gain_min})
    sl, vote = paired_means(scenes, "occ mIoU-19")
    checks.append({"target": "occupancy mIoU > aggregated-LiDAR baseline (voting voxels)",
                   "splatlabel": sl, "voting": vote,
                   "figure": None if sl is None else f"Δ {sl - vote:+.2f}",
                   "met": None if sl is None else sl > vote})
    sl, vote = paired_means(scenes, "trail fraction")
    checks.append({"target": f"trail fraction near zero (≤ {t.trail_fraction_max})",
                   "splatlabel": sl, "voting": vote, "figure": None,
                   "met": None if sl is None else sl <= t.trail_fraction_max})
    judged = [a for a in ablations if "degraded" in a]
    checks.append({"target": "every ablation degrades ≥ 1 metric", "splatlabel": None,
                   "voting": None,
                   "figure": (f"{sum(bool(a['degraded']) for a in judged)}/{len(judged)} run "
                              f"variants degrade; {len(ablations) - len(judged)} not run")
                   if ablations else "not requested (--ablations)",
                   "met": ablation_verdict(judged, len(ablations))})
    return checks


TARGET_ISSUES = {"synthetic": "issue 9", "real": "issue 18"}  # which issue set each target kind
SOFT_METRICS = {"AUGRC all": False, "mIoU-19@65.3": True}  # soft vs hard labels, higher better?


def soft_versus_hard(ablations: list[dict], variance: dict[str, dict[str, dict]]) -> dict:
    """Mean gain of soft over hard labels per metric, against the mean seed std of the full
    runs on the same scenes: soft "wins" a metric when its gain exceeds that spread."""
    rows = [a for a in ablations if a.get("variant") == "hard labels" and "deltas" in a]
    out: dict = {"scenes": len(rows)}
    for metric, higher_better in SOFT_METRICS.items():
        gains = [(-1 if higher_better else 1) * a["deltas"][metric] for a in rows
                 if a["deltas"].get(metric) is not None]
        spreads = [variance[a["scene"]][metric]["std"] for a in rows
                   if metric in variance.get(a["scene"], {})]
        out[metric] = {"gain": statistics.fmean(gains) if gains else None,
                       "seed_std": statistics.fmean(spreads) if spreads else None}
    return out


def real_target_checks(scenes: list[SceneResult], ablations: list[dict],
                       variance: dict[str, dict[str, dict]]) -> list[dict]:
    """Issue 18's targets on the means over the real sequences (one 2D source for all)."""
    t = REAL_TARGETS
    checks = []
    sl, vote = paired_means(scenes, "AUGRC all")
    checks.append({"target": f"AUGRC(all) ≤ {t.augrc_ratio_max} × voting", "splatlabel": sl,
                   "voting": vote, "figure": None if sl is None else f"ratio {sl / vote:.2f}",
                   "met": None if sl is None else sl <= t.augrc_ratio_max * vote})
    sl, vote = paired_means(scenes, "mIoU-19")
    checks.append({"target": f"mIoU-19(all) ≥ voting + {t.miou_gain_min:g}", "splatlabel": sl,
                   "voting": vote, "figure": None if sl is None else f"Δ {sl - vote:+.2f}",
                   "met": None if sl is None else sl - vote >= t.miou_gain_min})
    sl, given = paired_means(scenes, "mIoU-19 camera", FULL, "projection", "mIoU-19 own_view")
    checks.append({"target": f"mIoU-19(camera) ≥ {INPUT_ROW} mIoU-19", "splatlabel": sl,
                   "voting": given, "figure": None if sl is None else f"Δ {sl - given:+.2f}",
                   "met": None if sl is None else sl >= given})
    soft = soft_versus_hard(ablations, variance)
    won = [m for m in SOFT_METRICS if soft[m]["gain"] is not None and soft[m]["seed_std"]
           is not None and soft[m]["gain"] > soft[m]["seed_std"]]
    measured = soft["scenes"] and all(soft[m]["seed_std"] is not None for m in SOFT_METRICS)
    figure = "; ".join(f"{m}: gain {fmt(soft[m]['gain'])} vs seed std {fmt(soft[m]['seed_std'])}"
                       for m in SOFT_METRICS)
    checks.append({"target": "soft beats hard labels beyond the seed spread (AUGRC or "
                   "mIoU@65.3)", "splatlabel": None, "voting": None, "figure": figure,
                   "met": bool(won) if measured else None})
    return checks


def ablation_verdict(judged: list[dict], requested: int) -> bool | None:
    """False once a run variant degrades nothing; True only when all ran and all degrade."""
    if any(not a["degraded"] for a in judged):
        return False
    return True if judged and len(judged) == requested else None


def targets_table(checks: list[dict]) -> str:
    from splatlabel.eval.tables import markdown_table

    verdict = {True: "met", False: "**missed**", None: "not measured"}
    return markdown_table(["target", "SplatLabel", "voting", "figure", "verdict"],
                          [[c["target"], fmt(c["splatlabel"]), fmt(c["voting"]), c["figure"] or "",
                            verdict[c["met"]]] for c in checks])


# ---------------------------------------------------------------------------------- report


def scene_markdown(s: SceneResult) -> list[str]:
    """The report section of one scene."""
    from splatlabel.eval.tables import class_table

    main = [r for r in s.runs if r.role == "main"]
    scored = {r.name: r.points for r in main if r.ok and r.points}
    parts = [f"## Scene {s.spec.name}", "", f"Sequence `{s.seq_dir}`"
             + (f", generated in {s.generate_seconds:.1f} s." if s.generate_seconds else "."), "",
             "### Points (percentages; AUGRC x 100, lower is better)",
             metric_table(main, POINT_COLUMNS), ""]
    if any(r.occupancy is not None for r in main):
        parts += ["### Occupancy (SSC, ground-truth voxel frames) and trails", TRAIL_NOTE, "",
                  metric_table(main, OCCUPANCY_COLUMNS), ""]
    if scored:
        parts += ["### Per-class IoU (19 classes, all points)", class_table(scored), "",
                  "### Per-class IoU at 65.3 % recall", class_table(scored, recall="65.3"), ""]
    extra = [r for r in s.runs if r.role != "main"]
    if extra:
        parts += ["### Other SplatLabel runs (seeds, ablations)",
                  metric_table(extra, ("mIoU-19", "mIoU-19@65.3", "AUGRC all", "occ mIoU-19",
                                       "trail fraction")), ""]
    parts += ["### Time", time_table(s.runs), ""]
    parts += [f"![{f}]({f})" for f in s.figures]
    return parts + [""]


def variance_table(variance: dict[str, dict[str, dict]]) -> str:
    from splatlabel.eval.tables import markdown_table

    rows = [[scene] + [f"{v[m]['mean']:.2f} ± {v[m]['std']:.2f} (n={v[m]['n']})" if m in v else "–"
                       for m in VARIANCE_METRICS] for scene, v in variance.items()]
    return markdown_table(["scene", *VARIANCE_METRICS], rows)


SUMMARY_COLUMNS = ("mIoU-19", "mIoU-19 camera", "mIoU-19 own_view", "mIoU-19@65.3", "AUGRC all",
                   "AUGRC camera", "AUGRC own_view")


def summary_values(scene: SceneResult, row: str) -> dict[str, float | None]:
    """A summary row's figures on one scene: a run's headline, or the 2D input's own figures
    (the projection run restricted to the own_view domain)."""
    if row == INPUT_ROW:
        proj = scene.run("projection")
        values = headline(proj) if proj is not None and proj.ok else {}
        return {c: values.get(c) for c in ("mIoU-19 own_view", "AUGRC own_view")}
    run = scene.run(row)
    return headline(run) if run is not None and run.ok else {}


def summary_rows(scenes: list[SceneResult]) -> list[str]:
    names = [r.name for r in scenes[0].runs if r.role == "main"] if scenes else []
    return ([INPUT_ROW] if "projection" in names else []) + names


def mean_table(scenes: list[SceneResult]) -> str:
    """Each main row's figures averaged over the scenes that measured them (n shown)."""
    from splatlabel.eval.tables import markdown_table

    rows = []
    for name in summary_rows(scenes):
        cells = []
        for column in SUMMARY_COLUMNS:
            values = [v for s in scenes if (v := summary_values(s, name).get(column)) is not None]
            cells.append(f"{statistics.fmean(values):.2f}" if values else "–")
        rows.append([name, *cells])
    return markdown_table(["labeller", *SUMMARY_COLUMNS], rows)


def per_scene_table(scenes: list[SceneResult]) -> str:
    from splatlabel.eval.tables import markdown_table

    rows = [[s.spec.name, name, *(fmt(summary_values(s, name).get(c)) for c in SUMMARY_COLUMNS)]
            for s in scenes for name in summary_rows(scenes)]
    return markdown_table(["scene", "labeller", *SUMMARY_COLUMNS], rows)


def suite_markdown(suite: Suite, scenes: list[SceneResult], checks: list[dict],
                   ablations: list[dict], variance: dict, seconds: float) -> str:
    parts = [f"# Label-quality benchmark: suite `{suite.name}`", "", suite.note, "",
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {platform.node()}, "
             f"{platform.processor() or platform.machine()}, total {seconds / 60:.1f} min. "
             "SplatLabel runs through `jobs/label_sequence.py` "
             f"(preset `{suite.splatlabel.preset}`, "
             f"training seeds {list(suite.splatlabel.seeds)}).",
             "", f"## Targets ({TARGET_ISSUES[suite.targets]}; means over the scenes where "
             "both were measured)", targets_table(checks), ""]
    if len(scenes) > 1:
        parts += [f"## Means over the {len(scenes)} scenes", mean_table(scenes), "",
                  "## Per scene", per_scene_table(scenes), ""]
    if ablations:
        parts += ["## Ablations (variant − full SplatLabel, same scene and seed)",
                  "A metric is listed under *degrades* when it got worse by at least "
                  f"{TARGETS.degrade_min} points; * marks a degradation larger than the standard "
                  "deviation of the full run over training seeds on that scene (when measured).",
                  "", ablation_table(ablations), ""]
    if variance:
        parts += ["## SplatLabel over training seeds (mean ± std)", variance_table(variance), ""]
    for s in scenes:
        parts += scene_markdown(s)
    return "\n".join(parts)


def run_json(run: LabellerRun) -> dict:
    return {"labeller": run.labeller, "name": run.name, "role": run.role, "seed": run.seed,
            "variant": run.variant, "status": run.status, "seconds": run.seconds,
            "frames": run.frames, "stages": run.stages, "headline": headline(run),
            "points": strip_curves(run.points) if run.points else None,
            "occupancy": run.occupancy, "trails": run.trails}


def write_report(suite: Suite, scenes: list[SceneResult], out: Path, seconds: float) -> dict:
    """report.md and report.json of a finished suite; returns the JSON payload."""
    variance = seed_variance(scenes)
    ablations = ablation_results(scenes, variance)
    checks = (real_target_checks(scenes, ablations, variance) if suite.targets == "real"
              else target_checks(scenes, ablations))
    (out / "report.md").write_text(suite_markdown(suite, scenes, checks, ablations, variance,
                                                  seconds))
    payload = {"suite": suite.name, "note": suite.note, "seconds": seconds, "targets": checks,
               "ablations": ablations, "variance": variance,
               "scenes": {s.spec.name: {"sequence": str(s.seq_dir), "figures": s.figures,
                                        "generate_seconds": s.generate_seconds,
                                        "runs": [run_json(r) for r in s.runs]} for s in scenes}}
    (out / "report.json").write_text(json.dumps(payload, indent=1))
    return payload


def load_report(suite: Suite, path: Path) -> tuple[list[SceneResult], float]:
    """(scenes, total seconds) of a finished run's report.json, to re-render its report after
    a change of the report code without labelling anything again."""
    try:
        payload = json.loads(path.read_text())
        specs = {spec.name: spec for spec in suite.scenes}
        scenes = [SceneResult(specs[name], Path(entry["sequence"]),
                              entry.get("generate_seconds", 0.0),
                              [LabellerRun(r["labeller"], r["name"], Path(), r["status"],
                                           r["role"], r["seed"], r["variant"], r["seconds"],
                                           r["frames"], r["stages"], r["points"],
                                           r["occupancy"], r["trails"])
                               for r in entry["runs"]], entry["figures"])
                  for name, entry in payload["scenes"].items()]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(path, f"not a report.json of suite {suite.name!r}: {exc!r}") from exc
    return scenes, float(payload["seconds"])


# ---------------------------------------------------------------------------------- CLI


def parse_list(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/quality.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", required=True, choices=sorted(SUITES), help="suite to run")
    p.add_argument("--out", required=True, type=Path, help="report directory (work files inside)")
    p.add_argument("--labellers", type=parse_list, help=f"comma list of {','.join(LABELLERS)} "
                   "(default: the suite's)")
    p.add_argument("--ablations", nargs="?", const=("all",), type=parse_list, metavar="KEYS",
                   help="also run the ablation variants: all, or a comma list of "
                   f"{','.join(ablation_key(v) for v in ABLATIONS)}")
    p.add_argument("--seeds", type=parse_list, help="SplatLabel training seeds, e.g. 0,1,2 "
                   "(default: the suite's)")
    p.add_argument("--iterations", type=int, help="override the training preset's steps")
    p.add_argument("--preset", help="training preset of the job (default: the suite's)")
    p.add_argument("--train-cpus", type=int, help="torch threads per training (default: the job's "
                   "rule, the node's CPUs); 1 lets two benchmark processes share two cores")
    p.add_argument("--job-inline", action="store_true", help="run the job with --inline (no Ray)")
    p.add_argument("--keep-stores", action="store_true", help="continue SplatLabel runs from their "
                   "stores (the job skips what it finished) instead of starting them afresh")
    p.add_argument("--max-scenes", type=int, help="only the first N scenes of the suite")
    p.add_argument("--scenes", type=parse_list, help="only these scenes of the suite, by name "
                   "(comma list; ablations run on the first of them)")
    p.add_argument("--rerender", action="store_true", help="only re-write report.md and "
                   "report.json from OUT/report.json of a finished run (figures are kept)")
    return p


def configure(args: argparse.Namespace) -> tuple[Suite, tuple[str, ...]]:
    """The suite with the command line's overrides, and the labellers to run."""
    suite = SUITES[args.suite]
    labellers = args.labellers or suite.labellers
    if set(labellers) - set(LABELLERS):
        raise ConfigError(f"--labellers must be a subset of {LABELLERS}, got {labellers}")
    s = suite.splatlabel
    try:
        seeds = tuple(int(v) for v in args.seeds) if args.seeds else s.seeds
    except ValueError as exc:
        raise ConfigError(f"--seeds wants integers, got {args.seeds}") from exc
    if not seeds or (args.iterations is not None and args.iterations < 1):
        raise ConfigError("--seeds needs at least one seed and --iterations must be >= 1")
    s = replace(s, seeds=seeds, iterations=args.iterations or s.iterations,
                preset=args.preset or s.preset, inline=args.job_inline or s.inline,
                keep_stores=args.keep_stores, train_cpus=args.train_cpus or s.train_cpus)
    return replace(suite, splatlabel=s, scenes=chosen_scenes(suite, args)), labellers


def chosen_scenes(suite: Suite, args: argparse.Namespace) -> tuple:
    """The suite's scenes that --scenes names (all by default), then the first --max-scenes."""
    scenes = suite.scenes
    if args.scenes:
        unknown = set(args.scenes) - {s.name for s in scenes}
        if unknown:
            raise ConfigError(f"--scenes: suite {suite.name} has no scene {sorted(unknown)}; "
                              f"it has {[s.name for s in scenes]}")
        scenes = tuple(s for s in scenes if s.name in args.scenes)
    return scenes[:args.max_scenes] if args.max_scenes else scenes


def ablation_key(variant: AblationVariant) -> str:
    """Command-line name of a variant: "−virtual depth" -> no-virtual-depth."""
    return variant.name.replace("−", "no ").strip().replace(" ", "-")


def chosen_ablations(keys: tuple[str, ...] | None) -> tuple[AblationVariant, ...]:
    """The variants --ablations names (none without the flag, every one for `all`)."""
    if not keys:
        return ()
    if tuple(keys) == ("all",):
        return ABLATIONS
    by_key = {ablation_key(v): v for v in ABLATIONS}
    unknown = set(keys) - set(by_key)
    if unknown:
        raise ConfigError(f"--ablations: no variant {sorted(unknown)}; "
                          f"choose from {sorted(by_key)}")
    return tuple(v for k, v in by_key.items() if k in keys)


def run_suite(suite: Suite, labellers: tuple[str, ...], out: Path,
              ablations: tuple[AblationVariant, ...]) -> dict:
    """Run every scene of the suite and write the report."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    scenes = []
    for k, spec in enumerate(suite.scenes):
        variants = ablations if k < suite.ablation_scenes else ()
        scene = label_scene(spec, suite, labellers, out / "work", variants)
        scene_figures(scene, out)
        scenes.append(scene)
    return write_report(suite, scenes, out, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        suite, labellers = configure(args)
        if args.rerender:
            scenes, seconds = load_report(suite, args.out / "report.json")
            write_report(suite, scenes, args.out, seconds)
        else:
            run_suite(suite, labellers, args.out, chosen_ablations(args.ablations))
    except (ConfigError, DataError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
