"""What the stage functions read: the input sequence and its chunks as the run sees them, the
job's library configs, and the files earlier units committed (models, soft labels, views,
transient counts, labels, scores), checked on reading so an error names the store file."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from splatlabel.errors import DataError

from .config import JobConfig, training_copy
from .files import (
    COMPLETION_ALTERNATIVE_FILE,
    COMPLETION_LABELS_FILE,
    COMPLETION_PROBABILITY_FILE,
    EVAL_POINTS_FILE,
    GAUSSIANS_FILE,
    SEMANTICS_FILE,
    SHAPE_COLUMN_FILE,
    SHAPE_HEIGHT_FILE,
    TRANSIENTS_FILE,
    VIEW_CLASSES_FILE,
    VIEW_FRAMED_FILE,
    VIEW_PROBS_FILE,
    VIEWS_FILE,
)
from .frame_arrays import (
    COMPLETION_ALTERNATIVE,
    COMPLETION_LABELS,
    COMPLETION_PROBABILITY,
    SHAPE_COLUMN,
    SHAPE_HEIGHT,
    TRANSIENT_COUNTS,
    VIEW_FRAMED,
    FrameArrays,
    read_frame_arrays,
    read_view_labels,
    view_top_arrays,
)
from .frames import LEFT_OUT_KEY, without_left_out
from .manifest import Manifest, stored_file
from .plan import LABELLING_STAGES
from .stages import StageContext, StageInputs
from .store import sequence_layout
from .units import chunk_key, key_stage, unit_dir

if TYPE_CHECKING:
    from splatlabel.data import Sequence
    from splatlabel.data.chunks import Chunk
    from splatlabel.extract import ChunkPart, ExtractConfig, FrameJob
    from splatlabel.semantics.base import SemanticSource
    from splatlabel.train import TrainConfig
    from splatlabel.view.pictures import PictureFrames

GT_VOXELS_DIR = "voxels"  # the input sequence's ground-truth SSC grids, <frame>.label


def open_run_sequence(ctx: StageContext) -> Sequence:
    """The input sequence as this run sees it: without the frames split left out."""
    from splatlabel.data import open_sequence

    return without_left_out(open_sequence(ctx.sequence_dir()), ctx.params.get(LEFT_OUT_KEY))


def library_chunk(seq: Sequence, info: Mapping[str, int]) -> Chunk:
    """The splatlabel Chunk of a split-table entry (rebuilt in the task: nothing big travels)."""
    from splatlabel.data.chunks import Chunk

    start, stop = info["start"], info["stop"]
    return Chunk(info["index"], start, stop, seq.times[start:stop].copy())


def train_preset(ctx: StageContext) -> TrainConfig:
    """The job's TrainConfig (a copy the stage may modify)."""
    return training_copy(ctx.config)


def extract_config(ctx: StageContext) -> ExtractConfig:
    """splatlabel.extract's config of the job."""
    return ctx.config.extract


def training_scale(seq: Sequence, config: TrainConfig) -> float:
    """The image scale training reads the chunk at (its first camera's width sets the cap);
    precompute stores the soft labels at the same scale."""
    return config.data.scale_for(seq.camera(config.data.cams[0]).width)


def precomputed_semantics(ctx: StageContext, precomputed: Manifest) -> SemanticSource:
    """The soft labels a precompute unit wrote (manifest `precomputed`), as a parquet source."""
    from splatlabel.semantics import get_source

    return get_source("parquet", store=str(ctx.fetch(stored_file(precomputed, SEMANTICS_FILE))))


