"""Shape checks: classes the LiDAR geometry of a chunk settles where the 2D model cannot.

A per-pixel 2D model names what an object looks like, not how big it is, and it names only the
classes of its own class map. The chunk's accumulated returns know both the extent of a surface
and its shape, so two checks run on every labelled scan, after the fusion and the completion:

* **Too low for a vehicle.** A scan's points labelled a vehicle class (``vehicle_classes``) are
  linked into clusters (points closer than ``vehicle_link_m``); a cluster whose top (the
  ``vehicle_top_percentile``-th percentile of its points' height above the local ground) lies
  below ``vehicle_min_height_m`` is no vehicle: the 2D model's "car" on a patch of road, a guard
  rail or a low wall. Its points take their most probable class among the views' top classes
  that is no object (``object_categories``), else the completion's class when it is none, else
  the completion's most probable class that is none, else they stay.
* **A trunk inside the vegetation.** A point labelled ``column_class`` whose surroundings at its
  own height are a narrow column (a share of at least ``column_share_min`` of the voxels within
  ``column_outer_m`` horizontally and ``column_band_m`` vertically lie within ``column_inner_m``)
  becomes ``column_target`` (counted on the completion's voxels of the accumulated returns): a
  trunk stands free, foliage and hedges spread. A model trained on
  Cityscapes has no trunk class, so without this check no point is ever a trunk.

Both read the chunk's accumulated returns once, in the views stage (:func:`chunk_evidence`:
the height of each return above the local ground and its column share, on the completion's
voxels), and each relabelled point's confidence is multiplied by ``confidence_scale``: a
geometric rule is less sure than a class the model and the views agree on, and a class that a
sequence lacks costs the class-averaged AUGRC most when its first points rank high.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from splatlabel.classes import SEMANTICKITTI19, TO_CATEGORIES6
from splatlabel.extract.completion import (
    Completion,
    CompletionConfig,
    height_above_ground,
    voxelise,
)
from splatlabel.extract.views import ViewPosterior

NO_CLASS = -1  # no alternative class for a point
PERCENT = 100.0  # a percentile's scale


@dataclass(frozen=True)
class ShapeConfig:
    """The shape checks (see the module docstring)."""

    enabled: bool = True
    """False: labels are left as the fusion and the completion give them."""
    vehicle_classes: tuple[str, ...] = ("car", "truck", "other-vehicle")
    """Classes whose clusters must reach `vehicle_min_height_m` (two-wheelers are lower)."""
    vehicle_link_m: float = 0.5
    """Metres: points of a vehicle class closer than this belong to one cluster."""
    vehicle_top_percentile: float = 98.0
    """Percentile of a cluster's heights taken as its top (a few stray returns do not count)."""
    vehicle_min_height_m: float = 1.1
    """Metres above the ground: a cluster whose top is lower is no vehicle."""
    object_categories: tuple[str, ...] = ("vehicle", "human")
    """Categories (`splatlabel.classes.TO_CATEGORIES6`) a rejected vehicle cannot become."""
    column_class: str = "vegetation"
    """The class a column is looked for in."""
    column_target: str = "trunk"
    """The class a column of `column_class` becomes."""
    column_inner_m: float = 0.4
    """Metres, horizontal radius of a column."""
    column_outer_m: float = 1.5
    """Metres, horizontal radius the column's returns are counted against."""
    column_band_m: float = 0.25
    """Metres above and below the point within which returns are counted."""
    column_share_min: float = 0.45
    """Share of the band's voxels within `column_outer_m` that must lie within
    `column_inner_m` for a column."""
    confidence_scale: float = 0.3
    """A relabelled point's confidence is multiplied by this."""


@dataclass(frozen=True)
class ShapeEvidence:
    """What the chunk's accumulated returns say about each point of one scan."""

    height: np.ndarray  # float32 [N] metres above the local ground
    column_share: np.ndarray  # float32 [N] share of its band's voxels in its column


def column_shares(centres: np.ndarray, cfg: ShapeConfig) -> np.ndarray:
    """float32 [V]: per voxel centre [V, 3], the share of the centres within `column_outer_m`
    horizontally and `column_band_m` vertically that lie within `column_inner_m` horizontally.

    Heights are scaled so that each radius's ball spans the band: a ball of radius r over
    (x, y, z · r / band) is the cylinder of radius r and half height band, up to its rounded
    ends."""
    counts = []
    for radius in (cfg.column_inner_m, cfg.column_outer_m):
        scaled = centres * np.array([1.0, 1.0, radius / cfg.column_band_m])
        counts.append(cKDTree(scaled).query_ball_point(scaled, radius, return_length=True))
    return (counts[0] / np.maximum(counts[1], 1)).astype(np.float32)


