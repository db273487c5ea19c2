"""Leave-one-sequence-out (LOSO) figures of the label constants chosen on the real sequences.

    python benchmarks/loso.py --work DIR/work [--json OUT] [--weights 0.3,...] [--scales 0.1,...]

DIR is a `benchmarks/quality.py --suite kitti-real` run (its SplatLabel stores keep the
per-point distributions: the suite passes ``--keep-probabilities``). Two constants of the labels
are chosen on real data:

* the fusion's ``gaussian_weight`` w (`splatlabel.extract.fusion`): a point a camera view saw
  takes the argmax of p_g^w · p_v^(1-w) of the Gaussians' vote and the views' posterior, with
  the fused maximum as its confidence;
* the completion's ``confidence_scale``: a point no view saw takes the geometric classifier's
  class with confidence ``scale x probability`` (or, where a camera framed it, the Gaussians'
  class at ``scale x`` their vote's top probability), which decides where it ranks among the
  others;
* the shape checks' thresholds (`splatlabel.extract.shapes`): the column share that makes a
  vegetation point a trunk, the height a vehicle cluster must reach, and the confidence scale
  of the points they relabel.

All are re-applied exactly from the run's files: the Gaussians' vote (``gaussian_probs`` of the
Parquet point tables), the views' top classes, the completion and the shape evidence (the
store's ``views`` unit, with the motion guard's ``moving_share`` where the tables have it and
the views' framing flags where the unit has them), on every point of each labelled frame (a
vehicle cluster holds points without ground truth too); at the pipeline's defaults the rebuilt
labels equal the written ones (checked, the count of points that differ is printed; with the
motion guard on, a few guarded points the shape checks relabelled may differ: their pre-check
confidence is not stored). For each sequence
held out in turn, the (w, scale) pair with the lowest AUGRC(all), averaged over SplatLabel's
seeds and the other sequences, is chosen with the checks at their defaults, then the checks'
thresholds at that pair the same way, and every run is scored on the held-out sequence at the
fold's constants.
Views+completion has no Gaussians: only its completion scale is refitted (on its own AUGRC);
its shape checks stay at the defaults the run was written with.
In-sample figures are at the defaults. Prints Markdown; ``--json`` keeps every figure.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from suites import KITTI_REAL, shared_data_dir

from pipeline.config import build_job, read_config_file
from pipeline.files import (
    COMPLETION_ALTERNATIVE_FILE,
    COMPLETION_LABELS_FILE,
    COMPLETION_PROBABILITY_FILE,
    CONFIG_FILE,
    SHAPE_COLUMN_FILE,
    SHAPE_HEIGHT_FILE,
    VIEW_CLASSES_FILE,
    VIEW_FRAMED_FILE,
    VIEW_PROBS_FILE,
)
from pipeline.frame_arrays import (
    COMPLETION_ALTERNATIVE,
    COMPLETION_LABELS,
    COMPLETION_PROBABILITY,
    SHAPE_COLUMN,
    SHAPE_HEIGHT,
    VIEW_FRAMED,
    read_frame_arrays,
    view_top_arrays,
)
from splatlabel.classes import CLASS_SETS, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.eval.confusion import evaluate_set
from splatlabel.eval.points import PointEvalConfig, frame_domains, gather_points, labelled_frames
from splatlabel.eval.predictions import read_point_predictions
from splatlabel.eval.selective import iou_risk_curves, rank_points
from splatlabel.eval.tables import markdown_table
from splatlabel.eval.verdicts import HYBRID  # folder and run name of the no-Gaussians baseline
from splatlabel.extract.completion import BELOW_ONE, Completion, CompletionConfig
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT
from splatlabel.extract.fusion import fuse
from splatlabel.extract.points import gaussian_keeps, rank_hidden
from splatlabel.extract.shapes import ShapeEvidence, ShapeFindings, apply_shapes, find_shapes
from splatlabel.extract.views import ViewPosterior
from splatlabel.extract.writers import GAUSSIAN_PROBS_COLUMN, MOVING_SHARE_COLUMN, PARQUET_DIR

DEFAULT_SCALE = DEFAULT_EXTRACT.completion.confidence_scale  # the scale the runs were written at
DEFAULT_WEIGHT = DEFAULT_EXTRACT.fusion.gaussian_weight  # the fusion weight they were written at
SCALES = (0.3, 0.4, 0.5, 0.6, 0.7)  # the scale's candidates in each fold
WEIGHTS = (0.3, 0.4, 0.5, 0.6, 0.7, 1.0)  # the fusion weight's candidates (1 = Gaussians alone)
CLASS_SET = "semantickitti19"  # the class set of the targets
SPLATLABEL_PREFIX = "splatlabel seed "  # run names of SplatLabel's seeds
STORE_PREFIX = "store-seed"
FIGURES = ("augrc_all", "miou_all", "augrc_camera", "miou_camera")  # scored per run and fold


def scores(gt: np.ndarray, pred: np.ndarray, confidence: np.ndarray) -> tuple[float, float]:
    """(class-averaged AUGRC x 100, mIoU x 100) of class-set indices gt, pred [M]."""
    class_set = CLASS_SETS[CLASS_SET]
    curves = iou_risk_curves(gt, pred, rank_points(confidence), class_set.num_classes)
    miou = 100.0 * evaluate_set(gt, pred, class_set).miou if gt.size else float("nan")
    return curves.augrc, miou


def point_figures(gt: np.ndarray, pred: np.ndarray, confidence: np.ndarray,
                  camera: np.ndarray) -> dict[str, float]:
    """The FIGURES of class-set indices gt, pred [M] ranked by confidence [M], over all points
    and over the camera domain camera (bool [M])."""
    augrc_all, miou_all = scores(gt, pred, confidence)
    augrc_camera, miou_camera = scores(gt[camera], pred[camera], confidence[camera])
    return dict(zip(FIGURES, (augrc_all, miou_all, augrc_camera, miou_camera), strict=True))


ShapeParams = tuple[float, float, float]  # (column_share_min, vehicle_min_height_m, scale)
SHAPES = DEFAULT_EXTRACT.shapes
DEFAULT_SHAPES: ShapeParams = (SHAPES.column_share_min, SHAPES.vehicle_min_height_m,
                               SHAPES.confidence_scale)
COLUMN_SHARES = (0.35, 0.45, 0.55)  # the trunk's column share candidates
VEHICLE_HEIGHTS = (1.0, 1.1, 1.2, 1.3, 1.4, 1.5)  # the vehicle height candidates, metres
SHAPE_SCALES = (0.1, 0.3, 0.5)  # the relabelled points' confidence scale candidates


def shape_config(params: ShapeParams):
    """The default ShapeConfig with the three refitted thresholds `params`."""
    share, height, scale = params
    return replace(SHAPES, column_share_min=share, vehicle_min_height_m=height,
                   confidence_scale=scale)


@dataclass
class FrameInputs:
    """One labelled frame of a SplatLabel store, over all its points: what rebuilds its labels."""

    points: np.ndarray  # float32 [N, 3] the scan, LiDAR coordinates
    keep: np.ndarray  # bool [N] the points with ground truth (their order is the evaluation's)
    gaussian: np.ndarray  # float32 [N, K19] the Gaussians' vote
    posterior: ViewPosterior  # the views' top classes
    completion: Completion  # the geometry's class and probability
    evidence: ShapeEvidence  # heights and column shares
    written: tuple[np.ndarray, np.ndarray]  # (class index, confidence) [N] as written
    moving: np.ndarray | None = None  # float32 [N] the moving Gaussians' vote share; None: the
    # run's motion guard was off
    guard: CompletionConfig = DEFAULT_EXTRACT.completion  # the run's completion settings (the
    # motion guard's thresholds, as the job applied them)
    fused: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # weight
    # -> (class, confidence) of the seen points, computed once per weight
    findings: dict[float, ShapeFindings] = field(default_factory=dict)  # weight -> findings

    def fused_labels(self, weight: float) -> tuple[np.ndarray, np.ndarray]:
        """(class, confidence) of the points a view saw, with the fusion at `weight`."""
        if weight not in self.fused:
            seen = self.posterior.classes[:, 0] >= 0
            fused = fuse(self.gaussian[seen], self.posterior.classes[seen],
                         self.posterior.probs[seen],
                         replace(DEFAULT_EXTRACT.fusion, gaussian_weight=weight))
            self.fused[weight] = (fused.argmax(axis=1), fused.max(axis=1))
        return self.fused[weight]

    def before_shapes(self, weight: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """(class, confidence) [N] from the fusion at `weight` and the completion at `scale`;
        points that neither labels keep the Gaussians' class (their vote's argmax, as the job
        gave it before the shape checks) and the written confidence, but the hidden ones, which
        rank at `scale` x the vote's top probability (as the job ranked them)."""
        index, confidence = self.written[0].copy(), self.written[1].copy()
        voted = ~np.all(self.gaussian == 0, axis=1)  # no informed Gaussian: nothing was voted
        index[voted] = self.gaussian[voted].argmax(axis=1)
        seen = self.posterior.classes[:, 0] >= 0
        index[seen], confidence[seen] = self.fused_labels(weight)
        # the unseen points where the job kept the Gaussians' class, by the run's settings
        keep = gaussian_keeps(self.gaussian, self.moving, self.completion, self.posterior,
                              self.evidence, self.guard)
        self.completion.apply(index, confidence, self.posterior.labels, scale, keep)
        rank_hidden(confidence, self.gaussian, self.posterior,
                    replace(self.guard, confidence_scale=scale))
        return index, confidence

    def labels(self, weight: float, scale: float,
               shapes: ShapeParams) -> tuple[np.ndarray, np.ndarray]:
        """(class, confidence) of the kept points with the shape checks at `shapes`; the
        checks' findings (the clusters) depend on the weight only and are kept per weight."""
        index, confidence = self.before_shapes(weight, scale)
        if weight not in self.findings:
            self.findings[weight] = find_shapes(index, self.points, self.evidence, SHAPES,
                                                self.posterior, self.completion)
        apply_shapes(index, confidence, self.findings[weight], shape_config(shapes))
        return index[self.keep], confidence[self.keep]


