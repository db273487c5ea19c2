"""The error structure of 2D semantic sources at the LiDAR points their cameras see: the real
segmenter on real sequences beside the oracle's noise presets on real and synthetic scenes.

    python benchmarks/segmenter_errors.py --model FILE.tflite [--sequences DIR ...]
        [--presets realistic,kitti-calibrated] [--synthetic-frames 20] [--work DIR]
        [--out benchmarks/results/segmenter-errors] [--fit]

Sources and scenes:

* ``segmenter``: the real model (``--model``) on every real sequence (default: the seven shared
  SemanticKITTI sequences, all frames, both colour cameras);
* ``oracle-<preset>``: the oracle with each ``--presets`` noise preset on the same real sequences
  (its ground truth there is the projected LiDAR labels) and on the synthetic scenes of the
  ``standard`` benchmark suite (its presets and seeds, ``--synthetic-frames`` frames, generated
  under ``--work``).

Every source is asked for soft labels at most ``LABEL_WIDTH`` px wide (the baselines' resolution)
and read at the frame's visible labelled LiDAR points: inside the image, in front of the camera
and unoccluded, by the rule of :func:`splatlabel.eval.semantics2d.visible_labelled`. Per scene
and pooled over the real sequences and over the synthetic scenes:

* the 19 x 19 confusion matrix (rows: ground truth, normalised; columns: argmax);
* the error rate by class and by distance band (range from the LiDAR);
* calibration: accuracy and share of points per confidence bin (confidence = argmax probability),
  mean confidence of right and of wrong points;
* persistence: each point is put in a world voxel (``VOXEL_M``, through the frame's pose); for the
  same voxel and camera seen with the same class in frames j and j + k: P(wrong at j + k | wrong at
  j), the same with right at j, and P(the same wrong class at j + k | wrong at j);
* region sizes: the connected components of wrong and of right pixels of the densified LiDAR
  ground truth (the oracle's densification) at the label resolution, as the mean over pixels of
  the area of the component holding the pixel (share of the image).

``--fit`` also fits the ``kitti-calibrated`` preset's constants to the real statistics (procedure
in :func:`fit_preset`) and checks them leave-one-sequence-out; it prints the fitted constants.
Writes ``errors.json`` and ``README.md`` (the tables) into ``--out``. Every source's argmax and
confidence maps are cached under ``--work`` by the source's digest (and the synthetic scenes are
generated there once), so a rerun only computes what changed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path

import cv2
import numpy as np
from scipy import optimize, special, stats
from suites import STANDARD, shared_data_dir

from splatlabel.classes import NUM_CLASSES, SEMANTICKITTI19, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.eval.domains import DEFAULT_DOMAINS, lidar_depth_map
from splatlabel.semantics import get_source
from splatlabel.semantics.noise import KITTI_CALIBRATED, OracleNoise
from splatlabel.semantics.oracle import DensifyConfig, lidar_label_image, resize_index
from splatlabel.semantics.segmenter import load_classmap

SHARED = shared_data_dir() / "semantickitti-mini"  # $SPLATLABEL_SHARED_DATA or ../shared/data
REAL_SEQUENCES = ("00", "01", "03", "04", "06", "07", "09")  # the shared real sequences
DEFAULT_MODEL = shared_data_dir().parent / "models" / "deeplab-cityscapes" / \
    "deeplab_mobilenet_edgetpu_slim_cityscapes_quant.tflite"
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "segmenter-errors"
CAMS = (2, 3)
LABEL_WIDTH = 640  # soft labels at most this wide, as the baselines request them
DISTANCE_EDGES_M = (0.0, 10.0, 20.0, 40.0, np.inf)  # the distance bands
VOXEL_M = 0.2  # world voxel that identifies "the same 3D point" across frames
LAGS = (1, 2, 5)  # frame offsets of the persistence statistics
CONFIDENCE_EDGES = tuple(np.linspace(0.0, 1.0, 11))  # confidence bins
MIN_CLASS_POINTS = 200  # classes with fewer points in a scene are not reported for it
PERCENT = 100.0
TOP_CONFUSIONS = 8  # error cells listed per source
SYNTHETIC_FRAMES = 20  # frames per synthetic scene by default
HEADLINE_CLASSES = ("road", "sidewalk", "building", "vegetation", "terrain", "car")  # in tables


@dataclass
class PointSamples:
    """A source's argmax and confidence at the visible labelled points of some frames."""

    scene: np.ndarray  # int64 [M] scene number (pooled samples keep their voxels apart)
    frame: np.ndarray  # int64 [M] frame position
    cam: np.ndarray  # int64 [M] camera number
    gt: np.ndarray  # int64 [M] ground-truth class index
    pred: np.ndarray  # int64 [M] the source's argmax class index
    conf: np.ndarray  # float32 [M] the source's probability of its argmax
    range_m: np.ndarray  # float32 [M] distance of the point from the LiDAR
    voxel: np.ndarray  # int64 [M, 3] world voxel holding the point
    wrong_area: list[np.ndarray]  # per image: the component area (image share) of each wrong px
    right_area: list[np.ndarray]  # per image: the same for each right pixel

    @staticmethod
    def concat(parts: list[PointSamples], renumber: bool = False) -> PointSamples:
        """All parts as one; ``renumber``: each part's scene number set to its position (pooling
        scenes), else kept (the images of one scene)."""
        joined = {}
        for f in fields(PointSamples):
            values = [getattr(p, f.name) for p in parts]
            if f.name in ("wrong_area", "right_area"):
                joined[f.name] = [a for v in values for a in v]
            elif f.name == "scene" and renumber:
                joined[f.name] = np.concatenate([np.full(len(v), k) for k, v in enumerate(values)])
            else:
                joined[f.name] = np.concatenate(values)
        return PointSamples(**joined)


