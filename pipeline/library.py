"""The real stage table: each stage is a thin call into the `splatlabel` library.

A stage whose library part is not importable fails with "stage X not available: module Y missing"
(checked by the driver before any task starts, and again in the task), never with made-up output.
Store paths are relative to the store root (see pipeline/store.py for the layout).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from splatlabel.errors import DataError

from .config import (
    library_extract_config,
    library_train_config,
    stable_hash,
    stage_config_hash,
    views_enabled,
)
from .stages import CACHE_ENV, StageContext, StageSpec
from .store import sequence_layout, unit_dir

EVAL_POINTS_FILE = "points.json"  # evaluator JSON (CONTRACTS.md format) of the point labels
EVAL_OCCUPANCY_FILE = "occupancy.json"  # SSC scores of the occupancy grids
SEMANTICS_FILE = "semantics.parquet"  # precompute: soft labels (splatlabel.semantics.store)
GAUSSIANS_FILE = "gaussians.parquet"  # train: the chunk's Gaussians (splatlabel.model I/O)
VIEWS_FILE = "view_labels.npz"  # views: per frame (key: its position) the views' class per point
VIEW_LABEL_DTYPE = np.int16  # stored class indices and -1 (unseen): a quarter of int64's bytes
TRANSIENTS_FILE = "transients.npz"  # transients: per frame (key: its position) the sweeps that
# saw through each kept return (splatlabel.extract.transient_counts)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp, fixed: equal arrays, equal bytes
TABLE_SETS = ("semantickitti19", "merged11", "categories6")  # class sets in the summary table


def frame_holders(chunks: list[Any], count: int) -> list[list[int]]:
    """For each of `count` frames, the indices of the chunks whose range holds it (pure)."""
    return [[c.index for c in chunks if c.start <= i < c.stop] for i in range(count)]


def split_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Cut the sequence into chunks (splatlabel.data.chunks.split_chunks)."""
    from splatlabel.data import open_sequence
    from splatlabel.data.chunks import split_chunks

    seq = open_sequence(ctx.sequence_dir())
    chunks = split_chunks(seq.times, ctx.config.chunking.length_s,
                          ctx.config.chunking.overlap_frames)
    gt_dir = seq.path / "labels"
    return {"frames": list(seq.frame_ids), "holders": frame_holders(chunks, len(seq)),
            "cameras": list(seq.cameras),
            "chunks": [{"index": c.index, "start": c.start, "stop": c.stop} for c in chunks],
            "has_gt": gt_dir.is_dir() and any(gt_dir.glob("*.label"))}


def library_chunk(seq, info: dict[str, int]):
    """The splatlabel Chunk of a split-table entry (rebuilt in the task: nothing big travels)."""
    from splatlabel.data.chunks import Chunk

    start, stop = info["start"], info["stop"]
    return Chunk(info["index"], start, stop, seq.times[start:stop].copy())


def semantic_source(ctx: StageContext):
    """The configured 2D source (splatlabel.semantics.get_source)."""
    from splatlabel.semantics import get_source

    sem = ctx.config.semantics
    if sem.source == "oracle":
        return get_source("oracle", noise=sem.oracle_noise, seed=sem.seed)
    if sem.source == "sam3":
        return get_source("sam3", checkpoint=sem.sam3_checkpoint)
    return get_source("parquet", store=sem.parquet_store)


def train_preset(ctx: StageContext):
    """The TrainConfig of the job (see pipeline.config.library_train_config)."""
    return library_train_config(ctx.config.training)


def precompute_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """2D soft labels of the chunk's frames, at the training cameras and size, as Parquet.

    Virtual depth maps are not stored: the trainer projects each sweep itself (cheaper than
    reading them back), so storing them would be work nobody reads.
    """
    from splatlabel.data import open_sequence
    from splatlabel.semantics.store import precompute_chunk

    seq = open_sequence(ctx.sequence_dir())
    chunk = library_chunk(seq, {"index": ctx.params["chunk"], **ctx.params})
    config = train_preset(ctx)
    source = semantic_source(ctx)
    out_dir = ctx.output_dir(unit_dir(ctx.seq, "precompute", ctx.unit))
    precompute_chunk(seq, chunk, source, out_dir, cams=tuple(config.data.cams),
                     image_scale=config.data.image_scale)
    ctx.collect(unit_dir(ctx.seq, "precompute", ctx.unit))
    return {"frames": len(chunk), "semantics_hash": source.config_hash()}


