"""The report of the label-quality benchmark (``benchmarks/quality.py``): ``report.md`` with the
tables, the targets next to the figures and the per-scene pictures, and ``report.json`` with
every run's scores, from which `load_report` rebuilds the scenes to render them again."""

from __future__ import annotations

import json
import platform
import re
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from quality_judging import VARIANCE_METRICS, Judgement, judge
from quality_runs import LabellerRun, SceneResult
from quality_scoring import MOVING_MIOU, MOVING_RIGHT, headline, strip_curves
from suites import DEGRADE_RULE, Suite

from splatlabel.errors import DataError
from splatlabel.eval.tables import class_table, markdown_table
from splatlabel.eval.verdicts import ABLATION_METRICS, INPUT_ROW, fmt

POINT_COLUMNS = ("mIoU-19", "mIoU-11", "mIoU-19@65.3", "mIoU-11@65.3", "recall@65.3",
                 "mIoU-19@47.32", "mIoU-11@47.32", "recall@47.32", "cat. mIoU", "AUGRC all",
                 "AUGRC camera", "AUGRC unoccluded", MOVING_MIOU, MOVING_RIGHT)
OCCUPANCY_COLUMNS = ("occ IoU", "occ mIoU-19", "occ mIoU-18", "trail vox/frame", "trail fraction")
OTHER_RUN_COLUMNS = ("mIoU-19", "mIoU-19@65.3", "AUGRC all", "occ mIoU-19", "trail fraction")
SUMMARY_COLUMNS = ("mIoU-19", "mIoU-19 camera", "mIoU-19 own_view", "mIoU-19@65.3", "AUGRC all",
                   "AUGRC camera", "AUGRC own_view")
TRAIL_NOTE = ("Trails (`splatlabel.eval.trails`): occupied voxels that the ground truth holds "
              "empty, inside a moving actor's box at another frame's pose, outside every actor's "
              "current box; per frame, and as a fraction of the moving actors' current voxels.")
TARGET_KINDS = {"synthetic": "synthetic scenes", "real": "real data"}  # each target kind in words
VERDICT_WORDS = {True: "met", False: "**missed**", None: "not measured"}
STAMP_TIME = "%Y-%m-%d %H:%M UTC"  # how a report states when it was measured
# the line of report.md that states where and when the runs were measured
STAMP_LINE = re.compile(r"^(?P<utc>\d{4}-\d\d-\d\d \d\d:\d\d UTC), (?P<host>.+), (?P<cpu>[^,]+), "
                        r"total [\d.]+ min\. SplatLabel runs through `jobs/label_sequence\.py` "
                        r"\(preset `(?P<preset>[^`]+)`, training seeds \[(?P<seeds>[\d, ]*)\]\)\.",
                        re.MULTILINE)


@dataclass(frozen=True)
class RunStamp:
    """Where, when and with which SplatLabel settings a report's runs were measured."""

    utc: str  # STAMP_TIME of the run's end
    host: str  # platform.node()
    cpu: str  # platform.processor(), or the machine type
    preset: str  # the job's training preset, and the more options a measured variant gave
    seeds: tuple[int, ...]  # training seeds


def stamp_now(suite: Suite) -> RunStamp:
    """The stamp of a run that ends now, on this machine."""
    s = suite.splatlabel
    preset = " ".join((s.preset, *s.job_flags))  # a measured variant names its options
    return RunStamp(time.strftime(STAMP_TIME, time.gmtime()), platform.node(),
                    platform.processor() or platform.machine(), preset, tuple(s.seeds))


def stamp_from_markdown(text: str) -> RunStamp | None:
    """The stamp a report.md states, for a report.json written before stamps were stored."""
    match = STAMP_LINE.search(text)
    if match is None:
        return None
    seeds = tuple(int(s) for s in match["seeds"].split(",") if s.strip())
    return RunStamp(match["utc"], match["host"], match["cpu"], match["preset"], seeds)


# ---------------------------------------------------------------------------------- tables


def metric_table(runs: list[LabellerRun], columns: tuple[str, ...]) -> str:
    """One row per run; runs without numbers show their status."""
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
    rows = [[r.name, fmt(r.seconds, 1), fmt(r.seconds / max(r.frames, 1)),
             ", ".join(f"{k} {v:.1f}" for k, v in r.stages.items())] for r in runs if r.ok]
    return markdown_table(["labeller", "wall s", "s / frame", "stage seconds (summed over units)"],
                          rows)


def delta_cells(deltas: dict) -> list[str]:
    return [f"{deltas[m]:+.2f}" if deltas[m] is not None else "–" for m in ABLATION_METRICS]