@dataclass
class ScoredRun:
    """One labeller run on one sequence, with what the constants change marked.

    All arrays cover the sequence's labelled points in the class set, in evaluation order."""

    gt: np.ndarray  # int64 [M] ground-truth class (the class set's indices)
    pred: np.ndarray  # int64 [M] written class (-1: not labelled)
    confidence: np.ndarray  # float32 [M] written confidence
    camera: np.ndarray  # bool [M] the evaluator's camera domain
    completed: np.ndarray  # bool [M] labelled by the completion (no view saw the point)
    completion_probability: np.ndarray  # float32 [M] the classifier's probability there
    frames: list[FrameInputs] | None = None  # SplatLabel: every labelled frame; None: no
    # fusion and no shape checks (views+completion)

    def labels(self, weight: float, scale: float,
               shapes: ShapeParams = DEFAULT_SHAPES) -> tuple[np.ndarray, np.ndarray]:
        """(pred, confidence) [M] with the fusion at `weight`, the completion at `scale` and
        the shape checks at `shapes` (the last two only where the run has them)."""
        if self.frames is not None:
            parts = [frame.labels(weight, scale, shapes) for frame in self.frames]
            pred = CLASS_SETS[CLASS_SET].map_indices(np.concatenate([p for p, _ in parts]))
            return pred, np.concatenate([c for _, c in parts])
        pred, confidence = self.pred.copy(), self.confidence.copy()
        confidence[self.completed] = scale * np.minimum(
            self.completion_probability[self.completed], BELOW_ONE)
        return pred, confidence

    def augrc(self, weight: float, scale: float, shapes: ShapeParams = DEFAULT_SHAPES) -> float:
        return scores(self.gt, *self.labels(weight, scale, shapes))[0]

    def figures(self, weight: float, scale: float,
                shapes: ShapeParams = DEFAULT_SHAPES) -> dict[str, float]:
        """The four FIGURES at (weight, scale, shapes)."""
        return point_figures(self.gt, *self.labels(weight, scale, shapes), self.camera)

    def mismatches(self) -> int:
        """Points whose rebuilt label or confidence at the defaults differs from the written."""
        pred, confidence = self.labels(DEFAULT_WEIGHT, DEFAULT_SCALE)
        return int(np.count_nonzero((pred != self.pred) | ~np.isclose(confidence,
                                                                       self.confidence)))


