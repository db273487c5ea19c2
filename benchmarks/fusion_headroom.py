"""How much the Gaussians' vote can add inside the cameras: the fusion's headroom, measured.

    python benchmarks/fusion_headroom.py --work DIR/work [--json OUT] [--markdown OUT]

DIR is a `benchmarks/quality.py --suite kitti-real` run (its stores keep the per-point
distributions). Both experts of the fusion read the same 2D model: the Gaussians' k-NN vote and
the views' per-voxel posterior (`splatlabel.extract.fusion`). On the evaluator's camera domain,
before the shape checks (points no view saw there keep the pipeline's class: the Gaussians' where
a camera framed them, else the completion's; the same in every row), per sequence and SplatLabel
seed, the camera-domain mIoU-19 of:

* the views alone, the Gaussians alone, and their product at the pipeline's weight;
* a gate fitted leave-one-sequence-out: each class scores a · log p_g + b · log p_v + bias, with
  a and b linear in six features of the point (1, each expert's maximum and top-two margin,
  whether their classes agree), fitted by class-balanced cross-entropy on the ground truth of
  the six other sequences (both seeds), once without and once with a per-class bias;
* the oracle of the two: a point takes the Gaussians' class where it is right, else the views'.
  No rule that picks one of the two experts' classes per point can score above it.

The gap between the product and the oracle is what a better rule could still win; the learned
gates show how much of it the experts' own confidences predict on sequences they were not
fitted on.
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from loso import CLASS_SET, DEFAULT_SCALE, DEFAULT_WEIGHT, SPLATLABEL_PREFIX, ScoredRun, scene_runs
from suites import KITTI_REAL, shared_data_dir

from splatlabel.classes import CLASS_SETS
from splatlabel.data import open_sequence
from splatlabel.eval.confusion import evaluate_set
from splatlabel.eval.tables import markdown_table
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT
from splatlabel.extract.fusion import fuse, view_distribution

FIT_POINTS = 40_000  # seen points with ground truth drawn per run to fit a gate
FIT_ITERATIONS = 60  # L-BFGS iterations of a gate's fit
FIT_SEED = 0  # seeds the points drawn for the fit
ROWS = ("views alone", "Gaussians alone", "product (pipeline weight)", "gate (LOSO)",
        "gate + class bias (LOSO)", "oracle of the two")


@dataclass
class SeenPoints:
    """One run's camera-domain points, with what each rule needs."""

    gt: np.ndarray  # int64 [M] ground truth (class-set indices)
    base: np.ndarray  # int64 [M] the views' class where seen, else the pipeline's (as the job
    # labels the points no view saw)
    seen: np.ndarray  # bool [M] a view saw the point
    log_gaussian: np.ndarray  # float32 [S, K] log of the Gaussians' vote on the seen points
    log_views: np.ndarray  # float32 [S, K] log of the views' distribution there
    features: np.ndarray  # float32 [S, F] the gate's features
    product: np.ndarray  # int64 [S] the pipeline's fused class there


def gate_features(gaussian: np.ndarray, views: np.ndarray) -> np.ndarray:
    """float32 [S, 6]: 1, each expert's maximum and top-two margin, and their agreement."""
    top_g, top_v = np.sort(gaussian, axis=1), np.sort(views, axis=1)
    agree = gaussian.argmax(axis=1) == views.argmax(axis=1)
    return np.stack([np.ones(len(gaussian)), top_g[:, -1], top_v[:, -1],
                     top_g[:, -1] - top_g[:, -2], top_v[:, -1] - top_v[:, -2], agree],
                    axis=1).astype(np.float32)


def seen_points(run: ScoredRun) -> SeenPoints:
    """The camera-domain points of a SplatLabel run, before the shape checks."""
    gaussian, classes, probs, base = [], [], [], []
    for frame in run.frames:
        keep = frame.keep
        gaussian.append(frame.gaussian[keep])
        classes.append(frame.posterior.classes[keep])
        probs.append(frame.posterior.probs[keep])
        base.append(frame.before_shapes(0.0, DEFAULT_SCALE)[0][keep])  # w = 0: the views
    cam = run.camera
    gaussian, classes = np.concatenate(gaussian)[cam], np.concatenate(classes)[cam]
    probs = np.concatenate(probs)[cam]
    seen = classes[:, 0] >= 0
    return SeenPoints(run.gt[cam], np.concatenate(base)[cam], seen,
                      *experts(gaussian[seen], classes[seen], probs[seen]))


