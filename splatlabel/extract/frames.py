"""Extract and write a batch of frames: the unit of work the Ray pipeline runs in parallel."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from splatlabel.extract.carry import free_space
from splatlabel.extract.completion import Completion
from splatlabel.extract.config import DEFAULT, ExtractConfig
from splatlabel.extract.geometry_filter import LidarSupport
from splatlabel.extract.knn import StaticTreeCache
from splatlabel.extract.occupancy import occupancy_grid
from splatlabel.extract.points import label_scan
from splatlabel.extract.shapes import ShapeEvidence
from splatlabel.extract.stitch import StateProvider
from splatlabel.extract.views import ViewPosterior
from splatlabel.extract.writers import write_points, write_voxels


@dataclass(frozen=True)
class FrameJob:
    """One frame to label."""

    index: int  # position in Sequence.frame_ids (what the StateProvider is asked for)
    frame_id: str  # file stem, e.g. "000042"
    points: np.ndarray  # [N, >=3] the frame's scan in LiDAR coordinates
    pose: np.ndarray  # [4, 4] float64 LiDAR-to-world
    extra_scans: tuple = ()  # ((points [M, >=3] LiDAR, pose [4, 4]), ...) whose rays also observe
    view_labels: np.ndarray | None = None  # int [N] camera views' class per point, -1 = unseen
    # (`splatlabel.extract.views`); None = no 2D cross-check of the confidence
    completion: Completion | None = None  # geometry labels of the points (used where unseen)
    view_posterior: ViewPosterior | None = None  # the views' top classes per point, fused
    # with the Gaussians' vote where a view saw it (None = no fusion)
    shape_evidence: ShapeEvidence | None = None  # the chunk geometry at each point, for the
    # shape checks (None = no checks)


@dataclass(frozen=True)
class FrameSummary:
    """What one frame's extraction produced (for manifests and progress)."""

    frame_id: str  # file stem
    num_points: int  # points labelled (all of the scan)
    mean_confidence: float  # over labelled points, NaN without points
    low_band_fraction: float  # share of points with no Gaussian within the radius
    occupied_voxels: int  # -1 when occupancy was not extracted
    seconds_points: float  # wall time of point labelling
    seconds_occupancy: float  # wall time of occupancy


def frame_jobs(sequence: Any, indices: Sequence[int], observe_neighbours: int = 0,
               frames: range | None = None) -> list[FrameJob]:
    """FrameJobs of frames `indices` of a `splatlabel.data.Sequence` (scan, pose, frame id).

    observe_neighbours: scans up to this many frames before and after (within `frames`, default
    the whole sequence) also mark voxels observed (`FrameJob.extra_scans`).
    """
    frames = frames if frames is not None else range(len(sequence))
    jobs = []
    for i in indices:
        near = [j for j in range(i - observe_neighbours, i + observe_neighbours + 1)
                if j != i and j in frames]
        extra = tuple((np.asarray(sequence.scan(j)), sequence.pose(j)) for j in near)
        jobs.append(FrameJob(i, sequence.frame_ids[i], np.asarray(sequence.scan(i)),
                             sequence.pose(i), extra))
    return jobs


def extract_frames(states: StateProvider, jobs: Sequence[FrameJob], out_dir: str | Path,
                   config: ExtractConfig = DEFAULT, *, support: LidarSupport | None = None,
                   points: bool = True, occupancy: bool = True) -> list[FrameSummary]:
    """Label each job's scan and/or occupancy grid and write them under `out_dir`.

    states: frame index -> Gaussians at that frame (`chunk_states(...)` or `StitchedStates`);
    out_dir: ``<store>/sequences/<seq>/``; support: the chunk's LiDAR support (None when the
    provider already filtered, as `StitchedStates` does, or for the ablation).
    """
    summaries = []
    cache = StaticTreeCache(config.points)  # the batch's frames share one static KD-tree
    surface = getattr(states, "surface", None)  # StitchedStates hold the chunks' tagged LiDAR
    for job in jobs:
        state = states(job.index)
        started = time.perf_counter()
        num, mean_conf, low = 0, float("nan"), float("nan")
        if points:
            labels = label_scan(state, job.points, job.pose, config, support, cache,
                                job.view_labels, job.completion, job.view_posterior,
                                job.shape_evidence)
            raw, confidence = labels.raw, labels.confidence
            write_points(out_dir, job.frame_id, raw, confidence, labels.probs,
                         config.write_parquet, labels.gaussian_probs, labels.moving_share)
            num = int(raw.size)
            if np.isfinite(confidence).any():
                mean_conf = float(np.nanmean(confidence))
                low = float(np.mean(confidence < config.points.low_band))
        after_points = time.perf_counter()
        occupied = -1
        if occupancy:
            grid = config.occupancy.grid
            carried = None
            if surface and config.occupancy.geometry == "lidar":
                free = (free_space(job.points, job.pose, config.carry.free_space)
                        if config.carry.carve_free_space else None)
                carried = surface(job.index, free)
            labels, invalid = occupancy_grid(state, job.pose, config, grid,
                                             points_lidar=job.points, support=support,
                                             extra_scans=job.extra_scans, surface_world=carried)
            write_voxels(out_dir, job.frame_id, labels, invalid, grid, config.write_parquet)
            occupied = int(np.count_nonzero(labels))
        summaries.append(FrameSummary(job.frame_id, num, mean_conf, low, occupied,
                                      after_points - started, time.perf_counter() - after_points))
    return summaries
