"""Leave-one-sequence-out (LOSO) figures of the label constants chosen on the real sequences.

    python benchmarks/loso.py --work DIR/work [--json OUT] [--scales 0.1,0.2,...]

DIR is a `benchmarks/quality.py --suite kitti-real` run. The one constant of the labels that was
chosen on real data is the completion's ``confidence_scale``: a point no camera saw takes the
geometric classifier's class with confidence ``scale x probability``, which decides where it
ranks among the camera-seen points. It changes no label, only that ranking, so AUGRC is the
figure it was chosen on and the only one it moves.

The completed points' confidences are rescaled exactly from the run's files (they were written
at the pipeline's scale): SplatLabel's are the points its store's ``views`` unit left unseen and
its completion labelled; views+completion's are the points it labelled and the voting baseline
(the same vote) did not. For each sequence held out in turn, the scale of ``--scales`` with the
lowest mean AUGRC(all) of SplatLabel's first training seed over the other sequences is chosen,
and every labeller and seed is scored on the held-out sequence at that scale. In-sample figures
are at the pipeline's default scale. Prints Markdown; ``--json`` keeps every figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from suites import KITTI_REAL, shared_data_dir

from pipeline.library import (
    COMPLETION_LABELS,
    COMPLETION_LABELS_FILE,
    VIEW_LABELS,
    VIEWS_FILE,
    read_frame_arrays,
)
from splatlabel.classes import CLASS_SETS, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.eval.points import PointEvalConfig, frame_domains, gather_points, labelled_frames
from splatlabel.eval.selective import iou_risk_curves, rank_points
from splatlabel.eval.tables import markdown_table
from splatlabel.eval.verdicts import HYBRID  # folder and run name of the no-Gaussians baseline
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT

DEFAULT_SCALE = DEFAULT_EXTRACT.completion.confidence_scale  # the scale the runs were written at
SCALES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0)  # the candidates of each LOSO fold
CLASS_SET = "semantickitti19"  # the AUGRC of the targets
SELECTION_RUN = "splatlabel seed 0"  # the run whose AUGRC picks each fold's scale
STORE_PREFIX = "store-seed"


@dataclass
class ScoredRun:
    """One labeller run on one sequence, with its completed points marked."""

    gt: np.ndarray  # int64 [M] ground-truth class (the class set's indices)
    pred: np.ndarray  # int64 [M] predicted class (-1: not labelled)
    confidence: np.ndarray  # float32 [M]
    completed: np.ndarray  # bool [M] labelled by the completion at DEFAULT_SCALE

    def augrc(self, scale: float) -> float:
        """Class-averaged AUGRC x 100 with the completed points' confidence at `scale`."""
        confidence = self.confidence.copy()
        confidence[self.completed] *= np.float32(scale / DEFAULT_SCALE)
        curves = iou_risk_curves(self.gt, self.pred, rank_points(confidence),
                                 CLASS_SETS[CLASS_SET].num_classes)
        return curves.augrc


def store_completed(store: Path, seq) -> list[np.ndarray]:
    """Per labelled frame, bool [N]: the points SplatLabel's completion labelled (no view saw
    them, the geometry named a class), from the store's views unit."""
    units = sorted((store / "work" / seq.path.name / "views").glob("*/"))
    if len(units) != 1:
        raise SystemExit(f"{store}: expected one views unit (one chunk), found {len(units)}")
    frames = labelled_frames(seq)
    lengths = {i: seq.num_points(i) for i in frames}
    views = read_frame_arrays(units[0] / VIEWS_FILE, str(units[0]), VIEW_LABELS, lengths)
    path = units[0] / COMPLETION_LABELS_FILE
    if not path.is_file():
        return [np.zeros(lengths[i], bool) for i in frames]
    geometry = read_frame_arrays(path, str(path), COMPLETION_LABELS, lengths)
    return [(views[i] < 0) & (geometry[i] >= 0) for i in frames]


def kept(seq, frames: list[int], per_frame: list[np.ndarray]) -> np.ndarray:
    """Per-frame arrays over all points, cut to the labelled points in evaluation order (as
    `gather_points` keeps them)."""
    return np.concatenate([values[raw_to_index(seq.semantic(i)) >= 0]
                           for i, values in zip(frames, per_frame, strict=True)])


