"""Range images of one LiDAR sweep: what its rays reached, and where they passed through.

A spinning LiDAR's returns, binned by azimuth and elevation seen from the sensor, say two things
about the scene at the sweep's time: space up to the *farthest* return of a bin was observed
(occupancy's invalid mask), and space well in front of the *nearest* return of a bin was empty
(free-space carving of returns carried from other sweeps, `splatlabel.extract.carry`, and the
seen-through test of the motion initialisation, `splatlabel.train.motion`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter


@dataclass(frozen=True)
class RayBins:
    """An azimuth x elevation binning of directions seen from a sensor."""

    azimuth_res_deg: float  # bin width
    elevation_res_deg: float  # bin height (about a beam spacing)

    @property
    def shape(self) -> tuple[int, int]:
        """(elevation bins, azimuth bins) covering the whole sphere."""
        return (int(np.ceil(180.0 / self.elevation_res_deg)),
                int(np.ceil(360.0 / self.azimuth_res_deg)))

    def locate(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(elevation bin [N], azimuth bin [N], range [N]) of points xyz [N, 3] (sensor frame),
        computed in xyz's float precision (float32 halves the time of millions of returns)."""
        n_el, n_az = self.shape
        xyz = np.asarray(xyz)
        if not np.issubdtype(xyz.dtype, np.floating):
            xyz = xyz.astype(np.float64)
        horizontal = np.hypot(xyz[:, 0], xyz[:, 1])
        az = ((np.arctan2(xyz[:, 1], xyz[:, 0]) + np.pi) / (2 * np.pi) * n_az).astype(np.int64)
        el = ((np.arctan2(xyz[:, 2], horizontal) + np.pi / 2) / np.pi * n_el).astype(np.int64)
        return np.clip(el, 0, n_el - 1), az % n_az, np.hypot(horizontal, xyz[:, 2])


def farthest_returns(points: np.ndarray, bins: RayBins, window: int) -> np.ndarray:
    """float32 [n_el, n_az]: range of the farthest return of points [N, >=3] (sensor frame) in
    each bin, max-filtered over `window` bins so that gaps between beams count as reached;
    0 where no return is near."""
    el, az, rng = bins.locate(np.asarray(points)[:, :3])
    reach = np.zeros(bins.shape, dtype=np.float32)
    np.maximum.at(reach, (el, az), rng.astype(np.float32))
    return maximum_filter(reach, size=window, mode=("nearest", "wrap"))


def nearest_returns(points: np.ndarray, bins: RayBins, window: int) -> np.ndarray:
    """float32 [n_el, n_az]: range of the nearest return of points [N, >=3] (sensor frame) in
    each bin and its `window` x `window` neighbours; 0 where none of them holds a return.

    The minimum over neighbours is the cautious side for carving: a ray that grazes an edge
    (a pole, a car's side) counts as stopped there, not as passing to the wall behind it.
    """
    el, az, rng = bins.locate(np.asarray(points)[:, :3])
    near = np.full(bins.shape, np.inf, dtype=np.float32)
    np.minimum.at(near, (el, az), rng.astype(np.float32))
    near = minimum_filter(near, size=window, mode=("nearest", "wrap"))
    near[~np.isfinite(near)] = 0.0  # no return around: no evidence that the space is empty
    return near
