"""Point labels with confidence: k-NN voting of alive Gaussians (paper Sec. III-E).

For a LiDAR point at time t, the Gaussians alive at t (existence above the threshold, after the
geometry filter) at their time-t positions are indexed by a KD-tree; the k nearest within
`radius` vote over their soft semantic probabilities with weights o · ρ (o = the Gaussian's
opacity at t, so faint floaters barely vote; `opacity_weighted=False` drops it). ρ is the
Gaussian's density at the point, exp(−m²/2) of the Mahalanobis distance m with each axis's σ
floored at `density_min_scale`. A Gaussian votes where its ellipsoid lies, as it rendered the
images it was fitted to: a car's small Gaussians do not vote for the road half a metre below
them, which a wide, flat road Gaussian whose centre is farther away covers. With
`density_min_scale = 0`, ρ = 1 / (d + ε), the paper's inverse distance.
The label is the argmax of the voted distribution p and its certainty is c = 1 − H(p) / log K
(Shannon entropy, normalised; 1 = one class, 0 = uniform).

Confidence bands (what the evaluator ranks by):

* a point with voters in the radius gets ``low_band + (1 − low_band) · c · a · s · v``, in
  [low_band, 1], where a is the consensus (`PointLabelConfig.consensus`, else a = 1): the vote
  weight of the voters whose own argmax is the winning class; s is the informed share
  (`PointLabelConfig.informed_share`, else s = 1): the inverse-distance weight of informed
  Gaussians among the k nearest usable ones, informed or not; and v is the 2D cross-check
  (`ExtractConfig.view_check`, `splatlabel.extract.views`): 1 where the chunk's camera views,
  voting per voxel over its frames, name the same class, `disagree_factor` where they name
  another or never saw the point. Entropy alone ranks badly: it cannot see a split vote (a),
  uninformed neighbours (s) or camera views that disagree (v);
* Gaussians whose semantics are still uniform (no camera saw them) do not vote while informed
  ones exist (`ExtractConfig.min_semantic_certainty`). They still count in s: otherwise a road
  point behind the start of the drive, whose own Gaussians no camera saw, would take the class
  of a nearby parked car with full confidence;
* a point with no Gaussian in the radius is never dropped: the `fallback_k` nearest static,
  opaque informed Gaussians vote for it, in a distance that counts height offsets
  `fallback_vertical_weight` times (world z is up: the first LiDAR frame), and it gets
  ``low_band · c · radius / (d + ε)`` (d = that distance to the nearest of them), strictly below
  low_band, so such points are always the last accepted. Such points lie where no camera ever
  looked (behind the start of the drive, beside it); the one nearest Gaussian is often a faint
  moving one or a car beside the unseen road.

Where a camera view saw the point and fusion is on (`ExtractConfig.fusion`), label and confidence
come from the product of the Gaussians' vote and the views' posterior instead
(`splatlabel.extract.fusion`); where none saw it, the geometric completion may take over.

With no Gaussian at all the points get raw id 0 and confidence NaN ("not labelled").

`extract_frames` passes a `StaticTreeCache` so the frames of a batch share the static Gaussians'
KD-tree (`splatlabel.extract.knn`); results equal those of a fresh tree per frame (neighbour
choice up to `static_tolerance`, 1 mm by default).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from splatlabel.classes import index_to_raw
from splatlabel.extract.completion import BELOW_ONE, Completion, CompletionConfig
from splatlabel.extract.config import DEFAULT, ExtractConfig, PointLabelConfig, ViewCheckConfig
from splatlabel.extract.fusion import fuse_seen
from splatlabel.extract.gaussians import (
    check_scan,
    inverse_covariances,
    quadric_coefficients,
    quadric_form,
    quat_to_rotmat,
    transform_points,
)
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.knn import (
    KnnIndex,
    RowIndex,
    StaticTreeCache,
    merge_neighbours,
    near_moving,
    split_indexes,
)
from splatlabel.extract.shapes import ShapeEvidence, check_shapes
from splatlabel.extract.views import ViewPosterior
from splatlabel.model.state import GaussianFrameState

WHOLE_VOTE = 1.0  # the largest share of a point's vote any group of voters can hold
ARGMAX_FLOOR = 0.5  # a probability this high is a row's argmax whatever the others hold
DENSITY_BLOCK = 1 << 16  # points whose neighbours' densities are computed at once (memory)


def normalised_certainty(probs: np.ndarray) -> np.ndarray:
    """float32 [N]: 1 − H(p) / log K of distributions probs [N, K] (rows summing to 1)."""
    num_classes = probs.shape[1]
    if num_classes < 2:
        return np.ones(probs.shape[0], dtype=np.float32)
    p = np.clip(probs, 0.0, 1.0)
    entropy = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=1)
    return np.clip(1.0 - entropy / np.log(num_classes), 0.0, 1.0).astype(np.float32)


def density_factors(state: GaussianFrameState, dist: np.ndarray, ids: np.ndarray,
                    points_world: np.ndarray, min_scale: float) -> np.ndarray:
    """float32 [N, k]: each neighbour's Gaussian density at its point [N, 3], exp(−m²/2) of the
    Mahalanobis distance m with every σ floored at `min_scale`, over the row's densest (a
    ratio: votes are normalised per point, and absolute densities underflow); 0 where missing.

    dist, ids: [N, k] as in :func:`vote` (ids are rows of `state`)."""
    if min_scale <= 0:
        raise ValueError(f"density_factors: min_scale must be > 0 m, got {min_scale}")
    found = np.isfinite(dist)
    # one Σ⁻¹ per Gaussian that votes, not one rotation per (point, neighbour) pair
    voters, pair_voter = np.unique(np.where(found, ids, 0), return_inverse=True)
    pair_voter = pair_voter.reshape(dist.shape)
    sigma = np.maximum(state.scales[voters].astype(np.float64), min_scale)
    quadric = quadric_coefficients(inverse_covariances(quat_to_rotmat(state.quats[voters]),
                                                       sigma))  # [V, 6] float64
    means = state.means[voters].astype(np.float64)
    squared = np.full(dist.shape, np.inf)
    for start in range(0, len(points_world), DENSITY_BLOCK):
        block = slice(start, start + DENSITY_BLOCK)
        near = pair_voter[block]
        offset = np.asarray(points_world[block], dtype=np.float64)[:, None, :] - means[near]
        squared[block] = np.where(found[block], quadric_form(quadric[near], offset), np.inf)
    nearest = np.min(squared, axis=1, keepdims=True)
    relative = np.where(found, squared - np.where(np.isfinite(nearest), nearest, 0.0), np.inf)
    return np.exp(-0.5 * relative).astype(np.float32)


def neighbour_weights(dist: np.ndarray, ids: np.ndarray, eps: float,
                      voter_weights: np.ndarray | None = None,
                      density: np.ndarray | None = None) -> np.ndarray:
    """float32 [N, k]: 1 / (d + eps) of each neighbour (dist, ids [N, k]; 0 where missing), or
    its density [N, k] when given (:func:`density_factors`), times voter_weights [M] of its row
    when given."""
    found = np.isfinite(dist)
    if density is not None:
        weights = np.where(found, density, 0.0).astype(np.float32)
    else:
        weights = np.where(found, 1.0 / (np.where(found, dist, 0.0) + eps),
                           0.0).astype(np.float32)
    if voter_weights is not None:
        weights *= np.asarray(voter_weights, dtype=np.float32)[np.where(found, ids, 0)]
    return weights


def voter_rows(ids: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """int [N, k]: the neighbours' rows ids [N, k] where they weigh (weights [N, k] > 0), 0
    elsewhere: a missing neighbour's id may lie past the Gaussians."""
    return np.where(weights > 0, ids, 0)


