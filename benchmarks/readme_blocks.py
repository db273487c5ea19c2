"""The generated blocks of ``benchmarks/README.md``: each a function of the committed results
directory that returns the block's Markdown (``render_readme.py`` writes them in place).

Quality blocks re-read a report's runs with ``quality_report.load_report`` and judge them with
the current rules (``quality_judging``), as ``quality.py --rerender`` does; the other blocks read
the JSON their benchmark script wrote with ``--json``.
"""

from __future__ import annotations

import json
import statistics
import textwrap
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from chunk_length import json_markdown as chunk_length_table
from fusion_headroom import markdown as headroom_table
from loso import markdown as loso_table
from quality import ablation_key
from quality_judging import Judgement, judge
from quality_report import (
    LoadedReport,
    ablation_table,
    load_report,
    summary_values,
    targets_table,
    variance_table,
    variant_table,
)
from quality_runs import LabellerRun
from quality_scoring import MOVING_MIOU, MOVING_RIGHT, headline
from segmenter_errors import headline_table as error_structure_table
from suites import ABLATIONS, DEGRADE_RULE, SUITES, Suite
from vote_density import json_markdown as density_tables

from splatlabel.classes import SEMANTICKITTI19
from splatlabel.eval.tables import markdown_table
from splatlabel.eval.verdicts import HYBRID, INPUT_ROW, SPLATLABEL, VOTING, fmt

# the result directories whose figures the README shows (the latest run of each benchmark)
KITTI_REAL = "kitti-real"
KITTI_REAL_TORCH = "kitti-real-torch"  # the 320 px pure-torch run of `small` (two seeds)
STANDARD = "standard-calibrated"
STANDARD_ABLATIONS = "standard-seed0"  # the last standard run with ablations (`realistic` noise)
URBAN_SEEDS = "urban-seeds0-2"
HIGHWAY_HARD_LABELS = "ablations-highway-hard-labels-seed0"
KITTI_MINI = "kitti-mini-seed0"
REAL_COLUMNS = ("mIoU-19", "mIoU-19 camera", "mIoU-19 own_view", "mIoU-19@65.3", "AUGRC all",
                "AUGRC camera", "AUGRC own_view")  # means of the real-data suite
SYNTHETIC_COLUMNS = ("mIoU-19", "mIoU-19@65.3", "AUGRC all", "AUGRC camera", MOVING_MIOU,
                     MOVING_RIGHT, "occ IoU", "occ mIoU-19",
                     "trail fraction")  # means of the suites with voxel labels
UNSEEN_ROWS = ("views+completion", "SplatLabel")  # breakdown rows that label unseen points
PER_SCENE_MIN_SCENES = 2  # a per-scene table is shown only for this many scenes or more
LINE_LENGTH = 100  # the README's prose and command lines are wrapped at this many characters
CONTINUED = " \\"  # end of a shell line that the next one continues
CONTINUATION_INDENT = "    "  # start of a continued shell line


@dataclass(frozen=True)
class QualityResult:
    """One committed label-quality report, loaded and judged."""

    name: str  # its directory under results/
    suite: Suite  # the suite it ran
    report: LoadedReport  # its runs, wall time and stamp
    judgement: Judgement  # the verdicts of the current rules


def quality_result(results: Path, name: str) -> QualityResult:
    path = results / name / "report.json"
    suite = SUITES[json.loads(path.read_text())["suite"]]
    report = load_report(suite, path)
    return QualityResult(name, suite, report, judge(suite, report.scenes))


def reproduce_command(q: QualityResult) -> str:
    """The quality.py command line that measures what the report holds."""
    args = ["python benchmarks/quality.py", f"--suite {q.suite.name}",
            f"--out benchmarks/results/{q.name}"]
    names = [s.spec.name for s in q.report.scenes]
    if names != [s.name for s in q.suite.scenes]:
        args.append(f"--scenes {','.join(names)}")
    stamp = q.report.stamp
    # the stamp names a measured variant's job options after the preset (stamp_now)
    preset, *job_flags = stamp.preset.split() if stamp is not None else [None]
    if stamp is not None and preset != q.suite.splatlabel.preset:
        args.append(f"--preset {preset}")
    if job_flags:
        args.append(f"--job-args \"{' '.join(job_flags)}\"")
    if stamp is not None:
        args.append(f"--seeds {','.join(str(s) for s in stamp.seeds)}")
    variants = {r.variant for s in q.report.scenes for r in s.runs if r.role == "ablation"}
    keys = [ablation_key(v) for v in ABLATIONS if v.name in variants]
    if len(keys) == len(ABLATIONS):
        args.append("--ablations")
    elif keys:
        args.append(f"--ablations {','.join(keys)}")
    return shell_lines(args)


