"""Why a labeller wins or loses on the real sequences: per class, per domain and per distance.

    python benchmarks/real_breakdown.py --work DIR [--json OUT]

DIR is the work directory of a `benchmarks/quality.py --suite kitti-real` run (one folder per
scene holding `projection/`, `voting/`, `views+completion/` and `store-seed0/`). For every scene,
printed as Markdown:

* per-class IoU in the `own_view` domain (the points a camera of their own frame sees, where the
  2D model labels them directly) of the 2D input (the projection baseline there), voting,
  views+completion and SplatLabel;
* per class, the share of the points outside every camera that each labeller gets right (there
  only the geometric completion labels; it is fitted per chunk on that chunk's camera votes, so
  no ground truth of the sequence it labels was seen);
* point accuracy by distance from the sensor, inside the camera domain and outside it (points no
  camera saw in any frame), and each labeller's share of labelled points there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from suites import KITTI_REAL, shared_data_dir

from splatlabel.classes import SEMANTICKITTI19, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.eval.confusion import confusion_matrix, iou_from_confusion
from splatlabel.eval.points import (
    PointEvalConfig,
    frame_domains,
    gather_points,
    labelled_frames,
)
from splatlabel.eval.tables import markdown_table

SHARED = shared_data_dir() / "semantickitti-mini"  # $SPLATLABEL_SHARED_DATA or ../shared/data
SUITE_SEQUENCES = {s.name: Path(s.shared).name for s in KITTI_REAL.scenes}  # scene -> sequence
DISTANCE_EDGES = (0.0, 10.0, 20.0, 40.0, np.inf)  # metres from the sensor
LABELLERS = {"2D input": "projection", "voting": "voting", "views+completion": "views+completion",
             "SplatLabel": "store-seed0"}  # row name -> folder of the run in a scene's work dir


def prediction_dir(scene: Path, folder: str, seq: str) -> Path:
    return scene / folder / "sequences" / seq if folder.startswith("store") else scene / folder


def distances(seq) -> np.ndarray:
    """float [M] range of every labelled point of every labelled frame (evaluation order)."""
    parts = []
    for i in labelled_frames(seq):
        keep = raw_to_index(seq.semantic(i)) >= 0
        parts.append(np.linalg.norm(np.asarray(seq.scan(i))[keep, :3], axis=1))
    return np.concatenate(parts)


def class_iou(points, domain: str) -> tuple[np.ndarray, np.ndarray]:
    """(IoU [19], ground-truth points [19]) of the points in `domain`."""
    inside = points.domains[domain]
    matrix = confusion_matrix(points.gt19[inside], points.pred19[inside], len(SEMANTICKITTI19))
    return np.asarray(iou_from_confusion(matrix, SEMANTICKITTI19).iou), np.bincount(
        points.gt19[inside], minlength=len(SEMANTICKITTI19))


def outside_recall(points) -> list[float]:
    """Per class, the share of its points outside every camera that are labelled right (NaN
    where the class has none there)."""
    outside = ~points.domains["camera"]
    gt, pred = points.gt19[outside], points.pred19[outside]
    total = np.bincount(gt, minlength=len(SEMANTICKITTI19))
    right = np.bincount(gt[pred == gt], minlength=len(SEMANTICKITTI19))
    return [float(r / t) if t else float("nan") for r, t in zip(right, total, strict=True)]


def by_distance(points, dist: np.ndarray) -> dict[str, list]:
    """Per domain (camera / outside), per distance bin: [accuracy %, labelled %, points]."""
    out = {}
    for name, mask in (("camera", points.domains["camera"]),
                       ("outside", ~points.domains["camera"])):
        rows = []
        for lo, hi in zip(DISTANCE_EDGES[:-1], DISTANCE_EDGES[1:], strict=True):
            sel = mask & (dist >= lo) & (dist < hi)
            n = int(sel.sum())
            right = float(np.mean(points.pred19[sel] == points.gt19[sel])) if n else 0.0
            labelled = float(np.mean(points.pred19[sel] >= 0)) if n else 0.0
            rows.append([100 * right, 100 * labelled, n])
        out[name] = rows
    return out


def scene_breakdown(scene: Path, seq_name: str) -> dict:
    seq = open_sequence(SHARED / "sequences" / seq_name)
    dist = distances(seq)
    result = {"classes": {}, "outside": {}, "distance": {}, "gt_points": None,
              "outside_points": None}
    frames = labelled_frames(seq)
    masks = frame_domains(seq, frames, PointEvalConfig())  # once for the three labellers
    for label, folder in LABELLERS.items():
        points = gather_points(seq, prediction_dir(scene, folder, seq_name), frames,
                               masks=masks)
        iou, count = class_iou(points, "own_view")
        result["classes"][label] = iou.tolist()
        result["gt_points"] = count.tolist()
        result["outside"][label] = outside_recall(points)
        result["outside_points"] = np.bincount(points.gt19[~points.domains["camera"]],
                                               minlength=len(SEMANTICKITTI19)).tolist()
        result["distance"][label] = by_distance(points, dist)
    return result


def class_table(result: dict) -> str:
    rows = [[c, str(result["gt_points"][k])] + [f"{100 * result['classes'][lab][k]:.1f}"
                                                for lab in LABELLERS]
            for k, c in enumerate(SEMANTICKITTI19) if result["gt_points"][k] > 0]
    return markdown_table(["class (own_view)", "points", *LABELLERS], rows)


def outside_table(result: dict) -> str:
    """Per class: % of its points outside every camera labelled right, per labeller."""
    rows = [[c, str(result["outside_points"][k])] + [f"{100 * result['outside'][lab][k]:.1f}"
                                                     for lab in LABELLERS]
            for k, c in enumerate(SEMANTICKITTI19) if result["outside_points"][k] > 0]
    return markdown_table(["class (outside the cameras)", "points", *LABELLERS], rows)


def distance_table(result: dict) -> str:
    bins = [f"{lo:g}–{hi:g} m" for lo, hi in zip(DISTANCE_EDGES[:-1], DISTANCE_EDGES[1:],
                                                 strict=True)]
    rows = []
    for domain in ("camera", "outside"):
        for label in LABELLERS:
            cells = result["distance"][label][domain]
            rows.append([domain, label] + [f"{a:.1f} ({lab:.0f} % lab., {n})"
                                           for a, lab, n in cells])
    return markdown_table(["domain", "labeller", *bins], rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    results = {}
    for scene, seq in SUITE_SEQUENCES.items():
        if (args.work / scene).is_dir():
            results[scene] = scene_breakdown(args.work / scene, seq)
            print(f"## {scene}\n\n{class_table(results[scene])}\n\n"
                  f"{outside_table(results[scene])}\n\n{distance_table(results[scene])}\n",
                  flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