def views_unit(store: Path, seq) -> Path:
    """The store's one views unit (one chunk: the suite's sequences are one chunk long)."""
    units = sorted((store / "work" / seq.path.name / "views").glob("*/"))
    if len(units) != 1:
        raise SystemExit(f"{store}: expected one views unit (one chunk), found {len(units)}")
    return units[0]


def store_frames(store: Path, seq, frames: list[int]) -> list[FrameInputs]:
    """Every labelled frame's FrameInputs from the views unit's files, the Parquet tables'
    Gaussian vote and the written labels."""
    unit = views_unit(store, seq)
    lengths = {i: seq.num_points(i) for i in frames}
    classes_kind, probs_kind = view_top_arrays(DEFAULT_EXTRACT.fusion.top_k)
    read = {name: read_frame_arrays(unit / file, str(unit / file), kind, lengths)
            for name, file, kind in (("classes", VIEW_CLASSES_FILE, classes_kind),
                                     ("probs", VIEW_PROBS_FILE, probs_kind),
                                     ("geometry", COMPLETION_LABELS_FILE, COMPLETION_LABELS),
                                     ("probability", COMPLETION_PROBABILITY_FILE,
                                      COMPLETION_PROBABILITY),
                                     ("alternative", COMPLETION_ALTERNATIVE_FILE,
                                      COMPLETION_ALTERNATIVE),
                                     ("height", SHAPE_HEIGHT_FILE, SHAPE_HEIGHT),
                                     ("column", SHAPE_COLUMN_FILE, SHAPE_COLUMN))}
    # a unit written before the views recorded their framing holds no flags: none is hidden
    framed = (read_frame_arrays(unit / VIEW_FRAMED_FILE, str(unit / VIEW_FRAMED_FILE),
                                VIEW_FRAMED, lengths)
              if (unit / VIEW_FRAMED_FILE).is_file() else None)
    pred_dir = store / "sequences" / seq.path.name
    tables = pred_dir / PARQUET_DIR / "points"
    guard = build_job(read_config_file(
        str(store / "work" / seq.path.name / CONFIG_FILE))).extract.completion
    out = []
    for i in frames:
        path = tables / f"{seq.frame_ids[i]}.parquet"
        guarded = MOVING_SHARE_COLUMN in pq.read_schema(path).names
        table = pq.read_table(path, columns=[GAUSSIAN_PROBS_COLUMN,
                                             *([MOVING_SHARE_COLUMN] if guarded else [])])
        gaussian = np.asarray(table[GAUSSIAN_PROBS_COLUMN].combine_chunks().flatten(),
                              dtype=np.float32)
        moving = np.asarray(table[MOVING_SHARE_COLUMN], dtype=np.float32) if guarded else None
        written = read_point_predictions(pred_dir, seq.frame_ids[i], lengths[i])
        out.append(FrameInputs(
            np.asarray(seq.scan(i))[:, :3], raw_to_index(seq.semantic(i)) >= 0,
            gaussian.reshape(lengths[i], -1),
            ViewPosterior(read["classes"][i].astype(np.int64),
                          read["probs"][i].astype(np.float32),
                          None if framed is None else framed[i].astype(bool)),
            Completion(read["geometry"][i], read["probability"][i].astype(np.float32),
                       read["alternative"][i]),
            ShapeEvidence(read["height"][i].astype(np.float32),
                          read["column"][i].astype(np.float32)),
            (written.index.copy(), written.confidence.copy()), moving, guard=guard))
    return out