def shell_lines(args: list[str]) -> str:
    """Command-line arguments joined into lines of at most LINE_LENGTH, continued with \\."""
    lines = [args[0]]
    for arg in args[1:]:
        if len(lines[-1]) + len(" " + arg) + len(CONTINUED) > LINE_LENGTH:
            lines[-1] += CONTINUED
            lines.append(CONTINUATION_INDENT + arg)
        else:
            lines[-1] += " " + arg
    return "\n".join(lines)


def wrapped(text: str) -> str:
    """A paragraph wrapped to the README's line length."""
    return textwrap.fill(text, LINE_LENGTH, break_long_words=False, break_on_hyphens=False)


def source_line(q: QualityResult, command: bool = True) -> str:
    """Where a table's figures come from, when they were measured and (with `command`) how to
    measure them again."""
    stamp = q.report.stamp
    measured = (f"measured {stamp.utc} on `{stamp.host}` ({stamp.cpu}) in "
                f"{q.report.seconds / 60:.1f} min, preset `{stamp.preset}`, training seeds "
                f"{list(stamp.seeds)}" if stamp is not None
                else f"{q.report.seconds / 60:.1f} min")
    source = f"From [`results/{q.name}/report.md`](results/{q.name}/report.md) ({measured})"
    if not command:
        return wrapped(source + ".")
    return "\n".join([wrapped(source + ", reproduced by:"), "", "```", reproduce_command(q),
                      "```"])


def json_source(path: str, details: str = "") -> str:
    return wrapped(f"From [`results/{path}`](results/{path}).{details}")


def quality_targets(q: QualityResult) -> str:
    return "\n".join([source_line(q), "", targets_table(q.judgement.checks, "reference")])


def mean_rows(q: QualityResult, columns: tuple[str, ...]) -> list[list[str]]:
    """Per main row (and the 2D input where measured): its figures averaged over the scenes."""
    names = [INPUT_ROW] + [r.name for r in q.report.scenes[0].runs if r.role == "main"]
    rows = []
    for name in names:
        cells = []
        for column in columns:
            values = [v for s in q.report.scenes
                      if (v := summary_values(s, name).get(column)) is not None]
            cells.append(fmt(statistics.fmean(values)) if values else "–")
        if any(c != "–" for c in cells):
            rows.append([name, *cells])
    return rows


def per_scene_rows(q: QualityResult, columns: tuple[str, ...]) -> list[list[str]]:
    return [[s.spec.name, r.name, *(fmt(summary_values(s, r.name).get(c)) for c in columns)]
            for s in q.report.scenes for r in s.runs if r.role == "main"]


def means_caption(scenes: int, columns: tuple[str, ...]) -> str:
    what = f"Means over the {scenes} scenes" if scenes > 1 else "The one scene"
    trails = "; trail fraction: trail voxels per moving-actor voxel" if (
        "trail fraction" in columns) else ""
    moving = (f"; {MOVING_MIOU}, {MOVING_RIGHT}: the points of moving actors, mIoU over the "
              "classes they hold and the share labelled right") if MOVING_MIOU in columns else ""
    return wrapped(f"{what} (percent; AUGRC x 100, lower is better{trails}{moving}):")


def quality_means(q: QualityResult, columns: tuple[str, ...], per_scene: bool = True) -> str:
    """Means over the scenes, and with `per_scene` each scene's figures where there are several."""
    parts = [means_caption(len(q.report.scenes), columns), "",
             markdown_table(["labeller", *columns], mean_rows(q, columns))]
    if per_scene and len(q.report.scenes) >= PER_SCENE_MIN_SCENES:
        parts += ["", "Per scene:", "",
                  markdown_table(["scene", "labeller", *columns], per_scene_rows(q, columns))]
    return "\n".join(parts)


def degrade_rule() -> str:
    r = DEGRADE_RULE
    return wrapped(
        "An ablation degrades a metric when its change for the worse (variant − full run, same "
        "scene and training seed; over several scenes, the mean change) exceeds "
        f"{r.seed_k:g} × the full run's standard deviation of that metric over training seeds and "
        f"is at least {r.floor:g} points; where no seed spread was measured, the {r.floor:g}-point "
        "floor alone decides.")


