"""Scoring the runs of the label-quality benchmark (``benchmarks/quality.py``).

Every finished run is scored with the evaluation command line (``python -m splatlabel.eval
points|occupancy --json``) and the trail metric (:mod:`splatlabel.eval.trails`); `headline`
reads the figures the report and the verdicts use out of those results.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from quality_runs import LabellerRun, SceneResult, run_python

from splatlabel.eval.domains import DOMAINS
from splatlabel.eval.points import MOVING_DOMAIN

RECALLS = ("65.3", "47.32")  # recall levels of the tables (LeAP, UniLiPs), as the eval JSON keys
MOVING_MIOU = "mIoU moving"  # mIoU over the classes present among the moving points
MOVING_RIGHT = "% right moving"  # share of the moving points labelled right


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


def score_scene(scene: SceneResult, work: Path) -> None:
    """Score every finished run of a scene (its eval files under WORK/<scene>/eval/)."""
    from splatlabel.data import open_sequence

    seq = open_sequence(scene.seq_dir)
    tracks = scene_tracks(scene.seq_dir)
    evals = work / scene.spec.name / "eval"
    for k, run in enumerate(scene.runs):
        if run.ok:
            evaluate_run(run, seq, tracks, evals / f"{k:02d}-{run.labeller}")
        print(f"[quality] {scene.spec.name}: {run.name}: {run.status}, {run.seconds:.1f} s",
              flush=True)


def point_figures(points: dict) -> dict[str, float]:
    """The headline figures of an `eval points` JSON."""
    k19, m11 = points["sets"]["semantickitti19"], points["sets"]["merged11"]
    values = {"mIoU-19": k19["miou"], "mIoU-11": m11["miou"]}
    for r in RECALLS:
        values |= {f"mIoU-19@{r}": k19["at_recall"][r]["miou"],
                   f"mIoU-11@{r}": m11["at_recall"][r]["miou"],
                   f"recall@{r}": k19["at_recall"][r]["recall"]}
    values["cat. mIoU"] = points["sets"]["categories6"]["miou"]
    domains = points["domains"]
    values |= {f"AUGRC {d}": domains[d]["augrc"] for d in DOMAINS if d in domains}
    values |= {f"mIoU-19 {d}": domains[d]["miou"] for d in DOMAINS[1:]
               if "miou" in domains.get(d, {})}
    moving = domains.get(MOVING_DOMAIN, {})
    if "miou_present" in moving:  # over the classes the moving points hold (few of the 19)
        values |= {MOVING_MIOU: moving["miou_present"], MOVING_RIGHT: moving["accuracy"]}
    return values


def headline(run: LabellerRun) -> dict[str, float | None]:
    """The report's numbers of one run (percentages, AUGRC x 100); None where not measured."""
    values: dict[str, float | None] = {}
    if run.points is not None:
        values |= point_figures(run.points)
    if run.occupancy is not None:
        acc = run.occupancy["accumulated"]
        values |= {"occ IoU": acc["iou"], "occ mIoU-19": acc["miou"], "occ mIoU-18": acc["miou18"]}
    if run.trails is not None:
        values |= {"trail vox/frame": run.trails["trail_voxels_per_frame"],
                   "trail fraction": run.trails["fraction"]}
    if run.ok and run.frames:
        values["s/frame"] = run.seconds / run.frames
    return values