def scored(points, completed: np.ndarray) -> ScoredRun:
    """A ScoredRun of gathered points in the class set (points outside it dropped)."""
    class_set = CLASS_SETS[CLASS_SET]
    gt, pred = class_set.map_indices(points.gt19), class_set.map_indices(points.pred19)
    inside = gt >= 0
    return ScoredRun(gt[inside], pred[inside], points.confidence[inside], completed[inside])


def scene_runs(scene_dir: Path, seq) -> dict[str, ScoredRun]:
    """Run name -> scored run, for SplatLabel's seeds and views+completion on one sequence."""
    frames = labelled_frames(seq)
    masks = frame_domains(seq, frames, PointEvalConfig(with_domains=False))
    runs = {}
    for store in sorted(scene_dir.glob(f"{STORE_PREFIX}*")):
        pred_dir = store / "sequences" / seq.path.name
        if (pred_dir / "predictions").is_dir():
            points = gather_points(seq, pred_dir, frames, masks=masks)
            name = f"splatlabel seed {store.name.removeprefix(STORE_PREFIX)}"
            runs[name] = scored(points, kept(seq, frames, store_completed(store, seq)))
    voting = gather_points(seq, scene_dir / "voting", frames, masks=masks)
    hybrid = gather_points(seq, scene_dir / HYBRID, frames, masks=masks)
    runs[HYBRID] = scored(hybrid, (voting.pred19 < 0) & (hybrid.pred19 >= 0))
    return runs


def fold_scale(augrc: dict[str, dict[str, dict[float, float]]], held_out: str,
               scales: tuple[float, ...]) -> float:
    """The scale with the lowest mean AUGRC of SELECTION_RUN over the sequences but `held_out`."""
    others = [s for s in augrc if s != held_out and SELECTION_RUN in augrc[s]]
    return min(scales, key=lambda c: (statistics.fmean(augrc[s][SELECTION_RUN][c]
                                                       for s in others), abs(c - DEFAULT_SCALE)))


def loso(augrc: dict[str, dict[str, dict[float, float]]], scales: tuple[float, ...]) -> dict:
    """Per held-out sequence: the chosen scale, and each run's in-sample and held-out AUGRC."""
    out = {}
    for scene, runs in augrc.items():
        chosen = fold_scale(augrc, scene, scales)
        out[scene] = {"scale": chosen, "runs": {
            name: {"in_sample": values[DEFAULT_SCALE], "loso": values[chosen]}
            for name, values in runs.items()}}
    return out


def markdown(folds: dict) -> str:
    """Per sequence: the fold's scale and each run's AUGRC in sample / held out; then means."""
    names = list(dict.fromkeys(n for f in folds.values() for n in f["runs"]))
    rows = [[scene, f"{f['scale']:g}", *(pair(f["runs"].get(n)) for n in names)]
            for scene, f in folds.items()]
    rows.append(["mean", "", *(pair(mean_figures(folds, n)) for n in names)])
    return markdown_table(["held-out sequence", "scale chosen on the others",
                           *(f"AUGRC all {n}: in sample / LOSO" for n in names)], rows)


def mean_figures(folds: dict, name: str) -> dict:
    """A run's in-sample and held-out AUGRC averaged over the folds that scored it."""
    runs = [f["runs"][name] for f in folds.values() if name in f["runs"]]
    return {k: statistics.fmean(r[k] for r in runs) for k in ("in_sample", "loso")}


def pair(figures: dict | None) -> str:
    return "–" if figures is None else f"{figures['in_sample']:.2f} / {figures['loso']:.2f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("--scales", default=",".join(f"{c:g}" for c in SCALES),
                   help="comma list of candidate confidence scales")
    args = p.parse_args(argv)
    scales = tuple(sorted({float(c) for c in args.scales.split(",")} | {DEFAULT_SCALE}))
    augrc = {}
    for spec in KITTI_REAL.scenes:
        if (args.work / spec.name / HYBRID).is_dir():
            seq = open_sequence(shared_data_dir() / spec.shared)
            runs = scene_runs(args.work / spec.name, seq)
            augrc[spec.name] = {n: {c: r.augrc(c) for c in scales} for n, r in runs.items()}
            print(f"[loso] {spec.name}: {len(runs)} runs scored", file=sys.stderr, flush=True)
    if len(augrc) < 2:
        raise SystemExit(f"{args.work}: LOSO needs two scored sequences, found {len(augrc)}")
    folds = loso(augrc, scales)
    print(markdown(folds))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"default_scale": DEFAULT_SCALE, "scales": scales,
                                         "augrc": augrc, "folds": folds}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