def trio(runs: tuple[dict, ...], key: str) -> str:
    """One metric of several runs, "a / b / c" (– where a run did not measure it)."""
    return " / ".join(fmt(r.get(key)) for r in runs)


def ratio(values: dict, other: dict, key: str) -> str:
    a, b = values.get(key), other.get(key)
    return "–" if a is None or not b else f"{a / b:.3f}"


REAL_SEQUENCE_LABELLERS = (SPLATLABEL, VOTING, HYBRID)  # side by side in the per-sequence table
REAL_SEQUENCE_METRICS = ("AUGRC all", "mIoU-19", "AUGRC camera", "mIoU-19 camera")


def real_sequence_rows(q: QualityResult) -> list[list[str]]:
    rows = []
    for s in q.report.scenes:
        runs = tuple(summary_values(s, n) for n in REAL_SEQUENCE_LABELLERS)
        spread = q.judgement.variance.get(s.spec.name, {})
        stds = [f"± {fmt(spread[m]['std'])}" if m in spread else "–"
                for m in ("AUGRC all", "mIoU-19", "mIoU-19 camera")]
        rows.append([s.spec.name, *(trio(runs, m) for m in REAL_SEQUENCE_METRICS),
                     ratio(runs[0], runs[1], "AUGRC all"), ", ".join(stds)])
    return rows


def kitti_real_sequences(results: Path) -> str:
    q = quality_result(results, KITTI_REAL)
    names = " / ".join(REAL_SEQUENCE_LABELLERS)
    table = markdown_table(["sequence", *(f"{m}: {names}" for m in REAL_SEQUENCE_METRICS),
                            "AUGRC all: SplatLabel / voting",
                            "seed std (AUGRC all, mIoU-19, mIoU-19 camera)"],
                           real_sequence_rows(q))
    return "\n".join([quality_means(q, REAL_COLUMNS, per_scene=False), "", "Per sequence "
                      "(SplatLabel's first training seed):", "", table])


BACKEND_METRICS = ("AUGRC all", "mIoU-19", "mIoU-19 camera", "mIoU-19@65.3")  # seed-varied


def backend_cells(native: dict, torch_: dict, metric: str) -> str:
    a, b = native[metric], torch_[metric]
    spread = max(a["std"], b["std"])
    return f"{a['mean']:.2f} / {b['mean']:.2f} ({a['mean'] - b['mean']:+.2f}; std {spread:.2f})"


def over_sequences(variance: dict, scenes: list[str]) -> dict[str, dict[str, float]]:
    """metric -> the mean of the sequences' seed means and the largest seed std of any."""
    return {m: {"mean": statistics.mean(variance[s][m]["mean"] for s in scenes),
                "std": max(variance[s][m]["std"] for s in scenes)} for m in BACKEND_METRICS}


def kitti_real_native(results: Path) -> str:
    """SplatLabel's seed means with the native renderer against pure torch's, per sequence."""
    name = f"{KITTI_REAL}-native"
    native = quality_result(results, name).judgement.variance
    torch_ = quality_result(results, KITTI_REAL_TORCH).judgement.variance
    scenes = [s for s in torch_ if s in native]
    rows = [[s, *(backend_cells(native[s], torch_[s], m) for m in BACKEND_METRICS)]
            for s in scenes]
    means = over_sequences(native, scenes), over_sequences(torch_, scenes)
    rows.append(["mean", *(backend_cells(*means, m) for m in BACKEND_METRICS)])
    return "\n".join([json_source(f"{name}/report.json", f" Against `results/{KITTI_REAL_TORCH}/`: "
                                  "SplatLabel's mean over its two training seeds, native / pure "
                                  "torch (difference; the larger seed std of the two runs, on "
                                  "the mean row the largest of any sequence)."), "",
                       markdown_table(["sequence", *(f"{m}: native / torch"
                                                     for m in BACKEND_METRICS)], rows)])


# The training variants measured on the real suite, each a results directory of quality.py:
# (name, directory, training seed shown).
SPEND_RUNS = (("320 px cap (320×97)", "kitti-real-native", 0),
              ("320 px cap, seed 1", "kitti-real-native", 1),
              ("no cap (620×188): today's `small`", "kitti-real-nocap", 0),
              ("no cap, seed 1", "kitti-real-nocap", 1),
              ("320 px cap, 2× Gaussians (voxel 0.5 m, 48k–72k)", "kitti-real-gauss2x", 0))
SPEND_METRICS = ("AUGRC all", "AUGRC camera", "mIoU-19", "mIoU-19 camera")


