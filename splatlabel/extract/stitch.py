"""Stitching chunks: which Gaussians label a frame that two consecutive chunks share.

Chunks are trained independently on overlapping frame ranges, so a frame in the overlap has two
reconstructions. Two modes (`StitchConfig.mode`):

* ``"central"``: the frame is labelled by the chunk in which it is most central (largest
  centrality 1 − |2t − 1| of its normalised chunk time t).
* ``"blend"`` (default): the chunks' states at the frame are merged, weighted by centrality, so
  the weight moves linearly from one chunk to the next across the overlap and labels cannot jump
  at a border. Merging (`merge_states`): the other chunk is first aligned to the reference (the
  heavier chunk) by a robust translation estimated from nearest static Gaussians; static Gaussians
  of the other chunk within `merge_radius` of a reference static Gaussian are deduplicated into it
  (their class probabilities blended by weight); unmatched static Gaussians are added; moving
  Gaussians come from the reference only, so a moving actor is never represented twice.

A chunk here is anything with ``start``, ``stop`` (frames ``[start, stop)``) and
``normalised_time(i)``, as `splatlabel.data.chunks.Chunk`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from splatlabel.extract.carry import CarriedLidar, FreeSpace, lidar_at
from splatlabel.extract.config import ExtractConfig, StitchConfig
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.points import usable_gaussians
from splatlabel.model.state import GaussianFrameState

StateAt = Callable[[float], GaussianFrameState]  # normalised chunk time -> Gaussians at that time
StateProvider = Callable[[int], GaussianFrameState]  # sequence frame index -> Gaussians to label it


@dataclass(frozen=True)
class ChunkPart:
    """One trained chunk as extraction sees it."""

    chunk: Any  # a splatlabel.data.chunks.Chunk (start, stop, normalised_time)
    state_at: StateAt  # e.g. GaussianModel.state_at
    support: LidarSupport | None = None  # the chunk's accumulated-LiDAR support (None = no filter)
    lidar: CarriedLidar | None = None  # the chunk's returns tagged with Gaussians (lidar occupancy)


def centrality(chunk: Any, index: int) -> float:
    """1 at the chunk's middle frame, 0 at its first and last (from its normalised time)."""
    t = float(chunk.normalised_time(index))
    return 1.0 - abs(2.0 * t - 1.0)


def frame_weights(chunks: Sequence[Any], index: int) -> list[tuple[int, float]]:
    """(chunk position, weight) of every chunk holding frame `index`; weights sum to 1."""
    holders = [c for c, chunk in enumerate(chunks) if chunk.start <= index < chunk.stop]
    if not holders:
        raise IndexError(f"frame {index} lies in no chunk")
    raw = np.array([centrality(chunks[c], index) for c in holders])
    if raw.sum() <= 0:  # e.g. a frame that is the last of one chunk and the first of the next
        raw = np.ones_like(raw)
    return list(zip(holders, (raw / raw.sum()).tolist(), strict=True))


def align_translation(reference: np.ndarray, other: np.ndarray, cfg: StitchConfig,
                      tree: cKDTree | None = None) -> np.ndarray:
    """float64 [3]: translation moving static centres other [M, 3] onto reference [R, 3].

    The median displacement to nearest neighbours closer than `align_max_offset`, iterated;
    tree: a cKDTree over reference when the caller has one.
    """
    offset = np.zeros(3)
    if len(reference) == 0 or len(other) == 0:
        return offset
    tree = tree or cKDTree(reference)
    for _ in range(cfg.align_iterations):
        moved = other + offset
        dist, nearest = tree.query(moved, distance_upper_bound=cfg.align_max_offset)
        close = np.isfinite(dist)
        if not close.any():
            break
        offset = offset + np.median(reference[nearest[close]] - moved[close], axis=0)
    return offset


