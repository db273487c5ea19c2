"""Voxel downsampling of the accumulated LiDAR (splatlabel.train.init): the numpy fallback equals
open3d's ``voxel_down_sample`` and is used where open3d is absent (the GPU machine has none)."""

from __future__ import annotations

import numpy as np
import pytest

from splatlabel.errors import ConfigError


def cloud(seed: int = 0, count: int = 5000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(count, 3)) * [15.0, 8.0, 1.5] + [3.0, -40.0, 1.0]).astype(np.float32)


def sorted_rows(points: np.ndarray) -> np.ndarray:
    return points[np.lexsort(points.T[::-1])]


@pytest.mark.parametrize("voxel_size", [0.15, 0.35, 2.0])
def test_numpy_voxel_downsampling_equals_open3d(voxel_size):
    o3d = pytest.importorskip("open3d")
    from splatlabel.train.init import voxel_centroids

    points = cloud()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    expected = np.asarray(pcd.voxel_down_sample(voxel_size).points, dtype=np.float32)
    ours = voxel_centroids(points, voxel_size)
    assert ours.dtype == np.float32 and len(ours) < len(points)
    np.testing.assert_array_equal(sorted_rows(ours), sorted_rows(expected))


def test_voxel_downsample_falls_back_without_open3d(monkeypatch):
    from splatlabel.train import init

    points = cloud(seed=1, count=2000)
    monkeypatch.setattr(init, "o3d", None)
    means = init.voxel_downsample(points, 0.5)
    # every centroid lies in the cell of the voxel grid (anchored half a voxel below the minimum)
    origin = points.astype(np.float64).min(axis=0) - 0.25
    cells = np.floor((points - origin) / 0.5).astype(np.int64)
    assert len(means) == len(np.unique(cells, axis=0))
    inside = np.floor((means - origin) / 0.5).astype(np.int64)
    assert len(np.unique(inside, axis=0)) == len(means)
    assert init.voxel_downsample(points[:0], 0.5).shape == (0, 3)
    with pytest.raises(ConfigError, match="voxel_size"):
        init.voxel_downsample(points, 0.0)