def runs_of_seed(results: Path, name: str, seed: int) -> dict[str, LabellerRun]:
    """scene -> the SplatLabel run of that training seed in a report (no ablation variant)."""
    return {scene.spec.name: run for scene in quality_result(results, name).report.scenes
            for run in scene.runs
            if run.ok and run.labeller == "splatlabel" and run.seed == seed
            and run.role != "ablation"}


def spend_the_speed(results: Path) -> str:
    """Means over the real sequences of each training variant (one seed) and train seconds."""
    measured = [(name, runs) for name, d, seed in SPEND_RUNS
                if (results / d / "report.json").is_file()
                and (runs := runs_of_seed(results, d, seed))]
    scenes = sorted(set.intersection(*(set(runs) for _, runs in measured)))
    rows = []
    for name, runs in measured:
        means = [statistics.mean(headline(runs[s])[m] for s in scenes) for m in SPEND_METRICS]
        train = statistics.mean(runs[s].stages["train"] for s in scenes)
        rows.append([name, *(f"{v:.2f}" for v in means), f"{train:.0f}"])
    per_scene = [[s, *(f"{headline(runs[s])['mIoU-19 camera']:.2f}" for _, runs in measured)]
                 for s in scenes]
    folders = ",".join(dict.fromkeys(d for _, d, _ in SPEND_RUNS))
    return "\n".join([wrapped(f"From `results/{{{folders}}}/"
                               "report.json`. Means over the sequences of one training seed; "
                               "train s: the train stage's mean seconds in that run."), "",
                       markdown_table(["training", *SPEND_METRICS, "train s"], rows), "",
                       "mIoU-19 camera per sequence:", "",
                       markdown_table(["sequence", *(n for n, _ in measured)], per_scene)])


def kitti_real_ablations(results: Path) -> str:
    q = quality_result(results, KITTI_REAL)
    if not q.judgement.ablations:
        return wrapped(f"The run in `results/{KITTI_REAL}/` ran no ablation variants "
                       "(`--ablations`); the no-Gaussians labeller `views+completion` is its "
                       "reference for what the Gaussians add.")
    return "\n".join([degrade_rule(), "", "Mean change over the sequences:", "",
                      variant_table(q.judgement.variant_verdicts), "", "Per sequence:", "",
                      ablation_table(q.judgement.ablations)])


def camera_split(entry: dict, labeller: str) -> tuple[float, float, int, int]:
    """(% right inside the cameras, % right outside, points inside, points outside)."""
    def accuracy(bins: list) -> tuple[float, int]:
        points = sum(n for _, _, n in bins)
        return (sum(a * n for a, _, n in bins) / points if points else 0.0), points

    inside, n_in = accuracy(entry["distance"][labeller]["camera"])
    outside, n_out = accuracy(entry["distance"][labeller]["outside"])
    return inside, outside, n_in, n_out


def kitti_real_breakdown(results: Path) -> str:
    """Per sequence: the share of points outside every camera and how many each labeller gets
    right inside and outside the cameras (results/kitti-real/breakdown.json)."""
    breakdown = json.loads((results / KITTI_REAL / "breakdown.json").read_text())
    rows = []
    for scene, entry in breakdown.items():
        split = {lab: camera_split(entry, lab) for lab in entry["distance"]}
        _, _, n_in, n_out = next(iter(split.values()))
        rows.append([scene, f"{100 * n_out / (n_in + n_out):.0f} %"]
                    + [f"{split[lab][0]:.1f}" for lab in split]
                    + [f"{split[lab][1]:.1f}" for lab in split])
    labellers = list(next(iter(breakdown.values()))["distance"])
    header = (["sequence", "points outside the cameras"]
              + [f"% right in camera: {lab}" for lab in labellers]
              + [f"% right outside: {lab}" for lab in labellers])
    return "\n".join([json_source(f"{KITTI_REAL}/breakdown.json", " Per class and by distance: "
                                  f"[`breakdown.md`](results/{KITTI_REAL}/breakdown.md)."), "",
                      markdown_table(header, rows)])


