"""The real stage table: each stage is a thin call into the `splatlabel` library.

A stage whose library part is not importable fails with "stage X not available: module Y missing"
(checked by the driver before any task starts, and again in the task), never with made-up output.
Store paths are relative to the store root (see pipeline/store.py for the layout).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from splatlabel.errors import DataError

from .checkpoints import (
    CheckpointStore,
    CheckpointUploader,
    clear_unit_checkpoints,
    restore_latest,
)
from .config import (
    stable_hash,
    stage_config_hash,
    training_copy,
    views_enabled,
)
from .frames import LEFT_OUT_KEY, bad_frames, without_left_out
from .stages import PHASES_KEY, StageContext, StageSpec, cache_dir
from .store import local_file, sequence_layout, unit_dir

EVAL_POINTS_FILE = "points.json"  # evaluator JSON (docs/FORMATS.md) of the point labels
EVAL_OCCUPANCY_FILE = "occupancy.json"  # SSC scores of the occupancy grids
SEMANTICS_FILE = "semantics.parquet"  # precompute: soft labels (splatlabel.semantics.store)
GAUSSIANS_FILE = "gaussians.parquet"  # train: the chunk's Gaussians (splatlabel.model I/O)
VIEWS_FILE = "view_labels.npz"  # views: per frame (key: its position) the views' class per point
COMPLETION_LABELS_FILE = "completion_labels.npz"  # views: per frame the geometry's class per
COMPLETION_PROBABILITY_FILE = "completion_probability.npz"  # point, and its probability
VIEW_CLASSES_FILE = "view_top_classes.npz"  # views, with fusion on: per frame each point's
VIEW_PROBS_FILE = "view_top_probs.npz"  # top classes of the views' posterior, and their
# probabilities ([N, top_k]; splatlabel.extract.view_posteriors)
VIEW_LABEL_DTYPE = np.int16  # stored class indices and -1 (unseen): a quarter of int64's bytes
TRANSIENTS_FILE = "transients.npz"  # transients: per frame (key: its position) the sweeps that
# saw through each kept return (splatlabel.extract.transient_counts)
ZIP_EPOCH = (1980, 1, 1, 0, 0, 0)  # the earliest zip timestamp, fixed: equal arrays, equal bytes
TABLE_SETS = ("semantickitti19", "merged11", "categories6")  # class sets in the summary table
LABELLING_STAGES = ("extract", "stitch")  # the stages that write a sequence's labels


def frame_holders(chunks: list[Any], count: int) -> list[list[int]]:
    """For each of `count` frames, the indices of the chunks whose range holds it (pure)."""
    return [[c.index for c in chunks if c.start <= i < c.stop] for i in range(count)]


def split_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Cut the sequence into chunks (splatlabel.data.chunks.split_chunks). With
    --skip-bad-frames every frame is read first and the unreadable ones are left out (listed in
    the meta, which every later unit receives): the chunks cover the remaining frames."""
    from splatlabel.data import open_sequence
    from splatlabel.data.chunks import chunks_for

    seq = open_sequence(ctx.sequence_dir())
    left_out = bad_frames(seq) if ctx.config.skip_bad_frames else []
    seq = without_left_out(seq, left_out)
    chunks = chunks_for(seq.times, ctx.config.chunking)
    gt_dir = seq.path / "labels"
    meta = {"frames": list(seq.frame_ids), "holders": frame_holders(chunks, len(seq)),
            "cameras": list(seq.cameras),
            "chunks": [{"index": c.index, "start": c.start, "stop": c.stop} for c in chunks],
            "has_gt": gt_dir.is_dir() and any(gt_dir.glob("*.label"))}
    return meta | ({LEFT_OUT_KEY: left_out} if left_out else {})  # absent: digest unchanged


def open_run_sequence(ctx: StageContext):
    """The input sequence as this run sees it: without the frames split left out."""
    from splatlabel.data import open_sequence

    return without_left_out(open_sequence(ctx.sequence_dir()), ctx.params.get(LEFT_OUT_KEY))


def library_chunk(seq, info: dict[str, int]):
    """The splatlabel Chunk of a split-table entry (rebuilt in the task: nothing big travels)."""
    from splatlabel.data.chunks import Chunk

    start, stop = info["start"], info["stop"]
    return Chunk(info["index"], start, stop, seq.times[start:stop].copy())


