"""Point-label evaluation of one prediction directory against a sequence's ground truth.

The evaluated set is every point, over all evaluated frames together, whose ground truth is
labelled (learning id ≠ 0); coverage and recall are fractions of it (of its domain subset for the
domain figures). IoU conventions: :mod:`splatlabel.eval.confusion`; ranking, recall selection and
AUGRC: :mod:`splatlabel.eval.selective`; domains: :mod:`splatlabel.eval.domains`. A domain's
``recall`` is the share of the evaluated points inside it, and its AUGRC ranks only its points.
All figures in the JSON are percentages; AUGRC is x 100.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from splatlabel.classes import CLASS_SETS, ClassSet, is_moving_raw, raw_to_index
from splatlabel.errors import DataError
from splatlabel.eval.confusion import IoUResult, confusion_matrix, iou_from_confusion
from splatlabel.eval.domains import DOMAINS, DomainConfig, domain_masks
from splatlabel.eval.predictions import read_point_predictions
from splatlabel.eval.selective import (
    Ranking,
    accepted_count,
    iou_risk_curves,
    pointwise_risk_curve,
    rank_points,
)

PERCENT = 100.0
DEFAULT_RECALLS = (65.3, 47.32)  # the operating points of LeAP and UniLiPs (paper, Sec. IV)
POINT_SETS = ("semantickitti19", "merged11", "categories6")
MOVING_DOMAIN = "moving"  # the points the ground truth calls moving objects (raw ids 252-259)
LABEL_DOMAINS: tuple[str, ...] = (MOVING_DOMAIN,)  # domains the ground truth defines
ALL_DOMAINS: tuple[str, ...] = (*DOMAINS, *LABEL_DOMAINS)


@dataclass(frozen=True)
class PointEvalConfig:
    """What `evaluate_points` computes."""

    recalls: tuple[float, ...] = DEFAULT_RECALLS  # recall levels in percent
    class_sets: tuple[str, ...] = POINT_SETS  # keys of splatlabel.classes.CLASS_SETS
    with_domains: bool = True  # compute the camera / unoccluded domains (needs poses and cameras)
    domain: DomainConfig = field(default_factory=DomainConfig)  # how domains are computed
    curve_points: int = 400  # vertices of the thinned risk–coverage curves kept in the JSON


@dataclass
class EvaluatedPoints:
    """The evaluated points of a sequence, concatenated over frames."""

    gt19: np.ndarray  # int64 [M] ground-truth class indices 0..18
    pred19: np.ndarray  # int64 [M] predicted class indices, -1 = not labelled
    confidence: np.ndarray  # float32 [M], NaN = not labelled
    frame: np.ndarray  # int32 [M] frame position of each point
    domains: dict[str, np.ndarray]  # domain name -> bool [M]
    frames: list[int]  # evaluated frame positions


def labelled_frames(seq) -> list[int]:
    """Positions of the frames that have a ground-truth label file."""
    folder = seq.path / "labels"
    return [i for i, f in enumerate(seq.frame_ids) if (folder / f"{f}.label").is_file()]


def gather_points(seq, pred_dir: str | Path, frames: list[int] | None = None,
                  cfg: PointEvalConfig = PointEvalConfig(),
                  masks: dict[str, list[np.ndarray]] | None = None) -> EvaluatedPoints:
    """Read ground truth and predictions of `frames` (default: all labelled frames).

    masks: the domains of `frames` as returned by :func:`frame_domains` (computed when None; pass
    them to evaluate several labellers of one sequence without recomputing them).
    """
    frames = evaluation_frames(seq, frames)
    masks = frame_domains(seq, frames, cfg) if masks is None else masks
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("gt", "pred", "conf", "frame",
                                                           *ALL_DOMAINS)}
    for n, i in enumerate(frames):
        raw = seq.semantic(i)
        gt = raw_to_index(raw)
        pred = read_point_predictions(pred_dir, seq.frame_ids[i], gt.size)
        keep = gt >= 0
        parts["gt"].append(gt[keep])
        parts["pred"].append(pred.index[keep])
        parts["conf"].append(pred.confidence[keep])
        parts["frame"].append(np.full(int(keep.sum()), i, dtype=np.int32))
        for name in DOMAINS:
            parts[name].append(masks[name][n][keep])
        parts[MOVING_DOMAIN].append(is_moving_raw(raw)[keep])
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return EvaluatedPoints(cat["gt"], cat["pred"], cat["conf"], cat["frame"],
                           {name: cat[name] for name in ALL_DOMAINS}, frames)


def evaluation_frames(seq, frames: list[int] | None) -> list[int]:
    """The given frame positions, or every labelled frame; DataError when there is none."""
    frames = labelled_frames(seq) if frames is None else list(frames)
    if not frames:
        raise DataError(seq.path / "labels", "no ground-truth label file to evaluate against")
    return frames


def frame_domains(seq, frames: list[int], cfg: PointEvalConfig) -> dict[str, list[np.ndarray]]:
    """Per domain, per frame, bool [N_i] (camera domains empty without cameras or when disabled)."""
    if cfg.with_domains and seq.cameras:
        return domain_masks(seq, frames, cfg.domain)
    sizes = [seq.num_points(i) for i in frames]
    full = [np.ones(n, dtype=bool) for n in sizes]
    empty = [np.zeros(n, dtype=bool) for n in sizes]
    return {"all": full, **{name: empty for name in DOMAINS if name != "all"}}


def recall_key(recall_percent: float) -> str:
    """JSON key of a recall level: 65.3 -> "65.3", 47.32 -> "47.32"."""
    return f"{recall_percent:g}"


def _iou_json(result) -> dict:
    return {c: PERCENT * float(v) for c, v in zip(result.classes, result.iou, strict=True)}


def _set_iou(gt: np.ndarray, pred: np.ndarray, class_set: ClassSet) -> IoUResult:
    """IoU of indices already mapped into `class_set` (gt, pred: int [M], -1 = none)."""
    return iou_from_confusion(confusion_matrix(gt, pred, class_set.num_classes), class_set.classes)


def _at_recall(gt: np.ndarray, pred: np.ndarray, ranking: Ranking, recall: float,
               class_set: ClassSet) -> dict:
    count = accepted_count(ranking, recall / PERCENT)
    chosen = ranking.order[:count]
    result = _set_iou(gt[chosen], pred[chosen], class_set)
    return {"recall": PERCENT * count / max(ranking.num_points, 1), "num_points": count,
            "miou": PERCENT * result.miou, "miou_present": PERCENT * result.miou_present,
            "iou": _iou_json(result)}


def evaluate_set_selective(gt19: np.ndarray, pred19: np.ndarray, confidence: np.ndarray,
                           set_name: str, cfg: PointEvalConfig,
                           ranking: Ranking | None = None) -> dict:
    """Full-coverage IoU, AUGRC (class-averaged, per class, point-wise) and IoU at each recall.

    gt19: [N] ground-truth class indices 0..18; pred19: [N] predicted ones (-1 = not labelled);
    confidence: [N].
    ranking: :func:`rank_points` of `confidence`, reused when the set drops no point.
    """
    class_set = CLASS_SETS[set_name]
    gt, pred = class_set.map_indices(gt19), class_set.map_indices(pred19)
    keep = gt >= 0
    if ranking is None or not keep.all():
        gt, pred, confidence = gt[keep], pred[keep], confidence[keep]
        ranking = rank_points(confidence)
    full = _set_iou(gt, pred, class_set)
    selective = iou_risk_curves(gt, pred, ranking, class_set.num_classes)
    curve = selective.curve.thinned(cfg.curve_points)
    return {
        "miou": PERCENT * full.miou, "miou_present": PERCENT * full.miou_present,
        "iou": _iou_json(full), "augrc": selective.augrc,
        "augrc_per_class": {c: _finite_or_none(v) for c, v in
                            zip(class_set.classes, selective.per_class_augrc, strict=True)},
        "augrc_pointwise": pointwise_risk_curve(gt, pred, ranking).augrc,
        "labelled": PERCENT * float(np.mean(pred >= 0)) if pred.size else 0.0,
        "at_recall": {recall_key(r): _at_recall(gt, pred, ranking, r, class_set)
                      for r in cfg.recalls},
        "curve": {"coverage": curve.coverage.round(6).tolist(),
                  "risk": curve.risk.round(6).tolist()},
    }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def evaluate_points(points: EvaluatedPoints, cfg: PointEvalConfig = PointEvalConfig()) -> dict:
    """The evaluation JSON (docs/FORMATS.md, "Evaluation JSON") from gathered points."""
    total = int(points.gt19.size)
    ranking = rank_points(points.confidence)
    sets = {name: evaluate_set_selective(points.gt19, points.pred19, points.confidence, name, cfg,
                                         ranking) for name in cfg.class_sets}
    domains = {}
    for name in ALL_DOMAINS:
        inside = points.domains[name]
        entry = {"recall": PERCENT * float(inside.mean()) if total else 0.0,
                 "num_points": int(inside.sum())}
        if inside.any():
            domain_ranking = rank_points(points.confidence[inside])
            for set_name in cfg.class_sets:
                scores = sets[set_name] if name == "all" else evaluate_set_selective(
                    points.gt19[inside], points.pred19[inside], points.confidence[inside],
                    set_name, cfg, domain_ranking)
                suffix = "" if set_name == "semantickitti19" else f"_{set_name}"
                entry[f"augrc{suffix}"] = scores["augrc"]
                entry[f"miou{suffix}"] = scores["miou"]
                entry[f"miou_present{suffix}"] = scores["miou_present"]
                if not suffix:
                    entry["accuracy"] = PERCENT * float(np.mean(
                        points.gt19[inside] == points.pred19[inside]))
                    entry["augrc_per_class"] = scores["augrc_per_class"]
                    entry["augrc_pointwise"] = scores["augrc_pointwise"]
        domains[name] = entry
    return {"num_points": total, "frames": len(points.frames), "sets": sets, "domains": domains}