def kitti_real_unseen(results: Path) -> str:
    """Per class, the share of the points outside every camera each labeller gets right, mean
    over the sequences where the class has such points (results/kitti-real/breakdown.json)."""
    breakdown = json.loads((results / KITTI_REAL / "breakdown.json").read_text())
    labellers = [lab for lab in next(iter(breakdown.values()))["outside"] if lab in UNSEEN_ROWS]
    rows = []
    for k, name in enumerate(SEMANTICKITTI19):
        entries = [e for e in breakdown.values() if e["outside_points"][k] > 0]
        if not entries:
            continue
        cells = [f"{100 * statistics.fmean(e['outside'][lab][k] for e in entries):.1f}"
                 for lab in labellers]
        rows.append([name, str(len(entries)), str(sum(e["outside_points"][k] for e in entries)),
                     *cells])
    return "\n".join([json_source(f"{KITTI_REAL}/breakdown.json", " Points outside every "
                                  "camera, per class: % labelled right (mean over the sequences "
                                  "that have the class there)."), "", markdown_table(
        ["class", "sequences", "points", *(f"% right: {lab}" for lab in labellers)], rows)])


def kitti_real_loso(results: Path) -> str:
    """The fusion weight, the completion's confidence scale and the shape checks' thresholds
    chosen leave-one-sequence-out (results/kitti-real/loso.json, `benchmarks/loso.py`, whose
    tables these are)."""
    figures = json.loads((results / KITTI_REAL / "loso.json").read_text())

    def listed(key: str) -> str:
        return ", ".join(f"{c:g}" for c in figures[key])

    share, height, scale = figures["default_shapes"]
    return "\n".join([json_source(f"{KITTI_REAL}/loso.json", " The fusion's `gaussian_weight` w "
                                  f"(default {figures['default_weight']:g}; candidates "
                                  f"{listed('weights')}) and the completion's "
                                  f"`confidence_scale` (default {figures['default_scale']:g}; "
                                  f"candidates {listed('scales')}), chosen together on the other "
                                  "sequences by SplatLabel's AUGRC(all); then at that pair the "
                                  f"shape checks' `column_share_min` (default {share:g}; "
                                  f"candidates {listed('column_shares')}), "
                                  f"`vehicle_min_height_m` (default {height:g}; candidates "
                                  f"{listed('vehicle_heights')}) and `confidence_scale` (default "
                                  f"{scale:g}; candidates {listed('shape_scales')}), the same "
                                  "way."), "", loso_table(figures["folds"])])


def kitti_real_targets(results: Path) -> str:
    """The real targets; SplatLabel's column is the mean over its training seeds."""
    q = quality_result(results, KITTI_REAL)
    stamp = q.report.stamp
    seeds = f" {', '.join(str(seed) for seed in stamp.seeds)}" if stamp else ""
    return "\n".join([source_line(q), "", f"SplatLabel: the mean over its training seeds{seeds}.",
                      "", targets_table(q.judgement.checks, "reference")])


def standard_targets(results: Path) -> str:
    return quality_targets(quality_result(results, STANDARD))


def standard_scenes(results: Path) -> str:
    return quality_means(quality_result(results, STANDARD), SYNTHETIC_COLUMNS)


def standard_ablations(results: Path) -> str:
    """The ablations of the standard run (first scene) and the hard-label run on highway."""
    parts = [degrade_rule(), ""]
    for name in (STANDARD_ABLATIONS, HIGHWAY_HARD_LABELS):
        q = quality_result(results, name)
        parts += [source_line(q, command=name != STANDARD_ABLATIONS), "",
                  ablation_table(q.judgement.ablations), ""]
    return "\n".join(parts).rstrip("\n")


def standard_seeds(results: Path) -> str:
    q = quality_result(results, URBAN_SEEDS)
    return "\n".join([source_line(q), "", "SplatLabel over training seeds (mean ± std):", "",
                      variance_table(q.judgement.variance)])


def kitti_mini(results: Path) -> str:
    q = quality_result(results, KITTI_MINI)
    return "\n".join([quality_targets(q), "", quality_means(q, REAL_COLUMNS[:1] + (
        "mIoU-19 camera", "mIoU-19@65.3", "recall@65.3", "AUGRC all", "AUGRC camera"))])


def pictures(results: Path) -> str:
    """The risk–coverage pictures of the first scene of each shown quality report."""
    links = []
    for name in (KITTI_REAL, STANDARD, KITTI_MINI):
        q = quality_result(results, name)
        scene = q.report.scenes[0]
        links += [f"![{name}, {scene.spec.name}: risk–coverage](results/{name}/{f})"
                  for f in scene.figures if f.endswith("risk_coverage.png")
                  and (results / name / f).is_file()]
    return "\n".join(links)


SEGMENTER_CROPS = {"height": "image height", "256": "256 px", "188": "188 px"}


