"""Selective classification: recall selection, risk–coverage curves and AUGRC.

Conventions (Traub et al. 2024 / fd-shifts; docs/FORMATS.md, evaluation JSON):

* Points are ranked by confidence, most confident first, over the whole evaluated set (all frames
  of the sequence at once). Unlabelled points (confidence NaN or < 0) rank last, as one tie group;
  once accepted they count as predicted "none" (a false negative of their ground-truth class, and
  wrong in the point-wise risk).
* **Ties are never split**: the curve has one point per distinct confidence value, after its whole
  tie group is accepted, plus the point (coverage 0, risk 0). The area is the trapezoid rule over
  this exact curve (no coverage grid).
* **Recall selection** accepts the largest set of whole tie groups whose size does not exceed
  ``floor(r * M)`` (rounding **down**: the achieved recall never exceeds the requested one and is
  reported beside every figure).
* **Generalized risk** at coverage c is (errors among accepted) / M. The class-averaged variant of
  the paper uses ``(1 - mIoU_c) * c``, where mIoU_c averages IoU over the classes whose union
  (TP + FP + FN) among the accepted points is non-empty, so a perfect labeller scores 0;
  per-class risk is ``(1 - IoU_k,c) * c`` (0 while class k's union is still empty; the class's
  AUGRC is NaN when it never occurs at all). AUGRC = area x 100, bounded by 50.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Areas are reported x 100, as percentages.
PERCENT = 100.0
# Tolerance when turning a recall fraction into a point count (0.653 * 1000 must give 653).
RECALL_COUNT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Ranking:
    """Points in acceptance order and the whole-tie-group acceptance counts."""

    order: np.ndarray  # int64 [M] point indices, most confident first (stable for equal values)
    group_ends: np.ndarray  # int64 [B] accepted count after each tie group; increasing, last = M

    @property
    def num_points(self) -> int:
        return int(self.order.size)


def ranking_key(confidence: np.ndarray) -> np.ndarray:
    """float64 [M] sort key: the confidence [M], with unlabelled points (NaN, < 0) at -inf."""
    key = np.asarray(confidence, dtype=np.float64).copy()
    key[~(key >= 0)] = -np.inf
    return key


def rank_points(confidence: np.ndarray) -> Ranking:
    """Rank points by confidence [M] (higher first); equal values form one tie group."""
    key = ranking_key(confidence)
    # the order inside a tie group never matters (groups are accepted whole): no stable sort
    order = np.argsort(-key)
    ordered = key[order]
    if ordered.size == 0:
        return Ranking(order, np.zeros(0, dtype=np.int64))
    changes = np.flatnonzero(ordered[1:] != ordered[:-1]) + 1
    ends = np.concatenate([changes, [ordered.size]]).astype(np.int64)
    return Ranking(order.astype(np.int64), ends)


def accepted_count(ranking: Ranking, recall: float) -> int:
    """Points accepted at recall fraction `recall` in [0, 1]: whole tie groups, rounded down."""
    if not 0.0 <= recall <= 1.0:
        raise ValueError(f"recall {recall} is not a fraction in [0, 1]")
    target = math.floor(recall * ranking.num_points + RECALL_COUNT_TOLERANCE)
    fitting = ranking.group_ends[ranking.group_ends <= target]
    return int(fitting[-1]) if fitting.size else 0


def select_at_recall(ranking: Ranking, recall: float) -> np.ndarray:
    """bool [M]: the points accepted at `recall` (see :func:`accepted_count`)."""
    mask = np.zeros(ranking.num_points, dtype=bool)
    mask[ranking.order[: accepted_count(ranking, recall)]] = True
    return mask


@dataclass(frozen=True)
class RiskCoverageCurve:
    """A generalized risk–coverage curve starting at (0, 0)."""

    coverage: np.ndarray  # float64 [B+1] accepted fraction, 0 then one value per tie group
    risk: np.ndarray  # float64 [B+1] generalized risk at that coverage

    @property
    def augrc(self) -> float:
        """Area under the curve by the trapezoid rule, x 100."""
        return PERCENT * trapezoid(self.coverage, self.risk)

    def thinned(self, max_points: int) -> RiskCoverageCurve:
        """At most `max_points` vertices of the curve (for plots; the area is not recomputed)."""
        if self.coverage.size <= max_points:
            return self
        keep = np.unique(np.linspace(0, self.coverage.size - 1, max_points).round().astype(int))
        return RiskCoverageCurve(self.coverage[keep], self.risk[keep])


def trapezoid(x: np.ndarray, y: np.ndarray) -> float:
    """Trapezoid-rule area under y [P] over x [P]."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) * 0.5))