def checkpoint_dir(ctx: StageContext, inputs_digest: str) -> Path:
    """A node-local directory that outlives the task, so a retried chunk resumes its training;
    keyed by settings and inputs, so a checkpoint of other soft labels is never resumed."""
    key = stable_hash([ctx.store.uri, ctx.seq, ctx.unit, stage_config_hash(ctx.config, "train"),
                       inputs_digest])
    return Path(os.environ.get(CACHE_ENV, Path.home() / ".cache" / "splatlabel")) / "ckpt" / key


def precomputed_semantics(ctx: StageContext, precomputed):
    """The soft labels a precompute unit wrote (manifest `precomputed`), as a parquet source."""
    from splatlabel.semantics import get_source

    semantics_file = next(r for r in precomputed.files if r.endswith(SEMANTICS_FILE))
    return get_source("parquet", store=str(ctx.fetch(semantics_file)))


def train_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Fit the chunk's 4D Gaussians; report iteration and loss to the progress actor."""
    from splatlabel.data import open_sequence
    from splatlabel.train import load_chunk_data, train_chunk

    seq = open_sequence(ctx.sequence_dir())
    chunk = library_chunk(seq, {"index": ctx.params["chunk"], **ctx.params})
    config = train_preset(ctx)
    (precomputed,) = inputs.values()
    semantics = precomputed_semantics(ctx, precomputed)
    data = load_chunk_data(seq, chunk, semantics, cams=tuple(config.data.cams),
                           image_scale=config.data.image_scale,
                           lidar_stride=config.data.lidar_stride)

    def progress(step: int, total: int, losses: dict[str, float]) -> None:
        ctx.report("train", iteration=step, total=total, loss=losses.get("total"))

    ckpt = checkpoint_dir(ctx, precomputed.digest)
    if not ctx.config.training.resume:
        shutil.rmtree(ckpt, ignore_errors=True)
    model = train_chunk(data, None, config, progress=progress, checkpoint_dir=ckpt)
    model.save_parquet(ctx.output(f"{unit_dir(ctx.seq, 'train', ctx.unit)}/{GAUSSIANS_FILE}"))
    shutil.rmtree(ckpt, ignore_errors=True)
    return {"gaussians": len(model)}


def extract_config(ctx: StageContext):
    """splatlabel.extract's config for the job (see pipeline.config.library_extract_config)."""
    return library_extract_config(ctx.config.extract)


def chunk_part(ctx: StageContext, seq, info: dict[str, int], inputs: dict, config):
    """One trained chunk for extraction: its model's state_at, its accumulated-LiDAR support and,
    for LiDAR-based occupancy, its returns tagged with their Gaussians and, with free-space
    carving, with the transient counts its chunk's `transients` unit stored (read here rather
    than recounted in every extract task: the count is the costliest part)."""
    from splatlabel.extract import ChunkPart, carried_lidar, support_from_scans
    from splatlabel.model import load_parquet

    chunk = library_chunk(seq, info)
    manifest = inputs[f"train/{info['index']:03d}"]
    model = load_parquet(ctx.fetch(next(r for r in manifest.files if r.endswith(GAUSSIANS_FILE))))
    frames = range(chunk.start, chunk.stop)
    scans = [seq.scan(i) for i in frames]
    poses = seq.poses[chunk.start:chunk.stop]
    support = support_from_scans(scans, poses, config.filter) if config.geometry_filter else None
    lidar = None
    if "occupancy" in ctx.config.extract.outputs and config.occupancy.geometry == "lidar":
        times = [chunk.normalised_time(i) for i in frames]
        counts = None  # without free-space carving carried_lidar counts nothing
        if config.carry.free_space.enabled:  # with the branch's test: transients_enabled
            counts = stored_transients(ctx, inputs, info["index"],
                                       dict(zip(frames, scans, strict=True)), config.carry.stride)
        lidar = carried_lidar(model.state_at, times, list(frames), scans, poses, config, support,
                              counts=counts)
    return ChunkPart(chunk, model.state_at, support, lidar)