def segmenter(results: Path) -> str:
    """The 2D model's agreement with the projected LiDAR labels, per crop size and sequence."""
    figures = json.loads((results / "segmenter" / "segmenter.json").read_text())
    rows = []
    for crop, sequences in figures.items():
        for seq, rep in sequences.items():
            s = rep["scores"]
            rows.append([SEGMENTER_CROPS.get(crop, crop), seq, f"{s['points']:,}",
                         f"{s['accuracy']:.1f}", f"{s['miou_present']:.1f}",
                         f"{rep['best_temperature']:g}", f"{s['nll']:.3f}",
                         f"{rep['seconds_per_image']:.2f}"])
    return "\n".join([json_source("segmenter/segmenter.json"), "", markdown_table(
        ["crops", "sequence", "points", "accuracy %", "mIoU % (present classes)",
         "best temperature", "NLL there", "s / image"], rows)])


def kitti_real_headroom(results: Path) -> str:
    """What a rule choosing between the Gaussians' and the views' classes could still win
    (results/kitti-real/headroom.json, `benchmarks/fusion_headroom.py`)."""
    source = f"{KITTI_REAL}/headroom.json"
    figures = json.loads((results / source).read_text())
    return "\n".join([json_source(source, " Camera-domain mIoU-19 before the shape checks, "
                                           "mean over SplatLabel's training seeds; the gates "
                                           "are fitted on the six other sequences."), "",
                      headroom_table(figures)])


def kitti_real_density(results: Path) -> str:
    """The vote's density floor chosen leave-one-sequence-out (results/kitti-real/density.json,
    `benchmarks/vote_density.py`)."""
    source = f"{KITTI_REAL}/density.json"
    figures = json.loads((results / source).read_text())
    runs = next(iter(next(iter(figures["figures"].values())).values()))
    return "\n".join([json_source(source, " Every SplatLabel store re-extracted at each floor "
                                           "and scored as written; means over "
                                           f"{len(runs)} training seeds; each fold chooses by "
                                           f"AUGRC(all) on the {len(figures['figures']) - 1} "
                                           "other sequences."), "", density_tables(figures)])


def kitti_real_chunk_length(results: Path) -> str:
    """SplatLabel's margins over views+completion on the same points from a shorter chunk
    (results/kitti-real/chunk_length.json, `benchmarks/chunk_length.py`)."""
    source = f"{KITTI_REAL}/chunk_length.json"
    figures = json.loads((results / source).read_text())
    scene = next(iter(figures["figures"].values()))
    seeds = {length: len(scene[length][SPLATLABEL]) for length in ("whole", "cut")}
    return "\n".join([json_source(source, f" Means over {seeds['whole']} SplatLabel training "
                                           f"seeds in the whole run and {seeds['cut']} in the "
                                           "cut one."), "",
                      chunk_length_table(figures)])


def segmenter_errors(results: Path) -> str:
    """The real segmenter's error structure beside the oracle presets', real and synthetic."""
    source = "segmenter-errors/errors.json"
    figures = json.loads((results / source).read_text())
    pooled = {tuple(key.split("/")): stats for key, stats in figures["pooled"].items()}
    return "\n".join([json_source(source, " Per class, distance and confusion, and the fit's "
                                           "leave-one-sequence-out check: "
                                           "[`results/segmenter-errors/README.md`]"
                                           "(results/segmenter-errors/README.md)."), "",
                      *error_structure_table(pooled)])


def chunk_time_table(results: Path, folder: str) -> str:
    """Where a chunk's training time goes, per chunk kind, width cap and thread count, from
    `folder`/chunk_time.json (one `benchmarks/chunk_time.py` run)."""
    source = f"{folder}/chunk_time.json"
    figures = json.loads((results / source).read_text())
    rows = [[name.rsplit(",", 1)[0], "×".join(str(v) for v in run["image_size"]),
             str(run["threads"]), f"{run['steps_s']:.2f}", f"{run['init']:.1f}",
             f"{run['lift']:.1f}", f"{run['per_chunk_frame_s']:.1f}"]
            for name, run in figures["runs"].items()]
    return "\n".join([json_source(source, f" Preset `{figures['preset']}`"
                                  f", {figures['steps_run']} steps run, per chunk-frame scaled to "
                                  f"{figures['full_steps']} steps."), "", markdown_table(
                          ["chunk", "training image", "threads", "s / step", "init s", "lift s",
                           "s per chunk-frame"], rows)])


