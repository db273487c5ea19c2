"""Motion-aware LiDAR initialisation without boxes (paper Sec. III, temporal manifold).

The chunk's accumulated LiDAR leaves a trail of a moving actor: one copy of it per frame. Started
as static Gaussians on every voxel of that trail, the optimiser only needs to shorten lifespans,
and nothing moves. Here the trail is found and replaced by Gaussians that move:

1. ``dynamic_points``: a point clear of the ground (``above_ground``) is dynamic when at least
   ``min_free_frames`` other sweeps within ``free_space.sweep_window`` frames saw through its
   place (their range image's nearest return lies well beyond it, ``splatlabel.extract.carry``).
   A static surface is rarely seen through; the place a moving actor left, by nearly every later
   sweep, however slowly it moves and however long it is (a test of whether its place is empty
   at another frame misses slow or long actors, which still overlap their earlier place).
2. ``frame_clusters``: dynamic points are clustered per frame (touching occupied cells);
3. ``link_tracks`` links clusters of consecutive frames by nearest centroid within a max speed,
   ``fit_path`` fits each track's centroid path (least squares, polynomial in t − τ) and
   ``refine_velocity`` aligns consecutive frames' points to correct its horizontal velocity;
4. ``track_gaussians``: the track's points of every frame, moved back to a reference frame along
   the fitted path, give the actor's Gaussians at that frame (mask open, τ = its time, lifespan
   covering the track, trajectory = fitted path, see ``path_to_coeffs``); dynamic points along the
   predicted path (``absorb_trail``) also leave the static init.

Shapes: points are world metres float [P, 3], frame indices int [P], times normalised in [0, 1].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from splatlabel.data.grid import pack_voxel_keys
from splatlabel.geometry.free_space import FreeSpaceConfig, free_space, seen_through

# 27 voxel offsets of a 3x3x3 neighbourhood.
_NEIGHBOURHOOD = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
# Cells of consecutive frames lie this many cells apart on the lifted frame axis (> 1: no touch).
_FRAME_CELL_GAP = 4


@dataclass(frozen=True)
class MotionInitConfig:
    """Switch and thresholds of the motion-aware initialisation (``splatlabel.train.motion``)."""

    enabled: bool = True
    """Find moving LiDAR clusters and start them as moving Gaussians."""
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    """Range images whose rays test whether a place was empty at another sweep's time."""
    min_free_frames: int = 3
    """Other sweeps that must see through a point for it to be dynamic (fewer let many more static
    points through, at no gain in recall)."""
    ground_cell: float = 1.0
    """m, cells of the ground height map (lowest point, 3x3-dilated)."""
    ground_clearance: float = 0.3
    """m, points this close above the ground are never dynamic."""
    cluster_radius: float = 1.0
    """m, dynamic points this close join one cluster."""
    min_cluster_points: int = 15
    """Smaller clusters are ignored."""
    max_speed: float = 4.0
    """m per frame, largest centroid step linked into a track."""
    max_skip: int = 1
    """Frames a track may miss between two of its clusters."""
    min_track_frames: int = 4
    """Shorter tracks are ignored."""
    min_speed: float = 0.05
    """m per frame, slower tracks are left static (walkers: 0.08-0.17)."""
    refine_step: float = 0.1
    """First step of the velocity refinement, share of the speed."""
    refine_tolerance: float = 0.002
    """m per frame, the refinement stops below this step."""
    refine_cap: float = 0.2
    """m, point distances are capped here (parts seen in one frame only)."""
    refine_max_points: int = 20_000
    """Points of a track the refinement aligns (evenly strided)."""
    fit_degree: int = 1
    """Polynomial degree of the fitted path (≤ the model's poly_degree)."""
    planar: bool = True
    """Fit horizontal motion only (a partial view's centroid drifts in z)."""
    absorb_radius: float = 0.5
    """m, dynamic points this close to the moved track cloud join it."""
    absorb_frames: int = 6
    """Frames beyond a track's span whose points it may absorb (the fitted path is not extrapolated
    far)."""
    mask_logit: float = 3.0
    """Initial mask logit of track Gaussians (M ≈ 0.95, open)."""
    lifespan_margin: float = 1.0
    """Frames added on each side of the track's window."""


