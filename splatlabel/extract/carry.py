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
empty space at that sweep's time. A still owner's carried return is dropped when frame i's own
rays passed through it, or when `transient_sweeps` of the other sweeps within `sweep_window`
frames did (`seen_through`): a static surface is rarely seen through, a moving actor's old place
by nearly every later sweep. (Returns that `carry_moving` moves with their owner skip the second
test, since their old place says nothing of the new one; frame i's rays still carve them.)
Occupancy then marks the voxels holding these returns
(`OccupancyConfig.geometry = "lidar"`), and the Gaussians' semantic field gives their class.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.extract.config import CarryConfig, ExtractConfig
from splatlabel.extract.gaussians import transform_points
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.points import usable_gaussians
from splatlabel.geometry.free_space import FreeSpace, free_space, seen_through
from splatlabel.model.state import GaussianFrameState

StateAt = Callable[[float], GaussianFrameState]  # normalised chunk time -> all Gaussians at t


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


def sweep_returns(scans: Sequence[np.ndarray], poses: Sequence[np.ndarray],
                  stride: int) -> list[np.ndarray]:
    """float32 [N_j // stride (rounded up), 3] world positions of every stride-th return of each
    sweep: the returns a CarriedLidar holds. scans: [N_j, >=3] LiDAR; poses: [4, 4] to world."""
    return [transform_points(pose, np.asarray(scan)[::stride, :3]).astype(np.float32)
            for scan, pose in zip(scans, poses, strict=True)]


def transient_counts(frames: Sequence[int], scans: Sequence[np.ndarray],
                     poses: Sequence[np.ndarray], cfg: CarryConfig,
                     returns: Sequence[np.ndarray] | None = None) -> dict[int, np.ndarray]:
    """Frame index -> int16 [N_j // stride (rounded up)]: for each of its sweep's kept returns,
    how many other sweeps within `free_space.sweep_window` frames saw through it (`seen_through`).

    It needs no model, so the pipeline computes it once per chunk, beside training, instead of
    in every extract task (its cost grows with sweeps x returns). returns: the sweeps'
    `sweep_returns`, when the caller already has them.
    """
    world = sweep_returns(scans, poses, cfg.stride) if returns is None else list(returns)
    if not world:
        return {}
    frame = np.concatenate([np.full(len(w), f, dtype=np.int32)
                            for f, w in zip(frames, world, strict=True)])
    # one range image at a time: 3 MB each at the default bins
    sweeps = ((f, free_space(scan, pose, cfg.free_space))
              for f, scan, pose in zip(frames, scans, poses, strict=True))
    count = seen_through(np.concatenate(world), frame, sweeps, cfg.free_space.sweep_window)
    bounds = np.cumsum([len(w) for w in world])[:-1]
    return dict(zip(frames, np.split(count, bounds), strict=True))


def carried_lidar(state_at: StateAt, times: Sequence[float], frames: Sequence[int],
                  scans: Sequence[np.ndarray], poses: Sequence[np.ndarray], config: ExtractConfig,
                  support: LidarSupport | None = None,
                  counts: Mapping[int, np.ndarray] | None = None) -> CarriedLidar:
    """Tag every return of a chunk's sweeps with its owning Gaussian and, with free-space
    carving on, the number of other sweeps that saw through it.

    times: normalised chunk time of each sweep; frames: their sequence frame indices; scans:
    [N_j, >=3] LiDAR coordinates; poses: [4, 4] LiDAR-to-world; support: the geometry filter's;
    counts: `transient_counts` of these sweeps, when already computed (else computed here).
    """
    cfg = config.carry
    returns = sweep_returns(scans, poses, cfg.stride)
    if cfg.carve_free_space and counts is None:
        counts = transient_counts(frames, scans, poses, cfg, returns)
    parts: dict[str, list[np.ndarray]] = {"points": [], "frame": [], "owner": [], "means": [],
                                          "count": []}
    for t, frame, world in zip(times, frames, returns, strict=True):
        state = state_at(float(t))
        owner = owners(state, world, config, support, config.points.workers)
        if owner is None:
            continue
        parts["points"].append(world)
        parts["frame"].append(np.full(len(world), frame, dtype=np.int32))
        parts["owner"].append(owner)
        parts["means"].append(np.asarray(state.means, dtype=np.float32)[owner])
        if cfg.carve_free_space:
            parts["count"].append(checked_counts(counts, frame, len(world)))
    if not parts["points"]:
        empty = np.zeros((0, 3), dtype=np.float32)
        return CarriedLidar(empty, np.zeros(0, np.int32), np.zeros(0, np.int64), empty)
    joined = [np.concatenate(parts[k]) for k in ("points", "frame", "owner", "means")]
    count = np.concatenate(parts["count"]) if parts["count"] else None
    return CarriedLidar(*joined, count)


def checked_counts(counts: Mapping[int, np.ndarray], frame: int, returns: int) -> np.ndarray:
    """int16 [returns]: the transient counts of one sweep; ValueError if they do not match it."""
    if frame not in counts:
        raise ValueError(f"no transient counts for frame {frame}")
    values = np.asarray(counts[frame])
    if values.shape != (returns,):
        raise ValueError(f"transient counts of frame {frame} have shape {values.shape}; its "
                         f"sweep keeps {returns} returns")
    return values.astype(np.int16, copy=False)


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
    counted = lidar.seen_through is not None and cfg.carve_free_space
    transient = (lidar.seen_through >= cfg.free_space.transient_sweeps if counted
                 else np.zeros(len(lidar), dtype=bool))
    # a still owner's returns count unless other sweeps saw through them; a moved owner's
    # returns travel with it (carry_moving), where their old place says nothing
    carried = alive & ~own & ((still & ~transient) | (cfg.carry_moving & ~still))
    placed = lidar.points[carried] + np.where(still[carried, None], 0.0, move[carried])
    if free is not None:
        placed = placed[~free.passed(placed)]
    return np.concatenate([lidar.points[own], placed.astype(np.float32)])