def vote(sem_probs: np.ndarray, ids: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """float32 [N, K]: the weighted mean of sem_probs [M, K] over each point's neighbours.

    ids: [N, k] rows of sem_probs; weights: [N, k] each neighbour's weight
    (:func:`neighbour_weights`, 0 where missing). Rows with no weight are 0.
    """
    rows = voter_rows(ids, weights)
    acc = np.zeros((ids.shape[0], sem_probs.shape[1]), dtype=np.float32)
    for j in range(ids.shape[1]):
        acc += weights[:, j:j + 1] * sem_probs[rows[:, j]]
    total = weights.sum(axis=1, keepdims=True)
    return np.divide(acc, total, out=np.zeros_like(acc), where=total > 0)


def weight_share(member: np.ndarray, weights: np.ndarray, empty: float) -> np.ndarray:
    """float32 [N]: the share of each point's neighbour weight [N, k] on the neighbours where
    member [N, k] is set; `empty` where a point has no weight."""
    total = weights.sum(axis=1)
    share = (weights * member).sum(axis=1)
    return np.where(total > 0, share / np.where(total > 0, total, 1.0), empty).astype(np.float32)


def moving_share(motion_mask: np.ndarray, ids: np.ndarray, weights: np.ndarray,
                 threshold: float) -> np.ndarray:
    """float32 [N]: the vote weight of the neighbours whose motion mask [M] is at least
    `threshold` (moving Gaussians; ids, weights [N, k] as in :func:`vote`); 0 without
    neighbours."""
    moving = np.asarray(motion_mask)[voter_rows(ids, weights)] >= threshold
    return weight_share(moving, weights, 0.0)


def consensus(sem_probs: np.ndarray, ids: np.ndarray, weights: np.ndarray,
              winner: np.ndarray) -> np.ndarray:
    """float32 [N]: the vote weight of the neighbours whose own argmax is the point's winning
    class winner [N] (ids, weights [N, k] as in :func:`vote`); 0 where a point has no neighbour.

    The entropy of the mean distribution cannot tell a point amid Gaussians that all lean to
    its class from one on a boundary where two confident groups disagree and one barely wins.
    """
    # one argmax per Gaussian, not a [N, k, K] gather of every neighbour's distribution
    own = np.argmax(np.asarray(sem_probs), axis=1)[voter_rows(ids, weights)]
    return weight_share(own == winner[:, None], weights, 0.0)


def usable_gaussians(state: GaussianFrameState, config: ExtractConfig,
                     support: LidarSupport | None) -> np.ndarray:
    """int64 [M] rows of the Gaussians extraction uses at the state's time: alive, then
    LiDAR-supported (when the filter is on and a support is given). Indices, not copies: the
    state's arrays are large and most columns are never read."""
    rows = np.flatnonzero(np.asarray(state.existence) > config.existence_threshold)
    if config.geometry_filter and support is not None:
        rows = rows[support.supports(state.means[rows])]
    return rows


def informative_rows(state: GaussianFrameState, rows: np.ndarray,
                     min_certainty: float) -> np.ndarray:
    """The rows [M] whose semantics are more certain than `min_certainty`, or all of them when
    none is. Gaussians no camera saw keep the uniform initial semantics; letting them vote
    dilutes camera-seen neighbours and, where only they are near, labels a point with the
    argmax of a uniform distribution (class 0) instead of the nearest informed Gaussian's."""
    if min_certainty <= 0 or rows.size == 0:
        return rows
    informed = rows[normalised_certainty(np.asarray(state.sem_probs)[rows]) >= min_certainty]
    return informed if informed.size else rows


def rows_near_points(means: np.ndarray, rows: np.ndarray, points_world: np.ndarray,
                     margin: float) -> np.ndarray:
    """The rows [M] whose means [N, 3] lie in the bounding box of points [P, 3] grown by margin."""
    low = points_world.min(axis=0) - margin
    high = points_world.max(axis=0) + margin
    selected = means[rows]
    return rows[np.all((selected >= low) & (selected <= high), axis=1)]


def neighbours(state: GaussianFrameState, rows: np.ndarray, points_world: np.ndarray,
               cfg: PointLabelConfig, cache: StaticTreeCache | None
               ) -> tuple[np.ndarray, np.ndarray, list[RowIndex]]:
    """(dist [N, k], ids [N, k], the trees searched) of the k nearest usable Gaussians.

    With a cache: the static tree (kept across frames) and, near moving Gaussians only, a
    per-frame tree of the moving ones. Without: one tree over the Gaussians near the scan.
    """
    if cache is None:
        cropped = rows_near_points(state.means, rows, points_world, cfg.radius + cfg.crop_margin)
        index = RowIndex(state.means, cropped if cropped.size else rows, cfg)
        dist, ids = index.query(points_world, cfg.k, cfg.radius)
        return dist, ids, [index]
    static, moving = split_indexes(state.means, state.motion_mask, rows, cfg, cache)
    parts = [] if static is None else [static.query(points_world, cfg.k, cfg.radius)]
    if moving is not None:
        near = near_moving(state.means, moving, points_world, cfg.radius)
        parts.append(moving.query_near(points_world, cfg.k, cfg.radius, near))
    dist, ids = merge_neighbours(parts, cfg.k)
    return dist, ids, [index for index in (static, moving) if index is not None]


def informed_share(state: GaussianFrameState, usable: np.ndarray, informed: np.ndarray,
                   points_world: np.ndarray, cfg: PointLabelConfig,
                   cache: StaticTreeCache | None) -> np.ndarray:
    """float32 [N]: the inverse-distance weight of informed rows among each point's k nearest
    usable rows (usable [M] ⊇ informed); 1 where no usable Gaussian lies in the radius. It
    measures how much of the neighbourhood the cameras informed, not a class vote: a point
    inside one informed ellipsoid amid uninformed ones is still poorly covered."""
    dist, ids, _ = neighbours(state, usable, points_world, cfg,
                              None if cache is None else cache.sibling("usable"))
    weights = neighbour_weights(dist, ids, cfg.distance_epsilon,
                                state.opacities if cfg.opacity_weighted else None)
    is_informed = np.zeros(len(state.means), dtype=bool)
    is_informed[informed] = True
    return weight_share(is_informed[voter_rows(ids, weights)], weights, 1.0)


def vote_points(state: GaussianFrameState, rows: np.ndarray, points_world: np.ndarray,
                cfg: PointLabelConfig, cache: StaticTreeCache | None = None,
                usable: np.ndarray | None = None, view_factor: Callable | None = None,
                with_moving_share: bool = False
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(probs [N, K] float32, confidence [N] float32, moving share [N] float32 — the vote weight
    of moving Gaussians, :func:`moving_share`, None unless `with_moving_share`) of points [N, 3]
    (world).

    rows: the voting Gaussians of `state` (informed, usable), at least one; usable: all usable
    rows when some of them are uninformed (their weight lowers the confidence), else None;
    view_factor: class index int [N] -> float [N] multiplying the certainty (the 2D cross-check).
    """
    dist, ids, _ = neighbours(state, rows, points_world, cfg, cache)
    voter_weights = state.opacities if cfg.opacity_weighted else None
    density = (density_factors(state, dist, ids, points_world, cfg.density_min_scale)
               if cfg.density_min_scale > 0 else None)
    weights = neighbour_weights(dist, ids, cfg.distance_epsilon, voter_weights, density)
    probs = vote(state.sem_probs, ids, weights)
    moving = (moving_share(state.motion_mask, ids, weights, cfg.static_mask_threshold)
              if with_moving_share else None)
    winner = np.argmax(probs, axis=1)
    certainty = normalised_certainty(probs)
    if cfg.consensus:
        certainty = certainty * consensus(state.sem_probs, ids, weights, winner)
    if usable is not None and cfg.informed_share:
        certainty = certainty * informed_share(state, usable, rows, points_world, cfg, cache)
    if view_factor is not None:
        certainty = certainty * view_factor(winner)
    confidence = cfg.low_band + (1.0 - cfg.low_band) * certainty
    far = np.flatnonzero(~np.isfinite(dist[:, 0]))
    if far.size:
        far_probs, far_dist = fallback_vote(state, rows, points_world[far], cfg, cache)
        probs[far] = far_probs
        confidence[far] = (cfg.low_band * normalised_certainty(far_probs)
                           * cfg.radius / (far_dist + cfg.distance_epsilon))
    return probs, confidence.astype(np.float32), moving


def fallback_voters(state: GaussianFrameState, rows: np.ndarray,
                    cfg: PointLabelConfig) -> np.ndarray:
    """The rows [F] of `rows` [M] that vote for points with no voter in the radius: static and at
    least `fallback_min_opacity` opaque (faint moving Gaussians drift to where no camera looked),
    or all of `rows` when none is."""
    keep = ((np.asarray(state.motion_mask)[rows] < cfg.static_mask_threshold)
            & (np.asarray(state.opacities)[rows] >= cfg.fallback_min_opacity))
    return rows[keep] if keep.any() else rows


def fallback_vote(state: GaussianFrameState, rows: np.ndarray, points: np.ndarray,
                  cfg: PointLabelConfig, cache: StaticTreeCache | None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(probs [F, K] float32, distance [F] to the nearest voter) of far points [F, 3] (world).

    Distances stretch height offsets by `fallback_vertical_weight`; the voters' tree is kept in
    the cache (a sibling of its own) since static Gaussians do not move within a chunk.
    """
    voters = fallback_voters(state, rows, cfg)
    stretch = np.array([1.0, 1.0, cfg.fallback_vertical_weight], dtype=np.float32)
    centres = state.means[voters] * stretch
    index = (KnnIndex(centres, cfg.backend, cfg.workers) if cache is None
             else cache.sibling("fallback").index_for(centres)[0])
    _, local = index.query(points * stretch, cfg.fallback_k, np.inf)
    ids = voters[np.minimum(local, voters.size - 1)]
    # recomputed from the current centres: a cached tree may be up to static_tolerance stale
    dist = np.linalg.norm((points[:, None, :] - state.means[ids]) * stretch, axis=2)
    voter_weights = state.opacities if cfg.opacity_weighted else None
    probs = vote(state.sem_probs, ids, neighbour_weights(dist, ids, cfg.distance_epsilon,
                                                         voter_weights))
    return probs, dist.min(axis=1)


def view_check_factor(view_labels: np.ndarray | None, cfg: ViewCheckConfig,
                      num_points: int) -> Callable | None:
    """The certainty factor of the 2D cross-check: 1 where the views' class equals the
    Gaussians' label, `disagree_factor` elsewhere (unseen included); None when it is off."""
    if view_labels is None or not cfg.enabled:
        return None
    views = np.asarray(view_labels)
    if views.shape != (num_points,):
        raise ValueError(f"view_labels must be [{num_points}] (one class per point), "
                         f"got shape {views.shape}")
    return lambda labels: np.where(views == labels, 1.0, cfg.disagree_factor).astype(np.float32)


@dataclass(frozen=True)
class PointLabels:
    """What extraction gives one scan."""

    raw: np.ndarray  # uint32 [N] raw SemanticKITTI ids (0 = not labelled)
    confidence: np.ndarray  # float32 [N] in [0, 1], NaN = not labelled
    probs: np.ndarray | None  # float32 [N, K] the final distribution (argmax = the label);
    # None unless `points.keep_probs`
    gaussian_probs: np.ndarray | None  # float32 [N, K] the Gaussians' own vote, before the
    # views' fusion and the completion; None unless `points.keep_probs`
    moving_share: np.ndarray | None = None  # float32 [N] the vote weight of moving Gaussians;
    # None unless `points.keep_probs` and the completion's motion guard is on


def label_points(state: GaussianFrameState, points_lidar: np.ndarray, pose: np.ndarray,
                 config: ExtractConfig = DEFAULT, support: LidarSupport | None = None,
                 cache: StaticTreeCache | None = None, view_labels: np.ndarray | None = None,
                 completion: Completion | None = None, view_posterior: ViewPosterior | None = None,
                 shape_evidence: ShapeEvidence | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(raw ids uint32 [N], confidence float32 [N], probs float32 [N, K] or None unless
    `config.points.keep_probs`) of a LiDAR scan: :func:`label_scan`'s first three parts."""
    labels = label_scan(state, points_lidar, pose, config, support, cache, view_labels,
                        completion, view_posterior, shape_evidence)
    return labels.raw, labels.confidence, labels.probs


def label_scan(state: GaussianFrameState, points_lidar: np.ndarray, pose: np.ndarray,
               config: ExtractConfig = DEFAULT, support: LidarSupport | None = None,
               cache: StaticTreeCache | None = None, view_labels: np.ndarray | None = None,
               completion: Completion | None = None, view_posterior: ViewPosterior | None = None,
               shape_evidence: ShapeEvidence | None = None) -> PointLabels:
    """Label a LiDAR scan from the Gaussians at its time.

    state: the chunk's Gaussians at the scan's normalised time; points_lidar: [N, >=3] LiDAR
    coordinates; pose: [4, 4] LiDAR-to-world; support: the chunk's LiDAR support (None = no filter);
    cache: a StaticTreeCache shared by the frames of one chunk (None = one tree per call);
    view_labels: int [N] the camera views' class index of each point, -1 = unseen
    (`splatlabel.extract.views`; used when `config.view_check.enabled`, None = no cross-check;
    taken from `view_posterior` when None);
    completion: the geometry's classes of the points (`splatlabel.extract.completion`), taken
    where view_labels says no view saw the point, when `config.completion.enabled`, except
    where the Gaussians keep their class (:func:`gaussian_keeps`: a camera framed the point,
    or with the motion guard on the 4D model moves it);
    view_posterior: the views' top classes of each point, fused with the Gaussians' vote where
    a view saw it when `config.fusion.enabled` (`splatlabel.extract.fusion`);
    shape_evidence: the chunk geometry at each point, for the shape checks when
    `config.shapes.enabled` (`splatlabel.extract.shapes`; None = no checks).
    """
    check_scan(points_lidar, pose)
    if view_labels is None and view_posterior is not None:
        view_labels = view_posterior.labels
    points_world = transform_points(pose, points_lidar)
    usable = usable_gaussians(state, config, support)
    rows = informative_rows(state, usable, config.min_semantic_certainty)
    keep = config.points.keep_probs
    if rows.size == 0 or len(points_world) == 0:
        probs = np.zeros((len(points_world), state.sem_probs.shape[1]), dtype=np.float32)
        raw = np.zeros(len(points_world), dtype=np.uint32)
        confidence = np.full(len(points_world), np.nan, dtype=np.float32)
        return PointLabels(raw, confidence, probs if keep else None, probs if keep else None)
    completes = completion is not None and view_labels is not None and config.completion.enabled
    # a share never exceeds the whole vote: at that bound no point is kept, nothing to compute
    keeps_moving = completes and config.completion.moving_share_max < WHOLE_VOTE
    gaussian, confidence, moving = vote_points(state, rows, points_world, config.points, cache,
                                               usable if usable.size > rows.size else None,
                                               view_check_factor(view_labels, config.view_check,
                                                                 len(points_world)),
                                               with_moving_share=keeps_moving)
    probs = gaussian
    if view_posterior is not None and config.fusion.enabled:
        probs, confidence = fuse_seen(gaussian, confidence, view_posterior.classes,
                                      view_posterior.probs, config.fusion)
    index = np.argmax(probs, axis=1)
    if completes:
        taken = completion.apply(index, confidence, np.asarray(view_labels),
                                 config.completion.confidence_scale,
                                 keep=gaussian_keeps(gaussian, moving, completion,
                                                     view_posterior, shape_evidence,
                                                     config.completion))
        rank_hidden(confidence, gaussian, view_posterior, config.completion)
        if keep:
            probs = probs.copy() if probs is gaussian else probs
            probs[taken] = one_hot_rows(index[taken], completion.probability[taken],
                                        probs.shape[1])
    if shape_evidence is not None and config.shapes.enabled:
        checked = shape_checked(index, confidence, probs if keep else None, points_world,
                                shape_evidence, config, view_posterior,
                                completion if completes else None)
        probs = probs if checked is None else checked
    raw = index_to_raw(index).astype(np.uint32)
    return PointLabels(raw, confidence, probs if keep else None, gaussian if keep else None,
                       moving if keep else None)


def gaussian_keeps(vote: np.ndarray, moving: np.ndarray | None, completion: Completion,
                   view_posterior: ViewPosterior | None, evidence: ShapeEvidence | None,
                   cfg: CompletionConfig) -> np.ndarray | None:
    """bool [N] or None (none): the unseen points that keep the Gaussians' class instead of the
    completion's: those a camera framed but no view saw (`cfg.hidden_keeps_gaussians`; near
    them the Gaussians were fitted to those images) and, with the motion guard on (moving [N]
    the shares), what the 4D model moves (:func:`moving_keeps`; static geometry cannot know
    it). vote [N, K]: the Gaussians' vote."""
    keeps = hidden_kept(view_posterior, cfg)
    if moving is not None:
        guarded = moving_keeps(moving, vote, completion, evidence, cfg)
        keeps = guarded if keeps is None else keeps | guarded
    return keeps


def hidden_kept(view_posterior: ViewPosterior | None, cfg: CompletionConfig
                ) -> np.ndarray | None:
    """bool [N]: the points a camera framed but no view saw, where they keep the Gaussians'
    class (`cfg.hidden_keeps_gaussians`); None where the rule is off or nothing was recorded."""
    if not cfg.hidden_keeps_gaussians or view_posterior is None:
        return None
    return view_posterior.hidden


def rank_hidden(confidence: np.ndarray, vote: np.ndarray, view_posterior: ViewPosterior | None,
                cfg: CompletionConfig) -> None:
    """In place on confidence [N]: the hidden points that keep the Gaussians' class (vote [N, K])
    rank as the completed points do, at ``cfg.confidence_scale`` × the vote's top probability:
    both are labels of points no view saw."""
    hidden = hidden_kept(view_posterior, cfg)
    if hidden is not None:
        confidence[hidden] = cfg.confidence_scale * np.minimum(vote[hidden].max(axis=1), BELOW_ONE)


def moving_keeps(moving: np.ndarray, vote: np.ndarray, completion: Completion,
                 evidence: ShapeEvidence | None, cfg: CompletionConfig) -> np.ndarray:
    """bool [N]: the points whose vote is more than `cfg.moving_share_max` from moving Gaussians
    (moving [N], the shares), whose Gaussians' vote (vote [N, K]; only unseen points matter)
    gives its top class at least `cfg.moving_min_vote` and another class than the completion's
    (where both agree the completion's confidence ranks the point) and, where the shape evidence
    gives heights, that stand at least `cfg.moving_min_height_m` above the ground: they keep the
    Gaussians' class and confidence."""
    keeps = ((moving > cfg.moving_share_max) & (vote.argmax(axis=1) != completion.labels)
             & (vote.max(axis=1) >= cfg.moving_min_vote))
    if evidence is not None:
        keeps &= evidence.height >= cfg.moving_min_height_m
    return keeps


def shape_checked(index: np.ndarray, confidence: np.ndarray, probs: np.ndarray | None,
                  points_world: np.ndarray, evidence: ShapeEvidence, config: ExtractConfig,
                  view_posterior: ViewPosterior | None, completion: Completion | None
                  ) -> np.ndarray | None:
    """The shape checks on one scan's labels index int [N] and confidence float32 [N] (in
    place); probs float32 [N, K] or None: the distribution to keep, returned with the
    relabelled rows on their new class (a copy; None stays None)."""
    changed = check_shapes(index, confidence, points_world, evidence, config.shapes,
                           view_posterior, completion)
    if probs is None:
        return None
    probs = probs.copy()
    # the row's old maximum, at least ARGMAX_FLOOR, on the new class keeps argmax = label
    peak = np.maximum(probs[changed].max(axis=1), ARGMAX_FLOOR)
    probs[changed] = one_hot_rows(index[changed], peak, probs.shape[1])
    return probs


def one_hot_rows(index: np.ndarray, probability: np.ndarray, num_classes: int) -> np.ndarray:
    """float32 [N, K]: `probability` [N] on class `index` [N], the rest spread evenly (the
    completion keeps only its top class per point)."""
    rest = (1.0 - probability) / max(num_classes - 1, 1)
    rows = np.repeat(rest[:, None], num_classes, axis=1).astype(np.float32)
    rows[np.arange(index.size), index] = probability
    return rows