def chunk_evidence(frames: list[np.ndarray], completion: CompletionConfig,
                   cfg: ShapeConfig) -> list[ShapeEvidence]:
    """Per frame, the ShapeEvidence of each of its returns.

    frames: per frame, [N_i, 4] world returns with intensity (the completion's input); heights
    above the ground use the completion's voxels and ground cells, so both see one ground.
    """
    voxels = voxelise(frames, completion.voxel_size)
    height = height_above_ground(voxels.centres, completion)
    share = column_shares(voxels.centres, cfg)
    bounds = np.cumsum([0] + [len(f) for f in frames])
    return [ShapeEvidence(height[voxels.of_return[a:b]].astype(np.float32),
                          share[voxels.of_return[a:b]])
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def class_indices(names: tuple[str, ...]) -> np.ndarray:
    """int64 [C] indices of the named classes among the 19."""
    return np.array([SEMANTICKITTI19.index(n) for n in names], dtype=np.int64)


def object_classes(categories: tuple[str, ...]) -> np.ndarray:
    """int64 [C] indices of the classes whose category is one of `categories`."""
    return np.array([k for k, name in enumerate(SEMANTICKITTI19)
                     if TO_CATEGORIES6[name] in categories], dtype=np.int64)


def alternative_leave_out(cfg: ShapeConfig) -> np.ndarray | None:
    """int64 [C] the classes the completion's `alternative` must avoid (the object classes),
    or None with the checks off: then no alternative is asked for."""
    return object_classes(cfg.object_categories) if cfg.enabled else None


def cluster_tops(points: np.ndarray, members: np.ndarray, height: np.ndarray,
                 cfg: ShapeConfig) -> np.ndarray:
    """float32 [N]: for each point [N, >=3] that `members` [N] marks, the top of its cluster
    (module docstring); NaN for the others."""
    tops = np.full(len(points), np.nan, dtype=np.float32)
    rows = np.flatnonzero(members)
    if rows.size == 0:
        return tops
    xyz = np.asarray(points[rows, :3], dtype=np.float64)
    pairs = cKDTree(xyz).query_pairs(cfg.vehicle_link_m, output_type="ndarray")
    links = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(rows.size, rows.size))
    _, cluster = connected_components(links, directed=False)
    order = np.lexsort((height[rows], cluster))
    sorted_cluster = cluster[order]
    starts = np.searchsorted(sorted_cluster, np.arange(cluster.max() + 1))
    counts = np.bincount(cluster)
    picks = starts + np.floor((counts - 1) * cfg.vehicle_top_percentile / PERCENT).astype(np.int64)
    tops[rows] = height[rows][order][picks][cluster]
    return tops


def non_object_alternative(num_points: int, objects: np.ndarray,
                           view_posterior: ViewPosterior | None,
                           completion: Completion | None) -> np.ndarray:
    """int64 [N]: each point's most probable class among the views' top classes that is no
    object (objects: int [C] class indices), else the completion's class when it is none,
    else the completion's most probable class that is none (its `alternative`, when it has
    one), else NO_CLASS."""
    alternative = np.full(num_points, NO_CLASS, dtype=np.int64)
    if view_posterior is not None:
        classes, probs = view_posterior.classes, view_posterior.probs
        for k in reversed(range(classes.shape[1])):  # the most probable written last
            usable = (classes[:, k] >= 0) & (probs[:, k] > 0) & ~np.isin(classes[:, k], objects)
            alternative[usable] = classes[usable, k]
    if completion is not None:
        labels = completion.labels.astype(np.int64)
        usable = (alternative == NO_CLASS) & (labels >= 0) & ~np.isin(labels, objects)
        alternative[usable] = labels[usable]
        if completion.alternative is not None:
            second = completion.alternative.astype(np.int64)
            usable = (alternative == NO_CLASS) & (second >= 0) & ~np.isin(second, objects)
            alternative[usable] = second[usable]
    return alternative


@dataclass(frozen=True)
class ShapeFindings:
    """What the checks measure on one scan's labels, before any threshold."""

    vehicle_top: np.ndarray  # float32 [N] the top of the point's vehicle cluster, NaN otherwise
    alternative: np.ndarray  # int64 [N] its most probable non-object class, NO_CLASS if none
    column_share: np.ndarray  # float32 [N] (ShapeEvidence.column_share)


def find_shapes(index: np.ndarray, points: np.ndarray, evidence: ShapeEvidence,
                cfg: ShapeConfig, view_posterior: ViewPosterior | None = None,
                completion: Completion | None = None) -> ShapeFindings:
    """The ShapeFindings of one scan's labels.

    index: int [N] class indices; points: [N, >=3] the scan (any metric frame: only distances
    count); evidence: of the same N points; view_posterior / completion: where a rejected
    vehicle's class comes from.
    """
    if not len(index) == len(points) == len(evidence.height) == len(evidence.column_share):
        raise ValueError(f"shape checks: {len(index)} labels, {len(points)} points and "
                         f"{len(evidence.height)} evidence rows must be one per point")
    vehicles = np.isin(index, class_indices(cfg.vehicle_classes))
    return ShapeFindings(cluster_tops(points, vehicles, evidence.height, cfg),
                         non_object_alternative(len(index), object_classes(cfg.object_categories),
                                                view_posterior, completion),
                         evidence.column_share)


def apply_shapes(index: np.ndarray, confidence: np.ndarray, findings: ShapeFindings,
                 cfg: ShapeConfig) -> np.ndarray:
    """Relabel index int [N] in place by the thresholds of `cfg` (module docstring); bool [N]:
    the points relabelled, whose confidence float32 [N] is multiplied (in place) by
    `confidence_scale`."""
    rejected = ((findings.vehicle_top < cfg.vehicle_min_height_m)
                & (findings.alternative != NO_CLASS))
    index[rejected] = findings.alternative[rejected]
    column = ((index == SEMANTICKITTI19.index(cfg.column_class))
              & (findings.column_share >= cfg.column_share_min))
    index[column] = SEMANTICKITTI19.index(cfg.column_target)
    changed = rejected | column
    confidence[changed] *= np.float32(cfg.confidence_scale)
    return changed


def check_shapes(index: np.ndarray, confidence: np.ndarray, points: np.ndarray,
                 evidence: ShapeEvidence, cfg: ShapeConfig,
                 view_posterior: ViewPosterior | None = None,
                 completion: Completion | None = None) -> np.ndarray:
    """Both checks on one scan's labels, in place (arguments as :func:`find_shapes`); bool
    [N]: the points relabelled."""
    findings = find_shapes(index, points, evidence, cfg, view_posterior, completion)
    return apply_shapes(index, confidence, findings, cfg)
