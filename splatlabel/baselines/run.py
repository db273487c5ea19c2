"""Run a baseline over a sequence window and write the evaluator's files (docs/FORMATS.md)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from splatlabel.baselines.occupancy import fill_unseen, frame_occupancy
from splatlabel.baselines.projection import ProjectionConfig, label_frame
from splatlabel.baselines.voting import (
    VotingConfig,
    build_voxel_map,
    collect_votes,
    voxel_posterior,
)
from splatlabel.classes import index_to_raw
from splatlabel.eval.predictions import write_point_predictions, write_voxel_prediction

# SemanticKITTI provides SSC voxels every 5th frame; used when the sequence has none.
DEFAULT_VOXEL_EVERY = 5
DEFAULT_PROJECTION = ProjectionConfig()
DEFAULT_VOTING = VotingConfig()


@dataclass(frozen=True)
class RunSummary:
    """What a baseline run wrote and how long it took."""

    frames: int  # frames labelled
    labelled_fraction: float  # share of points that got a label
    seconds: float  # wall time of the whole run
    voxel_frames: int  # frames with a written voxels/<frame>.label

    @property
    def seconds_per_frame(self) -> float:
        return self.seconds / max(self.frames, 1)


def write_frame(out_dir: Path, frame_id: str, index: np.ndarray, confidence: np.ndarray) -> None:
    """Write one frame's labels: class index int [N] (-1 = none) and confidence float32 [N]."""
    conf = np.where(index >= 0, confidence, np.float32(np.nan)).astype(np.float32)
    write_point_predictions(out_dir, frame_id, index_to_raw(index), conf)


def run_projection(seq, source, out_dir: str | Path, frames: list[int],
                   cfg: ProjectionConfig = DEFAULT_PROJECTION) -> RunSummary:
    """Single-frame projection labels of `frames` into ``out_dir/{predictions,confidence}``."""
    start = time.perf_counter()
    labelled = total = 0
    for i in frames:
        index, conf = label_frame(seq, source, i, cfg)
        write_frame(Path(out_dir), seq.frame_ids[i], index, conf)
        labelled, total = labelled + int((index >= 0).sum()), total + index.size
    return RunSummary(len(frames), labelled / max(total, 1), time.perf_counter() - start, 0)


def occupancy_frames(seq, frames: list[int]) -> list[int]:
    """Frames to write voxels for: those with ground-truth voxel labels, else every 5th."""
    with_gt = [i for i in frames if (seq.path / "voxels" / f"{seq.frame_ids[i]}.label").is_file()]
    return with_gt or frames[::DEFAULT_VOXEL_EVERY]


def run_voting(seq, source, out_dir: str | Path, frames: list[int],
               cfg: VotingConfig = DEFAULT_VOTING, with_occupancy: bool = True) -> RunSummary:
    """Voting labels of `frames`, and (with_occupancy) aggregated-LiDAR ``voxels/``."""
    start = time.perf_counter()
    vmap = build_voxel_map(seq, frames, source.num_classes, cfg)
    collect_votes(seq, source, vmap, frames, cfg)
    voxel_index, voxel_conf = voxel_posterior(vmap, cfg)
    labelled = total = 0
    for i in frames:
        point_voxel = vmap.point_voxel[i]
        index = voxel_index[point_voxel]
        write_frame(Path(out_dir), seq.frame_ids[i], index, voxel_conf[point_voxel])
        labelled, total = labelled + int((index >= 0).sum()), total + index.size
    written = occupancy_frames(seq, frames) if with_occupancy else []
    filled = fill_unseen(vmap, voxel_index) if written else voxel_index
    for i in written:
        write_voxel_prediction(out_dir, seq.frame_ids[i], frame_occupancy(seq, i, vmap, filled))
    return RunSummary(len(frames), labelled / max(total, 1), time.perf_counter() - start,
                      len(written))
