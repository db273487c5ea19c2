"""Geometric completion: a class for the LiDAR points that no camera of the chunk saw.

A forward camera sees about a quarter of a 360° sweep; over a short chunk most returns (behind
and beside the car) are never in any image, and the Gaussians there carry no semantics. Their
class is read from the LiDAR geometry instead: a small classifier is fitted, per chunk, on the
points the chunk's camera views did label (their per-voxel vote over the chunk's frames,
`splatlabel.extract.views`), and applied to the points they did not.

The classifier works on the voxels (``voxel_size``) of the chunk's accumulated returns in the
world frame, not on each return: static surfaces are swept many times, so this is several times
fewer rows, and the cost grows with the scene's extent rather than with the chunk's length. A
voxel's label is the most frequent view label of its returns; each return takes its voxel's
prediction. Per voxel (:func:`voxel_features`), at the mean of its returns:

* height above the local ground: the point's z minus the lowest ``ground_percentile`` of the
  returns in its ``ground_cell`` XY cell, taken as the minimum over the 3 x 3 cells around it;
* the mean intensity of its returns;
* for each radius of ``radii``, the shape of its ``neighbours`` nearest returns (of every
  ``cloud_stride``-th return): linearity, planarity and scattering from the covariance's
  eigenvalues, the verticality of the normal, the spread, the neighbour count and the height span.

A point that a camera of the chunk framed but no view saw unoccluded (`hidden_keeps_gaussians`)
keeps the Gaussians' class too: near it they were fitted to those images.

With the motion guard on (`moving_share_max` below 1; off by default), a point whose Gaussians
the 4D model moves (more than that share of its vote), that stands `moving_min_height_m` above
the ground and that they give another class by a vote of at least `moving_min_vote` keeps their
class
(:func:`splatlabel.extract.points.moving_keeps`): a static classifier of geometry cannot tell a
passing car from the building behind it, and the road beside the car does not move.

The classifier (:func:`fit_classifier`) is a two-layer MLP trained by Adam on standardised
features, with a fixed seed and torch's CPU kernels: the same chunk gives the same labels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

CELL_KEY_STRIDE = 1 << 21  # XY cell indices are packed as ix * stride + iy (|index| < 2^20)
EIGEN_FLOOR = 1e-9  # eigenvalues are floored here before ratios (flat or empty neighbourhoods)
FEATURE_STD_FLOOR = 1e-6  # a constant feature is divided by this instead of 0
FEATURE_BLOCK = 1 << 18  # points whose neighbourhoods are held in memory at once
SHAPE_FEATURES = 7  # columns shape_features gives per radius
BELOW_ONE = np.float32(0.999)  # probability cap: a completed point stays below `scale`


@dataclass(frozen=True)
class CompletionConfig:
    """Geometric completion of points no camera saw (see the module docstring)."""

    enabled: bool = True
    """False: such points keep the Gaussians' nearest-informed fallback."""
    voxel_size: float = 0.1
    """Metres, voxels of the accumulated returns the classifier labels."""
    ground_cell: float = 1.0
    """Metres, XY cell of the local ground height."""
    ground_percentile: float = 5.0
    """Percentile of a cell's heights taken as its ground."""
    radii: tuple[float, ...] = (0.5, 1.5)
    """Metres, neighbourhoods of the shape features."""
    neighbours: int = 16
    """Returns in each neighbourhood."""
    cloud_stride: int = 3
    """Every n-th accumulated return makes the neighbourhood cloud."""
    hidden: int = 64
    """Width of the classifier's two hidden layers."""
    steps: int = 300
    """Adam steps of the classifier."""
    batch: int = 8192
    """Labelled points per step."""
    learning_rate: float = 1e-2
    """Adam's step size."""
    max_train_points: int = 400_000
    """Labelled points kept for fitting (a seeded subset)."""
    min_train_points: int = 1000
    """Fewer labelled points: no completion (nothing to learn from)."""
    seed: int = 0
    """Seeds the subset, the initial weights and the batches."""
    confidence_scale: float = 0.5
    """A completed point's confidence = this x the classifier's probability: ranked among the
    camera-seen points by it, not all after them."""
    moving_share_max: float = 1.0
    """A point whose Gaussian vote is more than this share from moving Gaussians keeps their class
    (the motion guard: the 4D model tracks it, static geometry cannot know it); 1 keeps none, the
    default (the 4D model's class of such points was measured right less often; 0.5 the option)."""
    moving_min_height_m: float = 0.2
    """Metres above the local ground a point must stand to keep the moving Gaussians' class: the
    ground under and beside a moving actor does not move (needs the shape evidence's heights)."""
    hidden_keeps_gaussians: bool = True
    """A point some camera's image held but no view saw (hidden behind nearer returns) keeps the
    Gaussians' class, confidence `confidence_scale` x their vote's top probability: they were
    fitted to those images around it, the geometry only to seen points."""
    moving_min_vote: float = 0.5
    """Least top probability of the Gaussians' vote for a moving point to keep its class: a vote
    without a majority class is no surer than the geometry's."""