def chunk_part(ctx: StageContext, seq: Sequence, info: Mapping[str, int], inputs: StageInputs,
               config: ExtractConfig) -> ChunkPart:
    """One trained chunk for extraction: its model's state_at, its accumulated-LiDAR support and,
    for LiDAR-based occupancy, its returns tagged with their Gaussians and, with free-space
    carving, with the transient counts its chunk's `transients` unit stored (read here rather
    than recounted in every extract task: the count is the costliest part)."""
    from splatlabel.extract import ChunkPart, carried_lidar, support_from_scans
    from splatlabel.model import load_parquet

    chunk = library_chunk(seq, info)
    manifest = inputs[chunk_key("train", info["index"])]
    model = load_parquet(ctx.fetch(stored_file(manifest, GAUSSIANS_FILE)))
    frames = range(chunk.start, chunk.stop)
    scans = [seq.scan(i) for i in frames]
    poses = seq.poses[chunk.start:chunk.stop]
    support = support_from_scans(scans, poses, config.filter) if config.geometry_filter else None
    lidar = None
    if "occupancy" in ctx.config.outputs.kinds and config.occupancy.geometry == "lidar":
        times = [chunk.normalised_time(i) for i in frames]
        counts = None  # without free-space carving carried_lidar counts nothing
        if config.carry.carve_free_space:  # with the branch's test: transients_enabled
            counts = stored_transients(ctx, inputs, info["index"],
                                       dict(zip(frames, scans, strict=True)), config.carry.stride)
        lidar = carried_lidar(model.state_at, times, list(frames), scans, poses, config, support,
                              counts=counts)
    return ChunkPart(chunk, model.state_at, support, lidar)


def stored_transients(ctx: StageContext, inputs: StageInputs, index: int,
                      scans: Mapping[int, np.ndarray], stride: int) -> dict[int, np.ndarray]:
    """The transient counts chunk `index`'s transients unit stored for the sweeps `scans`
    (frame -> scan), checked against the returns each keeps (`scan[::stride]`) here, so a
    mismatch names the store file instead of surfacing as carried_lidar's bare ValueError."""
    rel = stored_file(inputs[chunk_key("transients", index)], TRANSIENTS_FILE)
    lengths = {frame: len(range(0, len(scan), stride)) for frame, scan in scans.items()}
    return read_frame_arrays(ctx.fetch(rel), ctx.store.full(rel), TRANSIENT_COUNTS, lengths)


def with_view_labels(ctx: StageContext, jobs: list[FrameJob],
                     inputs: StageInputs) -> list[FrameJob]:
    """The jobs with their points' class voted by the camera views of the first chunk holding
    them, the views' top classes where fusion is on, and the geometry's class of each point, as
    that chunk's views unit stored them."""
    info = ctx.params["chunks"][0]
    manifest = inputs[chunk_key("views", info["index"])]
    rel = stored_file(manifest, VIEWS_FILE)
    jobs = read_view_labels(ctx.fetch(rel), ctx.store.full(rel), jobs)
    if extract_config(ctx).fusion.enabled:
        jobs = with_view_posteriors(ctx, manifest, jobs)
    if manifest.meta.get("shapes"):
        jobs = with_shape_evidence(ctx, manifest, jobs)
    if not manifest.meta.get("completed"):
        return jobs
    # with the shape checks on, the views unit also stored the completion's alternative
    return with_completion(ctx, manifest, jobs, alternative=bool(manifest.meta.get("shapes")))


def with_shape_evidence(ctx: StageContext, manifest: Manifest,
                        jobs: list[FrameJob]) -> list[FrameJob]:
    """The jobs with the shape evidence their views unit stored (shape checks on)."""
    from splatlabel.extract.shapes import ShapeEvidence

    height, column = unit_frame_arrays(ctx, manifest, jobs, ((SHAPE_HEIGHT_FILE, SHAPE_HEIGHT),
                                                             (SHAPE_COLUMN_FILE, SHAPE_COLUMN)))
    return [dataclasses.replace(job, shape_evidence=ShapeEvidence(
        height[job.index].astype(np.float32), column[job.index].astype(np.float32)))
        for job in jobs]


def with_view_posteriors(ctx: StageContext, manifest: Manifest,
                         jobs: list[FrameJob]) -> list[FrameJob]:
    """The jobs with the views' top classes their views unit stored (fusion on)."""
    from splatlabel.extract import ViewPosterior

    classes_kind, probs_kind = view_top_arrays(extract_config(ctx).fusion.top_k)
    classes, probs = unit_frame_arrays(ctx, manifest, jobs, ((VIEW_CLASSES_FILE, classes_kind),
                                                             (VIEW_PROBS_FILE, probs_kind)))
    # a unit written before the views recorded their framing holds no flags: none is hidden
    framed = (unit_frame_arrays(ctx, manifest, jobs, ((VIEW_FRAMED_FILE, VIEW_FRAMED),))[0]
              if any(r.endswith(VIEW_FRAMED_FILE) for r in manifest.files) else None)
    return [dataclasses.replace(job, view_posterior=ViewPosterior(
        classes[job.index].astype(np.int64), probs[job.index].astype(np.float32),
        None if framed is None else framed[job.index].astype(bool)))
        for job in jobs]