def visible_points(seq, i: int, cam: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(point index [M], row [M], col [M]) of frame i's labelled points camera ``cam`` sees,
    with the rule (and order) of :func:`splatlabel.eval.semantics2d.visible_labelled`."""
    cfg = DEFAULT_DOMAINS
    camera = seq.camera(cam)
    points = seq.scan(i)
    index = raw_to_index(seq.semantic(i))
    depth_map = lidar_depth_map(points, camera, cfg.densify_kernel_deg, cfg.min_depth_m)
    uv, depth = camera.project(points)
    inside = np.flatnonzero(camera.in_image(uv, depth, cfg.min_depth_m) & (index >= 0))
    col, row = camera.pixel_of(uv[inside]).T
    seen = depth[inside] <= depth_map[row, col] + cfg.occlusion_margin_m
    return inside[seen], row[seen], col[seen]


def label_size(camera) -> tuple[int, int]:
    """(w, h) of the soft labels of a camera: at most LABEL_WIDTH wide, aspect kept."""
    if camera.width <= LABEL_WIDTH:
        return camera.width, camera.height
    return LABEL_WIDTH, round(camera.height * LABEL_WIDTH / camera.width)


def component_areas(mask: np.ndarray) -> np.ndarray:
    """float32 [n]: for each True pixel, the area (image share) of its 8-connected component."""
    count, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                             connectivity=8)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float32) / mask.size
    return area[comp[mask]] if count > 1 else np.zeros(0, np.float32)


@dataclass
class ImageTruth:
    """What every source is read against in one image (computed once per image)."""

    row: np.ndarray  # int64 [M] label-resolution row of each visible labelled point
    col: np.ndarray  # int64 [M] its column
    gt: np.ndarray  # int64 [M] its ground-truth class
    range_m: np.ndarray  # float32 [M] its distance from the LiDAR
    voxel: np.ndarray  # int64 [M, 3] its world voxel
    dense: np.ndarray  # int64 [h, w] densified LiDAR ground truth at the label resolution


def image_truth(seq, i: int, cam: int, size: tuple[int, int]) -> ImageTruth:
    """The visible labelled points of one image and the dense ground truth at size (w, h)."""
    camera = seq.camera(cam)
    points = seq.scan(i)
    idx, row, col = visible_points(seq, i, cam)
    w, h = size
    gt_index = raw_to_index(seq.semantic(i))
    xyz = np.asarray(points[idx, :3], dtype=np.float64)
    world = xyz @ seq.pose(i)[:3, :3].T + seq.pose(i)[:3, 3]
    dense = resize_index(lidar_label_image(points, gt_index, camera, DensifyConfig()), (w, h))
    return ImageTruth(
        row=np.minimum((row * h / camera.height).astype(np.int64), h - 1),
        col=np.minimum((col * w / camera.width).astype(np.int64), w - 1),
        gt=gt_index[idx].astype(np.int64), range_m=np.linalg.norm(xyz, axis=1).astype(np.float32),
        voxel=np.floor(world / VOXEL_M).astype(np.int64), dense=dense)


def image_samples(truth: ImageTruth, i: int, cam: int, pred_map: np.ndarray,
                  conf_map: np.ndarray) -> PointSamples:
    """One image's samples from a source's argmax and confidence maps [h, w]."""
    labelled = truth.dense >= 0
    wrong = labelled & (pred_map != truth.dense)
    n = len(truth.gt)
    return PointSamples(
        scene=np.zeros(n, np.int64), frame=np.full(n, i), cam=np.full(n, cam), gt=truth.gt,
        pred=pred_map[truth.row, truth.col].astype(np.int64),
        conf=conf_map[truth.row, truth.col].astype(np.float32), range_m=truth.range_m,
        voxel=truth.voxel, wrong_area=[component_areas(wrong)],
        right_area=[component_areas(labelled & ~wrong)])


@dataclass
class Source:
    """A semantic source to measure, and where its maps are cached."""

    name: str  # report name: "segmenter" or "oracle-<preset>"
    source: object  # a splatlabel.semantics source
    cache: Path  # directory of its cached argmax / confidence maps (by the source's digest)


def source_maps(src: Source, scene: str, seq, i: int, cam: int,
                size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(argmax uint8 [h, w], confidence float32 [h, w]) of one image, cached under src.cache."""
    path = src.cache / scene / f"{i:06d}_{cam}.npz"
    if path.is_file():
        with np.load(path) as data:
            return data["pred"], data["conf"].astype(np.float32)
    probs = src.source.predict_frame(seq, i, cam, size=size)
    pred, conf = probs.argmax(0).astype(np.uint8), probs.max(0)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, pred=pred, conf=conf.astype(np.float16))
    return pred, conf.astype(np.float16).astype(np.float32)