@dataclass(frozen=True)
class FrameArrays:
    """A per-chunk unit's .npz of one integer array per frame (key: frame position): the stored
    dtype and the words its errors use, so views and transients share one byte-stable writer
    and one reader that names the store file."""

    dtype: type  # stored integer dtype (values must fit it)
    what: str  # the arrays in errors, e.g. "view labels"
    archive: str  # the file in errors, e.g. "view-label" ("not a view-label archive")
    length: str  # what fixes an array's length, "{}" = that length: "its scan has {} points"


VIEW_LABELS = FrameArrays(VIEW_LABEL_DTYPE, "view labels", "view-label", "its scan has {} points")
TRANSIENT_COUNTS = FrameArrays(np.int16, "transient counts", "transient-count",
                               "its sweep keeps {} returns")  # int16: what transient_counts gives


def write_frame_arrays(path: Path, arrays: Mapping[int, np.ndarray], kind: FrameArrays) -> None:
    """Frame position -> array, as an .npz of `kind.dtype` arrays (key: position).

    Written member by member with a fixed timestamp (np.savez stamps the time), so the same arrays
    give the same bytes and a recomputed per-chunk unit leaves its extract units valid.
    """
    limit = np.iinfo(kind.dtype)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for index in sorted(arrays):
            values = np.asarray(arrays[index])
            if values.size and (values.min() < limit.min or values.max() > limit.max):
                raise ValueError(f"{kind.what} of frame {index} do not fit {limit.dtype}")
            info = zipfile.ZipInfo(f"{index}.npy", date_time=ZIP_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, values.astype(kind.dtype), allow_pickle=False)


def read_frame_arrays(path: Path, where: str, kind: FrameArrays,
                      lengths: Mapping[int, int]) -> dict[int, np.ndarray]:
    """Frame -> its stored array (`kind.dtype`) for each frame of `lengths` (frame -> expected
    length); a DataError naming the file `where` when the file is no archive, a frame is
    missing or its length does not match, rather than a bare KeyError or ValueError later."""
    try:
        stored = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise DataError(where, f"not a {kind.archive} archive: {exc}") from exc
    out = {}
    with stored:
        for frame, length in lengths.items():
            if str(frame) not in stored.files:
                raise DataError(where, f"no {kind.what} of frame {frame} "
                                       f"({len(stored.files)} frames stored)")
            values = stored[str(frame)]
            if values.shape != (length,):
                raise DataError(where, f"{kind.what} of frame {frame} have shape "
                                       f"{values.shape}; {kind.length.format(length)}")
            out[frame] = values
    return out


def write_view_labels(path: Path, labels: Mapping[int, np.ndarray]) -> None:
    """Frame position -> class per point, as VIEW_LABEL_DTYPE arrays (`write_frame_arrays`)."""
    write_frame_arrays(path, labels, VIEW_LABELS)


def read_view_labels(path: Path, where: str, jobs: list) -> list:
    """The jobs with their stored view labels (int64, as `view_labels` returns them); a
    DataError naming the file `where` when a frame is missing or its points do not match."""
    labels = read_frame_arrays(path, where, VIEW_LABELS, {job.index: len(job.points)
                                                          for job in jobs})
    return [dataclasses.replace(job, view_labels=labels[job.index].astype(np.int64))
            for job in jobs]