def build_source(sem):
    """The 2D source a SemanticsConfig names (splatlabel.semantics.get_source)."""
    from splatlabel.semantics import get_source

    if sem.source == "oracle":
        return get_source("oracle", noise=sem.oracle_noise, seed=sem.seed)
    if sem.source == "segmenter":  # model and class map may sit in a store (s3://...)
        cache = cache_dir("models")
        return get_source("segmenter", model=sem.segmenter_model and local_file(
            sem.segmenter_model, cache), class_map=sem.segmenter_classes and local_file(
            sem.segmenter_classes, cache))
    if sem.source == "sam3":
        return get_source("sam3", checkpoint=sem.sam3_checkpoint)
    return get_source("parquet", store=sem.parquet_store)


def semantic_source(ctx: StageContext):
    """The job's configured 2D source."""
    return build_source(ctx.config.semantics)


def describe_semantics(sem) -> dict[str, Any]:
    """What the job's 2D source is (name, settings, model hash), checked by building the source
    (a missing model or class map fails here, before anything is written). SAM 3 is described by
    its options only: loading its weights in the driver would cost minutes."""
    if sem.source == "sam3":
        from splatlabel.semantics.sam3 import checkpoint_dir as sam3_dir

        return {"source": "sam3", "settings": {"checkpoint": str(sam3_dir(sem.sam3_checkpoint))}}
    return build_source(sem).describe()


def train_preset(ctx: StageContext):
    """The job's TrainConfig (a copy the stage may modify)."""
    return training_copy(ctx.config)


def training_scale(seq, config) -> float:
    """The image scale training reads the chunk at (its first camera's width sets the cap);
    precompute stores the soft labels at the same scale."""
    return config.data.scale_for(seq.camera(config.data.cams[0]).width)


def precompute_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """2D soft labels of the chunk's frames, at the training cameras and size, as Parquet.

    Virtual depth maps are not stored: the trainer projects each sweep itself (cheaper than
    reading them back), so storing them would be work nobody reads.
    """
    from splatlabel.semantics.store import precompute_chunk

    seq = open_run_sequence(ctx)
    chunk = library_chunk(seq, {"index": ctx.params["chunk"], **ctx.params})
    config = train_preset(ctx)
    source = semantic_source(ctx)
    out_dir = ctx.output_dir(unit_dir(ctx.seq, "precompute", ctx.unit))
    precompute_chunk(seq, chunk, source, out_dir, cams=tuple(config.data.cams),
                     image_scale=training_scale(seq, config))
    ctx.collect(unit_dir(ctx.seq, "precompute", ctx.unit))
    return {"frames": len(chunk), "semantics_hash": source.config_hash(),
            "semantics_source": source.name}


def checkpoint_key(ctx: StageContext, inputs_digest: str) -> str:
    """What a chunk's training checkpoints belong to, its settings and inputs: a checkpoint of
    other soft labels or settings is never resumed."""
    return stable_hash([ctx.store.uri, ctx.seq, ctx.unit, stage_config_hash(ctx.config, "train"),
                        inputs_digest])


def checkpoint_dir(key: str) -> Path:
    """A node-local directory that outlives the task, so a retry on the same node resumes its
    training without a download."""
    return cache_dir("ckpt", key)


def precomputed_semantics(ctx: StageContext, precomputed):
    """The soft labels a precompute unit wrote (manifest `precomputed`), as a parquet source."""
    from splatlabel.semantics import get_source

    semantics_file = next(r for r in precomputed.files if r.endswith(SEMANTICS_FILE))
    return get_source("parquet", store=str(ctx.fetch(semantics_file)))