def unit_frame_arrays(ctx: StageContext, manifest: Manifest, jobs: list[FrameJob],
                      files: Iterable[tuple[str, FrameArrays]]) -> list[dict[int, np.ndarray]]:
    """For each (file name, FrameArrays kind) of `files`: that file of the unit `manifest`,
    frame -> array for the jobs' frames; a DataError naming the unit when it holds no such
    file."""
    lengths = {job.index: len(job.points) for job in jobs}
    arrays = []
    for name, kind in files:
        rel = next((r for r in manifest.files if r.endswith(name)), None)
        if rel is None:
            raise DataError(ctx.store.full(unit_dir(manifest.seq, manifest.stage, manifest.unit)),
                            f"the {manifest.stage} unit holds no {name}")
        arrays.append(read_frame_arrays(ctx.fetch(rel), ctx.store.full(rel), kind, lengths))
    return arrays


def with_completion(ctx: StageContext, manifest: Manifest, jobs: list[FrameJob],
                    alternative: bool) -> list[FrameJob]:
    """The jobs with the completion a views unit stored for their frames (with its
    alternative class when `alternative`)."""
    from splatlabel.extract.completion import Completion

    labels, probability = unit_frame_arrays(
        ctx, manifest, jobs, ((COMPLETION_LABELS_FILE, COMPLETION_LABELS),
                              (COMPLETION_PROBABILITY_FILE, COMPLETION_PROBABILITY)))
    second = (unit_frame_arrays(ctx, manifest, jobs, ((COMPLETION_ALTERNATIVE_FILE,
                                                       COMPLETION_ALTERNATIVE),))[0]
              if alternative else None)
    return [dataclasses.replace(job, completion=Completion(
        labels[job.index], probability[job.index].astype(np.float32),
        None if second is None else second[job.index])) for job in jobs]


def labelled_positions(inputs: StageInputs) -> list[int]:
    """Frame positions the run's extract and stitch units labelled (their manifests' meta)."""
    return sorted({f for key, m in inputs.items() if key_stage(key) in LABELLING_STAGES
                   for f in m.meta.get("frames", [])})


def occupancy_gt(seq: Sequence) -> bool:
    """Whether the input sequence has ground-truth SSC grids to score occupancy against."""
    voxels = seq.path / GT_VOXELS_DIR
    return voxels.is_dir() and any(voxels.glob("*.label"))


def ssc_occupancy(cfg: JobConfig) -> bool:
    """Whether the run writes the SSC grid (`voxels/`), the one the pictures show."""
    from splatlabel.data.grid import SSC_GRID

    return ("occupancy" in cfg.outputs.kinds
            and np.isclose(cfg.extract.occupancy.grid.voxel_size, SSC_GRID.voxel_size))


def fetch_picture_labels(ctx: StageContext, seq: Sequence, frames: PictureFrames) -> Path:
    """A local directory holding the label files of the pictured frames (only those: on S3 a
    sequence's files are thousands); for a local store the store's own directory."""
    from splatlabel.eval.predictions import CONFIDENCE_DIR, PREDICTIONS_DIR, VOXELS_DIR

    outputs = sequence_layout(ctx.seq)["outputs"]
    ids = [seq.frame_ids[i] for i in frames.bev]
    rels = [f"{folder}/{f}.{suffix}" for f in ids for folder, suffix in
            ((PREDICTIONS_DIR, "label"), (CONFIDENCE_DIR, "bin"))]
    if frames.occupancy is not None:
        rels.append(f"{VOXELS_DIR}/{seq.frame_ids[frames.occupancy]}.label")
    local = [ctx.fetch(f"{outputs}/{rel}") for rel in rels]
    return local[0].parents[1] if local else ctx.workdir / "in" / outputs


def evaluated_points(ctx: StageContext, inputs: StageInputs) -> dict[str, Any] | None:
    """The evaluate unit's point scores (the risk-coverage curve), None when not evaluated."""
    manifest = next((m for key, m in inputs.items() if key_stage(key) == "evaluate"), None)
    rel = None if manifest is None else next(
        (r for r in manifest.files if r.endswith(EVAL_POINTS_FILE)), None)
    return None if rel is None else json.loads(ctx.fetch(rel).read_text())