def neighbour_cells(unique: np.ndarray, cells: np.ndarray, offsets: np.ndarray):
    """Per offset [3] of offsets [O, 3]: (hit bool [P], at int [P]) — whether each integer cell
    [P, 3] + offset is among the sorted voxel keys unique [U] (``pack_voxel_keys``), and where."""
    for offset in offsets:
        keys = pack_voxel_keys(cells + offset)
        at = np.clip(np.searchsorted(unique, keys), 0, len(unique) - 1)
        yield unique[at] == keys, at


def above_ground(points: np.ndarray, config: MotionInitConfig) -> np.ndarray:
    """bool [P]: points [P, 3] at least ``ground_clearance`` above the lowest point of their
    3x3 block of ``ground_cell`` columns (the ground under movers is seen in other frames)."""
    cells = np.floor(points[:, :2] / config.ground_cell).astype(np.int64)
    flat = np.concatenate([cells, np.zeros((len(cells), 1), np.int64)], axis=1)
    unique, inverse = np.unique(pack_voxel_keys(flat), return_inverse=True)
    lowest = np.full(len(unique), np.inf)
    np.minimum.at(lowest, inverse, points[:, 2])
    ground = points[:, 2].astype(np.float64)
    columns = _NEIGHBOURHOOD[_NEIGHBOURHOOD[:, 2] == 0]
    for hit, at in neighbour_cells(unique, flat, columns):
        ground[hit] = np.minimum(ground[hit], lowest[at[hit]])
    return points[:, 2] - ground >= config.ground_clearance


def frame_step(times: np.ndarray) -> float:
    """Median normalised time between consecutive frames of times [F] (1 for a single frame)."""
    return float(np.median(np.diff(times))) if len(times) > 1 else 1.0


def dynamic_points(points: np.ndarray, frame: np.ndarray, sweeps: list[np.ndarray],
                   poses: np.ndarray, config: MotionInitConfig) -> np.ndarray:
    """int [D]: indices of the world points [P, 3] (frame int [P]) above the ground that at least
    ``min_free_frames`` other sweeps within ``free_space.sweep_window`` frames saw through.

    sweeps: F arrays [P_f, 3] in LiDAR coordinates; poses [F, 4, 4] LiDAR -> world.
    """
    elevated = np.flatnonzero(above_ground(points, config))  # the ground under movers is hidden
    free = config.free_space
    ranges = ((f, free_space(scan, pose, free))
              for f, (scan, pose) in enumerate(zip(sweeps, poses, strict=True)))
    count = seen_through(points[elevated], frame[elevated], ranges, free.sweep_window)
    return elevated[count >= config.min_free_frames]


def frame_clusters(points: np.ndarray, frame: np.ndarray, config: MotionInitConfig
                   ) -> np.ndarray:
    """Cluster label int [P] of dynamic points [P, 3] (frame int [P]); −1 = too small a cluster.

    Points join when their ``cluster_radius`` cells of the same frame touch (26-neighbourhood
    components of occupied cells: cost grows with cells, not with point pairs).
    """
    labels = np.full(len(points), -1, dtype=np.int64)
    if not len(points):
        return labels
    cells = np.floor(points / config.cluster_radius).astype(np.int64)
    lifted = np.concatenate([cells, frame[:, None] * _FRAME_CELL_GAP], axis=1)
    unique, inverse = np.unique(lifted, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    pairs = cKDTree(unique).query_pairs(1.0, p=np.inf, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(unique), len(unique)))
    _, cell_component = connected_components(graph, directed=False)
    components = cell_component[inverse]
    sizes = np.bincount(components)
    big = sizes[components] >= config.min_cluster_points
    _, labels[big] = np.unique(components[big], return_inverse=True)
    return labels


