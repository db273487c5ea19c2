"""Semantic occupancy at any voxel size from the Gaussians at one frame's time (paper Sec. III-E).

Definitions used here:

* **Occupied** (`OccupancyConfig.geometry`):
  - ``"lidar"`` (default, when the chunk's tagged returns are given as `surface_world`): a voxel
    holding one of the chunk's LiDAR returns that the 4D model keeps at this frame's time
    (`splatlabel.extract.carry`: static surfaces from every sweep, moving actors only where
    they are now). Gaussian ellipsoids are blobby where the model is coarse, so far fewer of
    their voxels are right;
  - ``"gaussians"``, the paper's rule: a voxel whose centre lies within Mahalanobis distance
    `mahalanobis` of an alive, geometry-filtered Gaussian with opacity ≥ `min_opacity`, its
    covariance Σ = R diag(s²) Rᵀ taken into the frame's LiDAR coordinates. Scales are floored
    at `min_reach_voxels` · voxel / `mahalanobis` so that a thin surfel still fills the voxels
    it crosses at any resolution. Each Gaussian's bounding box is splatted into the grid
    (vectorised over batches of Gaussians); moving Gaussians are placed at their time-t
    positions, so they leave no trail.
* **Semantic field**: f(x) = Σ_i w_i(x) p_i / Σ_i w_i(x), w_i(x) = o_i exp(−½ m_i(x)²), with p_i the
  Gaussian's class probabilities, o_i its opacity and m_i the Mahalanobis distance; the sum runs
  over the `field_k` Gaussians whose centres are nearest x (KD-tree), which hold nearly all the
  weight. Where those weights all underflow, the nearest Gaussian's p is used. Only Gaussians
  with informed (not uniform) semantics make the field while any exists
  (`ExtractConfig.min_semantic_certainty`): the ones no camera saw still occupy voxels but take
  the class of their informed neighbours.
* **Class** of an occupied voxel: argmax of the mean of f at its 8 corner vertices.
* **Invalid** (never observed): judged from LiDAR rays — the frame's own scan, plus any further
  scans passed as `extra_scans` (e.g. neighbouring frames of the chunk, each from its own sensor
  origin). Per scan, a range image (`azimuth_res_deg` × `elevation_res_deg` bins holding the
  farthest return, gaps between beams closed by a `fill_bins` max filter); a voxel is observed
  when the ray bin of its centre reaches its range, or when it holds a return. Without a scan no
  voxel is marked invalid. (SemanticKITTI's own `.invalid` comes from many aggregated scans, so a
  single frame marks far more voxels invalid than the ground truth does.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.classes import index_to_raw
from splatlabel.data.grid import VoxelGrid
from splatlabel.extract.config import DEFAULT, ExtractConfig, OccupancyConfig
from splatlabel.extract.gaussians import (
    box_half_extents,
    check_scan,
    inverse_covariances,
    quadric_coefficients,
    quadric_form,
    quat_to_rotmat,
    transform_points,
)
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.points import informative_rows, usable_gaussians
from splatlabel.geometry.rays import RayBins, farthest_returns
from splatlabel.model.state import GaussianFrameState

# Voxel centres converted to angles per slab when judging observation (memory bound).
OBSERVE_SLAB = 2_000_000
# Vertices whose semantic field is evaluated at once (temporaries of a few tens of MB).
FIELD_SLAB = 65_536


class LidarGaussians:
    """Alive, filtered Gaussians in a frame's LiDAR coordinates, ready for grid queries."""

    def __init__(self, state: GaussianFrameState, pose: np.ndarray, min_scale: float,
                 keep: np.ndarray | None = None):
        """state: Gaussians (world); pose [4, 4] LiDAR-to-world; min_scale: metres;
        keep: optional bool mask or index array [N] of the usable Gaussians to take."""
        keep = slice(None) if keep is None else keep
        world_to_lidar = np.linalg.inv(np.asarray(pose, dtype=np.float64))
        self.means = transform_points(world_to_lidar, state.means[keep])  # [N, 3]
        self.rotations = world_to_lidar[:3, :3] @ quat_to_rotmat(state.quats[keep])  # [N, 3, 3]
        self.scales = np.maximum(np.asarray(state.scales[keep], np.float64), min_scale)  # [N, 3]
        self.opacities = np.asarray(state.opacities[keep], dtype=np.float32)  # [N]
        self.sem_probs = np.asarray(state.sem_probs[keep], dtype=np.float32)  # [N, K]
        # Σ⁻¹ as the six coefficients of the quadric x'Σ⁻¹x, float32 (memory traffic per pair)
        self.quadric = quadric_coefficients(
            inverse_covariances(self.rotations, self.scales)).astype(np.float32)  # [N, 6]
        self.means32 = self.means.astype(np.float32)  # [N, 3]

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def subset(self, keep: np.ndarray) -> LidarGaussians:
        """These Gaussians restricted to keep (bool [N] or indices), without recomputing them."""
        part = object.__new__(LidarGaussians)
        for name in ("means", "rotations", "scales", "opacities", "sem_probs", "quadric",
                     "means32"):
            setattr(part, name, getattr(self, name)[keep])
        return part

    def mahalanobis_sq(self, gaussian: np.ndarray, points: np.ndarray) -> np.ndarray:
        """float32 [P]: squared Mahalanobis distance of points [P, 3] to Gaussians gaussian [P]."""
        d = np.asarray(points, dtype=np.float32) - self.means32[gaussian]
        return quadric_form(self.quadric[gaussian], d)