def train_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Fit the chunk's 4D Gaussians; report iteration and loss to the progress actor."""
    import torch

    from splatlabel.train import load_chunk_data
    from splatlabel.train.trainer import PhaseClock

    started = time.perf_counter()
    seq = open_run_sequence(ctx)
    chunk = library_chunk(seq, {"index": ctx.params["chunk"], **ctx.params})
    config = train_preset(ctx)
    (precomputed,) = inputs.values()
    semantics = precomputed_semantics(ctx, precomputed)
    data = load_chunk_data(seq, chunk, semantics, cams=tuple(config.data.cams),
                           image_scale=training_scale(seq, config),
                           lidar_stride=config.data.lidar_stride)
    loaded = time.perf_counter()

    def progress(step: int, total: int, losses: dict[str, float]) -> None:
        ctx.report("train", iteration=step, total=total, loss=losses.get("total"))

    clock = PhaseClock()
    model, checkpoints = checkpointed_training(ctx, data, config, precomputed.digest, progress,
                                               clock)
    model.save_parquet(ctx.output(f"{unit_dir(ctx.seq, 'train', ctx.unit)}/{GAUSSIANS_FILE}"))
    return {"gaussians": len(model), PHASES_KEY: clock.seconds | checkpoints | {
        "load_s": round(loaded - started, 3), "steps_run": clock.steps,
        "threads": torch.get_num_threads(), "image_size": list(data.size)}}


def checkpointed_training(ctx: StageContext, data, config, inputs_digest: str, progress,
                          clock) -> tuple[Any, dict[str, Any]]:
    """train_chunk with checkpoints every `train.checkpoint_every` steps, copied into the store
    (pipeline/checkpoints.py) so that a retry on any node resumes from the newest: (the model,
    where it resumed from and what was copied, for the manifest's timing)."""
    from splatlabel.train import train_chunk

    settings = ctx.config.checkpoints
    key = checkpoint_key(ctx, inputs_digest)
    local, shared = checkpoint_dir(key), CheckpointStore(ctx.store, ctx.seq, ctx.unit, key)
    resumed: dict[str, Any] = {}
    if settings.resume:
        shared.clear_other_keys()
        resumed = restore_latest(shared, local)
    else:
        shutil.rmtree(local, ignore_errors=True)
        clear_unit_checkpoints(ctx.store, ctx.seq, ctx.unit)
    uploader = CheckpointUploader(shared if settings.upload else None, settings.upload_every_s)
    try:
        model = train_chunk(data, None, config, progress=progress, checkpoint_dir=local,
                            clock=clock, on_checkpoint=uploader.offer)
    finally:
        copied = uploader.close()
    shutil.rmtree(local, ignore_errors=True)
    if resumed:
        resumed["resumed_from_step"] = config.optim.steps - clock.steps
    return model, resumed | copied


def drop_training_checkpoints(ctx: StageContext) -> None:
    """A committed train unit's store checkpoints are of no more use."""
    clear_unit_checkpoints(ctx.store, ctx.seq, ctx.unit)


def extract_config(ctx: StageContext):
    """splatlabel.extract's config of the job."""
    return ctx.config.extract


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
    if "occupancy" in ctx.config.outputs.kinds and config.occupancy.geometry == "lidar":
        times = [chunk.normalised_time(i) for i in frames]
        counts = None  # without free-space carving carried_lidar counts nothing
        if config.carry.carve_free_space:  # with the branch's test: transients_enabled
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

    dtype: type  # stored dtype (integer values must fit it)
    what: str  # the arrays in errors, e.g. "view labels"
    archive: str  # the file in errors, e.g. "view-label" ("not a view-label archive")
    length: str  # what fixes an array's length, "{}" = that length: "its scan has {} points"
    columns: int | None = None  # values per point ([length, columns]); None = one ([length])


VIEW_LABELS = FrameArrays(VIEW_LABEL_DTYPE, "view labels", "view-label", "its scan has {} points")
TRANSIENT_COUNTS = FrameArrays(np.int16, "transient counts", "transient-count",
                               "its sweep keeps {} returns")  # int16: what transient_counts gives
COMPLETION_LABELS = FrameArrays(np.int16, "completion labels", "completion-label",
                                "its scan has {} points")
COMPLETION_PROBABILITY = FrameArrays(np.float16, "completion probabilities",
                                     "completion-probability", "its scan has {} points")


def view_top_arrays(top_k: int) -> tuple[FrameArrays, FrameArrays]:
    """The kinds of the views' top classes and their probabilities, `top_k` per point."""
    return (FrameArrays(VIEW_LABEL_DTYPE, "view top classes", "view-top-class",
                        "its scan has {} points", top_k),
            FrameArrays(np.float16, "view top probabilities", "view-top-probability",
                        "its scan has {} points", top_k))