def ablation_table(rows: list[dict]) -> str:
    """Per ablation run: its deltas to the full run and the metrics it degrades."""
    table = []
    for row in rows:
        if "deltas" in row:
            table.append([row["scene"], row["variant"], *delta_cells(row["deltas"]),
                          ", ".join(row["degraded"]) or "**none**"])
        else:
            table.append([row["scene"], row["variant"], row["status"]]
                         + [""] * len(ABLATION_METRICS))
    return markdown_table(["scene", "variant", *(f"Δ {m}" for m in ABLATION_METRICS),
                           "degrades"], table)


def variant_table(verdicts: list[dict]) -> str:
    """Per variant: the mean deltas over its scenes and the metrics that mean degrades."""
    rows = [[v["variant"], str(len(v["scenes"])), *delta_cells(v["mean_deltas"]),
             ", ".join(v["degraded"]) or "**none**"] for v in verdicts]
    return markdown_table(["variant", "scenes", *(f"Δ {m}" for m in ABLATION_METRICS),
                           "degrades"], rows)


def targets_table(checks: list[dict], reference: str = "voting") -> str:
    """The targets, each with SplatLabel's figure, the reference's, and the verdict."""
    return markdown_table(["target", "SplatLabel", reference, "figure", "verdict"],
                          [[c["target"], fmt(c["splatlabel"]), fmt(c["voting"]), c["figure"] or "",
                            VERDICT_WORDS[c["met"]]] for c in checks])


def variance_table(variance: dict[str, dict[str, dict]]) -> str:
    rows = [[scene] + [f"{v[m]['mean']:.2f} ± {v[m]['std']:.2f} (n={v[m]['n']})" if m in v else "–"
                       for m in VARIANCE_METRICS] for scene, v in variance.items()]
    return markdown_table(["scene", *VARIANCE_METRICS], rows)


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


def mean_table(scenes: list[SceneResult], columns: tuple[str, ...] = SUMMARY_COLUMNS) -> str:
    """Each main row's figures averaged over the scenes that measured them (n shown)."""
    rows = []
    for name in summary_rows(scenes):
        cells = []
        for column in columns:
            values = [v for s in scenes if (v := summary_values(s, name).get(column)) is not None]
            cells.append(f"{statistics.fmean(values):.2f}" if values else "–")
        rows.append([name, *cells])
    return markdown_table(["labeller", *columns], rows)


def per_scene_table(scenes: list[SceneResult],
                    columns: tuple[str, ...] = SUMMARY_COLUMNS) -> str:
    rows = [[s.spec.name, name, *(fmt(summary_values(s, name).get(c)) for c in columns)]
            for s in scenes for name in summary_rows(scenes)]
    return markdown_table(["scene", "labeller", *columns], rows)


# ---------------------------------------------------------------------------------- markdown


def scene_markdown(s: SceneResult, pictures: list[str]) -> list[str]:
    """The report section of one scene, linking `pictures` (paths relative to the report)."""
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
                  metric_table(extra, OTHER_RUN_COLUMNS), ""]
    parts += ["### Time", time_table(s.runs), ""]
    parts += [f"![{f}]({f})" for f in pictures]
    return parts + [""]


def degrade_rule_text(rows: list[dict]) -> str:
    """How the ablation table's *degrades* column was decided, and on which scenes only the
    floor decided (no seed spread measured there)."""
    rule = DEGRADE_RULE
    text = (f"A metric is listed under *degrades* when it got worse by more than {rule.seed_k:g} "
            "× the standard deviation of the full run over training seeds on that scene, and by "
            f"at least {rule.floor:g} points.")
    floor_only = list(dict.fromkeys(r["scene"] for r in rows if "deltas" in r and all(
        s is None for s in r["seed_std"].values())))
    if floor_only:
        text += (f" No seed spread was measured on {', '.join(floor_only)}: there the "
                 f"{rule.floor:g}-point floor alone decides.")
    return text


def ablation_markdown(judgement: Judgement) -> list[str]:
    """The ablation section: per run, and per variant where a variant ran on several scenes."""
    parts = ["## Ablations (variant − full SplatLabel, same scene and seed)",
             degrade_rule_text(judgement.ablations), "", ablation_table(judgement.ablations), ""]
    if any(len(v["scenes"]) > 1 for v in judgement.variant_verdicts):
        parts += ["### Ablation verdicts over the scenes (mean change)",
                  f"A variant degrades a metric when its mean change over the scenes got worse by "
                  f"more than {DEGRADE_RULE.seed_k:g} × the mean seed standard deviation of the "
                  f"full runs there, and by at least {DEGRADE_RULE.floor:g} points.", "",
                  variant_table(judgement.variant_verdicts), ""]
    return parts


