"""The chunk's LiDAR at any frame's time, sorted by the 4D model into what is still there.

Aggregating a chunk's sweeps gives dense surfaces but smears moving actors into trails; a single
sweep has no trail but is sparse. The 4D model tells the two apart: each return of sweep j is
owned by the nearest Gaussian alive at t_j (after the geometry filter). For another frame i the
return still describes the scene when its owner is alive at t_i and has moved less than
`still_tolerance` between t_j and t_i (static background, a parked car). Returns of owners that
moved are dropped (``carry_moving=False``) or moved along with their owner (``True``); frame
i's own sweep is always kept. Occupancy then marks the voxels holding these returns
(`OccupancyConfig.geometry = "lidar"`), and the Gaussians' semantic field gives their class.

Measured on the urban 40-frame chunk (small preset; benchmarks/README.md): geometric IoU 48.6
(precision 94.8 %) against 28.4 for Gaussian ellipsoids and 46.8 for plain aggregation, with a
trail fraction of 0.31 against 2.63 for plain aggregation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.extract.config import CarryConfig, ExtractConfig
from splatlabel.extract.gaussians import transform_points
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.points import usable_gaussians
from splatlabel.model.state import GaussianFrameState

StateAt = Callable[[float], GaussianFrameState]  # normalised chunk time -> all Gaussians at t


@dataclass(frozen=True)
class CarriedLidar:
    """A chunk's LiDAR returns in world coordinates, each tagged with its owning Gaussian."""

    points: np.ndarray  # float32 [P, 3] world position of each return at its own frame's time
    frame: np.ndarray  # int32 [P] sequence frame index of the sweep each return belongs to
    owner: np.ndarray  # int64 [P] row of the owning Gaussian in the model's (unfiltered) state
    owner_means: np.ndarray  # float32 [P, 3] the owner's centre at the return's frame time

    def __len__(self) -> int:
        return int(self.points.shape[0])


def owners(state: GaussianFrameState, points_world: np.ndarray, config: ExtractConfig,
           support: LidarSupport | None, workers: int) -> np.ndarray | None:
    """int64 [N]: row of the nearest usable Gaussian of `state` for each point [N, 3], or None
    when no Gaussian is usable."""
    rows = usable_gaussians(state, config, support)
    if rows.size == 0:
        return None
    _, nearest = cKDTree(state.means[rows]).query(points_world, k=1, workers=workers)
    return rows[nearest]


def carried_lidar(state_at: StateAt, times: Sequence[float], frames: Sequence[int],
                  scans: Sequence[np.ndarray], poses: Sequence[np.ndarray], config: ExtractConfig,
                  support: LidarSupport | None = None) -> CarriedLidar:
    """Tag every return of a chunk's sweeps with its owning Gaussian.

    times: normalised chunk time of each sweep; frames: their sequence frame indices; scans:
    [N_j, >=3] LiDAR coordinates; poses: [4, 4] LiDAR-to-world; support: the geometry filter's.
    """
    cfg = config.carry
    parts: dict[str, list[np.ndarray]] = {"points": [], "frame": [], "owner": [], "means": []}
    for t, frame, scan, pose in zip(times, frames, scans, poses, strict=True):
        world = transform_points(pose, np.asarray(scan)[::cfg.stride, :3]).astype(np.float32)
        state = state_at(float(t))
        owner = owners(state, world, config, support, config.points.workers)
        if owner is None:
            continue
        parts["points"].append(world)
        parts["frame"].append(np.full(len(world), frame, dtype=np.int32))
        parts["owner"].append(owner)
        parts["means"].append(np.asarray(state.means, dtype=np.float32)[owner])
    if not parts["points"]:
        empty = np.zeros((0, 3), dtype=np.float32)
        return CarriedLidar(empty, np.zeros(0, np.int32), np.zeros(0, np.int64), empty)
    return CarriedLidar(*(np.concatenate(parts[k]) for k in ("points", "frame", "owner", "means")))


def lidar_at(lidar: CarriedLidar, state: GaussianFrameState, frame: int, config: ExtractConfig
             ) -> np.ndarray:
    """float32 [M, 3] world returns that describe the scene at frame `frame` (module doc).

    state: all of the chunk's Gaussians at that frame's time (the rows `owner` refers to).
    """
    cfg: CarryConfig = config.carry
    own = lidar.frame == frame
    move = np.asarray(state.means, dtype=np.float32)[lidar.owner] - lidar.owner_means
    alive = np.asarray(state.existence)[lidar.owner] > config.existence_threshold
    still = np.einsum("ij,ij->i", move, move) < cfg.still_tolerance ** 2
    kept = lidar.points[own | (alive & still)]
    if not cfg.carry_moving:
        return kept
    moving = alive & ~still & ~own
    return np.concatenate([kept, lidar.points[moving] + move[moving]])