def experts(gaussian: np.ndarray, classes: np.ndarray, probs: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(log p_g, log p_v [S, K], gate features [S, F], the pipeline's fused class [S]) of seen
    points: the Gaussians' vote gaussian [S, K] and the views' top classes and probabilities
    classes, probs [S, k], both clipped as the fusion clips them."""
    fusion = DEFAULT_EXTRACT.fusion
    views = view_distribution(classes, probs, gaussian.shape[1])
    g = np.clip(gaussian, fusion.min_probability, 1.0)
    v = np.clip(views, fusion.min_probability, 1.0)
    product = fuse(gaussian, classes, probs, fusion).argmax(axis=1)
    return np.log(g), np.log(v), gate_features(g, v), product


def gate_scores(theta: torch.Tensor, bias: torch.Tensor, log_g: torch.Tensor,
                log_v: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
    """[S, K] class scores a · log p_g + b · log p_v + bias, (a, b) = features @ theta.T."""
    weights = features @ theta.T
    return weights[:, :1] * log_g + weights[:, 1:] * log_v + bias


def fit_gate(runs: list[SeenPoints], with_bias: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(theta [2, F], bias [K]) minimising the class-balanced cross-entropy over `runs`."""
    rng = np.random.default_rng(FIT_SEED)
    batches = []
    for r in runs:
        labelled = np.flatnonzero(r.gt[r.seen] >= 0)
        pick = rng.choice(labelled, min(FIT_POINTS, labelled.size), replace=False)
        batches.append(tuple(torch.from_numpy(a[pick]) for a in
                             (r.log_gaussian, r.log_views, r.features, r.gt[r.seen])))
    num_classes = runs[0].log_gaussian.shape[1]
    theta = torch.zeros(2, runs[0].features.shape[1])
    theta[:, 0] = torch.tensor([DEFAULT_WEIGHT, 1.0 - DEFAULT_WEIGHT])  # the pipeline's product
    theta.requires_grad_(True)
    bias = torch.zeros(num_classes, requires_grad=with_bias)
    opt = torch.optim.LBFGS([theta, bias] if with_bias else [theta], max_iter=FIT_ITERATIONS,
                            line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = torch.zeros(())
        for log_g, log_v, feats, gt in batches:
            counts = torch.bincount(gt, minlength=num_classes).float()
            weight = torch.where(counts > 0, 1.0 / counts.clamp(min=1.0), 0.0)
            loss = loss + torch.nn.functional.cross_entropy(
                gate_scores(theta, bias, log_g, log_v, feats), gt, weight=weight,
                reduction="sum") / (counts > 0).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return theta.detach(), bias.detach()


def camera_miou(points: SeenPoints, seen_labels: np.ndarray) -> float:
    """mIoU-19 x 100 of the camera domain with `seen_labels` on the seen points."""
    pred = points.base.copy()
    pred[points.seen] = seen_labels
    return 100.0 * evaluate_set(points.gt, pred, CLASS_SETS[CLASS_SET]).miou


def rule_labels(points: SeenPoints, theta: torch.Tensor, bias: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        scores = gate_scores(theta, bias, *(torch.from_numpy(a) for a in
                                            (points.log_gaussian, points.log_views,
                                             points.features)))
    return scores.argmax(dim=1).numpy()


def figures(points: SeenPoints, gates: dict[str, tuple[torch.Tensor, torch.Tensor]]
            ) -> dict[str, float]:
    """Camera-domain mIoU of every row of ROWS for one run."""
    gaussian = points.log_gaussian.argmax(axis=1)
    views = points.log_views.argmax(axis=1)
    gt_seen = points.gt[points.seen]
    oracle = np.where(gaussian == gt_seen, gaussian, views)
    labels = {ROWS[0]: views, ROWS[1]: gaussian, ROWS[2]: points.product, ROWS[5]: oracle}
    labels |= {name: rule_labels(points, *gate) for name, gate in gates.items()}
    return {row: camera_miou(points, labels[row]) for row in ROWS}


def headroom(runs: dict[str, dict[str, SeenPoints]]) -> dict[str, dict[str, dict[str, float]]]:
    """Sequence -> seed run -> row -> camera mIoU, the gates fitted without the sequence."""
    out = {}
    for scene in runs:
        train = [p for other, seeds in runs.items() if other != scene for p in seeds.values()]
        gates = {ROWS[3]: fit_gate(train, with_bias=False),
                 ROWS[4]: fit_gate(train, with_bias=True)}
        out[scene] = {name: figures(points, gates) for name, points in runs[scene].items()}
        print(f"[headroom] {scene}: " + ", ".join(
            f"{row} {statistics.fmean(f[row] for f in out[scene].values()):.2f}"
            for row in ROWS), flush=True)
    return out


def markdown(result: dict[str, dict[str, dict[str, float]]]) -> str:
    """Per sequence (mean over the seeds) and the mean over the sequences, one column a row."""
    per_scene = {scene: {row: statistics.fmean(f[row] for f in seeds.values()) for row in ROWS}
                 for scene, seeds in result.items()}
    rows = [[scene, *(f"{v[row]:.2f}" for row in ROWS)] for scene, v in per_scene.items()]
    rows.append(["mean", *(f"{statistics.fmean(v[row] for v in per_scene.values()):.2f}"
                           for row in ROWS)])
    return markdown_table(["sequence (camera-domain mIoU-19)", *ROWS], rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("--markdown", type=Path, help="write the table here")
    args = p.parse_args(argv)
    torch.manual_seed(FIT_SEED)
    runs = {}
    for spec in KITTI_REAL.scenes:
        seq = open_sequence(shared_data_dir() / spec.shared)
        runs[spec.name] = {name: seen_points(run) for name, run in
                           scene_runs(args.work / spec.name, seq).items()
                           if name.startswith(SPLATLABEL_PREFIX)}
    result = headroom(runs)
    table = markdown(result)
    print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    if args.markdown:
        args.markdown.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