def views_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """The camera views' class of every point of the chunk's frames (splatlabel.extract.
    view_labels), voted once per chunk: the voxel map spans all its frames, so computing it per
    extract batch repeated the same pass. It votes with the soft labels the chunk was trained on
    (its precompute output, which holds the training cameras only)."""
    from splatlabel.data import open_sequence
    from splatlabel.extract import view_labels

    seq = open_sequence(ctx.sequence_dir())
    frames = range(ctx.params["start"], ctx.params["stop"])
    (precomputed,) = inputs.values()
    labels = view_labels(seq, precomputed_semantics(ctx, precomputed), frames, list(frames),
                         extract_config(ctx).view_check.voting,
                         cams=tuple(train_preset(ctx).data.cams))
    write_view_labels(ctx.output(f"{unit_dir(ctx.seq, 'views', ctx.unit)}/{VIEWS_FILE}"), labels)
    seen = sum(int(np.count_nonzero(v >= 0)) for v in labels.values())
    total = sum(v.size for v in labels.values())
    return {"frames": len(frames), "seen_fraction": seen / total if total else 0.0}


def transients_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """How many of the chunk's other sweeps saw through each of its kept returns (splatlabel.
    extract.transient_counts), counted once per chunk: it needs no model, so it runs beside
    training, and counting it in every extract task repeated the chunk's costliest pass."""
    from splatlabel.data import open_sequence
    from splatlabel.extract import transient_counts

    seq = open_sequence(ctx.sequence_dir())
    start, stop = ctx.params["start"], ctx.params["stop"]
    frames = range(start, stop)
    carry = extract_config(ctx).carry
    # the scans and poses chunk_part gives carried_lidar, so the counts match its returns
    counts = transient_counts(list(frames), [seq.scan(i) for i in frames], seq.poses[start:stop],
                              carry)
    rel = f"{unit_dir(ctx.seq, 'transients', ctx.unit)}/{TRANSIENTS_FILE}"
    write_frame_arrays(ctx.output(rel), counts, TRANSIENT_COUNTS)
    returns = sum(v.size for v in counts.values())
    transient = sum(int(np.count_nonzero(v >= carry.free_space.transient_sweeps))
                    for v in counts.values())
    return {"frames": len(frames), "returns": returns,
            "transient_fraction": transient / returns if returns else 0.0}


def stored_transients(ctx: StageContext, inputs: dict, index: int,
                      scans: Mapping[int, np.ndarray], stride: int) -> dict[int, np.ndarray]:
    """The transient counts chunk `index`'s transients unit stored for the sweeps `scans`
    (frame -> scan), checked against the returns each keeps (`scan[::stride]`) here, so a
    mismatch names the store file instead of surfacing as carried_lidar's bare ValueError."""
    manifest = inputs[f"transients/{index:03d}"]
    rel = next(r for r in manifest.files if r.endswith(TRANSIENTS_FILE))
    lengths = {frame: len(range(0, len(scan), stride)) for frame, scan in scans.items()}
    return read_frame_arrays(ctx.fetch(rel), ctx.store.full(rel), TRANSIENT_COUNTS, lengths)


def with_view_labels(ctx: StageContext, jobs: list, inputs: dict) -> list:
    """The jobs with their points' class voted by the camera views of the first chunk holding
    them, as that chunk's views unit stored them."""
    info = ctx.params["chunks"][0]
    manifest = inputs[f"views/{info['index']:03d}"]
    rel = next(r for r in manifest.files if r.endswith(VIEWS_FILE))
    return read_view_labels(ctx.fetch(rel), ctx.store.full(rel), jobs)