def link_tracks(centroids: np.ndarray, frames: np.ndarray, config: MotionInitConfig
                ) -> np.ndarray:
    """Track id int [C] of clusters with centroids [C, 3] at frames int [C]; −1 = unlinked.

    Frame by frame, each cluster continues the track whose constant-velocity prediction is nearest
    within ``max_speed`` per frame (one cluster per track, ``max_skip`` frames may be missed).
    """
    track = np.full(len(centroids), -1, dtype=np.int64)
    ends: list[list[int]] = []  # per track: its clusters in frame order
    for f in np.unique(frames):
        here = np.flatnonzero(frames == f)
        candidates = []
        for t, members in enumerate(ends):
            last = members[-1]
            skip = f - frames[last]
            if not 1 <= skip <= config.max_skip + 1:
                continue
            step = (centroids[last] - centroids[members[-2]]) / (frames[last] - frames[
                members[-2]]) if len(members) > 1 else 0.0
            predicted = centroids[last] + step * skip
            for c in here:
                gap = float(np.linalg.norm(centroids[c] - predicted))
                if gap <= config.max_speed * skip:
                    candidates.append((gap, t, c))
        used_tracks, used = set(), set()
        for _, t, c in sorted(candidates):
            if t not in used_tracks and c not in used:
                used_tracks.add(t), used.add(c)
                ends[t].append(c)
                track[c] = t
        for c in here:
            if c not in used:
                track[c] = len(ends)
                ends.append([c])
    return track


def fit_path(centroids: np.ndarray, times: np.ndarray, tau: float, degree: int) -> np.ndarray:
    """Least-squares path of centroids [T, 3] at times [T]: coefficients c [degree, 3] with
    centroid(t) ≈ c₀ + Σ_k c_k (t − τ)^k (c₀ dropped); degree is capped at T − 1."""
    degree = max(1, min(degree, len(times) - 1))
    dt = times - tau
    design = np.stack([dt ** k for k in range(degree + 1)], axis=1)  # [T, degree + 1]
    solution, *_ = np.linalg.lstsq(design, centroids, rcond=None)
    return solution[1:]