def chunk_time(results: Path) -> str:
    """The `small` preset's chunk time (results/chunk-time/)."""
    return chunk_time_table(results, "chunk-time")


def chunk_time_default(results: Path) -> str:
    """The paper-scale `default` preset's chunk time on the CPU (results/chunk-time-default/)."""
    return chunk_time_table(results, "chunk-time-default")


SHORT_DEFAULT_RUN = "kitti-00-default-600"  # the `default` preset at 600 steps on kitti-00
SHORT_DEFAULT_METRICS = ("mIoU-19", "mIoU-19@65.3", "AUGRC all", "mIoU-19 camera", "s/frame")


def short_default_run(results: Path) -> str:
    """The `default` preset's shortened run on one real sequence beside the `small` runs of the
    committed kitti-real benchmark on the same sequence (same 2D input, same step count)."""
    short = json.loads((results / SHORT_DEFAULT_RUN / "report.json").read_text())
    small = json.loads((results / KITTI_REAL_TORCH / "report.json").read_text())
    (scene,) = short["scenes"]
    rows = []
    for label, report, names in (("default", short, ("splatlabel",)),
                                 ("small", small, ("splatlabel", "splatlabel seed 1")),
                                 ("voting", small, ("voting",))):
        for run in report["scenes"][scene]["runs"]:
            if run["name"] in names:
                head = run["headline"]
                rows.append([f"{label}: {run['name']}", *(
                    f"{head[m]:.2f}" for m in SHORT_DEFAULT_METRICS)])
    return "\n".join([json_source(f"{SHORT_DEFAULT_RUN}/report.json", f" Sequence `{scene}`; "
                                  f"`small` and voting from `results/{KITTI_REAL_TORCH}/"
                                  "report.json`."),
                      "", markdown_table(["run", *SHORT_DEFAULT_METRICS], rows)])


def checkpoints(results: Path) -> str:
    """A real chunk's checkpoint size and the time of its copy into each store."""
    figures = json.loads((results / "checkpoints" / "checkpoint_cost.json").read_text())
    rows = []
    for store, f in figures["figures"].items():
        copies = f["checkpoint_upload_s"]
        rows.append([store, f"{f['gaussians']:,}", f"{f['checkpoint_bytes'] / 1e6:.1f} MB",
                     f"{sum(copies) / len(copies):.2f} s ({len(copies)} copies)",
                     f"{f['steps'] / f['steps_run']:.2f} s"])
    args = figures["args"]
    return "\n".join([json_source("checkpoints/checkpoint_cost.json", f" Preset "
                                  f"`{args['preset']}`, {args['steps']} steps, a checkpoint every "
                                  f"{args['every']} steps."), "", markdown_table(
                          ["store", "Gaussians", "checkpoint", "copy (mean, beside training)",
                           "training step"], rows)])


# pipeline.bench_scale's target names, in words with their unit
SCALE_TARGETS = {"driver_ms_per_unit": "driver CPU per unit (ms)", "rss_gb": "peak driver RSS (GB)",
                 "status_s": "`status` table (s)", "resume_s": "resume of the finished job (s)"}


def scale_row(f: dict) -> list[str]:
    job = f["job"]
    return [f"{f['chunks']:,} ({job['units']:,})", f"{job['driver_ms_per_unit']:.1f} ms",
            f"{job['units_per_s']:.0f} ({f['baseline']['tasks_per_s']:.0f})",
            f"{job['first_dispatch_s']:.2f} s", f"{job['peak_rss_gb']:.2f} GB",
            f"{f['status']['wall_s']:.2f} s / {f['status_verbose']['wall_s']:.2f} s",
            f"{f['resume']['wall_s']:.2f} s",
            f"{f['load_before'][0]:.1f} → {f['load_after'][0]:.1f}"]


def scale(results: Path) -> str:
    """The driver at scale, per plan size, and its targets (pipeline.bench_scale)."""
    from pipeline.bench_scale import verdicts

    runs = [json.loads(p.read_text()) for p in sorted((results / "scale").glob("scale_*.json"),
                                                      key=lambda p: int(p.stem.split("_")[1]))]
    table = markdown_table(["chunks (units)", "driver CPU per unit", "units/s (bare Ray tasks/s)",
                            "first dispatch", "peak driver RSS", "`status` (table / -v)",
                            "resume of the finished job", "load before → after"],
                           [scale_row(f) for f in runs])
    judged = [verdicts(f) for f in runs]
    targets = [[SCALE_TARGETS.get(name, name), f"≤ {target:g}"]
               + [f"{j[name][0]:.2f}: {'met' if j[name][2] else 'missed'}" for j in judged]
               for name, (_, target, _) in judged[-1].items()]
    return "\n".join([json_source("scale/"), "", table, "", markdown_table(
        ["target", "bound", *(f"{f['chunks']:,} chunks" for f in runs)], targets)])


