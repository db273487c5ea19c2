"""Exact semantic occupancy of one frame in the SSC layout, from the scene at that frame's time.

Rules (in the frame's LiDAR coordinates, grid :data:`splatlabel.data.grid.SSC_GRID`):

* a voxel that touches a solid gets that solid's raw id (later solids win: static world first,
  then actors, as they exist at this frame's time — no trails). "Touches" is tested as: the voxel
  centre lies inside the solid grown by half a voxel along each grid axis, converted into the
  solid's own axes (:func:`touch_pad`), so LiDAR points on a surface fall in labelled voxels;
* in each voxel column, the voxel that contains the ground surface below the column's centre
  (z = 0 on road / parking, the curb height elsewhere) gets that ground class, unless a solid
  claims the voxel;
* ``invalid`` marks voxels that can never be observed: every voxel below the ground layer, and
  voxels deeper than one voxel inside a solid (their label is still the solid's class).
"""

from __future__ import annotations

import numpy as np

from splatlabel.data.grid import SSC_GRID, VoxelGrid

from .primitives import BOX, CYLINDER, Primitives, inside, world_aabb
from .scene import Scene

INTERIOR_DEPTH_VOXELS = 1.0  # voxels deeper than this inside a solid are unobservable


def touch_pad(prims: Primitives, p: int, grid_yaw: float, voxel_size: float) -> np.ndarray:
    """float64 [3] growth of solid p (its local axes) that covers every voxel touching it."""
    half = 0.5 * voxel_size
    kind = int(prims.kind[p])
    if kind == BOX:
        rel = float(prims.yaw[p]) - grid_yaw
        xy = half * (abs(np.cos(rel)) + abs(np.sin(rel)))
        return np.array([xy, xy, half])
    if kind == CYLINDER:
        return np.array([half * np.sqrt(2.0), half * np.sqrt(2.0), half])
    return np.full(3, half * np.sqrt(3.0))


def _axes(grid: VoxelGrid) -> list[np.ndarray]:
    return [grid.origin[a] + (np.arange(grid.dims[a]) + 0.5) * grid.voxel_size for a in range(3)]


def frame_occupancy(scene: Scene, frame: int, prims: Primitives,
                    grid: VoxelGrid = SSC_GRID) -> tuple[np.ndarray, np.ndarray]:
    """uint16 [nx, ny, nz] raw ids (0 = empty) and bool [nx, ny, nz] invalid of one frame."""
    pose = scene.lidar_poses[frame]
    labels = np.zeros(grid.dims, dtype=np.uint16)
    invalid = np.zeros(grid.dims, dtype=bool)
    ax = _axes(grid)
    xy = np.stack(np.meshgrid(ax[0], ax[1], indexing="ij"), axis=-1)
    world_xy = xy @ pose[:2, :2].T + pose[:2, 3]
    ground_raw = scene.ground.lookup(world_xy)
    surface = np.where(scene.ground.raised(ground_raw), scene.ground.curb_height, 0.0)
    # Layer of each column's surface (world height -> LiDAR z -> voxel index).
    k_ground = np.floor((surface - pose[2, 3] - grid.origin[2]) / grid.voxel_size).astype(int)
    i, j = np.nonzero((k_ground >= 0) & (k_ground < grid.dims[2]))
    labels[i, j, k_ground[i, j]] = ground_raw[i, j]
    invalid |= np.arange(grid.dims[2])[None, None, :] < k_ground[..., None]
    world_to_lidar = np.linalg.inv(pose)
    grid_yaw = float(np.arctan2(pose[1, 0], pose[0, 0]))
    for p in range(len(prims)):
        pad = touch_pad(prims, p, grid_yaw, grid.voxel_size)
        block = _index_block(grid, world_to_lidar, world_aabb(prims, p), float(pad.max()))
        if block is None:
            continue
        block_axes = [a[b] for a, b in zip(ax, block, strict=True)]
        centres = np.stack(np.meshgrid(*block_axes, indexing="ij"), -1)
        world = centres @ pose[:3, :3].T + pose[:3, 3]
        occupied = inside(prims, p, world, pad)
        if not occupied.any():
            continue
        labels[block][occupied] = prims.raw[p]
        deep = inside(prims, p, world, -INTERIOR_DEPTH_VOXELS * grid.voxel_size)
        invalid[block] |= deep
    return labels, invalid


def _index_block(grid: VoxelGrid, world_to_lidar: np.ndarray, aabb: np.ndarray,
                 pad: float) -> tuple[slice, slice, slice] | None:
    """Index slices of the grid covering a world AABB [2, 3] grown by pad (m); None if outside."""
    grown = aabb + np.array([[-pad], [pad]])
    corners = np.array(np.meshgrid(*grown.T, indexing="ij")).reshape(3, -1).T
    local = corners @ world_to_lidar[:3, :3].T + world_to_lidar[:3, 3]
    lo = np.floor((local.min(axis=0) - grid.origin) / grid.voxel_size).astype(int)
    hi = np.floor((local.max(axis=0) - grid.origin) / grid.voxel_size).astype(int) + 1
    lo, hi = np.maximum(lo, 0), np.minimum(hi, grid.dims)
    if np.any(lo >= hi):
        return None
    return tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))  # type: ignore[return-value]


def scan_occupancy(points: np.ndarray, grid: VoxelGrid = SSC_GRID) -> np.ndarray:
    """bool [nx, ny, nz]: voxels holding at least one point of points [N, 3+] (LiDAR frame)."""
    return grid.occupied_by(points)