def near_grid(means: np.ndarray, scales: np.ndarray, pose: np.ndarray, grid: VoxelGrid,
              sigma: float, min_scale: float) -> np.ndarray:
    """bool [N]: Gaussians (means [N, 3] world, scales [N, 3]) whose sigma-ellipsoid (scales
    floored at min_scale) may reach within a voxel of the grid (LiDAR frame); pose [4, 4]
    LiDAR -> world.

    A cheap cull before the per-Gaussian covariance work: a real chunk spans a long drive and most
    of its Gaussians are far from one frame's grid.
    """
    world_to_lidar = np.linalg.inv(np.asarray(pose, dtype=np.float64))
    means = transform_points(world_to_lidar, means)
    largest = np.maximum(np.asarray(scales).max(axis=1, initial=0.0), min_scale)
    margin = sigma * largest + grid.voxel_size  # the extra voxel keeps border vertices' neighbours
    low, high = grid.extent
    outside = np.maximum(low - means, 0) + np.maximum(means - high, 0)
    return np.all(outside <= margin[:, None], axis=1)


def _box_ranges(gaussians: LidarGaussians, grid: VoxelGrid, sigma: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) int64 [N, 3]: inclusive voxel-index ranges whose centres the σ-boxes may contain."""
    half = box_half_extents(gaussians.rotations, gaussians.scales, sigma)
    rel_low = (gaussians.means - half - np.asarray(grid.origin)) / grid.voxel_size - 0.5
    rel_high = (gaussians.means + half - np.asarray(grid.origin)) / grid.voxel_size - 0.5
    lo = np.maximum(np.ceil(rel_low), 0).astype(np.int64)
    hi = np.minimum(np.floor(rel_high), np.asarray(grid.dims) - 1).astype(np.int64)
    return lo, hi


def _box_pairs(lo: np.ndarray, hi: np.ndarray, owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(gaussian [P], voxel index [P, 3]) of every voxel in the boxes lo..hi [B, 3] (inclusive);
    owner [B] is the Gaussian of each box."""
    # int32 halves the memory traffic; a batch holds far fewer than 2^31 pairs (max_pairs).
    extent = np.maximum(hi - lo + 1, 0).astype(np.int32)
    counts = extent.prod(axis=1)
    local_box = np.repeat(np.arange(len(lo), dtype=np.int32), counts)
    starts = (np.cumsum(counts) - counts).astype(np.int32)
    local = np.arange(int(counts.sum()), dtype=np.int32) - np.repeat(starts, counts)
    ey, ez = extent[local_box, 1], extent[local_box, 2]
    offset = np.stack([local // (ey * ez), (local // ez) % ey, local % ez], axis=1)
    return owner[local_box], lo[local_box].astype(np.int32) + offset


def _split_large_boxes(lo: np.ndarray, hi: np.ndarray, max_pairs: int
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, owner): boxes [B, 3] with more than max_pairs voxels cut into x slabs that each
    hold at most max_pairs (one x layer at least), so a huge Gaussian cannot exhaust memory."""
    extent = np.maximum(hi - lo + 1, 0)
    owner = np.arange(len(lo))
    large = np.flatnonzero(extent.prod(axis=1) > max_pairs)
    if large.size == 0:
        return lo, hi, owner
    pieces_lo, pieces_hi, pieces_owner = [lo], [hi], [owner]
    for g in large:
        width = max(1, max_pairs // int(extent[g, 1] * extent[g, 2]))
        starts = np.arange(lo[g, 0], hi[g, 0] + 1, width)
        slab_lo = np.repeat(lo[g][None], len(starts), axis=0)
        slab_hi = np.repeat(hi[g][None], len(starts), axis=0)
        slab_lo[:, 0], slab_hi[:, 0] = starts, np.minimum(starts + width - 1, hi[g, 0])
        pieces_lo.append(slab_lo)
        pieces_hi.append(slab_hi)
        pieces_owner.append(np.full(len(starts), g))
    keep = np.ones(len(lo), dtype=bool)
    keep[large] = False
    pieces_lo[0], pieces_hi[0], pieces_owner[0] = lo[keep], hi[keep], owner[keep]
    return np.concatenate(pieces_lo), np.concatenate(pieces_hi), np.concatenate(pieces_owner)


def _pair_batches(counts: np.ndarray, max_pairs: int) -> list[tuple[int, int]]:
    """[first, stop) Gaussian ranges whose pair counts [N] sum to about `max_pairs` each."""
    cumulative = np.cumsum(counts)
    bounds, first = [], 0
    while first < len(counts):
        base = cumulative[first - 1] if first else 0
        stop = int(np.searchsorted(cumulative, base + max_pairs, side="right"))
        stop = max(stop, first + 1)
        bounds.append((first, stop))
        first = stop
    return bounds


def occupied_voxels(gaussians: LidarGaussians, grid: VoxelGrid, cfg: OccupancyConfig) -> np.ndarray:
    """bool [nx, ny, nz]: voxels whose centre lies inside a Gaussian (Mahalanobis ≤ threshold)."""
    occupied = np.zeros(int(np.prod(grid.dims)), dtype=bool)
    if len(gaussians) == 0:
        return occupied.reshape(grid.dims)
    lo, hi, owner = _split_large_boxes(*_box_ranges(gaussians, grid, cfg.mahalanobis),
                                       cfg.max_pairs)
    counts = np.maximum(hi - lo + 1, 0).prod(axis=1)
    centre_origin = (np.asarray(grid.origin) + 0.5 * grid.voxel_size).astype(np.float32)
    threshold_sq = cfg.mahalanobis ** 2
    for first, stop in _pair_batches(counts, cfg.max_pairs):
        gaussian, index = _box_pairs(lo[first:stop], hi[first:stop], owner[first:stop])
        centres = centre_origin + index.astype(np.float32) * np.float32(grid.voxel_size)
        inside = gaussians.mahalanobis_sq(gaussian, centres) <= threshold_sq
        occupied[np.ravel_multi_index(index[inside].T, grid.dims)] = True
    return occupied.reshape(grid.dims)


def semantic_field(gaussians: LidarGaussians, points: np.ndarray, tree: cKDTree,
                   k: int, workers: int) -> np.ndarray:
    """float32 [P, K]: the semantic field f at points [P, 3] (LiDAR coordinates), see module doc.

    Evaluated in slabs of FIELD_SLAB points so the [slab, k, ...] temporaries stay cache-sized.
    """
    field = np.empty((len(points), gaussians.sem_probs.shape[1]), dtype=np.float32)
    for start in range(0, len(points), FIELD_SLAB):
        slab = points[start:start + FIELD_SLAB]
        field[start:start + len(slab)] = _field_slab(gaussians, slab, tree, k, workers)
    return field


def _field_slab(gaussians: LidarGaussians, points: np.ndarray, tree: cKDTree, k: int,
                workers: int) -> np.ndarray:
    """float32 [P, K]: f at points [P, 3] from each point's k nearest Gaussian centres."""
    k = min(k, len(gaussians))
    _, nbr = tree.query(points, k=k, workers=workers)
    nbr = nbr.reshape(len(points), k)
    d = points.astype(np.float32)[:, None, :] - gaussians.means32[nbr]  # [P, k, 3]
    m_sq = quadric_form(gaussians.quadric[nbr], d)  # [P, k]
    weights = gaussians.opacities[nbr] * np.exp(-0.5 * m_sq)  # [P, k] float32
    field = np.einsum("pk,pkc->pc", weights, gaussians.sem_probs[nbr])
    total = weights.sum(axis=1, keepdims=True)
    field = np.divide(field, total, out=np.zeros_like(field), where=total > 0)
    empty = total[:, 0] <= 0
    field[empty] = gaussians.sem_probs[nbr[empty, 0]]
    return field


def voxel_classes(gaussians: LidarGaussians, grid: VoxelGrid, occupied: np.ndarray,
                  cfg: OccupancyConfig) -> np.ndarray:
    """int64 [M]: class of each occupied voxel (C order): argmax of its 8 corners' mean field.

    gaussians: those the field is made of (they need not be the ones that occupy);
    occupied: bool [nx, ny, nz] in the grid's dims, M of them set.
    """
    voxel_index = np.argwhere(occupied)  # [M, 3]
    if voxel_index.size == 0:
        return np.zeros(0, dtype=np.int64)
    corner_offsets = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    # Corners are shared by neighbouring voxels: mark the needed vertices on the (n+1)^3 lattice
    # and evaluate the field once per vertex (a dense mark + cumsum, no sort).
    needed = np.zeros(tuple(d + 1 for d in grid.dims), dtype=bool)
    nx, ny, nz = grid.dims
    for a, b, c in corner_offsets:
        needed[a:a + nx, b:b + ny, c:c + nz] |= occupied
    vertex_number = np.cumsum(needed.reshape(-1), dtype=np.int64).reshape(needed.shape) - 1
    vertex_xyz = np.asarray(grid.origin) + np.argwhere(needed) * grid.voxel_size
    tree = cKDTree(gaussians.means, balanced_tree=False, compact_nodes=False)
    field = semantic_field(gaussians, vertex_xyz, tree, cfg.field_k, cfg.workers)
    mean = np.zeros((len(voxel_index), field.shape[1]), dtype=np.float32)
    for a, b, c in corner_offsets:
        corner = vertex_number[voxel_index[:, 0] + a, voxel_index[:, 1] + b, voxel_index[:, 2] + c]
        mean += field[corner]
    return np.argmax(mean, axis=1)


def observed_voxels(points_lidar: np.ndarray, grid: VoxelGrid, cfg: OccupancyConfig,
                    scan_to_frame: np.ndarray | None = None) -> np.ndarray:
    """bool [nx, ny, nz]: voxels observed by one scan's rays.

    points_lidar: [N, >=3] the scan in its own LiDAR coordinates (rays start at its origin);
    scan_to_frame: [4, 4] that LiDAR's pose in the grid's frame (None = the grid's own scan).
    """
    bins = RayBins(cfg.azimuth_res_deg, cfg.elevation_res_deg)
    points = np.asarray(points_lidar, dtype=np.float64)[:, :3]
    reach = farthest_returns(points, bins, cfg.fill_bins)
    to_scan = np.eye(4) if scan_to_frame is None else np.linalg.inv(scan_to_frame)
    centres = grid.centers().reshape(-1, 3)
    observed = np.empty(len(centres), dtype=bool)
    for start in range(0, len(centres), OBSERVE_SLAB):
        el, az, rng = bins.locate(transform_points(to_scan, centres[start:start + OBSERVE_SLAB]))
        observed[start:start + len(rng)] = rng <= reach[el, az]
    frame_points = points if scan_to_frame is None else transform_points(scan_to_frame, points)
    return observed.reshape(grid.dims) | grid.occupied_by(frame_points)  # voxels holding a return


def surface_voxels(surface_world: np.ndarray, pose: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """bool [nx, ny, nz]: voxels holding at least one of the world points surface_world [M, 3];
    pose [4, 4] LiDAR-to-world of the grid's frame."""
    return grid.occupied_by(
        transform_points(np.linalg.inv(np.asarray(pose, dtype=np.float64)), surface_world))


def occupying_gaussians(state: GaussianFrameState, pose: np.ndarray, rows: np.ndarray,
                        grid: VoxelGrid, cfg: OccupancyConfig, ellipsoids: bool
                        ) -> tuple[np.ndarray, LidarGaussians]:
    """(rows, their LidarGaussians) of the usable rows [M] that can reach the grid; with
    ellipsoids (the "gaussians" geometry) only those bright enough to occupy voxels."""
    if ellipsoids:
        rows = rows[np.asarray(state.opacities)[rows] >= cfg.min_opacity]
    min_scale = cfg.min_reach_voxels * grid.voxel_size / cfg.mahalanobis
    rows = rows[near_grid(state.means[rows], state.scales[rows], pose, grid, cfg.mahalanobis,
                          min_scale)]
    return rows, LidarGaussians(state, pose, min_scale, rows)


def occupancy_grid(state: GaussianFrameState, pose: np.ndarray, config: ExtractConfig = DEFAULT,
                   grid: VoxelGrid | None = None, *, points_lidar: np.ndarray | None = None,
                   support: LidarSupport | None = None,
                   extra_scans: Sequence[tuple[np.ndarray, np.ndarray]] = (),
                   surface_world: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Semantic occupancy of one frame.

    state: the chunk's Gaussians at the frame's time (world); pose [4, 4] LiDAR-to-world; grid:
    defaults to `config.occupancy.grid`; points_lidar [N, >=3]: the frame's scan, used to mark
    never-observed voxels; support: the chunk's LiDAR support for the geometry filter;
    extra_scans: (points [M, >=3] in their LiDAR coordinates, pose [4, 4] LiDAR-to-world) of
    further scans whose rays also count as observations; surface_world [S, 3]: the chunk's LiDAR
    returns that hold at this frame (`StitchedStates.surface`), which occupy the voxels holding
    them when `occupancy.geometry` is "lidar" (without them, the Gaussians' ellipsoids do).
    Returns (labels uint16 [nx, ny, nz] raw ids, 0 = empty; invalid bool [nx, ny, nz]).
    """
    cfg = config.occupancy
    grid = grid or cfg.grid
    check_scan(np.zeros((0, 3)) if points_lidar is None else points_lidar, pose)
    from_lidar = cfg.geometry == "lidar" and surface_world is not None
    rows, gaussians = occupying_gaussians(state, pose, usable_gaussians(state, config, support),
                                          grid, cfg, ellipsoids=not from_lidar)
    occupied = (surface_voxels(surface_world, pose, grid) if from_lidar
                else occupied_voxels(gaussians, grid, cfg))
    if len(gaussians) == 0:
        occupied[:] = False  # no Gaussian to give a class
    labels = np.zeros(grid.dims, dtype=np.uint16)
    informed = informative_rows(state, rows, config.min_semantic_certainty)
    field_gaussians = (gaussians if informed.size == rows.size
                       else gaussians.subset(np.isin(rows, informed)))
    classes = voxel_classes(field_gaussians, grid, occupied, cfg)
    labels[occupied] = index_to_raw(classes).astype(np.uint16)
    if points_lidar is None:
        return labels, np.zeros(grid.dims, dtype=bool)
    observed = observed_voxels(points_lidar, grid, cfg)
    world_to_frame = np.linalg.inv(np.asarray(pose, dtype=np.float64))
    for scan, scan_pose in extra_scans:
        observed |= observed_voxels(scan, grid, cfg, world_to_frame @ scan_pose)
    return labels, ~observed
