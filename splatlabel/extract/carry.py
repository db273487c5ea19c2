"""The chunk's LiDAR at any frame's time, sorted by the 4D model into what is still there.

Aggregating a chunk's sweeps gives dense surfaces but smears moving actors into trails; a single
sweep has no trail but is sparse. The 4D model tells the two apart: each return of sweep j is
owned by the nearest Gaussian alive at t_j (after the geometry filter). For another frame i the
return still describes the scene when its owner is alive at t_i and has moved less than
`still_tolerance` between t_j and t_i (static background, a parked car). Returns of owners that
moved are dropped (``carry_moving=False``) or moved along with their owner (``True``); frame
i's own sweep is always kept. The model is not always right about owners: the static road
Gaussian under a car that has driven on may own the car's returns. The rays say more: a return
that a sweep passed through, well in front of the nearest return of its ray (`FreeSpace`), was
empty space at that sweep's time. A carried return is dropped when frame i's own rays passed
through it, or when `transient_sweeps` of the chunk's other sweeps did (`seen_through`): a
static surface is never seen through, a moving actor's old place by nearly every later sweep.
Occupancy then marks the voxels holding these returns
(`OccupancyConfig.geometry = "lidar"`), and the Gaussians' semantic field gives their class.

Measured on the urban 40-frame chunk (small preset; benchmarks/README.md): geometric IoU 48.6
(precision 94.8 %) against 28.4 for Gaussian ellipsoids and 46.8 for plain aggregation, with a
trail fraction of 0.31 against 2.63 for plain aggregation. Carving by the frame's own rays took
the urban trail fraction from 0.33 to 0.11, carving by the other sweeps as well to 0.007, with
IoU 49.5 -> 50.3; on highway 0.27 -> 0.14 -> 0.012 and IoU 64.9 -> 67.0 (frames 0/10/20/30).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.extract.config import CarryConfig, ExtractConfig, FreeSpaceConfig
from splatlabel.extract.gaussians import transform_points
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.points import usable_gaussians
from splatlabel.extract.rays import RayBins, nearest_returns
from splatlabel.model.state import GaussianFrameState

StateAt = Callable[[float], GaussianFrameState]  # normalised chunk time -> all Gaussians at t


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


def free_space(scan: np.ndarray, pose: np.ndarray, cfg: FreeSpaceConfig) -> FreeSpace | None:
    """The FreeSpace of a sweep scan [N, >=3] (LiDAR coordinates) with pose [4, 4]
    LiDAR-to-world; None when carving is switched off."""
    if not cfg.enabled:
        return None
    bins = RayBins(cfg.azimuth_res_deg, cfg.elevation_res_deg)
    world_to_lidar = np.linalg.inv(np.asarray(pose, dtype=np.float64))
    return FreeSpace(bins, nearest_returns(scan, bins, cfg.window), world_to_lidar, cfg.margin)


@dataclass(frozen=True)
class CarriedLidar:
    """A chunk's LiDAR returns in world coordinates, each tagged with its owning Gaussian."""

    points: np.ndarray  # float32 [P, 3] world position of each return at its own frame's time
    frame: np.ndarray  # int32 [P] sequence frame index of the sweep each return belongs to
    owner: np.ndarray  # int64 [P] row of the owning Gaussian in the model's (unfiltered) state
    owner_means: np.ndarray  # float32 [P, 3] the owner's centre at the return's frame time
    seen_through: np.ndarray | None = None  # int16 [P] the chunk's other sweeps whose rays
    # passed through each return (`FreeSpace`); None = not counted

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


def seen_through(points: np.ndarray, frame: np.ndarray,
                 sweeps: Sequence[tuple[int, FreeSpace]]) -> np.ndarray:
    """int16 [P]: how many of the sweeps (frame index, FreeSpace) other than its own passed
    through each return points [P, 3] of sweep frame [P]. A static surface is never seen
    through; what a moving actor left behind is, by nearly every later sweep."""
    count = np.zeros(len(points), dtype=np.int16)
    for index, free in sweeps:
        count += free.passed(points) & (frame != index)
    return count


def carried_lidar(state_at: StateAt, times: Sequence[float], frames: Sequence[int],
                  scans: Sequence[np.ndarray], poses: Sequence[np.ndarray], config: ExtractConfig,
                  support: LidarSupport | None = None) -> CarriedLidar:
    """Tag every return of a chunk's sweeps with its owning Gaussian, and count the sweeps that
    saw through it.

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
    points, frame, owner, means = (np.concatenate(parts[k])
                                   for k in ("points", "frame", "owner", "means"))
    count = None
    if cfg.free_space.enabled:
        sweeps = [(f, free_space(scan, pose, cfg.free_space))
                  for f, scan, pose in zip(frames, scans, poses, strict=True)]
        count = seen_through(points, frame, sweeps)
    return CarriedLidar(points, frame, owner, means, count)


def lidar_at(lidar: CarriedLidar, state: GaussianFrameState, frame: int, config: ExtractConfig,
             free: FreeSpace | None = None) -> np.ndarray:
    """float32 [M, 3] world returns that describe the scene at frame `frame` (module doc).

    state: all of the chunk's Gaussians at that frame's time (the rows `owner` refers to);
    free: the frame's own sweep's FreeSpace (None: no carving).
    """
    cfg: CarryConfig = config.carry
    own = lidar.frame == frame
    move = np.asarray(state.means, dtype=np.float32)[lidar.owner] - lidar.owner_means
    alive = np.asarray(state.existence)[lidar.owner] > config.existence_threshold
    still = np.einsum("ij,ij->i", move, move) < cfg.still_tolerance ** 2
    transient = (np.zeros(len(lidar), dtype=bool) if lidar.seen_through is None
                 else lidar.seen_through >= cfg.free_space.transient_sweeps)
    # a still owner's returns count unless other sweeps saw through them; a moved owner's
    # returns travel with it (carry_moving), where their old place says nothing
    carried = alive & ~own & ((still & ~transient) | (cfg.carry_moving & ~still))
    placed = lidar.points[carried] + np.where(still[carried, None], 0.0, move[carried])
    if free is not None:
        placed = placed[~free.passed(placed)]
    return np.concatenate([lidar.points[own], placed.astype(np.float32)])
