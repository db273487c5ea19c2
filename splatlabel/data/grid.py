"""Voxel grids in a frame's LiDAR coordinates, and the bit-packed SSC file encoding.

The SemanticKITTI SSC grid is 256 x 256 x 32 voxels of 0.2 m, indexed [x, y, z] in the LiDAR frame
of its scan; :data:`SSC_GRID` holds the origin convention this project adopts, pinned by a test on
the real sample (``tests/test_grid.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned voxel grid: voxel (i, j, k) spans origin + [i, i+1) * voxel_size, ..."""

    origin: tuple[float, float, float]
    """Metres, the low corner of voxel (0, 0, 0)."""
    voxel_size: float
    """Metres, edge length of a cubic voxel."""
    dims: tuple[int, int, int]
    """Voxel counts along x, y, z."""

    @property
    def extent(self) -> np.ndarray:
        """float64 [2, 3]: low and high corner of the grid."""
        low = np.asarray(self.origin, dtype=np.float64)
        return np.stack([low, low + np.asarray(self.dims) * self.voxel_size])

    def index_of(self, points: np.ndarray) -> np.ndarray:
        """int64 [N, 3] voxel index of each point [N, 3] (may lie outside the grid)."""
        rel = (
            np.asarray(points, dtype=np.float64)[:, :3] - np.asarray(self.origin)
        ) / self.voxel_size
        return np.floor(rel).astype(np.int64)

    def contains_index(self, index: np.ndarray) -> np.ndarray:
        """bool [N]: index [N, 3] lies inside the grid."""
        return np.all((index >= 0) & (index < np.asarray(self.dims)), axis=1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """bool [N]: point [N, 3] lies inside the grid."""
        return self.contains_index(self.index_of(points))

    def occupied_by(self, points: np.ndarray) -> np.ndarray:
        """bool [nx, ny, nz]: voxels holding at least one of points [N, >=3] (grid frame)."""
        index = self.index_of(points)
        index = index[self.contains_index(index)]
        occupied = np.zeros(self.dims, dtype=bool)
        occupied[index[:, 0], index[:, 1], index[:, 2]] = True
        return occupied

    def centers(self) -> np.ndarray:
        """float64 [nx, ny, nz, 3] voxel centres."""
        axes = [
            self.origin[a] + (np.arange(self.dims[a]) + 0.5) * self.voxel_size for a in range(3)
        ]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def with_voxel_size(self, voxel_size: float) -> VoxelGrid:
        """The same extent at another voxel size (dims rounded to cover it)."""
        size = np.asarray(self.dims) * self.voxel_size
        dims = tuple(int(round(s / voxel_size)) for s in size)
        return VoxelGrid(self.origin, float(voxel_size), dims)  # type: ignore[arg-type]


# The SemanticKITTI SSC grid (51.2 m ahead, +-25.6 m to the sides, 6.4 m high) in the scan's LiDAR
# frame, files in C order over [x, y, z]. The voxelizer's configured extent starts at z = -2.0 m,
# but its files sit one cell higher (semantic-kitti-api issue #49: an off-by-one in
# saveVoxelGrid), so file cell k spans z in [-2.2 + 0.2 k, -2.0 + 0.2 k). tests/test_grid.py
# pins this on the shared sample: with this origin and axis order its in-grid scan points fall in
# occupied `.bin` cells and none in `.invalid` ones.
# Everything in SplatLabel (synthetic ground truth, extracted occupancy, evaluation) uses this one
# grid, so our files stay aligned with real SemanticKITTI `.bin`/`.label` files.
SSC_Z_ORIGIN = -2.2  # metres, low face of file cell k = 0 (see above)
SSC_GRID = VoxelGrid(origin=(0.0, -25.6, SSC_Z_ORIGIN), voxel_size=0.2, dims=(256, 256, 32))


def unpack_bits(packed: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """bool array of `shape` from bit-packed uint8 (most significant bit first, SSC files)."""
    bits = np.unpackbits(np.asarray(packed, dtype=np.uint8))
    count = int(np.prod(shape))
    if bits.size < count:
        raise ValueError(f"packed data holds {bits.size} bits, {count} needed for shape {shape}")
    return bits[:count].reshape(shape).astype(bool)


def pack_bits(mask: np.ndarray) -> np.ndarray:
    """uint8 bit-packed (most significant bit first) form of a bool array, flattened in C order."""
    return np.packbits(np.asarray(mask, dtype=bool).reshape(-1))


# Unbounded world voxels are hashed into one int64 key with this many bits per axis
# (±2^20 voxels per axis, ±200 km at 0.2 m).
VOXEL_KEY_BITS = 21
VOXEL_KEY_OFFSET = 1 << (VOXEL_KEY_BITS - 1)


def pack_voxel_keys(index: np.ndarray) -> np.ndarray:
    """int64 [N] keys of integer voxel indices [N, 3] (int64, each within ±2^20).

    The packing is linear in each index: a neighbour's key is the key plus a constant offset.
    """
    shifted = index + VOXEL_KEY_OFFSET
    bits = VOXEL_KEY_BITS
    return (shifted[:, 0] << (2 * bits)) | (shifted[:, 1] << bits) | shifted[:, 2]