def write_frame_arrays(path: Path, arrays: Mapping[int, np.ndarray], kind: FrameArrays) -> None:
    """Frame position -> array, as an .npz of `kind.dtype` arrays (key: position).

    Written member by member with a fixed timestamp (np.savez stamps the time), so the same arrays
    give the same bytes and a recomputed per-chunk unit leaves its extract units valid.
    """
    integer = np.issubdtype(kind.dtype, np.integer)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for index in sorted(arrays):
            values = np.asarray(arrays[index])
            limit = np.iinfo(kind.dtype) if integer else None
            if limit and values.size and (values.min() < limit.min or values.max() > limit.max):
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
            if values.shape != ((length,) if kind.columns is None else (length, kind.columns)):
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
    view_posteriors), voted once per chunk: the voxel map spans all its frames, so computing it
    per extract batch would repeat the same pass. It votes with the soft labels the chunk was
    trained on (its precompute output, which holds the training cameras only). With fusion on
    it also stores each point's top classes of the views' posterior."""
    from splatlabel.extract import view_posteriors

    seq = open_run_sequence(ctx)
    frames = range(ctx.params["start"], ctx.params["stop"])
    (precomputed,) = inputs.values()
    config = extract_config(ctx)
    posteriors = view_posteriors(seq, precomputed_semantics(ctx, precomputed), frames,
                                 list(frames), config.view_check.voting,
                                 cams=tuple(train_preset(ctx).data.cams),
                                 top_k=config.fusion.top_k)
    labels = {i: posterior.labels for i, posterior in posteriors.items()}
    base = unit_dir(ctx.seq, "views", ctx.unit)
    write_view_labels(ctx.output(f"{base}/{VIEWS_FILE}"), labels)
    if config.fusion.enabled:
        classes_kind, probs_kind = view_top_arrays(config.fusion.top_k)
        write_frame_arrays(ctx.output(f"{base}/{VIEW_CLASSES_FILE}"),
                           {i: p.classes for i, p in posteriors.items()}, classes_kind)
        write_frame_arrays(ctx.output(f"{base}/{VIEW_PROBS_FILE}"),
                           {i: p.probs for i, p in posteriors.items()}, probs_kind)
    seen = sum(int(np.count_nonzero(v >= 0)) for v in labels.values())
    total = sum(v.size for v in labels.values())
    meta = {"frames": len(frames), "seen_fraction": seen / total if total else 0.0}
    if config.completion.enabled:
        meta["completed"] = write_completion(ctx, base, seq, labels, config.completion)
    return meta


def write_completion(ctx: StageContext, base: str, seq, labels: Mapping[int, np.ndarray],
                     config) -> bool:
    """Fit the chunk's geometric completion on the view labels and store its class and
    probability per point (splatlabel.extract.completion); False when too few points were
    seen to fit it (then nothing is stored and extraction keeps its fallback)."""
    from splatlabel.extract.completion import complete_chunk, world_returns

    frames = sorted(labels)
    done = complete_chunk([world_returns(seq, i) for i in frames], [labels[i] for i in frames],
                          train_preset(ctx).model.num_classes, config)
    if done is None:
        return False
    write_frame_arrays(ctx.output(f"{base}/{COMPLETION_LABELS_FILE}"),
                       {i: c.labels for i, c in zip(frames, done, strict=True)}, COMPLETION_LABELS)
    write_frame_arrays(ctx.output(f"{base}/{COMPLETION_PROBABILITY_FILE}"),
                       {i: c.probability for i, c in zip(frames, done, strict=True)},
                       COMPLETION_PROBABILITY)
    return True


def transients_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """How many of the chunk's other sweeps saw through each of its kept returns (splatlabel.
    extract.transient_counts), counted once per chunk: it needs no model, so it runs beside
    training, and counting it in every extract task would repeat the chunk's costliest pass."""
    from splatlabel.extract import transient_counts

    seq = open_run_sequence(ctx)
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
    them, the views' top classes where fusion is on, and the geometry's class of each point, as
    that chunk's views unit stored them."""
    info = ctx.params["chunks"][0]
    manifest = inputs[f"views/{info['index']:03d}"]
    rel = next(r for r in manifest.files if r.endswith(VIEWS_FILE))
    jobs = read_view_labels(ctx.fetch(rel), ctx.store.full(rel), jobs)
    if extract_config(ctx).fusion.enabled:
        jobs = with_view_posteriors(ctx, manifest, jobs)
    if not manifest.meta.get("completed"):
        return jobs
    return with_completion(ctx, manifest, jobs)