def collect(scene: str, seq_dir: Path, sources: list[Source],
            frames: int | None = None) -> dict[str, PointSamples]:
    """Source name -> samples of every frame (the first ``frames``) and camera of one scene."""
    seq = open_sequence(seq_dir)
    count = len(seq) if frames is None else min(frames, len(seq))
    parts: dict[str, list[PointSamples]] = {s.name: [] for s in sources}
    for i in range(count):
        for cam in CAMS:
            size = label_size(seq.camera(cam))
            truth = image_truth(seq, i, cam, size)
            for src in sources:
                pred, conf = source_maps(src, scene, seq, i, cam, size)
                parts[src.name].append(image_samples(truth, i, cam, pred, conf))
    return {name: PointSamples.concat(p) for name, p in parts.items()}


# --- statistics ---------------------------------------------------------------------------------

def rate(part: np.ndarray, whole: np.ndarray) -> float | None:
    """Percentage of ``part`` (bool) among ``whole`` (bool), None when ``whole`` is empty."""
    total = int(whole.sum())
    return None if total == 0 else PERCENT * int((part & whole).sum()) / total


def confusion_matrix(s: PointSamples) -> np.ndarray:
    """int64 [K, K] point counts, rows ground truth, columns argmax."""
    flat = s.gt * NUM_CLASSES + s.pred
    return np.bincount(flat, minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)


def class_errors(s: PointSamples) -> dict[str, dict]:
    """Class -> {points, error %} for the classes with at least MIN_CLASS_POINTS points."""
    out = {}
    wrong = s.pred != s.gt
    for k, name in enumerate(SEMANTICKITTI19):
        mine = s.gt == k
        if mine.sum() >= MIN_CLASS_POINTS:
            out[name] = {"points": int(mine.sum()), "error": rate(wrong, mine)}
    return out


def band_name(low: float, high: float) -> str:
    return f"{low:g}+" if not np.isfinite(high) else f"{low:g}-{high:g}"


def band_errors(s: PointSamples) -> dict[str, dict]:
    """Distance band -> {points, error %}."""
    wrong = s.pred != s.gt
    out = {}
    for low, high in zip(DISTANCE_EDGES_M[:-1], DISTANCE_EDGES_M[1:], strict=True):
        mine = (s.range_m >= low) & (s.range_m < high)
        out[band_name(low, high)] = {"points": int(mine.sum()), "error": rate(wrong, mine)}
    return out


def calibration(s: PointSamples) -> dict:
    """Accuracy and share of points per confidence bin; mean confidence of right and wrong."""
    right = s.pred == s.gt
    edges = np.asarray(CONFIDENCE_EDGES)
    bins = np.clip(np.digitize(s.conf, edges[1:-1]), 0, len(edges) - 2)
    per_bin = []
    for b in range(len(edges) - 1):
        mine = bins == b
        per_bin.append({"bin": f"{edges[b]:.1f}-{edges[b + 1]:.1f}",
                        "share": PERCENT * float(mine.mean()) if s.conf.size else 0.0,
                        "accuracy": rate(right, mine)})
    gap = [abs(PERCENT * float(s.conf[bins == b].mean()) - (rate(right, bins == b) or 0.0))
           * float((bins == b).mean()) for b in range(len(edges) - 1) if (bins == b).any()]
    return {"bins": per_bin, "ece": float(sum(gap)),
            "conf_right": PERCENT * float(s.conf[right].mean()) if right.any() else None,
            "conf_wrong": PERCENT * float(s.conf[~right].mean()) if (~right).any() else None}


def voxel_observations(s: PointSamples) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One observation per (scene, camera, voxel, frame), the first sample of each: its
    surface id [V], frame [V] and sample index [V]."""
    columns = np.column_stack([s.scene, s.cam, s.voxel])
    if columns.size == 0:
        return (np.zeros(0, np.int64),) * 3
    low = columns.min(0)
    # One int64 key per (scene, camera, voxel): a 1-D unique is far faster than a row unique.
    key = np.ravel_multi_index(tuple((columns - low).T), tuple(columns.max(0) - low + 1))
    _, surface = np.unique(key, return_inverse=True)
    surface = surface.reshape(-1)
    frames = int(s.frame.max()) + 1 if s.frame.size else 1
    _, first = np.unique(surface * frames + s.frame, return_index=True)
    return surface[first], s.frame[first], first


def lag_pairs(s: PointSamples, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices (a [n], b [n]) of the same surface seen with the same class in frames j
    and j + k (one observation per surface and frame)."""
    surface, frame, sample = voxel_observations(s)
    frames = int(frame.max()) + 1 if frame.size else 1
    key = surface * frames + frame
    order = np.argsort(key)
    key, sample = key[order], sample[order]
    later = np.searchsorted(key, key + k)
    found = later < len(key)
    found[found] = key[later[found]] == key[found] + k
    a, b = sample[found], sample[later[found]]
    same = s.gt[a] == s.gt[b]
    return a[same], b[same]


