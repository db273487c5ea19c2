"""Nearest-Gaussian search for point labelling: KD-trees, row bookkeeping and a per-chunk cache.

Building the KD-tree over up to a million Gaussians is a large part of labelling one scan. Static
Gaussians (motion mask below `static_mask_threshold`) sit at the same place at every time of a
chunk, so `StaticTreeCache` keeps their tree between the frames of a batch: it is reused while
the static set has the same size and no static centre has moved more than `static_tolerance`
since the tree was built (checked every frame, O(N)); moving Gaussians get a small tree per
frame. Neighbour distances are recomputed from the current centres, so weights stay exact.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.extract.config import GeometryFilterConfig, PointLabelConfig
from splatlabel.extract.geometry_filter import build_support

MISSING = -1  # row id of "no neighbour"


class KnnIndex:
    """k-nearest-neighbour search over centres with a scipy or open3d KD-tree."""

    def __init__(self, centres: np.ndarray, backend: str = "scipy", workers: int = 2):
        """centres: float [M, 3], M >= 1."""
        self.size = int(centres.shape[0])
        self.backend = backend
        self.workers = workers
        if backend == "open3d":
            import open3d.core as o3c  # optional backend, imported only when chosen

            self._o3c = o3c
            tensor = o3c.Tensor(np.ascontiguousarray(centres, np.float32))
            self._nns = o3c.nns.NearestNeighborSearch(tensor)
            self._nns.knn_index()
        else:
            # An unbalanced tree builds faster and queries as fast (benchmarks/extract.py).
            self._tree = cKDTree(centres, balanced_tree=False, compact_nodes=False)

    def query(self, points: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(dist [N, k] float64, inf beyond `radius`; index [N, k] int64, `size` where missing)."""
        k = min(k, self.size)
        if self.backend == "open3d":
            queries = self._o3c.Tensor(np.ascontiguousarray(points, np.float32))
            index, sq = self._nns.knn_search(queries, k)
            dist = np.sqrt(sq.numpy().astype(np.float64))
            index = index.numpy().astype(np.int64)
            missing = dist >= radius
            return np.where(missing, np.inf, dist), np.where(missing, self.size, index)
        dist, index = self._tree.query(points, k=k, distance_upper_bound=radius,
                                       workers=self.workers)
        return dist.reshape(len(points), k), index.reshape(len(points), k).astype(np.int64)


class RowIndex:
    """A KnnIndex over some rows of a state's centres, answering with those row ids."""

    def __init__(self, means: np.ndarray, rows: np.ndarray, cfg: PointLabelConfig,
                 index: KnnIndex | None = None, exact: bool = True):
        """means: [N, 3] all current centres; rows: [M] ids indexed (M >= 1); index: a tree
        already built over means[rows] (exact) or over centres up to a tolerance away from them
        (exact=False, e.g. from StaticTreeCache: distances are then recomputed)."""
        self.means = means
        self.rows = rows
        self.index = index or KnnIndex(means[rows], cfg.backend, cfg.workers)
        self.exact = exact if index is not None else True

    def query(self, points: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(dist [N, k] to current centres, inf where none within radius; ids [N, k], MISSING)."""
        dist, local = self.index.query(points, k, radius)
        found = np.isfinite(dist)
        ids = np.where(found, self.rows[np.minimum(local, self.rows.size - 1)], MISSING)
        if not self.exact:
            dist = np.linalg.norm(points[:, None, :] - self.means[np.maximum(ids, 0)], axis=2)
            found &= dist < radius
        return np.where(found, dist, np.inf), np.where(found, ids, MISSING)

    def query_near(self, points: np.ndarray, k: int, radius: float,
                   near: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As `query`, but only points flagged by near [N] bool are searched (others: none)."""
        dist = np.full((len(points), min(k, self.rows.size)), np.inf)
        ids = np.full(dist.shape, MISSING, dtype=np.int64)
        if near.any():
            dist[near], ids[near] = self.query(points[near], k, radius)
        return dist, ids


def merge_neighbours(parts: list[tuple[np.ndarray, np.ndarray]],
                     k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest of several (dist [N, k_i], ids [N, k_i]) answers, sorted by distance."""
    if len(parts) == 1:
        return parts[0]
    dist = np.concatenate([d for d, _ in parts], axis=1)
    ids = np.concatenate([i for _, i in parts], axis=1)
    order = np.argsort(dist, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(dist, order, axis=1), np.take_along_axis(ids, order, axis=1)


class StaticTreeCache:
    """The KD-tree of a chunk's static Gaussians, kept between frames (see module doc)."""

    def __init__(self, cfg: PointLabelConfig):
        self.cfg = cfg
        self._means: np.ndarray | None = None  # [S, 3] static centres the tree was built on
        self._index: KnnIndex | None = None
        self.builds = 0  # trees built (for tests and benchmarks)
        self.reuses = 0  # frames that reused the cached tree
        self._siblings: dict[str, StaticTreeCache] = {}

    def sibling(self, name: str) -> StaticTreeCache:
        """A cache of its own for another set of Gaussians queried every frame (e.g. all usable
        ones beside the informed ones), so the two sets do not evict each other's tree."""
        if name not in self._siblings:
            self._siblings[name] = StaticTreeCache(self.cfg)
        return self._siblings[name]

    def index_for(self, static_means: np.ndarray) -> tuple[KnnIndex, bool]:
        """(KD-tree over static_means [S, 3] (S >= 1), the cached one when still valid; whether
        its centres equal static_means exactly)."""
        cached = self._means
        if cached is not None and cached.shape == static_means.shape:
            moved = float(np.max(np.abs(cached - static_means)))
            if moved <= self.cfg.static_tolerance:
                self.reuses += 1
                return self._index, moved == 0.0
        self._means = np.array(static_means, copy=True)
        self._index = KnnIndex(self._means, self.cfg.backend, self.cfg.workers)
        self.builds += 1
        return self._index, True


def split_indexes(means: np.ndarray, motion_mask: np.ndarray, rows: np.ndarray,
                  cfg: PointLabelConfig, cache: StaticTreeCache
                  ) -> tuple[RowIndex | None, RowIndex | None]:
    """(static, moving) RowIndexes over the usable rows [M]; static from the cache, either None
    when it has no rows."""
    static = np.asarray(motion_mask)[rows] < cfg.static_mask_threshold
    static_index = moving_index = None
    if static.any():
        static_rows = rows[static]
        tree, exact = cache.index_for(means[static_rows])
        static_index = RowIndex(means, static_rows, cfg, tree, exact)
    if not static.all():
        moving_index = RowIndex(means, rows[~static], cfg)
    return static_index, moving_index


def near_moving(means: np.ndarray, moving: RowIndex, points: np.ndarray,
                radius: float) -> np.ndarray:
    """bool [N]: points [N, 3] that may have a moving Gaussian within `radius` (voxel hash of
    the moving centres at cell size `radius`, dilated by one cell). Moving actors cover a small
    part of a scan, so their tree is only searched there."""
    cells = GeometryFilterConfig(voxel_size=radius, min_points=1, dilation=1)
    return build_support(means[moving.rows], cells).supports(points)
