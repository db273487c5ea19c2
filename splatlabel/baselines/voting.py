"""Multi-frame voting baseline (LeAP-like): a world voxel map of accumulated log-probabilities.

1. **Map**: every scan of the window goes to the world frame (``Sequence.pose``) and is voxelised
   at :attr:`VotingConfig.voxel_size_m`; a voxel's position is the mean of its points.
2. **Votes**: for every frame j (every :attr:`VotingConfig.view_stride`-th) and camera, each voxel
   that projects into the image in front of the camera, within :attr:`VotingConfig.max_range_m`,
   and is **unoccluded** — its depth is at most the depth seen at its pixel plus
   :attr:`VotingConfig.occlusion_margin_m`, the depth map being frame j's own LiDAR projected into
   that camera, holes min-filled (:func:`splatlabel.eval.domains.lidar_depth_map`) — adds
   ``log(max(p, min_probability))`` of the pixel's soft label to its evidence and counts one view.
   With :attr:`VotingConfig.reject_free_space` a voxel more than the margin *in front of* the
   seen depth does not vote either: that view sees through it (the voxel held a moving object at
   another time), so the pixel's label belongs to the surface behind. Pixels with no LiDAR depth
   (+inf) accept any voxel.
3. **Posterior**: ``softmax(evidence / views)`` — the evidence is divided by the number of views
   (a geometric mean of the views' distributions) so the float32 confidence reflects agreement
   rather than saturating to exactly 1 for every often-seen voxel, which would make one huge tie
   group; ``normalise_by_views=False`` gives the plain product (Bayesian) posterior. Each point
   takes its voxel's posterior argmax, confidence = posterior max; voxels never seen stay
   unlabelled. Moving objects smear across voxels (the baseline has no notion of motion).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from splatlabel.baselines.projection import soft_view
from splatlabel.data.grid import VOXEL_KEY_BITS, VOXEL_KEY_OFFSET, pack_voxel_keys
from splatlabel.eval.domains import DENSIFY_KERNEL_DEG, lidar_depth_map

KEY_BITS = VOXEL_KEY_BITS  # bits per axis of a packed voxel key (±1M voxels = ±200 km at 0.2 m)
KEY_OFFSET = VOXEL_KEY_OFFSET


@dataclass(frozen=True)
class VotingConfig:
    """Settings of the voting baseline (and of the aggregated-LiDAR occupancy built on it)."""

    voxel_size_m: float = 0.2
    """Edge of the world voxels that collect votes."""
    label_width: int = 640
    """Soft labels at most this wide (aspect kept; never upsampled)."""
    view_stride: int = 1
    """Take the images of every n-th frame of the window."""
    occlusion_margin_m: float = 0.5
    """A voxel is unoccluded if depth <= seen depth + this."""
    densify_kernel_deg: tuple[float, float] = DENSIFY_KERNEL_DEG
    """Depth-map min filter, degrees."""
    min_depth_m: float = 0.5
    """Voxels nearer than this to the camera plane do not vote."""
    max_range_m: float = 60.0
    """Voxels farther than this from the camera do not vote."""
    min_probability: float = 1e-3
    """Probabilities are clipped to this before the log."""
    normalise_by_views: bool = True
    """Posterior from mean (not summed) log-probabilities."""
    reject_free_space: bool = True
    """No vote from views that see through the voxel (it moved)."""


@dataclass
class VoxelMap:
    """World voxels of the window's scans, their votes and each point's voxel."""

    keys: np.ndarray  # int64 [V] sorted packed voxel keys
    centers: np.ndarray  # float64 [V, 3] mean world position of each voxel's points
    evidence: np.ndarray  # float32 [V, K] summed log-probabilities
    views: np.ndarray  # int32 [V] number of votes
    point_voxel: dict[int, np.ndarray]  # frame position -> int64 [N_i] voxel of each point
    points: np.ndarray  # float32 [P, 3] every accumulated point in world coordinates
    voxel_of_point: np.ndarray  # int64 [P] voxel of each accumulated point
    framed: np.ndarray  # int32 [V] views whose image holds the voxel, seen or hidden


def voxel_keys(points_world: np.ndarray, voxel_size: float) -> np.ndarray:
    """int64 [N] packed key of the world voxel holding each point [N, 3]."""
    return pack_voxel_keys(np.floor(points_world[:, :3] / voxel_size).astype(np.int64))


def world_points(seq, frame: int) -> np.ndarray:
    """float64 [N, 3] the scan of `frame` in world coordinates."""
    pose = seq.pose(frame)
    return np.asarray(seq.scan(frame))[:, :3].astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]


def build_voxel_map(seq, frames: list[int], num_classes: int, cfg: VotingConfig) -> VoxelMap:
    """Voxelise the scans of `frames` in the world frame (no votes yet)."""
    points = [world_points(seq, i) for i in frames]
    keys = np.concatenate([voxel_keys(p, cfg.voxel_size_m) for p in points])
    unique, inverse = np.unique(keys, return_inverse=True)
    everything = np.concatenate(points)
    counts = np.bincount(inverse, minlength=unique.size).astype(np.float64)
    centers = np.stack([np.bincount(inverse, everything[:, a], unique.size) / counts
                        for a in range(3)], axis=1)
    splits = np.cumsum([p.shape[0] for p in points])[:-1]
    point_voxel = dict(zip(frames, np.split(inverse.astype(np.int64), splits), strict=True))
    return VoxelMap(unique, centers, np.zeros((unique.size, num_classes), dtype=np.float32),
                    np.zeros(unique.size, dtype=np.int32), point_voxel,
                    everything.astype(np.float32), inverse.astype(np.int64),
                    np.zeros(unique.size, dtype=np.int32))


def add_view_votes(vmap: VoxelMap, view, world_to_cam: np.ndarray, depth: np.ndarray,
                   cfg: VotingConfig) -> int:
    """Add one camera view's votes to the map; returns how many voxels voted.

    view: :class:`splatlabel.baselines.projection.SoftView`; world_to_cam: float64 [4, 4];
    depth: float32 [H, W] densified LiDAR depth of the view (native resolution).
    """
    cam = vmap.centers @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    z = cam[:, 2]
    near = np.flatnonzero((z > cfg.min_depth_m) & (np.linalg.norm(cam, axis=1) < cfg.max_range_m))
    z = z[near]
    uv = (cam[near] @ view.camera.K.T)[:, :2] / z[:, None]
    inside = view.camera.in_image(uv, z, cfg.min_depth_m)
    near, uv, z = near[inside], uv[inside], z[inside]
    vmap.framed[near] += 1
    col, row = view.camera.pixel_of(uv).T
    seen = depth[row, col]
    visible = z <= seen + cfg.occlusion_margin_m
    if cfg.reject_free_space:
        visible &= ~np.isfinite(seen) | (z >= seen - cfg.occlusion_margin_m)
    near, uv = near[visible], uv[visible]
    pcol, prow = view.pixels(uv)
    probs = view.probs[:, prow, pcol].T  # [n, K]
    vmap.evidence[near] += np.log(np.maximum(probs, cfg.min_probability))
    vmap.views[near] += 1
    return int(near.size)


def collect_votes(seq, source, vmap: VoxelMap, frames: list[int], cfg: VotingConfig,
                  cams: Sequence[int] | None = None) -> None:
    """Votes of every camera (or of `cams`) of every `view_stride`-th frame of `frames` into
    `vmap`."""
    for j in frames[:: cfg.view_stride]:
        for cam in seq.cameras if cams is None else cams:
            view = soft_view(seq, source, j, cam, cfg.label_width)
            depth = lidar_depth_map(seq.scan(j), view.camera, cfg.densify_kernel_deg,
                                    cfg.min_depth_m)
            world_to_cam = view.camera.T_cam_lidar @ np.linalg.inv(seq.pose(j))
            add_view_votes(vmap, view, world_to_cam, depth, cfg)


def voxel_probabilities(vmap: VoxelMap, cfg: VotingConfig) -> tuple[np.ndarray, np.ndarray]:
    """(bool [V] seen, float64 [S, K] posterior of the S seen voxels, in voxel order)."""
    seen = vmap.views > 0
    logits = vmap.evidence[seen].astype(np.float64)
    if cfg.normalise_by_views:
        logits /= vmap.views[seen, None]
    logits -= logits.max(axis=1, keepdims=True)
    probs = np.exp(logits)
    probs /= probs.sum(axis=1, keepdims=True)
    return seen, probs


def voxel_posterior(vmap: VoxelMap, cfg: VotingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Class index int64 [V] (-1 = never seen) and confidence float32 [V] (NaN = never seen)."""
    seen, probs = voxel_probabilities(vmap, cfg)
    index = np.full(vmap.keys.size, -1, dtype=np.int64)
    conf = np.full(vmap.keys.size, np.nan, dtype=np.float32)
    index[seen] = probs.argmax(axis=1)
    conf[seen] = probs.max(axis=1)
    return index, conf