def render_native(results: Path) -> str:
    """Native against pure-torch forward + backward, from one run (results/render-native/)."""
    source = "render-native/render_native.json"
    figures = json.loads((results / source).read_text())
    rows = [[r["size"], f"{1000 * r['torch']['median_s']:.0f}",
             f"{1000 * r['native']['median_s']:.0f}", f"{r['speedup']:.2f}×",
             f"{r['torch']['peak_mib']:.0f}", f"{r['native']['peak_mib']:.0f}",
             f"{r['max_abs_diff']:.1e}"] for r in figures["rows"]]
    load = figures["uptime_before"].split("load average:")[1].strip()
    return "\n".join([json_source(source, f" {figures['gaussians']:,} Gaussians, "
                                  f"{figures['channels']} channels + depth, float32, "
                                  f"{figures['threads']} threads, median of {figures['repeats']} "
                                  f"alternating rounds; {figures['build']}; machine load before "
                                  f"the run: `{load}` (1, 5, 15 min)."), "", markdown_table(
        ["image", "torch ms", "native ms", "speed-up", "torch peak MiB", "native peak MiB",
         "max abs difference"], rows)])


SHARED_CORES_TARGET = 2.2  # each of two trainings sharing the cores takes at most this x alone


def shared_cores_cells(runs: list[dict], alone: float) -> str:
    return "; ".join(f"{r['train_s']:.0f} s ({r['train_s'] / alone:.2f}×, "
                     f"{r['threads_fewest']} thread{'s' if r['threads_fewest'] > 1 else ''})"
                     for r in runs)


def shared_cores(results: Path) -> str:
    """Two label jobs sharing the cores against one alone, both backends (one run)."""
    source = "shared-cores/shared_cores_job.json"
    figures = json.loads((results / source).read_text())
    torch_alone = next(r["alone"]["train_s"] for r in figures["rows"] if r["backend"] == "torch")
    rows = []
    for r in figures["rows"]:
        alone = r["alone"]["train_s"]
        worst = max(p["train_s"] for p in r["pair"]) / alone
        rows.append([r["backend"], f"{alone:.0f} s ({r['alone']['threads']} threads)",
                     f"{torch_alone / alone:.2f}×", shared_cores_cells(r["pair"], alone),
                     f"{worst:.2f}×: {'met' if worst <= SHARED_CORES_TARGET else 'missed'}"])
    load = figures["uptime_before"].split("load average:")[1].strip()
    return "\n".join([json_source(source, f" Real sequence {figures['sequence']}, one 10-frame "
                                  f"chunk, preset `small`, {figures['cores']} cores; the train "
                                  f"stage's seconds from its manifest; machine load before the "
                                  f"run: `{load}`."), "", markdown_table(
        ["backend", "alone", "speed-up over torch alone", "each of two jobs started together",
         f"worst ratio (target ≤ {SHARED_CORES_TARGET}×)"], rows)])


BLOCKS: dict[str, Callable[[Path], str]] = {
    "kitti-real-targets": kitti_real_targets, "kitti-real-sequences": kitti_real_sequences,
    "kitti-real-ablations": kitti_real_ablations, "kitti-real-breakdown": kitti_real_breakdown,
    "kitti-real-unseen": kitti_real_unseen, "kitti-real-loso": kitti_real_loso,
    "kitti-real-headroom": kitti_real_headroom, "kitti-real-density": kitti_real_density,
    "kitti-real-chunk-length": kitti_real_chunk_length,
    "standard-targets": standard_targets, "standard-scenes": standard_scenes,
    "standard-ablations": standard_ablations, "standard-seeds": standard_seeds,
    "kitti-mini": kitti_mini, "pictures": pictures, "segmenter": segmenter,
    "segmenter-errors": segmenter_errors,
    "chunk-time": chunk_time, "chunk-time-default": chunk_time_default,
    "short-default-run": short_default_run,
    "checkpoints": checkpoints, "scale": scale, "render-native": render_native,
    "shared-cores": shared_cores, "kitti-real-native": kitti_real_native,
    "spend-the-speed": spend_the_speed,
}  # block name in the README's markers -> its function of the results directory