def path_offset(path: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """Σ_k c_k dt^k for path [D, 3] and dt [...] -> [..., 3] (displacement from τ)."""
    dt = np.asarray(dt, dtype=np.float64)
    powers = np.stack([dt ** k for k in range(1, len(path) + 1)], axis=-1)  # [..., D]
    return powers @ path


def path_to_coeffs(path: np.ndarray, tau: float, poly_degree: int, fourier_degree: int
                   ) -> np.ndarray:
    """Kernel coefficients [B, 3] (see ``temporal``) with Δ(t) − Δ(τ) = Σ_k c_k (t − τ)^k.

    path [D, 3], D ≤ poly_degree: (t − τ)^k = Σ_j C(k, j) t^j (−τ)^(k−j), constants cancel, so
    α_j = Σ_{k ≥ j} c_k C(k, j) (−τ)^(k−j).
    """
    if len(path) > poly_degree:
        raise ValueError(f"path degree {len(path)} exceeds the kernel's poly_degree {poly_degree}")
    coeffs = np.zeros((poly_degree + 2 * fourier_degree, 3))
    for j in range(1, len(path) + 1):
        for k in range(j, len(path) + 1):
            coeffs[j - 1] += path[k - 1] * math.comb(k, j) * (-tau) ** (k - j)
    return coeffs


class AlignmentCost:
    """Mean distance (capped at ``cap``) of each frame's points, moved back along a path to τ, to
    those of the next frame of the track moved likewise, and back (symmetric chamfer).

    Built for one base path; ``__call__(delta)`` scores the base path with ``delta`` [3] added to
    its velocity term. That moves frame f's points by −delta·(t_f − τ) (``path_offset`` is linear
    in it), a rigid shift between any two frames, so each frame's KD-tree is built once and the
    trials only query shifted points.
    """

    def __init__(self, points: np.ndarray, frame: np.ndarray, times: np.ndarray, tau: float,
                 path: np.ndarray, cap: float):
        """points [P, 3] of the track, frame int [P], times [F] normalised, path [D, 3]."""
        back = points - path_offset(path, times[frame] - tau)
        present = np.unique(frame)
        self.cap = cap
        self.clouds = [back[frame == f] for f in present]
        self.trees = [cKDTree(cloud) for cloud in self.clouds]
        self.dt = times[present] - tau  # [F'] each present frame's time from τ

    def __call__(self, delta: np.ndarray) -> float:
        total, count = 0.0, 0
        for i in range(len(self.clouds) - 1):
            for a, b in ((i, i + 1), (i + 1, i)):
                shifted = self.clouds[a] + delta * (self.dt[b] - self.dt[a])
                dist, _ = self.trees[b].query(shifted, distance_upper_bound=self.cap)
                total += float(np.minimum(dist, self.cap).sum())
                count += len(dist)
        return total / max(count, 1)


def refine_velocity(points: np.ndarray, frame: np.ndarray, times: np.ndarray, track: Track,
                    config: MotionInitConfig) -> np.ndarray:
    """The track's path [D, 3] with its horizontal velocity refined by a pattern search that
    aligns consecutive frames' points (centroids of partial views drift as the view changes).

    points [P, 3], frame int [P]: the track's points (at most ``refine_max_points`` of them are
    used, evenly strided: the order is frame-major, so every frame keeps its share). Steps start
    at ``refine_step`` of the speed and halve down to ``refine_tolerance`` (both per frame; m).
    """
    frame_dt = frame_step(times)
    stride = -(-len(points) // config.refine_max_points)  # ceil
    points, frame = points[::stride], frame[::stride]
    alignment = AlignmentCost(points, frame, times, track.tau, track.path, config.refine_cap)
    delta = np.zeros(3)  # added to the velocity term path[0]; only its horizontal part moves
    step = config.refine_step * max(float(np.linalg.norm(track.path[0, :2])), 1e-6)
    cost = alignment(delta)
    while step * frame_dt >= config.refine_tolerance:
        best = None
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            trial = delta + np.array([dx, dy, 0.0]) * step
            c = alignment(trial)
            if c < cost and (best is None or c < best[0]):
                best = (c, trial)
        if best is None:
            step /= 2.0
        else:
            cost, delta = best
    path = track.path.copy()
    path[0] += delta
    return path


@dataclass
class Track:
    """One moving cluster track found in the chunk's LiDAR."""

    frames: np.ndarray  # int [T] frames of its clusters
    centroids: np.ndarray  # float [T, 3] cluster centroids (world m)
    ref_frame: int  # frame its Gaussians are initialised at (the track's middle frame)
    tau: float  # normalised time of ref_frame
    path: np.ndarray  # float [D, 3] fitted path coefficients around tau (see fit_path)


def fit_tracks(points: np.ndarray, frame: np.ndarray, labels: np.ndarray, times: np.ndarray,
               config: MotionInitConfig) -> tuple[list[Track], np.ndarray]:
    """Tracks of clustered dynamic points [P, 3] (frame int [P], cluster labels [P], times [F]),
    and the track index int [P] of every point (−1 = none); slow or short tracks dropped."""
    n = int(labels.max()) + 1 if len(labels) else 0
    centroids = np.stack([points[labels == c].mean(0) for c in range(n)]) if n else np.zeros((0, 3))
    cluster_frame = np.array([frame[labels == c][0] for c in range(n)], dtype=np.int64)
    track_of = link_tracks(centroids, cluster_frame, config)
    frame_dt = frame_step(times)
    tracks, point_track = [], np.full(len(points), -1, dtype=np.int64)
    for t in np.unique(track_of):
        members = np.flatnonzero(track_of == t)
        if len(members) < config.min_track_frames:
            continue
        ref = members[len(members) // 2]  # the middle frame: the path is extrapolated least
        tau = float(times[cluster_frame[ref]])
        path = fit_path(centroids[members], times[cluster_frame[members]], tau, config.fit_degree)
        if config.planar:
            path[:, 2] = 0.0
        own = np.isin(labels, members)
        draft = Track(cluster_frame[members], centroids[members], int(cluster_frame[ref]), tau,
                      path)
        if np.linalg.norm(path[0]) * frame_dt < config.min_speed:
            continue
        if config.refine_step > 0:
            draft.path = refine_velocity(points[own], frame[own], times, draft, config)
        # a static object's seen-through edges can drift in centroid; aligned, they stand still
        if np.linalg.norm(draft.path[0]) * frame_dt < config.min_speed:
            continue
        point_track[own] = len(tracks)
        tracks.append(draft)
    return tracks, point_track


def to_reference(points: np.ndarray, frame: np.ndarray, track: Track, times: np.ndarray
                 ) -> np.ndarray:
    """Points [P, 3] seen at frames int [P], moved back along the track's path to its τ."""
    return points - path_offset(track.path, times[frame] - track.tau)


def absorb_trail(cloud: np.ndarray, track: Track, points: np.ndarray, frame: np.ndarray,
                 times: np.ndarray, config: MotionInitConfig) -> np.ndarray:
    """bool [Q]: candidate points [Q, 3] (frames int [Q]) within ``absorb_radius`` of the track's
    reference cloud [V, 3] moved along its path to their frame (frames within ``absorb_frames``
    of the track's span only, so that the fitted path is not extrapolated far)."""
    hit = np.zeros(len(points), dtype=bool)
    if not len(cloud) or not len(points):
        return hit
    tree = cKDTree(cloud)
    near = (frame >= track.frames.min() - config.absorb_frames) & \
        (frame <= track.frames.max() + config.absorb_frames)
    back = to_reference(points[near], frame[near], track, times)
    dist, _ = tree.query(back, distance_upper_bound=config.absorb_radius)
    hit[np.flatnonzero(near)[np.isfinite(dist)]] = True
    return hit


def find_moving(points: np.ndarray, frame: np.ndarray, sweeps: list[np.ndarray],
                poses: np.ndarray, times: np.ndarray, config: MotionInitConfig
                ) -> tuple[list[Track], list[np.ndarray]]:
    """Moving tracks in accumulated world points [P, 3] (frame int [P]) and, per track, the
    indices int [M] of its points (detected and absorbed trail).

    sweeps: F arrays [P_f, 3] LiDAR coordinates, poses [F, 4, 4] LiDAR -> world, times [F].
    """
    dynamic = dynamic_points(points, frame, sweeps, poses, config)
    labels = frame_clusters(points[dynamic], frame[dynamic], config)
    tracks, point_track = fit_tracks(points[dynamic], frame[dynamic], labels, times, config)
    taken = np.zeros(len(points), dtype=bool)
    members = []
    order = np.argsort(-np.bincount(point_track[point_track >= 0], minlength=len(tracks)),
                       kind="stable")
    kept = []
    for k in order:
        track = tracks[k]
        own = dynamic[point_track == k]
        own = own[~taken[own]]  # a fragment of a bigger track was absorbed by it
        if len(own) < config.min_cluster_points * config.min_track_frames:
            continue
        cloud = to_reference(points[own], frame[own], track, times)
        free = dynamic[~taken[dynamic]]  # e.g. fragments too small to cluster
        extra = free[absorb_trail(cloud, track, points[free], frame[free], times, config)]
        own = np.union1d(own, extra)
        taken[own] = True
        members.append(own)
        kept.append(track)
    return kept, members


def window_half_width(track: Track, frames: np.ndarray, times: np.ndarray,
                      config: MotionInitConfig) -> float:
    """Half-width (normalised time) of a window around τ covering frames int [M] of the track's
    points plus ``lifespan_margin`` frames on each side."""
    frame_dt = frame_step(times)
    span = np.abs(times[frames] - track.tau).max() if len(frames) else 0.0
    return float(span + config.lifespan_margin * frame_dt)