def label_frames_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Point labels and occupancy of a batch of frames, from the model(s) of the chunk(s) holding
    them (one chunk: extract; an overlap: stitch, blended by splatlabel.extract.StitchedStates)."""
    from splatlabel.data import open_sequence
    from splatlabel.extract import StitchedStates, extract_frames, frame_jobs

    seq = open_sequence(ctx.sequence_dir())
    config = extract_config(ctx)
    parts = [chunk_part(ctx, seq, info, inputs, config) for info in ctx.params["chunks"]]
    outputs = sequence_layout(ctx.seq)["outputs"]
    jobs = frame_jobs(seq, ctx.params["frames"])
    if views_enabled(ctx.config):
        jobs = with_view_labels(ctx, jobs, inputs)
    summaries = extract_frames(
        StitchedStates(parts, config), jobs, ctx.output_dir(outputs), config, support=None,
        points="points" in ctx.config.extract.outputs,
        occupancy="occupancy" in ctx.config.extract.outputs)
    ctx.collect(outputs)
    ctx.report("frames", count=len(summaries))
    return {"frames": ctx.params["frames"],
            "mean_confidence": [s.mean_confidence for s in summaries]}


def evaluate_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Score the labels against the sequence's ground truth (splatlabel.eval)."""
    from splatlabel.data import open_sequence
    from splatlabel.eval import evaluate_points, gather_points

    seq = open_sequence(ctx.sequence_dir())
    pred_dir = ctx.store.fetch_dir(sequence_layout(ctx.seq)["outputs"], ctx.workdir / "pred")
    base = unit_dir(ctx.seq, "evaluate", ctx.unit)
    table: dict[str, Any] = {}
    if "points" in ctx.config.extract.outputs:
        scores = evaluate_points(gather_points(seq, pred_dir))
        ctx.output(f"{base}/{EVAL_POINTS_FILE}").write_text(json.dumps(scores, sort_keys=True))
        table.update({f"points {name} mIoU": scores["sets"][name]["miou"] for name in TABLE_SETS
                      if name in scores["sets"]})
        table.update({f"points {name} AUGRC": scores["sets"][name]["augrc"] for name in TABLE_SETS
                      if name in scores["sets"]})
    if "occupancy" in ctx.config.extract.outputs and occupancy_gt(seq):
        from splatlabel.eval import evaluate_occupancy

        scores = evaluate_occupancy(seq, pred_dir)
        ctx.output(f"{base}/{EVAL_OCCUPANCY_FILE}").write_text(json.dumps(scores, sort_keys=True))
        table["occupancy IoU"] = scores["accumulated"]["iou"]
        table["occupancy mIoU"] = scores["accumulated"]["miou"]
    return {"table": table}


def sam3_needs_gpu(cfg) -> bool:
    """Precompute runs a foundation model only with SAM 3 (the oracle is cheap CPU work)."""
    return cfg.semantics.source == "sam3"


def occupancy_gt(seq) -> bool:
    voxels = seq.path / "voxels"
    return voxels.is_dir() and any(voxels.glob("*.label"))


EXTRACT_REQUIRES = ("splatlabel.extract:extract_frames", "splatlabel.extract:StitchedStates",
                    "splatlabel.model:load_parquet")
STAGES: dict[str, StageSpec] = {
    "split": StageSpec("split", split_stage, ("splatlabel.data", "splatlabel.data.chunks")),
    "precompute": StageSpec("precompute", precompute_stage, (
        "splatlabel.semantics:get_source", "splatlabel.semantics.store:precompute_chunk",
        "splatlabel.train.config:get_preset"), uses_gpu=sam3_needs_gpu),
    "train": StageSpec("train", train_stage, ("splatlabel.train:train_chunk",
                                              "splatlabel.train:load_chunk_data"),
                       uses_gpu=True, fresh_process=True),
    "views": StageSpec("views", views_stage, ("splatlabel.extract:view_labels",
                                              "splatlabel.semantics:get_source",
                                              "splatlabel.train.config:get_preset")),
    "transients": StageSpec("transients", transients_stage,
                            ("splatlabel.data", "splatlabel.extract:transient_counts")),
    "extract": StageSpec("extract", label_frames_stage, EXTRACT_REQUIRES),
    "stitch": StageSpec("stitch", label_frames_stage, EXTRACT_REQUIRES),
    "evaluate": StageSpec("evaluate", evaluate_stage, ("splatlabel.eval:evaluate_points",
                                                       "splatlabel.eval:gather_points")),
}