def with_view_posteriors(ctx: StageContext, manifest, jobs: list) -> list:
    """The jobs with the views' top classes their views unit stored (fusion on)."""
    from splatlabel.extract import ViewPosterior

    classes_kind, probs_kind = view_top_arrays(extract_config(ctx).fusion.top_k)
    classes, probs = unit_frame_arrays(ctx, manifest, jobs, ((VIEW_CLASSES_FILE, classes_kind),
                                                             (VIEW_PROBS_FILE, probs_kind)))
    return [dataclasses.replace(job, view_posterior=ViewPosterior(
        classes[job.index].astype(np.int64), probs[job.index].astype(np.float32)))
        for job in jobs]


def unit_frame_arrays(ctx: StageContext, manifest, jobs: list, files) -> list[dict]:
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


def with_completion(ctx: StageContext, manifest, jobs: list) -> list:
    """The jobs with the completion a views unit stored for their frames."""
    from splatlabel.extract.completion import Completion

    labels, probability = unit_frame_arrays(
        ctx, manifest, jobs, ((COMPLETION_LABELS_FILE, COMPLETION_LABELS),
                              (COMPLETION_PROBABILITY_FILE, COMPLETION_PROBABILITY)))
    return [dataclasses.replace(job, completion=Completion(
        labels[job.index], probability[job.index].astype(np.float32))) for job in jobs]


def label_frames_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Point labels and occupancy of a batch of frames, from the model(s) of the chunk(s) holding
    them (one chunk: extract; an overlap: stitch, blended by splatlabel.extract.StitchedStates)."""
    from splatlabel.extract import StitchedStates, extract_frames, frame_jobs

    seq = open_run_sequence(ctx)
    config = extract_config(ctx)
    parts = [chunk_part(ctx, seq, info, inputs, config) for info in ctx.params["chunks"]]
    outputs = sequence_layout(ctx.seq)["outputs"]
    jobs = frame_jobs(seq, ctx.params["frames"])
    if views_enabled(ctx.config):
        jobs = with_view_labels(ctx, jobs, inputs)
    summaries = extract_frames(
        StitchedStates(parts, config), jobs, ctx.output_dir(outputs), config, support=None,
        points="points" in ctx.config.outputs.kinds,
        occupancy="occupancy" in ctx.config.outputs.kinds)
    ctx.collect(outputs)
    ctx.report("frames", count=len(summaries))
    return {"frames": ctx.params["frames"],
            "mean_confidence": [s.mean_confidence for s in summaries]}


def evaluate_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """Score the labels against the sequence's ground truth (splatlabel.eval)."""
    from splatlabel.eval import evaluate_points, gather_points

    seq = open_run_sequence(ctx)
    pred_dir = ctx.store.fetch_dir(sequence_layout(ctx.seq)["outputs"], ctx.workdir / "pred")
    base = unit_dir(ctx.seq, "evaluate", ctx.unit)
    table: dict[str, Any] = {}
    if "points" in ctx.config.outputs.kinds:
        scores = evaluate_points(gather_points(seq, pred_dir))
        scores["semantics"] = describe_semantics(ctx.config.semantics)
        scores |= left_out_scores(ctx)
        ctx.output(f"{base}/{EVAL_POINTS_FILE}").write_text(json.dumps(scores, sort_keys=True))
        table.update({f"points {name} mIoU": scores["sets"][name]["miou"] for name in TABLE_SETS
                      if name in scores["sets"]})
        table.update({f"points {name} AUGRC": scores["sets"][name]["augrc"] for name in TABLE_SETS
                      if name in scores["sets"]})
    if "occupancy" in ctx.config.outputs.kinds and occupancy_gt(seq):
        from splatlabel.eval import evaluate_occupancy

        scores = evaluate_occupancy(seq, pred_dir)
        scores["semantics"] = describe_semantics(ctx.config.semantics)
        scores |= left_out_scores(ctx)
        ctx.output(f"{base}/{EVAL_OCCUPANCY_FILE}").write_text(json.dumps(scores, sort_keys=True))
        table["occupancy IoU"] = scores["accumulated"]["iou"]
        table["occupancy mIoU"] = scores["accumulated"]["miou"]
    return {"table": table}