def persistence(s: PointSamples) -> dict[str, dict]:
    """Per lag k: P(wrong at j+k) (the base rate), P(wrong at j+k | wrong at j), P(wrong at j+k |
    right at j) and P(same wrong class at j+k | wrong at j), over the same surface seen with the
    same class in both frames (percentages)."""
    out = {}
    for k in LAGS:
        a, b = lag_pairs(s, k)
        wrong_a, wrong_b = s.pred[a] != s.gt[a], s.pred[b] != s.gt[b]
        out[str(k)] = {"pairs": int(a.size),
                       "base": rate(wrong_b, np.ones(a.size, bool)),
                       "wrong_given_wrong": rate(wrong_b, wrong_a),
                       "wrong_given_right": rate(wrong_b, ~wrong_a),
                       "same_wrong_given_wrong": rate(wrong_b & (s.pred[a] == s.pred[b]), wrong_a)}
    return out


def region_sizes(s: PointSamples) -> dict:
    """Pixel-weighted mean component area (image %) of wrong and of right pixels."""
    def mean_area(parts: list[np.ndarray]) -> float | None:
        joined = np.concatenate(parts) if parts else np.zeros(0)
        return PERCENT * float(joined.mean()) if joined.size else None

    return {"wrong": mean_area(s.wrong_area), "right": mean_area(s.right_area)}


def statistics(s: PointSamples) -> dict:
    """Every statistic of the module docstring, JSON-ready."""
    counts = confusion_matrix(s)
    rows = counts.sum(1, keepdims=True)
    return {"points": int(s.gt.size), "error": rate(s.pred != s.gt, np.ones(s.gt.size, bool)),
            "confusion_counts": counts.tolist(),
            "confusion": np.where(rows > 0, counts / np.maximum(rows, 1), 0.0).round(4).tolist(),
            "by_class": class_errors(s), "by_distance": band_errors(s),
            "calibration": calibration(s), "persistence": persistence(s),
            "regions": region_sizes(s), "top_confusions": top_confusions(counts)}


def top_confusions(counts: np.ndarray) -> list[dict]:
    """The TOP_CONFUSIONS largest (truth, argmax) error cells: share of all errors and of the
    true class's points (percentages)."""
    errors = counts.copy()
    np.fill_diagonal(errors, 0)
    total = max(int(errors.sum()), 1)
    out = []
    for flat in np.argsort(errors, axis=None)[::-1][:TOP_CONFUSIONS]:
        t, p = divmod(int(flat), NUM_CLASSES)
        if errors[t, p] == 0:
            break
        out.append({"truth": SEMANTICKITTI19[t], "pred": SEMANTICKITTI19[p],
                    "of_errors": PERCENT * int(errors[t, p]) / total,
                    "of_class": PERCENT * int(errors[t, p]) / max(int(counts[t].sum()), 1)})
    return out


# --- fit of the kitti-calibrated preset ---------------------------------------------------------

PRIOR_POINTS = 500.0  # a class's error rate is shrunk toward the pooled rate by this many points
PRIOR_ERRORS = 50.0  # a class's confusion row is shrunk toward the pooled one by this many errors
MAX_TARGETS = 4  # confusion targets kept per class (the rest is folded into them)
MIN_TARGET_SHARE = 0.05  # targets below this share of a class's errors are dropped
RATE_LIMITS = (0.01, 0.99)  # fitted error rates are clipped here (the probit stays finite)
SHIFT_LIMITS = (-3.0, 3.0)  # probit distance shifts are searched in this range
FIT_LAG = 1  # frame offset whose persistence the fit matches
RHO_LIMITS = (0.0, 0.99)  # persistence values the fit searches (bisection)
BISECTION_STEPS = 10  # halvings of that range (precision 0.001)
THRESHOLD_STEP = 0.05  # probit thresholds are rounded to this to group pairs (bivariate CDF)
MC_DRAWS = 20000  # Monte Carlo draws of the class-persistence model (fixed seed)
FIT_SEED = 0  # seed of those draws
DECIMALS = 2  # printed precision of fitted constants


def never_predicted_classes() -> tuple[str, ...]:
    """Classes no model class of the segmenter's (shipped) class map goes to: never its argmax
    (a model class with no counterpart spreads evenly over all, which decides nothing)."""
    named = set()
    for target in load_classmap(None).targets.values():
        named |= {target} if isinstance(target, str) else set(target or {})
    return tuple(c for c in SEMANTICKITTI19 if c not in named)


def fit_error_rates(s: PointSamples, never: tuple[str, ...]) -> dict[str, float]:
    """Class -> error rate, shrunk toward the pooled rate of the predictable classes."""
    counts = confusion_matrix(s)
    points = counts.sum(1).astype(np.float64)
    wrong = points - np.diag(counts)
    predictable = np.array([c not in never for c in SEMANTICKITTI19])
    pooled = wrong[predictable].sum() / max(points[predictable].sum(), 1.0)
    rates = np.clip((wrong + PRIOR_POINTS * pooled) / (points + PRIOR_POINTS), *RATE_LIMITS)
    return {c: round(float(rates[k]), DECIMALS) for k, c in enumerate(SEMANTICKITTI19)
            if predictable[k]}