def scene_runs(scene_dir: Path, seq) -> dict[str, ScoredRun]:
    """Run name -> scored run, for SplatLabel's seeds and views+completion on one sequence."""
    frames = labelled_frames(seq)
    masks = frame_domains(seq, frames, PointEvalConfig())
    runs = {}
    for store in sorted(scene_dir.glob(f"{STORE_PREFIX}*")):
        pred_dir = store / "sequences" / seq.path.name
        if (pred_dir / "predictions").is_dir():
            points = gather_points(seq, pred_dir, frames, masks=masks)
            name = f"{SPLATLABEL_PREFIX}{store.name.removeprefix(STORE_PREFIX)}"
            nothing = np.zeros(points.gt19.size, dtype=bool)
            runs[name] = ScoredRun(points.gt19, points.pred19, points.confidence,
                                   points.domains["camera"], nothing,
                                   nothing.astype(np.float32), store_frames(store, seq, frames))
    voting = gather_points(seq, scene_dir / "voting", frames, masks=masks)
    hybrid = gather_points(seq, scene_dir / HYBRID, frames, masks=masks)
    completed = (voting.pred19 < 0) & (hybrid.pred19 >= 0)
    # the written confidence is scale x probability (below one) on the completed points (x the
    # shape checks' scale where they relabelled one: folded into the probability, as written)
    probability = np.where(completed, hybrid.confidence / DEFAULT_SCALE, 0).astype(np.float32)
    runs[HYBRID] = ScoredRun(hybrid.gt19, hybrid.pred19, hybrid.confidence,
                             hybrid.domains["camera"], completed, probability)
    for name, run in runs.items():
        print(f"[loso] {seq.path.name} {name}: {run.mismatches()} points differ from the "
              "written labels at the defaults", file=sys.stderr, flush=True)
    return runs