def left_out_scores(ctx: StageContext) -> dict[str, Any]:
    """The frames the run left out (not scored), for the evaluation JSON; nothing when none."""
    left_out = ctx.params.get(LEFT_OUT_KEY)
    return {"left_out_frames": left_out} if left_out else {}


def labelled_positions(inputs: dict) -> list[int]:
    """Frame positions the run's extract and stitch units labelled (their manifests' meta)."""
    return sorted({f for key, m in inputs.items() if key.split("/", 1)[0] in LABELLING_STAGES
                   for f in m.meta.get("frames", [])})


def ssc_occupancy(cfg) -> bool:
    """Whether the run writes the SSC grid (`voxels/`), the one the pictures show."""
    from splatlabel.data.grid import SSC_GRID

    return ("occupancy" in cfg.outputs.kinds
            and np.isclose(cfg.extract.occupancy.grid.voxel_size, SSC_GRID.voxel_size))


def fetch_picture_labels(ctx: StageContext, seq, frames) -> Path:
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


def evaluated_points(ctx: StageContext, inputs: dict) -> dict | None:
    """The evaluate unit's point scores (the risk-coverage curve), None when not evaluated."""
    manifest = next((m for key, m in inputs.items() if key.startswith("evaluate/")), None)
    rel = None if manifest is None else next(
        (r for r in manifest.files if r.endswith(EVAL_POINTS_FILE)), None)
    return None if rel is None else json.loads(ctx.fetch(rel).read_text())


def pictures_stage(ctx: StageContext, inputs: dict) -> dict[str, Any]:
    """PNGs of the run's labels in sequences/<seq>/pictures/ (splatlabel.view.pictures): BEVs of
    a few frames (class, confidence, right / wrong), risk-coverage when evaluated, an occupancy
    grid; their index names the input sequence for the viewer."""
    from splatlabel.view.pictures import PICTURES_DIR, choose_frames, write_pictures

    seq = open_run_sequence(ctx)
    labelled = labelled_positions(inputs)
    points = labelled if "points" in ctx.config.outputs.kinds else []
    frames = choose_frames(seq, points, labelled if ssc_occupancy(ctx.config) else [])
    rel = f"{sequence_layout(ctx.seq)['outputs']}/{PICTURES_DIR}"
    uri = ctx.config.sequence
    source = uri if "://" in uri else str(Path(uri).resolve())
    written = write_pictures(seq, fetch_picture_labels(ctx, seq, frames), ctx.output_dir(rel),
                             frames, scores=evaluated_points(ctx, inputs), truth=seq,
                             source=source)
    ctx.collect(rel)
    return {"pictures": [p.name for p in written], "input": source}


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
                       uses_gpu=True, fresh_process=True, shares_node=True,
                       after_commit=drop_training_checkpoints),
    "views": StageSpec("views", views_stage, ("splatlabel.extract:view_labels",
                                              "splatlabel.semantics:get_source",
                                              "splatlabel.train.config:get_preset")),
    "transients": StageSpec("transients", transients_stage,
                            ("splatlabel.data", "splatlabel.extract:transient_counts")),
    "extract": StageSpec("extract", label_frames_stage, EXTRACT_REQUIRES),
    "stitch": StageSpec("stitch", label_frames_stage, EXTRACT_REQUIRES),
    "evaluate": StageSpec("evaluate", evaluate_stage, ("splatlabel.eval:evaluate_points",
                                                       "splatlabel.eval:gather_points")),
    "pictures": StageSpec("pictures", pictures_stage, ("splatlabel.view.pictures:write_pictures",)),
}