def cell_keys(xy: np.ndarray, cell: float, offset: tuple[int, int] = (0, 0)) -> np.ndarray:
    """int64 [N] packed XY cell index of points xy [N, 2], shifted by `offset` cells."""
    ij = np.floor(xy / cell).astype(np.int64) + np.asarray(offset, dtype=np.int64)
    return ij[:, 0] * CELL_KEY_STRIDE + ij[:, 1]


def ground_heights(cloud: np.ndarray, cell: float, percentile: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(sorted cell keys [C], ground height [C]) of the cells of a cloud [M, 3]."""
    keys = cell_keys(cloud[:, :2], cell)
    order = np.lexsort((cloud[:, 2], keys))
    keys, z = keys[order], cloud[order, 2]
    unique, start, count = np.unique(keys, return_index=True, return_counts=True)
    pick = start + np.floor((count - 1) * percentile / 100.0).astype(np.int64)
    return unique, z[pick]


def local_ground(points: np.ndarray, keys: np.ndarray, ground: np.ndarray,
                 cell: float) -> np.ndarray:
    """float64 [N]: the lowest ground height of the 3 x 3 cells around each point [N, 3]."""
    best = np.full(len(points), np.inf)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            k = cell_keys(points[:, :2], cell, (dx, dy))
            at = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
            found = keys[at] == k
            best = np.where(found, np.minimum(best, ground[at]), best)
    return np.where(np.isfinite(best), best, points[:, 2])


def shape_features(points: np.ndarray, tree: cKDTree, cloud: np.ndarray, radius: float,
                   neighbours: int) -> np.ndarray:
    """float32 [N, 7] local shape of each point [N, 3] among its neighbours in `cloud`, in
    blocks of FEATURE_BLOCK points (the neighbourhoods of a long chunk would take gigabytes)."""
    return np.concatenate([block_shape(points[k:k + FEATURE_BLOCK], tree, cloud, radius,
                                       neighbours)
                           for k in range(0, len(points), FEATURE_BLOCK)] or
                          [np.zeros((0, SHAPE_FEATURES), np.float32)])


def block_shape(points: np.ndarray, tree: cKDTree, cloud: np.ndarray, radius: float,
                neighbours: int) -> np.ndarray:
    """shape_features of one block of points."""
    dist, ids = tree.query(points, k=neighbours, distance_upper_bound=radius)
    valid = np.isfinite(dist)
    near = np.where(valid[..., None], cloud[np.minimum(ids, len(cloud) - 1)], points[:, None])
    count = np.maximum(valid.sum(axis=1), 1)
    mean = (near * valid[..., None]).sum(axis=1) / count[:, None]
    offsets = (near - mean[:, None]) * valid[..., None]
    cov = np.einsum("nki,nkj->nij", offsets, offsets) / count[:, None, None]
    values, vectors = np.linalg.eigh(cov)
    small, mid, large = (np.maximum(values[:, k], EIGEN_FLOOR) for k in range(3))
    span = np.where(valid, near[..., 2], -np.inf).max(1) - np.where(valid, near[..., 2],
                                                                     np.inf).min(1)
    return np.stack([(large - mid) / large, (mid - small) / large, small / large,
                     np.abs(vectors[:, 2, 0]), np.sqrt(large), count / neighbours,
                     np.where(np.isfinite(span), span, 0.0)], axis=1).astype(np.float32)


@dataclass(frozen=True)
class Completion:
    """The geometry's class of each return of one frame."""

    labels: np.ndarray  # int16 [N] class index, -1 = none
    probability: np.ndarray  # float32 [N] the classifier's probability of that class
    alternative: np.ndarray | None = None  # int16 [N] its most probable class outside the
    # classes complete_chunk was told to leave out (-1 = none); None = not asked for

    def apply(self, index: np.ndarray, confidence: np.ndarray, view_labels: np.ndarray,
              scale: float, keep: np.ndarray | None = None) -> np.ndarray:
        """bool [N]: the returns no view saw that the geometry labels, but those `keep` [N]
        marks; their class index and confidence (in place) become the geometry's, confidence
        ``scale · probability``."""
        if self.labels.shape != view_labels.shape:
            raise ValueError(f"completion labels {self.labels.shape} and view labels "
                             f"{view_labels.shape} differ")
        taken = (view_labels < 0) & (self.labels >= 0)
        if keep is not None:
            taken &= ~np.asarray(keep, dtype=bool)
        index[taken] = self.labels[taken]
        confidence[taken] = scale * np.minimum(self.probability[taken], BELOW_ONE)
        return taken


@dataclass(frozen=True)
class Voxels:
    """The voxels of a chunk's accumulated returns."""

    centres: np.ndarray  # float64 [V, 3] mean position of each voxel's returns
    intensity: np.ndarray  # float32 [V] mean intensity of its returns
    of_return: np.ndarray  # int64 [M] voxel of each accumulated return (frames concatenated)


def voxelise(frames: list[np.ndarray], size: float) -> Voxels:
    """Voxels of the returns of every frame ([N_i, 4] world x, y, z, intensity)."""
    returns = np.concatenate([np.asarray(f, dtype=np.float64) for f in frames])
    cells = np.floor(returns[:, :3] / size).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    packed = (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    _, of_return, counts = np.unique(packed, return_inverse=True, return_counts=True)
    of_return = of_return.reshape(-1)
    means = np.stack([np.bincount(of_return, returns[:, k], counts.size) for k in range(4)],
                     axis=1) / counts[:, None]
    return Voxels(means[:, :3], means[:, 3].astype(np.float32), of_return)


def height_above_ground(centres: np.ndarray, cfg: CompletionConfig) -> np.ndarray:
    """float64 [V]: each voxel centre's [V, 3] height above the local ground of the centres."""
    keys, ground = ground_heights(centres, cfg.ground_cell, cfg.ground_percentile)
    return centres[:, 2] - local_ground(centres, keys, ground, cfg.ground_cell)


def voxel_features(voxels: Voxels, cfg: CompletionConfig) -> np.ndarray:
    """float32 [V, F] features of each voxel (module docstring)."""
    centres = voxels.centres
    height = height_above_ground(centres, cfg)
    tree = cKDTree(centres)
    parts = [height[:, None].astype(np.float32), voxels.intensity[:, None]]
    parts += [shape_features(centres, tree, centres, r, cfg.neighbours) for r in cfg.radii]
    return np.concatenate(parts, axis=1)


def voxel_labels(of_return: np.ndarray, labels: np.ndarray, voxels: int,
                 num_classes: int) -> np.ndarray:
    """int64 [V]: the most frequent label >= 0 of each voxel's returns, -1 where none has one."""
    seen = labels >= 0
    counts = np.bincount(of_return[seen] * num_classes + labels[seen],
                         minlength=voxels * num_classes).reshape(voxels, num_classes)
    return np.where(counts.sum(axis=1) > 0, counts.argmax(axis=1), -1)


@dataclass
class GeometryClassifier:
    """A fitted classifier: standardisation and MLP weights."""

    mean: np.ndarray  # float32 [F]
    std: np.ndarray  # float32 [F]
    net: torch.nn.Module  # [F] -> [K] logits

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Class probabilities float32 [N, K] of features [N, F]."""
        x = torch.from_numpy((features - self.mean) / self.std)
        with torch.no_grad():
            return torch.softmax(self.net(x), dim=1).numpy().astype(np.float32)


def fit_classifier(features: np.ndarray, labels: np.ndarray, num_classes: int,
                   cfg: CompletionConfig) -> GeometryClassifier | None:
    """An MLP fitted to the labelled rows (labels [N] >= 0) of features [N, F]; None when fewer
    than `min_train_points` are labelled."""
    rows = np.flatnonzero(labels >= 0)
    if rows.size < cfg.min_train_points:
        return None
    rng = np.random.default_rng(cfg.seed)
    if rows.size > cfg.max_train_points:
        rows = np.sort(rng.choice(rows, cfg.max_train_points, replace=False))
    x = features[rows]
    mean = x.mean(axis=0)
    std = np.maximum(x.std(axis=0), FEATURE_STD_FLOOR)
    generator = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], cfg.hidden), torch.nn.ReLU(),
                              torch.nn.Linear(cfg.hidden, cfg.hidden), torch.nn.ReLU(),
                              torch.nn.Linear(cfg.hidden, num_classes))
    inputs = torch.from_numpy(((x - mean) / std).astype(np.float32))
    targets = torch.from_numpy(labels[rows].astype(np.int64))
    optimiser = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
    for _ in range(cfg.steps):
        batch = torch.randint(len(inputs), (min(cfg.batch, len(inputs)),), generator=generator)
        loss = torch.nn.functional.cross_entropy(net(inputs[batch]), targets[batch])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return GeometryClassifier(mean.astype(np.float32), std.astype(np.float32), net.eval())


def world_returns(seq, i: int) -> np.ndarray:
    """float64 [N, 4]: frame i's returns in the world frame (x, y, z) with their intensity."""
    scan = np.asarray(seq.scan(i), dtype=np.float64)
    pose = seq.pose(i)
    return np.concatenate([scan[:, :3] @ pose[:3, :3].T + pose[:3, 3], scan[:, 3:4]], axis=1)


def complete_chunk(frames: list[np.ndarray], view_labels: list[np.ndarray], num_classes: int,
                   cfg: CompletionConfig, leave_out: np.ndarray | None = None
                   ) -> list[Completion] | None:
    """Per frame, the geometry's class of every return (the caller uses it where the views saw
    nothing), or None when too few voxels were seen to fit the classifier.

    frames: per frame, [N_i, 4] world returns with intensity; view_labels: per frame, int [N_i]
    the views' class of each return, -1 where no view saw it; leave_out: int [L] class indices; when
    given, each Completion also names the most probable class outside them (`alternative`).
    """
    voxels = voxelise(frames, cfg.voxel_size)
    targets = voxel_labels(voxels.of_return, np.concatenate(view_labels).astype(np.int64),
                           len(voxels.centres), num_classes)
    features = voxel_features(voxels, cfg)
    classifier = fit_classifier(features, targets, num_classes, cfg)
    if classifier is None:
        return None
    probs = classifier.predict(features)
    label, prob = probs.argmax(axis=1).astype(np.int16), probs.max(axis=1)
    alternative = None
    if leave_out is not None:
        others = np.setdiff1d(np.arange(num_classes), leave_out)
        alternative = others[probs[:, others].argmax(axis=1)].astype(np.int16)
    bounds = np.cumsum([0] + [len(f) for f in frames])
    per_return = [voxels.of_return[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    return [Completion(label[v], prob[v], None if alternative is None else alternative[v])
            for v in per_return]
