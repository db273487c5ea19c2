"""Extraction of one trained chunk, timed per frame, and its labels scored (gpu_check.py).

The chunk is prepared as the pipeline's views / transients / chunk_part stages prepare it (view
labels, LiDAR support, carried LiDAR), then its frames are extracted in order until a wall
deadline; extraction runs on the CPU (``splatlabel.extract`` is numpy/scipy). The scores are
points mIoU-19 and AUGRC, and occupancy IoU / mIoU where the sequence has voxel labels.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from extract import OCCUPANCY_TARGET_S, POINTS_TARGET_S  # the paper's A40 figures
from step_runner import StepSkipped


@dataclass
class PreparedChunk:
    """A trained chunk ready to extract."""

    seq: Any  # the Sequence
    part: Any  # splatlabel.extract.ChunkPart of the trained model
    labels: dict  # frame index -> its view labels
    config: Any  # the extraction config (library defaults, `workers` threads)
    workers: int  # KD-tree threads of that config
    prep_s: dict[str, float]  # seconds of each preparation: views, support, carried_lidar


def extraction_config(workers: int):
    """The library's extraction defaults with `workers` KD-tree threads."""
    from splatlabel.extract import DEFAULT

    return replace(DEFAULT, points=replace(DEFAULT.points, workers=workers),
                   occupancy=replace(DEFAULT.occupancy, workers=workers))


def default_workers(config):
    """`config` with the library's default worker counts."""
    from splatlabel.extract import DEFAULT

    return replace(config, points=DEFAULT.points, occupancy=DEFAULT.occupancy)


def prepare_chunk(seq, chunk, data, semantics, model, workers: int) -> PreparedChunk:
    """View labels, LiDAR support and carried LiDAR of the chunk's frames, each timed."""
    from splatlabel.extract import ChunkPart, carried_lidar, support_from_scans, view_labels

    config = extraction_config(workers)
    frames = list(chunk.frames)
    scans, poses = [seq.scan(i) for i in frames], seq.poses[chunk.start:chunk.stop]
    seconds, start = {}, time.perf_counter()
    labels = view_labels(seq, semantics, frames, frames, config.view_check.voting,
                         cams=tuple(data.cams))
    seconds["views"], start = time.perf_counter() - start, time.perf_counter()
    support = support_from_scans(scans, poses, config.filter)
    seconds["support"], start = time.perf_counter() - start, time.perf_counter()
    times = [chunk.normalised_time(i) for i in frames]
    lidar = carried_lidar(model.state_at, times, frames, scans, poses, config, support)
    seconds["carried_lidar"] = time.perf_counter() - start
    part = ChunkPart(chunk, model.state_at, support, lidar)
    return PreparedChunk(seq, part, labels, config, workers, seconds)


def extract_until(prepared: PreparedChunk, config, out: Path, frames: list[int],
                  stop_at: float) -> list:
    """FrameSummaries of `frames` extracted in order (at least one) until perf_counter()
    passes stop_at."""
    from splatlabel.extract import StitchedStates, extract_frames, frame_jobs

    states = StitchedStates([prepared.part], config)
    summaries = []
    for job in frame_jobs(prepared.seq, frames):
        if summaries and time.perf_counter() >= stop_at:
            break
        job = replace(job, view_labels=prepared.labels[job.index])
        summaries += extract_frames(states, [job], out, config, support=None)
    return summaries


def median_of(summaries: list, key: str) -> float | None:
    values = [getattr(s, key) for s in summaries]
    return statistics.median(values) if values else None


def extraction_figures(prepared: PreparedChunk, gaussians: int, done: list,
                       again: list) -> tuple[str, dict]:
    """Seconds per frame of `done` (our workers) and `again` (the library's default workers)."""
    from splatlabel.extract import DEFAULT

    figures = {"device": "cpu", "why_cpu": "splatlabel.extract has no GPU path",
               "gaussians": gaussians, "frames": len(done), "workers": prepared.workers,
               "points_s_per_frame": median_of(done, "seconds_points"),
               "occupancy_s_per_frame": median_of(done, "seconds_occupancy"),
               "prep_s": {k: round(v, 2) for k, v in prepared.prep_s.items()},
               "default_workers": DEFAULT.points.workers, "default_frames": len(again),
               "points_s_default_workers": median_of(again, "seconds_points"),
               "occupancy_s_default_workers": median_of(again, "seconds_occupancy"),
               "paper": {"points_s_per_frame": POINTS_TARGET_S,
                         "occupancy_s_per_frame": OCCUPANCY_TARGET_S}}
    figure = (f"{len(done)} frames, {gaussians} Gaussians, on the CPU ({prepared.workers} "
              f"workers; no GPU path): points {figures['points_s_per_frame']:.2f} s/frame "
              f"(paper {POINTS_TARGET_S}), occupancy {figures['occupancy_s_per_frame']:.2f} "
              f"s/frame (paper {OCCUPANCY_TARGET_S})")
    return figure, figures


def score_predictions(seq, pred_dir: Path, frames: list[int], semantics: dict
                      ) -> tuple[str, dict]:
    """Points mIoU-19 / AUGRC of the extracted frames that have labels, and occupancy IoU /
    mIoU of those with voxel labels; semantics: the 2D source's description, reported."""
    from splatlabel.eval import evaluate_occupancy, evaluate_points, gather_points
    from splatlabel.eval.occupancy import voxel_frames
    from splatlabel.eval.points import labelled_frames

    labelled = set(labelled_frames(seq))
    frames = [i for i in frames if i in labelled]
    if not frames:
        raise StepSkipped(f"no extracted frame of {seq.path} has ground-truth labels")
    scores = evaluate_points(gather_points(seq, pred_dir, frames=frames))
    main = scores["sets"]["semantickitti19"]
    figures = {"frames": len(frames), "num_points": scores["num_points"],
               "miou19": main["miou"], "augrc19": main["augrc"],
               "domains": {name: {"miou": d.get("miou"), "augrc": d.get("augrc")}
                           for name, d in scores["domains"].items()},
               "semantics": semantics}
    figure = (f"points mIoU-19 {main['miou']:.1f}, AUGRC {main['augrc']:.1f} over {len(frames)} "
              f"frames ({scores['num_points']} points; oracle 2D labels)")
    voxels = set(voxel_frames(seq))
    with_voxels = [i for i in frames if i in voxels]
    if with_voxels:
        occupancy = evaluate_occupancy(seq, pred_dir, with_voxels)["accumulated"]
        figures["occupancy"] = {"frames": len(with_voxels), "iou": occupancy["iou"],
                                "miou": occupancy["miou"]}
        figure += f"; occupancy IoU {occupancy['iou']:.1f}, mIoU {occupancy['miou']:.1f}"
    return figure, figures
