"""Where a LiDAR sweep's rays passed through empty space (`FreeSpace`), and how many sweeps saw
through each of a set of returns (`seen_through`).

A return that a sweep passed through, well in front of the nearest return of its ray, was empty
space at that sweep's time: a static surface is rarely seen through, a moving actor's old place
by nearly every later sweep. Extraction carves carried returns with it (`splatlabel.extract.
carry`), the motion initialisation finds moving points with it (`splatlabel.train.motion`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from splatlabel.geometry.rays import RayBins, nearest_returns


@dataclass(frozen=True)
class FreeSpaceConfig:
    """How a sweep's rays tell what it saw through: carried returns it saw through are dropped
    (`splatlabel.extract.carry`), moving LiDAR points are found (`splatlabel.train.motion`)."""

    margin: float = 0.3
    """Metres a carried return must lie in front of its ray's nearest return."""
    azimuth_res_deg: float = 0.2
    """Ray-bin width (a 1800-step spinning LiDAR's spacing)."""
    elevation_res_deg: float = 0.4
    """Ray-bin height (about a 64-beam sensor's spacing)."""
    window: int = 3
    """Odd; bins around a ray whose nearest return also stops it (grazed edges)."""
    transient_sweeps: int = 2
    """A still owner's return this many other sweeps saw through is transient (a moving actor's),
    kept in its own frame only; 2 tolerates one stray ray."""
    sweep_window: int = 20
    """Frames either side whose sweeps count (cost linear in the chunk's length instead of
    quadratic; a narrower window carves less of what actors leave)."""


@dataclass(frozen=True)
class FreeSpace:
    """Where one sweep's rays passed through empty space at its time."""

    bins: RayBins  # the range image's binning
    near: np.ndarray  # float32 [n_el, n_az] metres to the nearest return around each bin, 0 = none
    world_to_lidar: np.ndarray  # float64 [4, 4] world -> the sweep's LiDAR coordinates
    margin: float  # metres in front of that return a point must lie to count as passed through

    def passed(self, points_world: np.ndarray) -> np.ndarray:
        """bool [P]: the sweep's rays passed through each world point [P, 3]."""
        # float32 (about 0.1 mm at 1 km): a chunk's millions of returns are tested per sweep
        transform = self.world_to_lidar.astype(np.float32)
        local = np.asarray(points_world, dtype=np.float32) @ transform[:3, :3].T + transform[:3, 3]
        el, az, rng = self.bins.locate(local)
        return rng < self.near[el, az] - self.margin


def free_space(scan: np.ndarray, pose: np.ndarray, cfg: FreeSpaceConfig) -> FreeSpace:
    """The FreeSpace of a sweep scan [N, >=3] (LiDAR coordinates) with pose [4, 4]
    LiDAR-to-world."""
    bins = RayBins(cfg.azimuth_res_deg, cfg.elevation_res_deg)
    world_to_lidar = np.linalg.inv(np.asarray(pose, dtype=np.float64))
    return FreeSpace(bins, nearest_returns(scan, bins, cfg.window), world_to_lidar, cfg.margin)


def seen_through(points: np.ndarray, frame: np.ndarray,
                 sweeps: Iterable[tuple[int, FreeSpace]], window: int) -> np.ndarray:
    """int16 [P]: how many of the sweeps (frame index, FreeSpace), other than its own and at
    most `window` frames from it, passed through each return points [P, 3] of sweep frame [P].
    A static surface is rarely seen through; what a moving actor left behind is, by nearly every
    later sweep. The window keeps the cost linear in the chunk's length."""
    count = np.zeros(len(points), dtype=np.int16)
    for index, free in sweeps:
        rows = np.flatnonzero((np.abs(frame - index) <= window) & (frame != index))
        count[rows] += free.passed(points[rows])
    return count