def _counts_at_ends(mask_in_order: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """int64 [B]: how many of the first ends[j] ranked points have mask_in_order [M] set."""
    return np.cumsum(mask_in_order, dtype=np.int64)[ends - 1]


def _curve(ranking: Ranking, risk_at_ends: np.ndarray) -> RiskCoverageCurve:
    coverage = ranking.group_ends / max(ranking.num_points, 1)
    return RiskCoverageCurve(np.concatenate([[0.0], coverage]),
                             np.concatenate([[0.0], risk_at_ends]))


@dataclass(frozen=True)
class SelectiveResult:
    """Class-averaged and per-class generalized risk–coverage curves of one class set."""

    curve: RiskCoverageCurve  # (1 - mIoU_c) * c
    per_class_augrc: np.ndarray  # float64 [K] x 100; NaN for a class that never occurs

    @property
    def augrc(self) -> float:
        return self.curve.augrc


@dataclass(frozen=True)
class _CurveGrid:
    """The curve's coverage points and the trapezoid weights that make areas sums over points.

    For any risk values r_j on the points c_j (j = 0..B, c_0 = 0), the trapezoid area is
    sum_j r_j * h_j with h_j = (c_{j+1} - c_{j-1}) / 2 (one-sided at both ends); so a risk
    (1 - v) * c that is piecewise constant in v integrates with prefix sums of c_j * h_j.
    """

    coverage: np.ndarray  # float64 [B+1]
    prefix: np.ndarray  # float64 [B+2] prefix sums of coverage * h (prefix[0] = 0)
    point_of_rank: np.ndarray  # int64 [M] curve point (1..B) reached once a ranked point is in

    @classmethod
    def of(cls, ranking: Ranking) -> _CurveGrid:
        coverage = np.concatenate([[0.0], ranking.group_ends / max(ranking.num_points, 1)])
        padded = np.concatenate([[coverage[0]], coverage, [coverage[-1]]])
        weights = (padded[2:] - padded[:-2]) * 0.5
        prefix = np.concatenate([[0.0], np.cumsum(coverage * weights)])
        sizes = np.diff(np.concatenate([[0], ranking.group_ends]))
        point_of_rank = np.repeat(np.arange(1, coverage.size, dtype=np.int64), sizes)
        return cls(coverage, prefix, point_of_rank)

    def span(self, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
        """sum of coverage * h over curve points [start, stop); start, stop: int [M] -> [M]."""
        return self.prefix[stop] - self.prefix[start]


def _class_events(gt_ranked: np.ndarray, pred_ranked: np.ndarray, k: int,
                  grid: _CurveGrid) -> tuple[np.ndarray, np.ndarray]:
    """Curve points where class k's IoU changes (int64 [E]) and its IoU from there (float [E])."""
    involved = np.flatnonzero((gt_ranked == k) | (pred_ranked == k))
    is_gt, is_pred = gt_ranked[involved] == k, pred_ranked[involved] == k
    tp = np.cumsum(is_gt & is_pred)
    union = np.cumsum(is_gt) + np.cumsum(is_pred) - tp
    points = grid.point_of_rank[involved]
    last = np.concatenate([points[1:] != points[:-1], [True]]) if points.size else points
    return points[last], tp[last] / union[last]


def iou_risk_curves(gt: np.ndarray, pred: np.ndarray, ranking: Ranking,
                    num_classes: int) -> SelectiveResult:
    """Class-averaged IoU risk curve and per-class AUGRC, exact, in O(M) per class set.

    gt: int [M] class indices (every evaluated point labelled, >= 0)
    pred: int [M] class indices, -1 = not labelled
    A class's IoU only changes at the tie groups holding its points, so the mean IoU is built
    from per-class change events and per-class areas from prefix sums (see :class:`_CurveGrid`).
    """
    gt_ranked = np.asarray(gt)[ranking.order]
    pred_ranked = np.asarray(pred)[ranking.order]
    grid = _CurveGrid.of(ranking)
    size = grid.coverage.size
    iou_change = np.zeros(size)
    classes_seen = np.zeros(size, dtype=np.int64)
    per_class = np.full(num_classes, np.nan)
    for k in range(num_classes):
        points, iou = _class_events(gt_ranked, pred_ranked, k, grid)
        if points.size == 0:
            continue
        iou_change[points] += np.diff(np.concatenate([[0.0], iou]))
        classes_seen[points[0]] += 1
        stops = np.concatenate([points[1:], [size]])
        area = grid.span(points[:1], np.array([size]))[0] - np.sum(iou * grid.span(points, stops))
        per_class[k] = PERCENT * area
    counted = np.cumsum(classes_seen)
    miou = np.where(counted > 0, np.cumsum(iou_change) / np.maximum(counted, 1), 1.0)
    return SelectiveResult(RiskCoverageCurve(grid.coverage, (1.0 - miou) * grid.coverage),
                           per_class)


def pointwise_risk_curve(gt: np.ndarray, pred: np.ndarray, ranking: Ranking) -> RiskCoverageCurve:
    """Classic generalized risk curve: wrong labels among accepted / M (gt, pred: int [M])."""
    wrong_ranked = (np.asarray(pred) != np.asarray(gt))[ranking.order]
    errors = _counts_at_ends(wrong_ranked, ranking.group_ends)
    return _curve(ranking, errors / max(ranking.num_points, 1))