def header_markdown(suite: Suite, stamp: RunStamp, seconds: float) -> list[str]:
    return [f"# Label-quality benchmark: suite `{suite.name}`", "", suite.note, "",
            f"{stamp.utc}, {stamp.host}, {stamp.cpu}, total {seconds / 60:.1f} min. "
            "SplatLabel runs through `jobs/label_sequence.py` "
            f"(preset `{stamp.preset}`, training seeds {list(stamp.seeds)}).", ""]


def suite_markdown(suite: Suite, scenes: list[SceneResult], judgement: Judgement,
                   stamp: RunStamp, seconds: float, out: Path) -> str:
    """report.md of a suite written to OUT (it links only the pictures present there)."""
    parts = header_markdown(suite, stamp, seconds)
    parts += [f"## Targets ({TARGET_KINDS[suite.targets]}; means over the scenes where "
              "both were measured)", targets_table(judgement.checks), ""]
    if len(scenes) > 1:
        parts += [f"## Means over the {len(scenes)} scenes", mean_table(scenes), "",
                  "## Per scene", per_scene_table(scenes), ""]
    if judgement.ablations:
        parts += ablation_markdown(judgement)
    if judgement.variance:
        parts += ["## SplatLabel over training seeds (mean ± std)",
                  variance_table(judgement.variance), ""]
    for s in scenes:
        parts += scene_markdown(s, [f for f in s.figures if (out / f).is_file()])
    return "\n".join(parts)


# ---------------------------------------------------------------------------------- JSON


def run_json(run: LabellerRun) -> dict:
    return {"labeller": run.labeller, "name": run.name, "role": run.role, "seed": run.seed,
            "variant": run.variant, "status": run.status, "seconds": run.seconds,
            "frames": run.frames, "stages": run.stages, "headline": headline(run),
            "points": strip_curves(run.points) if run.points else None,
            "occupancy": run.occupancy, "trails": run.trails}


def write_report(suite: Suite, scenes: list[SceneResult], out: Path, seconds: float,
                 stamp: RunStamp | None = None) -> dict:
    """report.md and report.json of a finished suite (`stamp`: of a run ending now unless
    given); returns the JSON payload."""
    stamp = stamp or stamp_now(suite)
    judgement = judge(suite, scenes)
    (out / "report.md").write_text(suite_markdown(suite, scenes, judgement, stamp, seconds,
                                                          out))
    payload = {"suite": suite.name, "note": suite.note, "seconds": seconds,
               "measured": asdict(stamp), "targets": judgement.checks,
               "ablations": judgement.ablations, "ablation_verdicts": judgement.variant_verdicts,
               "variance": judgement.variance,
               "scenes": {s.spec.name: {"sequence": str(s.seq_dir), "figures": s.figures,
                                        "generate_seconds": s.generate_seconds,
                                        "runs": [run_json(r) for r in s.runs]} for s in scenes}}
    (out / "report.json").write_text(json.dumps(payload, indent=1))
    return payload


def run_from_json(r: dict) -> LabellerRun:
    return LabellerRun(r["labeller"], r["name"], Path(), r["status"], r["role"], r["seed"],
                       r["variant"], r["seconds"], r["frames"], r["stages"], r["points"],
                       r["occupancy"], r["trails"])


@dataclass(frozen=True)
class LoadedReport:
    """A finished run's report, as its report.json (and report.md) hold it."""

    scenes: list[SceneResult]  # every run with its scores
    seconds: float  # the run's total wall time
    stamp: RunStamp | None  # where and when it was measured (None: not recorded)


def load_report(suite: Suite, path: Path) -> LoadedReport:
    """A finished run's report.json, to re-render its report after a change of the report code
    without labelling anything again; its stamp from the JSON or else the report.md beside it."""
    try:
        payload = json.loads(path.read_text())
        specs = {spec.name: spec for spec in suite.scenes}
        scenes = [SceneResult(specs[name], Path(entry["sequence"]),
                              entry.get("generate_seconds", 0.0),
                              [run_from_json(r) for r in entry["runs"]], entry["figures"])
                  for name, entry in payload["scenes"].items()]
        stamp = (RunStamp(**{**payload["measured"], "seeds": tuple(payload["measured"]["seeds"])})
                 if "measured" in payload else markdown_stamp(path.with_name("report.md")))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(path, f"not a report.json of suite {suite.name!r}: {exc!r}") from exc
    return LoadedReport(scenes, float(payload["seconds"]), stamp)


def markdown_stamp(path: Path) -> RunStamp | None:
    return stamp_from_markdown(path.read_text()) if path.is_file() else None