def candidates(run: ScoredRun, weights: tuple[float, ...],
               scales: tuple[float, ...]) -> dict[tuple[float, float], float]:
    """(weight, scale) -> AUGRC(all) with the checks at their defaults; a run without fusion
    varies only in scale."""
    grid = weights if run.frames is not None else (DEFAULT_WEIGHT,)
    return {(w, c): run.augrc(w, c) for w in grid for c in scales}


def shape_candidates(run: ScoredRun, pair: tuple[float, float]
                     ) -> dict[ShapeParams, float]:
    """ShapeParams -> AUGRC(all) at the (weight, scale) `pair`; empty for a run without
    checks."""
    if run.frames is None:
        return {}
    return {params: run.augrc(*pair, params) for params in
            itertools.product(COLUMN_SHARES, VEHICLE_HEIGHTS, SHAPE_SCALES)}


def choosers(augrc: dict[str, dict[str, dict]], held_out: str, name: str) -> list[str]:
    """The runs whose figures choose for `name`: SplatLabel's seeds for a seed, the run itself
    otherwise."""
    if name.startswith(SPLATLABEL_PREFIX):
        return [n for n in augrc[held_out] if n.startswith(SPLATLABEL_PREFIX)]
    return [name]


def lowest_mean(values: list[dict], default: tuple) -> tuple:
    """The key with the lowest mean over `values` (dicts of one key set); ties: the nearest
    to `default`."""
    return min(values[0], key=lambda key: (statistics.fmean(v[key] for v in values),
                                           *(abs(k - d) for k, d in zip(key, default,
                                                                        strict=True))))


def fold_choice(augrc: dict[str, dict[str, dict]], held_out: str, name: str) -> tuple:
    """The (weight, scale) with the lowest mean AUGRC(all) over the other sequences."""
    values = [augrc[s][n] for s in augrc if s != held_out
              for n in choosers(augrc, held_out, name) if n in augrc[s]]
    return lowest_mean(values, (DEFAULT_WEIGHT, DEFAULT_SCALE))


def shape_choice(runs: dict[str, dict[str, ScoredRun]], augrc: dict[str, dict[str, dict]],
                 held_out: str, name: str, pair: tuple[float, float],
                 cache: dict) -> ShapeParams | None:
    """The ShapeParams with the lowest mean AUGRC(all) over the other sequences at `pair`;
    None for a run without checks. `cache` keeps each (sequence, run, pair)'s grid."""
    if runs[held_out][name].frames is None:
        return None
    values = []
    for scene in runs:
        for chooser in choosers(augrc, held_out, name):
            if scene != held_out and chooser in runs[scene]:
                key = (scene, chooser, pair)
                if key not in cache:
                    cache[key] = shape_candidates(runs[scene][chooser], pair)
                values.append(cache[key])
    return lowest_mean(values, DEFAULT_SHAPES)


def loso(runs: dict[str, dict[str, ScoredRun]], augrc: dict[str, dict[str, dict]]) -> dict:
    """Per held-out sequence and run: the constants chosen on the others, and its FIGURES in
    sample (defaults) and held out (the fold's constants)."""
    folds, cache = {}, {}
    for scene, scene_runs_ in runs.items():
        folds[scene] = {}
        for name, run in scene_runs_.items():
            weight, scale = fold_choice(augrc, scene, name)
            shapes = shape_choice(runs, augrc, scene, name, (weight, scale), cache)
            folds[scene][name] = {
                "weight": weight if run.frames is not None else None, "scale": scale,
                "shapes": shapes, "in_sample": run.figures(DEFAULT_WEIGHT, DEFAULT_SCALE),
                "loso": run.figures(weight, scale, shapes or DEFAULT_SHAPES)}
    return folds