def merge_states(reference: GaussianFrameState, other: GaussianFrameState, ref_weight: float,
                 cfg: StitchConfig) -> GaussianFrameState:
    """One state from two chunks' states at the same frame (module doc); ref_weight in [0, 1]."""
    ref_static_index = np.flatnonzero(np.asarray(reference.motion_mask) < cfg.static_mask_threshold)
    other_static = np.flatnonzero(np.asarray(other.motion_mask) < cfg.static_mask_threshold)
    ref_static_means = reference.means[ref_static_index]
    tree = cKDTree(ref_static_means) if ref_static_index.size else None
    offset = align_translation(ref_static_means, other.means[other_static], cfg, tree)
    other_means = (other.means[other_static] + offset).astype(reference.means.dtype)
    matched = np.zeros(len(other_static), dtype=bool)
    sem = np.asarray(reference.sem_probs, dtype=np.float64) * ref_weight
    weight_sum = np.full(len(reference), ref_weight)
    if tree is not None and other_static.size:
        dist, nearest = tree.query(other_means, distance_upper_bound=cfg.merge_radius)
        matched = np.isfinite(dist)
        target = ref_static_index[nearest[matched]]
        other_weight = 1.0 - ref_weight
        np.add.at(sem, target, other_weight * other.sem_probs[other_static[matched]])
        np.add.at(weight_sum, target, other_weight)
    merged = GaussianFrameState(reference.t, reference.means, reference.quats, reference.scales,
                                reference.opacities, reference.existence,
                                (sem / weight_sum[:, None]).astype(reference.sem_probs.dtype),
                                reference.motion_mask)
    added = other.select(other_static[~matched])
    added.means = other_means[~matched]
    return concatenate_states(merged, added)


def concatenate_states(first: GaussianFrameState, second: GaussianFrameState) -> GaussianFrameState:
    """The Gaussians of both states (the first's time is kept)."""
    fields = ("means", "quats", "scales", "opacities", "existence", "sem_probs", "motion_mask")
    parts = [np.concatenate([getattr(first, f), getattr(second, f)]) for f in fields]
    return GaussianFrameState(first.t, *parts)


class StitchedStates:
    """A `StateProvider` over a sequence of chunks: overlap frames stitched as configured.

    Each part's state is reduced to its alive, LiDAR-supported Gaussians before stitching, so
    extraction afterwards needs no support of its own (pass ``support=None``).
    """

    def __init__(self, parts: Sequence[ChunkPart], config: ExtractConfig):
        self.parts = list(parts)
        self.config = config
        self._evaluated: dict[tuple[int, int], GaussianFrameState] = {}  # the last frame's

    def model_state(self, position: int, index: int) -> GaussianFrameState:
        """All Gaussians of part `position` at frame `index`, evaluated once per frame (the
        labels and the occupancy surface of a frame both need them)."""
        key = (position, index)
        if key not in self._evaluated:
            if all(i != index for _, i in self._evaluated):
                self._evaluated.clear()
            part = self.parts[position]
            self._evaluated[key] = part.state_at(float(part.chunk.normalised_time(index)))
        return self._evaluated[key]

    def part_state(self, position: int, index: int) -> GaussianFrameState:
        """The prepared Gaussians of part `position` at frame `index`."""
        state = self.model_state(position, index)
        return state.select(usable_gaussians(state, self.config, self.parts[position].support))

    def __call__(self, index: int) -> GaussianFrameState:
        weights = frame_weights([p.chunk for p in self.parts], index)
        weights.sort(key=lambda item: -item[1])
        reference, ref_weight = weights[0]
        state = self.part_state(reference, index)
        if self.config.stitch.mode == "central" or len(weights) == 1:
            return state
        accumulated = ref_weight
        for position, weight in weights[1:]:
            share = accumulated / (accumulated + weight)
            state = merge_states(state, self.part_state(position, index), share, self.config.stitch)
            accumulated += weight
        return state

    def surface(self, index: int, free: FreeSpace | None = None) -> np.ndarray | None:
        """float32 [M, 3] world LiDAR returns that hold at frame `index`: the union over the
        chunks holding it (`splatlabel.extract.carry.lidar_at`, carved by the frame's own
        sweep's `free` space); None if no part has any."""
        found = []
        for position, _ in frame_weights([p.chunk for p in self.parts], index):
            lidar = self.parts[position].lidar
            if lidar is not None:
                found.append(lidar_at(lidar, self.model_state(position, index), index,
                                      self.config, free))
        return np.concatenate(found) if found else None


def chunk_states(chunk: Any, state_at: StateAt) -> StateProvider:
    """The `StateProvider` of a single chunk: frame index -> state at its normalised time."""
    return lambda index: state_at(float(chunk.normalised_time(index)))
