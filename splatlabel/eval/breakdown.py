"""Where a labeller's class-averaged AUGRC comes from (``benchmarks/augrc_breakdown.py``).

The class-averaged generalized risk at coverage c is (1 − mIoU_c)·c, and mIoU_c averages over every
class with a non-empty union among the accepted points. A class counts as soon as one accepted
point is predicted as it or belongs to it, so a few confidently wrong points of a rare class cost
a whole class's share of the mean, at every coverage from there on. Three views of that:

* **counterfactual AUGRCs**: the same labels ranked by an oracle (right labels first), and the
  same ranking with the labels made right inside or outside the camera domain; they say whether
  the ranking or the labels are the loss, and where the wrong labels lie;
* **1 − mIoU_c at a few coverages** (the risk curve divided by c);
* **the classes counted at a coverage**, with their TP / FP / FN among the accepted points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatlabel.eval.confusion import confusion_matrix, tp_fp_fn
from splatlabel.eval.points import EvaluatedPoints
from splatlabel.eval.selective import (
    RiskCoverageCurve,
    accepted_count,
    iou_risk_curves,
    rank_points,
)

COVERAGES = (0.05, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)  # where 1 − mIoU_c is reported


@dataclass(frozen=True)
class ClassCount:
    """One class among the accepted points."""

    index: int  # class index
    tp: int  # accepted points of the class labelled as it
    fp: int  # accepted points labelled as the class that belong to another
    fn: int  # accepted points of the class labelled otherwise (or not labelled)

    @property
    def iou(self) -> float:
        return self.tp / max(self.tp + self.fp + self.fn, 1)


def oracle_confidence(gt: np.ndarray, pred: np.ndarray, confidence: np.ndarray) -> np.ndarray:
    """float64 [M]: a ranking that accepts every right label (gt, pred [M]) before any wrong one,
    keeping the labeller's own order (confidence [M]) inside each of the two groups."""
    key = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=-1.0)
    order = np.argsort(np.argsort(key, kind="stable"), kind="stable") / max(key.size, 1)
    return (np.asarray(gt) == np.asarray(pred)) + order


def class_augrc(gt: np.ndarray, pred: np.ndarray, confidence: np.ndarray,
                num_classes: int) -> float:
    """Class-averaged AUGRC x 100 of labels pred [M] ranked by confidence [M] against gt [M]."""
    return iou_risk_curves(gt, pred, rank_points(confidence), num_classes).augrc


def counterfactuals(points: EvaluatedPoints, num_classes: int,
                    inside: str = "camera") -> dict[str, float]:
    """Class-averaged AUGRC x 100 of the labeller and of what-ifs (see the module docstring).

    inside: the domain (points.domains key) that splits the labels made right.
    """
    gt, pred, conf = points.gt19, points.pred19, points.confidence
    domain = points.domains[inside]
    return {
        "actual": class_augrc(gt, pred, conf, num_classes),
        "oracle ranking": class_augrc(gt, pred, oracle_confidence(gt, pred, conf), num_classes),
        f"labels right in {inside}": class_augrc(gt, np.where(domain, gt, pred), conf,
                                                 num_classes),
        f"labels right outside {inside}": class_augrc(gt, np.where(domain, pred, gt), conf,
                                                      num_classes),
    }


def miou_risk_at(curve: RiskCoverageCurve, coverages=COVERAGES) -> list[float]:
    """1 − mIoU_c at each coverage (the class-averaged risk divided by c, interpolated)."""
    return [float(np.interp(c, curve.coverage, curve.risk) / c) for c in coverages]


def classes_at_coverage(gt: np.ndarray, pred: np.ndarray, confidence: np.ndarray,
                        coverage: float, num_classes: int) -> list[ClassCount]:
    """The classes counted in mIoU_c at `coverage` (whole tie groups, as the metric accepts)."""
    ranking = rank_points(confidence)
    chosen = ranking.order[:accepted_count(ranking, coverage)]
    tp, fp, fn = tp_fp_fn(confusion_matrix(np.asarray(gt)[chosen], np.asarray(pred)[chosen],
                                           num_classes))
    return [ClassCount(k, int(tp[k]), int(fp[k]), int(fn[k]))
            for k in range(num_classes) if tp[k] + fp[k] + fn[k]]