def run_names(folds: dict) -> list[str]:
    return list(dict.fromkeys(n for fold in folds.values() for n in fold))


def mean_figures(folds: dict, name: str, kind: str) -> dict[str, float]:
    """A run's FIGURES (`kind`: in_sample or loso) averaged over the folds that scored it."""
    entries = [fold[name][kind] for fold in folds.values() if name in fold]
    return {f: statistics.fmean(e[f] for e in entries) for f in FIGURES}


def markdown(folds: dict) -> str:
    """Per held-out sequence: the constants chosen on the others and each run's AUGRC(all) and
    camera-domain mIoU in sample / held out; then the means of all four figures."""
    names = run_names(folds)
    main = next((n for n in names if n.startswith(SPLATLABEL_PREFIX)), names[0])
    rows = []
    for scene, fold in folds.items():
        chosen = fold.get(main, {})
        shapes = chosen.get("shapes")
        rows.append([scene, f"{chosen.get('weight') or '–'}", f"{chosen.get('scale', '–')}",
                     " / ".join(f"{v:g}" for v in shapes) if shapes else "–",
                     *(pair(fold.get(n), f) for n in names
                       for f in ("augrc_all", "miou_camera"))])
    header = ["held-out sequence", "w chosen", "scale chosen",
              "shapes chosen (column share / vehicle height / scale)",
              *(f"{n}: {f} in sample / LOSO" for n in names for f in ("AUGRC all",
                                                                      "mIoU camera"))]
    means = [[n, *(f"{mean_figures(folds, n, 'in_sample')[f]:.2f} / "
                   f"{mean_figures(folds, n, 'loso')[f]:.2f}" for f in FIGURES)] for n in names]
    return "\n\n".join([markdown_table(header, rows), markdown_table(
        ["mean over the sequences", "AUGRC all", "mIoU all", "AUGRC camera", "mIoU camera"],
        means)])


def pair(entry: dict | None, figure: str) -> str:
    if entry is None:
        return "–"
    return f"{entry['in_sample'][figure]:.2f} / {entry['loso'][figure]:.2f}"


def parse_floats(text: str, default: float) -> tuple[float, ...]:
    return tuple(sorted({float(c) for c in text.split(",")} | {default}))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("--weights", default=",".join(f"{c:g}" for c in WEIGHTS),
                   help="comma list of candidate fusion weights")
    p.add_argument("--scales", default=",".join(f"{c:g}" for c in SCALES),
                   help="comma list of candidate confidence scales")
    args = p.parse_args(argv)
    weights = parse_floats(args.weights, DEFAULT_WEIGHT)
    scales = parse_floats(args.scales, DEFAULT_SCALE)
    runs, augrc = {}, {}
    for spec in KITTI_REAL.scenes:
        if (args.work / spec.name / HYBRID).is_dir():
            seq = open_sequence(shared_data_dir() / spec.shared)
            runs[spec.name] = scene_runs(args.work / spec.name, seq)
            augrc[spec.name] = {n: candidates(r, weights, scales)
                                for n, r in runs[spec.name].items()}
            print(f"[loso] {spec.name}: {len(runs[spec.name])} runs scored", file=sys.stderr,
                  flush=True)
    if len(runs) < 2:
        raise SystemExit(f"{args.work}: LOSO needs two scored sequences, found {len(runs)}")
    folds = loso(runs, augrc)
    print(markdown(folds))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        flat = {s: {n: {f"{w:g},{c:g}": v for (w, c), v in grid.items()}
                    for n, grid in by_run.items()} for s, by_run in augrc.items()}
        args.json.write_text(json.dumps({
            "default_weight": DEFAULT_WEIGHT, "default_scale": DEFAULT_SCALE,
            "default_shapes": DEFAULT_SHAPES, "column_shares": COLUMN_SHARES,
            "vehicle_heights": VEHICLE_HEIGHTS, "shape_scales": SHAPE_SCALES,
            "weights": weights, "scales": scales, "augrc_all": flat, "folds": folds}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