def fit_confusion(s: PointSamples, never: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """Class -> {target: share of its errors}: its own errors' targets shrunk toward the pooled
    ones, never itself or a never-predicted class, the MAX_TARGETS largest (MIN_TARGET_SHARE)."""
    errors = confusion_matrix(s).astype(np.float64)
    np.fill_diagonal(errors, 0.0)
    banned = [SEMANTICKITTI19.index(c) for c in never]
    errors[:, banned] = 0.0
    pooled = errors.sum(0) / max(errors.sum(), 1.0)
    rows = {}
    for k, name in enumerate(SEMANTICKITTI19):
        own = errors[k].sum()
        row = (errors[k] + PRIOR_ERRORS * pooled) / (own + PRIOR_ERRORS)
        row[k] = 0.0
        keep = [t for t in np.argsort(row)[::-1][:MAX_TARGETS]
                if row[t] >= MIN_TARGET_SHARE * row.sum()]
        total = row[keep].sum()
        rows[name] = {SEMANTICKITTI19[t]: round(float(row[t] / total), DECIMALS) for t in keep}
    return rows


def class_thresholds(s: PointSamples, rates: dict[str, float]) -> np.ndarray:
    """float64 [M]: probit of each sample's class error rate (inf: never predicted)."""
    table = np.array([special.ndtri(rates[c]) if c in rates else np.inf
                      for c in SEMANTICKITTI19])
    return table[s.gt]


def fit_distance_shift(s: PointSamples, rates: dict[str, float]
                       ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(knots m, probit shifts): per distance band the shift that makes the model's expected
    error of the band's points match theirs; knots at the bands' median ranges."""
    t = class_thresholds(s, rates)
    wrong = s.pred != s.gt
    knots, shifts = [], []
    for low, high in zip(DISTANCE_EDGES_M[:-1], DISTANCE_EDGES_M[1:], strict=True):
        mine = (s.range_m >= low) & (s.range_m < high) & np.isfinite(t)
        if mine.sum() < MIN_CLASS_POINTS:
            continue
        observed, band_t = wrong[mine].mean(), t[mine]

        def gap(shift: float, band_t=band_t, observed=observed) -> float:
            return float(special.ndtr(band_t + shift).mean() - observed)

        low_s, high_s = SHIFT_LIMITS
        shift = low_s if gap(low_s) > 0 else high_s if gap(high_s) < 0 else \
            optimize.brentq(gap, low_s, high_s)
        knots.append(round(float(np.median(s.range_m[mine])), 0))
        shifts.append(round(float(shift), DECIMALS))
    return tuple(knots), tuple(shifts)


def sample_thresholds(s: PointSamples, params: dict) -> np.ndarray:
    """float64 [M]: each sample's probit threshold with the distance shift (inf: never)."""
    shift = np.interp(s.range_m, params["distance_m"], params["distance_shift"]) \
        if params["distance_m"] else 0.0
    return class_thresholds(s, params["error_rate"]) + shift


def model_wrong_given_wrong(ta: np.ndarray, tb: np.ndarray, rho: float) -> float:
    """P(wrong at b | wrong at a) of thresholded unit Gaussians with correlation rho (finite
    thresholds only), pairs grouped by thresholds rounded to THRESHOLD_STEP."""
    keys = np.round(np.column_stack([ta, tb]) / THRESHOLD_STEP).astype(np.int64)
    groups, count = np.unique(keys, axis=0, return_counts=True)
    points = groups * THRESHOLD_STEP
    if rho == 0.0:
        joint = special.ndtr(points[:, 0]) * special.ndtr(points[:, 1])
    else:
        joint = stats.multivariate_normal(cov=[[1.0, rho], [rho, 1.0]]).cdf(points)
    return float((joint * count).sum() / max((special.ndtr(points[:, 0]) * count).sum(), 1e-12))


def persistence_inputs(s: PointSamples, params: dict) -> tuple[np.ndarray, np.ndarray, float]:
    """(threshold at a, at b, observed P(wrong at b | wrong at a)) of the FIT_LAG pairs of
    predictable classes."""
    a, b = lag_pairs(s, FIT_LAG)
    t = sample_thresholds(s, params)
    a, b = a[np.isfinite(t[a])], b[np.isfinite(t[a])]
    wrong_a, wrong_b = s.pred[a] != s.gt[a], s.pred[b] != s.gt[b]
    return t[a], t[b], float((wrong_a & wrong_b).sum() / max(wrong_a.sum(), 1))


def bisect_rho(model: Callable[[float], float], observed: float) -> float:
    """The rho in RHO_LIMITS where the increasing ``model(rho)`` meets ``observed``."""
    low, high = RHO_LIMITS
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if model(mid) < observed else (low, mid)
    return round(0.5 * (low + high), DECIMALS)


def fit_persistence(s: PointSamples, params: dict) -> float:
    """The rho whose model P(wrong at j+k | wrong at j) matches the observed."""
    ta, tb, observed = persistence_inputs(s, params)
    return bisect_rho(lambda rho: model_wrong_given_wrong(ta, tb, rho), observed)


def model_same_target(shares: list[float], rho: float, z: np.ndarray) -> float:
    """P(the same target in two frames) for a confusion row split at correlated Gaussians."""
    cumulative = np.cumsum(shares) / np.sum(shares)
    x = z[:, 0]
    y = rho * z[:, 0] + math.sqrt(1.0 - rho ** 2) * z[:, 1]
    bins = [np.searchsorted(cumulative, special.ndtr(v), side="right") for v in (x, y)]
    return float((bins[0] == bins[1]).mean())


def fit_class_persistence(s: PointSamples, params: dict) -> float:
    """The rho whose model P(same wrong class | wrong in both frames) at FIT_LAG, over the
    classes' confusion rows (Monte Carlo, fixed seed), matches the observed."""
    a, b = lag_pairs(s, FIT_LAG)
    both = (s.pred[a] != s.gt[a]) & (s.pred[b] != s.gt[b])
    a, b = a[both], b[both]
    if a.size == 0:
        return 1.0
    observed = float((s.pred[a] == s.pred[b]).mean())
    z = np.random.default_rng(FIT_SEED).standard_normal((MC_DRAWS, 2))
    weight = np.bincount(s.gt[a], minlength=NUM_CLASSES)
    rows = params["confusion"]

    def model(rho: float) -> float:
        same = [weight[k] * model_same_target(list(rows[c].values()), rho, z)
                for k, c in enumerate(SEMANTICKITTI19) if weight[k]]
        return sum(same) / weight.sum()

    return bisect_rho(model, observed)


def fit_preset(s: PointSamples) -> dict:
    """The surface-noise constants of ``kitti-calibrated`` from the segmenter's samples:

    1. error rate per class: its share of wrong points, shrunk toward the pooled rate
       (PRIOR_POINTS); classes the class map gives no mass are ``never_predicted``;
    2. confusion rows: each class's error targets, shrunk toward the pooled targets;
    3. distance shifts: per band, the probit shift matching the band's error (model expectation
       over its points' classes);
    4. persistence: the field correlation whose bivariate-probit P(wrong at j+1 | wrong at j)
       matches the observed one; class persistence likewise for P(same wrong class | wrong twice).

    The correlation length, the logit ranges and the boundary noise are not fitted (kept)."""
    never = never_predicted_classes()
    params = {"error_rate": fit_error_rates(s, never), "confusion": fit_confusion(s, never),
              "never_predicted": never}
    params["distance_m"], params["distance_shift"] = fit_distance_shift(s, params["error_rate"])
    params["persistence"] = fit_persistence(s, params)
    params["class_persistence"] = fit_class_persistence(s, params)
    return params


def predicted_statistics(s: PointSamples, params: dict) -> dict:
    """What the fitted model predicts for these samples (their classes, ranges and pairs): error
    %, P(wrong at j+1 | wrong at j) %, and the latter without persistence (rho 0)."""
    t = sample_thresholds(s, params)
    error = np.where(np.isfinite(t), special.ndtr(np.where(np.isfinite(t), t, 0.0)), 1.0)
    ta, tb, _ = persistence_inputs(s, params)
    return {"error": PERCENT * float(error.mean()),
            "wrong_given_wrong": PERCENT * model_wrong_given_wrong(ta, tb, params["persistence"]),
            "wrong_given_wrong_rho0": PERCENT * model_wrong_given_wrong(ta, tb, 0.0)}


def observed_statistics(s: PointSamples, params: dict) -> dict:
    """The same figures measured (P(wrong | wrong) over the predictable classes' pairs)."""
    _, _, wgw = persistence_inputs(s, params)
    return {"error": rate(s.pred != s.gt, np.ones(s.gt.size, bool)),
            "wrong_given_wrong": PERCENT * wgw}


def preset_with(params: dict, name: str) -> OracleNoise:
    """The kitti-calibrated preset with the fitted surface constants ``params``."""
    return replace(KITTI_CALIBRATED, name=name,
                   surface=replace(KITTI_CALIBRATED.surface, **params))


def leave_one_out(per_sequence: dict[str, PointSamples], seq_dirs: dict[str, Path],
                  work: Path) -> list[dict]:
    """Per held-out sequence: constants fitted on the others, what their model predicts for it,
    what the segmenter shows there, and what the oracle with those constants shows there."""
    out = []
    for held in per_sequence:
        train = PointSamples.concat([v for k, v in per_sequence.items() if k != held],
                                    renumber=True)
        params = fit_preset(train)
        test = per_sequence[held]
        noise = preset_with(params, f"{KITTI_CALIBRATED.name}-without-{held}")
        src = get_source("oracle", noise=noise, seed=0)
        oracle = Source(noise.name, src, work / "maps" / f"{noise.name}-{src.config_hash()}")
        oracle_samples = collect(held, seq_dirs[held], [oracle])[oracle.name]
        out.append({"held_out": held, "persistence": params["persistence"],
                    "class_persistence": params["class_persistence"],
                    "error_rate": {c: params["error_rate"][c] for c in HEADLINE_CLASSES},
                    "predicted": predicted_statistics(test, params),
                    "observed": observed_statistics(test, params),
                    "oracle": observed_statistics(oracle_samples, params)})
    return out


# --- scenes, report, entry point ----------------------------------------------------------------

def synthetic_scenes(work: Path, frames: int) -> dict[str, Path]:
    """Scene name -> sequence directory of the standard suite's synthetic scenes (its presets and
    seeds, ``frames`` frames), generated under ``work`` unless already there."""
    from splatlabel.data.synthetic import generate_sequence

    out = {}
    for spec in STANDARD.scenes:
        name = f"{spec.preset}-s{spec.seed}-f{frames}"
        seq_dir = work / "synthetic" / name / "sequences" / "00"
        if not (seq_dir / "poses.txt").is_file():
            generate_sequence(work / "synthetic" / name, preset=spec.preset, seed=spec.seed,
                              frames=frames, workers=1)
        out[name] = seq_dir
    return out


def make_sources(model: Path | None, presets: list[str], work: Path) -> list[Source]:
    """The segmenter (when ``model``) and one oracle per preset, with their map caches."""
    sources = []
    if model is not None:
        sources.append(get_source("segmenter", model=str(model), threads=1))
    sources += [get_source("oracle", noise=p, seed=0) for p in presets]
    names = (["segmenter"] if model is not None else []) + [f"oracle-{p}" for p in presets]
    return [Source(n, src, work / "maps" / f"{n}-{src.config_hash()}")
            for n, src in zip(names, sources, strict=True)]


def measure(scenes: dict[str, Path], sources: list[Source], frames: int | None
            ) -> tuple[dict[str, dict[str, PointSamples]], dict[str, dict]]:
    """(source -> scene -> samples, source -> {scene: statistics}) over the given scenes."""
    samples: dict[str, dict[str, PointSamples]] = {s.name: {} for s in sources}
    for scene, seq_dir in scenes.items():
        start = time.perf_counter()
        for name, part in collect(scene, seq_dir, sources, frames).items():
            samples[name][scene] = part
        print(f"  {scene}: {time.perf_counter() - start:.0f} s", file=sys.stderr)
    per_scene = {name: {scene: statistics(v) for scene, v in by_scene.items()}
                 for name, by_scene in samples.items()}
    return samples, per_scene


def pooled(samples: dict[str, PointSamples]) -> dict:
    """Statistics of the scenes pooled (their voxels kept apart)."""
    return statistics(PointSamples.concat(list(samples.values()), renumber=True))


def fmt(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def headline_table(pooled_stats: dict[str, dict[str, dict]]) -> list[str]:
    """Markdown rows: per source and domain, error, persistence, calibration, region size."""
    lag, far = str(LAGS[0]), str(LAGS[-1])
    lines = [f"| source | scenes | points | error % | P(wrong) pairs % "
             f"| P(wrong@+{lag} \\| wrong) % | P(wrong@+{lag} \\| right) % "
             f"| P(same wrong@+{lag} \\| wrong) % "
             f"| P(wrong@+{far} \\| wrong) % | ECE % | conf right % | conf wrong % "
             "| wrong region % img |", "|" + "---|" * 13]
    for (source, domain), st in pooled_stats.items():
        p, q, cal = st["persistence"][lag], st["persistence"][far], st["calibration"]
        lines.append(f"| {source} | {domain} | {st['points']} | {fmt(st['error'])} "
                     f"| {fmt(p['base'])} | {fmt(p['wrong_given_wrong'])} "
                     f"| {fmt(p['wrong_given_right'])} | {fmt(p['same_wrong_given_wrong'])} "
                     f"| {fmt(q['wrong_given_wrong'])} | {fmt(cal['ece'])} "
                     f"| {fmt(cal['conf_right'])} | {fmt(cal['conf_wrong'])} "
                     f"| {fmt(st['regions']['wrong'], 2)} |")
    return lines


def breakdown_table(pooled_stats: dict[tuple[str, str], dict], key: str, label: str) -> list[str]:
    """Markdown rows: error % per class (key "by_class") or distance band ("by_distance")."""
    columns = list(pooled_stats)
    rows = []
    for st in pooled_stats.values():
        rows += [r for r in st[key] if r not in rows]
    lines = [f"| {label} | " + " | ".join(f"{s} ({d})" for s, d in columns) + " |",
             "|" + "---|" * (len(columns) + 1)]
    for r in rows:
        cells = []
        for col in columns:
            entry = pooled_stats[col][key].get(r)
            cells.append("–" if entry is None else f"{fmt(entry['error'])} ({entry['points']})")
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    return lines


def confusion_lines(pooled_stats: dict[tuple[str, str], dict]) -> list[str]:
    """Markdown: the top confusions of each source and domain."""
    lines = []
    for (source, domain), st in pooled_stats.items():
        cells = ", ".join(f"{c['truth']}→{c['pred']} {c['of_errors']:.0f} % of errors "
                          f"({c['of_class']:.0f} % of {c['truth']})" for c in st["top_confusions"])
        lines.append(f"- **{source}** ({domain}): {cells}")
    return lines


def loso_table(loso: list[dict]) -> list[str]:
    """Markdown rows of the leave-one-sequence-out check."""
    lines = ["| held out | fitted persistence | class persistence | error % segmenter / model / "
             "oracle | P(wrong@+1 \\| wrong) % segmenter / model / oracle / model without "
             "persistence |", "|---|---|---|---|---|"]
    for r in loso:
        p, o, q = r["predicted"], r["observed"], r["oracle"]
        lines.append(f"| {r['held_out']} | {r['persistence']:.2f} | {r['class_persistence']:.2f} "
                     f"| {fmt(o['error'])} / {fmt(p['error'])} / {fmt(q['error'])} "
                     f"| {fmt(o['wrong_given_wrong'])} / {fmt(p['wrong_given_wrong'])} / "
                     f"{fmt(q['wrong_given_wrong'])} / {fmt(p['wrong_given_wrong_rho0'])} |")
    lines.append("")
    for source in ("predicted", "oracle"):
        gaps = {k: np.mean([abs(r[source][k] - r["observed"][k]) for r in loso])
                for k in ("error", "wrong_given_wrong")}
        lines.append(f"Mean absolute gap to the segmenter over the held-out sequences, {source}: "
                     f"error {gaps['error']:.1f} points, P(wrong@+1 | wrong) "
                     f"{gaps['wrong_given_wrong']:.1f} points.")
    return lines


def write_readme(out: Path, pooled_stats: dict[tuple[str, str], dict], result: dict) -> None:
    """README.md: the tables of the module docstring, real beside synthetic."""
    s = result["settings"]
    lines = ["# Error structure of the 2D sources: the real segmenter against the oracle presets",
             "", f"Written by `benchmarks/segmenter_errors.py` ({s['command']}). Read at the "
             "visible labelled LiDAR points of every frame and both colour cameras; `real`: the "
             f"shared SemanticKITTI sequences {', '.join(s['real_sequences'])} (projected LiDAR "
             f"ground truth), `synthetic`: the standard suite's scenes ({s['synthetic_frames']} "
             f"frames each, exact ground truth). Labels at most {LABEL_WIDTH} px wide. "
             f"Persistence: the same {VOXEL_M} m world voxel, camera and true class in frames j "
             "and j + k; `P(wrong) pairs` is the base rate over those pairs.", "",
             "## Headline", "", *headline_table(pooled_stats), "",
             "## Error by class (error %, points)", "",
             *breakdown_table(pooled_stats, "by_class", "class"), "",
             "## Error by distance from the LiDAR (error %, points)", "",
             *breakdown_table(pooled_stats, "by_distance", "range m"), "",
             "## Top confusions", "", *confusion_lines(pooled_stats), ""]
    if "loso" in result:
        lines += ["## Fit of `kitti-calibrated` and leave-one-sequence-out check", "",
                  "Surface constants fitted on all real sequences (`--fit`; procedure in "
                  "`fit_preset`; the preset holds them):", "", "```json",
                  json.dumps(result["fit"]), "```", "",
                  "Each row: constants fitted on the other sequences; `segmenter`: what the "
                  "segmenter shows on the held-out sequence; `model`: what the fitted surface "
                  "model predicts for it (its classes, ranges and frame pairs); `oracle`: the "
                  "oracle with those constants run on it (all of its noise steps); `without "
                  "persistence`: the model with independent frames (rho 0).", "",
                  *loso_table(result["loso"]), ""]
    (out / "README.md").write_text("\n".join(lines) + "\n")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="segmenter .tflite")
    parser.add_argument("--sequences", type=Path, nargs="*",
                        default=[SHARED / "sequences" / s for s in REAL_SEQUENCES])
    parser.add_argument("--presets", default="realistic,kitti-calibrated",
                        help="oracle noise presets, comma-separated")
    parser.add_argument("--synthetic-frames", type=int, default=SYNTHETIC_FRAMES,
                        help="frames per synthetic scene (0: no synthetic scenes)")
    parser.add_argument("--work", type=Path, default=Path("/tmp/splatlabel-segmenter-errors"),
                        help="generated scenes and cached source outputs")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--fit", action="store_true", help="fit kitti-calibrated, LOSO check")
    return parser.parse_args(argv)


def run_all(args: argparse.Namespace) -> tuple[dict, dict]:
    """(result JSON, (source, domain) -> pooled statistics)."""
    presets = [p for p in args.presets.split(",") if p]
    real = {p.name: p for p in args.sequences}
    print(f"real sequences {', '.join(real)}", file=sys.stderr)
    real_samples, real_scene = measure(real, make_sources(args.model, presets, args.work), None)
    synth_samples, synth_scene = {}, {}
    if args.synthetic_frames > 0:
        scenes = synthetic_scenes(args.work, args.synthetic_frames)
        synth_samples, synth_scene = measure(scenes, make_sources(None, presets, args.work),
                                             args.synthetic_frames)
    pooled_stats = {}
    for source in real_samples:
        pooled_stats[(source, "real")] = pooled(real_samples[source])
        if source in synth_samples:
            pooled_stats[(source, "synthetic")] = pooled(synth_samples[source])
    result = {"settings": {"command": " ".join(["python", *sys.argv]),
                           "real_sequences": list(real), "synthetic_frames": args.synthetic_frames,
                           "presets": presets, "label_width": LABEL_WIDTH, "voxel_m": VOXEL_M},
              "pooled": {f"{s}/{d}": v for (s, d), v in pooled_stats.items()},
              "per_scene": {"real": real_scene, "synthetic": synth_scene}}
    if args.fit:
        result["fit"] = fit_preset(PointSamples.concat(list(real_samples["segmenter"].values()),
                                                       renumber=True))
        result["loso"] = leave_one_out(real_samples["segmenter"], real, args.work)
    return result, pooled_stats


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.model.is_file():
        print(f"segmenter model not found: {args.model} (--model)", file=sys.stderr)
        return 2
    result, pooled_stats = run_all(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "errors.json").write_text(json.dumps(result, indent=1) + "\n")
    write_readme(args.out, pooled_stats, result)
    print("\n".join(headline_table(pooled_stats)))
    if args.fit:
        print("fitted kitti-calibrated surface constants:\n" + json.dumps(result["fit"], indent=1))
        print("\n".join(loso_table(result["loso"])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
