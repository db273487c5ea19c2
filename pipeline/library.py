"""The real stage table: each stage is a thin call into the `splatlabel` library.

A stage whose library part is not importable fails with "stage X not available: module Y missing"
(checked by the driver before any task starts, and again in the task), never with made-up output.
What the stages read back from earlier units is in pipeline/stage_inputs.py, the names of the
files they write in pipeline/files.py.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .checkpoints import checkpointed_training, drop_training_checkpoints
from .config import JobConfig, views_enabled
from .files import (
    COMPLETION_ALTERNATIVE_FILE,
    COMPLETION_LABELS_FILE,
    COMPLETION_PROBABILITY_FILE,
    EVAL_OCCUPANCY_FILE,
    EVAL_POINTS_FILE,
    GAUSSIANS_FILE,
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
    view_top_arrays,
    write_frame_arrays,
    write_view_labels,
)
from .frames import LEFT_OUT_KEY, bad_frames, without_left_out
from .plan import frame_holders
from .sources import build_source, describe_semantics
from .stage_inputs import (
    chunk_part,
    evaluated_points,
    extract_config,
    fetch_picture_labels,
    labelled_positions,
    library_chunk,
    occupancy_gt,
    open_run_sequence,
    precomputed_semantics,
    ssc_occupancy,
    train_preset,
    training_scale,
    with_view_labels,
)
from .stages import PHASES_KEY, StageContext, StageInputs, StageMeta, StageSpec
from .store import sequence_layout
from .units import unit_dir, unit_file

if TYPE_CHECKING:
    from splatlabel.extract import ExtractConfig

TABLE_SETS = ("semantickitti19", "merged11", "categories6")  # class sets in the summary table
GT_LABELS_DIR = "labels"  # the input sequence's ground-truth point labels, <frame>.label


def unit_output(ctx: StageContext, stage: str, name: str) -> Path:
    """A local path to write, committed as file `name` in the store directory of this unit of
    `stage`."""
    return ctx.output(unit_file(ctx.seq, stage, ctx.unit, name))


def split_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
    """Cut the sequence into chunks (splatlabel.data.chunks.split_chunks). With
    --skip-bad-frames every frame is read first and the unreadable ones are left out (listed in
    the meta, which every later unit receives): the chunks cover the remaining frames."""
    from splatlabel.data import open_sequence
    from splatlabel.data.chunks import chunks_for

    seq = open_sequence(ctx.sequence_dir())
    left_out = bad_frames(seq) if ctx.config.skip_bad_frames else []
    seq = without_left_out(seq, left_out)
    chunks = chunks_for(seq.times, ctx.config.chunking)
    gt_dir = seq.path / GT_LABELS_DIR
    meta = {"frames": list(seq.frame_ids), "holders": frame_holders(chunks, len(seq)),
            "cameras": list(seq.cameras),
            "chunks": [{"index": c.index, "start": c.start, "stop": c.stop} for c in chunks],
            "has_gt": gt_dir.is_dir() and any(gt_dir.glob("*.label"))}
    return meta | ({LEFT_OUT_KEY: left_out} if left_out else {})  # absent: digest unchanged


def precompute_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
    """2D soft labels of the chunk's frames, at the training cameras and size, as Parquet.

    Virtual depth maps are not stored: the trainer projects each sweep itself (cheaper than
    reading them back), so storing them would be work nobody reads.
    """
    from splatlabel.semantics.store import precompute_chunk

    seq = open_run_sequence(ctx)
    chunk = library_chunk(seq, {"index": ctx.params["chunk"], **ctx.params})
    config = train_preset(ctx)
    source = build_source(ctx.config.semantics)
    out_dir = ctx.output_dir(unit_dir(ctx.seq, "precompute", ctx.unit))
    precompute_chunk(seq, chunk, source, out_dir, cams=tuple(config.data.cams),
                     image_scale=training_scale(seq, config))
    ctx.collect(unit_dir(ctx.seq, "precompute", ctx.unit))
    return {"frames": len(chunk), "semantics_hash": source.config_hash(),
            "semantics_source": source.name}


def train_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
    """Fit the chunk's 4D Gaussians; report iteration and loss to the progress actor."""
    import torch

    from splatlabel.train import load_chunk_data
    from splatlabel.train.core_share import cores_shared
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
    with cores_shared(ctx.config.cluster.share_cores, torch.get_num_threads()) as on_step:
        model, checkpoints = checkpointed_training(ctx, data, config, precomputed.digest,
                                                   progress, clock, on_step)
    model.save_parquet(unit_output(ctx, "train", GAUSSIANS_FILE))
    return {"gaussians": len(model), PHASES_KEY: clock.seconds | checkpoints | {
        "load_s": round(loaded - started, 3), "steps_run": clock.steps,
        "threads": torch.get_num_threads(), "image_size": list(data.size),
        "threads_fewest": on_step.fewest if on_step is not None else torch.get_num_threads()}}


def views_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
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
    write_view_labels(unit_output(ctx, "views", VIEWS_FILE), labels)
    if config.fusion.enabled:
        classes_kind, probs_kind = view_top_arrays(config.fusion.top_k)
        write_frame_arrays(unit_output(ctx, "views", VIEW_CLASSES_FILE),
                           {i: p.classes for i, p in posteriors.items()}, classes_kind)
        write_frame_arrays(unit_output(ctx, "views", VIEW_PROBS_FILE),
                           {i: p.probs for i, p in posteriors.items()}, probs_kind)
        write_frame_arrays(unit_output(ctx, "views", VIEW_FRAMED_FILE),
                           {i: p.framed for i, p in posteriors.items()}, VIEW_FRAMED)
    seen = sum(int(np.count_nonzero(v >= 0)) for v in labels.values())
    total = sum(v.size for v in labels.values())
    meta = {"frames": len(frames), "seen_fraction": seen / total if total else 0.0}
    if config.completion.enabled or config.shapes.enabled:  # both read the chunk's returns
        from splatlabel.extract.completion import world_returns

        returns = {i: world_returns(seq, i) for i in sorted(labels)}
    if config.completion.enabled:
        meta["completed"] = write_completion(ctx, returns, labels, config)
    if config.shapes.enabled:
        write_shape_evidence(ctx, returns, config)
        meta["shapes"] = True
    return meta


def write_shape_evidence(ctx: StageContext, returns: Mapping[int, np.ndarray],
                         config: ExtractConfig) -> None:
    """Store each point's height above the ground and column share from the chunk's
    accumulated returns (frame -> [N, 4] world returns; splatlabel.extract.shapes.
    chunk_evidence), for the shape checks."""
    from splatlabel.extract.shapes import chunk_evidence

    frames = list(returns)
    evidence = chunk_evidence(list(returns.values()), config.completion, config.shapes)
    write_frame_arrays(unit_output(ctx, "views", SHAPE_HEIGHT_FILE),
                       {i: e.height for i, e in zip(frames, evidence, strict=True)}, SHAPE_HEIGHT)
    write_frame_arrays(unit_output(ctx, "views", SHAPE_COLUMN_FILE),
                       {i: e.column_share for i, e in zip(frames, evidence, strict=True)},
                       SHAPE_COLUMN)


def write_completion(ctx: StageContext, returns: Mapping[int, np.ndarray],
                     labels: Mapping[int, np.ndarray], config: ExtractConfig) -> bool:
    """Fit the chunk's geometric completion on the view labels and store its class and
    probability per point (splatlabel.extract.completion), with the shape checks on also its
    most probable class that is no object; False when too few points were seen to fit it
    (then nothing is stored and extraction keeps its fallback). returns: frame -> [N, 4] world
    returns of the chunk's frames."""
    from splatlabel.extract.completion import complete_chunk
    from splatlabel.extract.shapes import alternative_leave_out

    frames = list(returns)
    objects = alternative_leave_out(config.shapes)
    done = complete_chunk([returns[i] for i in frames], [labels[i] for i in frames],
                          train_preset(ctx).model.num_classes, config.completion, objects)
    if done is None:
        return False
    by_frame = dict(zip(frames, done, strict=True))
    write_frame_arrays(unit_output(ctx, "views", COMPLETION_LABELS_FILE),
                       {i: c.labels for i, c in by_frame.items()}, COMPLETION_LABELS)
    write_frame_arrays(unit_output(ctx, "views", COMPLETION_PROBABILITY_FILE),
                       {i: c.probability for i, c in by_frame.items()}, COMPLETION_PROBABILITY)
    if objects is not None:
        write_frame_arrays(unit_output(ctx, "views", COMPLETION_ALTERNATIVE_FILE),
                           {i: c.alternative for i, c in by_frame.items()},
                           COMPLETION_ALTERNATIVE)
    return True


def transients_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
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
    write_frame_arrays(unit_output(ctx, "transients", TRANSIENTS_FILE), counts, TRANSIENT_COUNTS)
    returns = sum(v.size for v in counts.values())
    transient = sum(int(np.count_nonzero(v >= carry.free_space.transient_sweeps))
                    for v in counts.values())
    return {"frames": len(frames), "returns": returns,
            "transient_fraction": transient / returns if returns else 0.0}


def label_frames_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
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


def evaluate_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
    """Score the labels against the sequence's ground truth (splatlabel.eval)."""
    from splatlabel.eval import evaluate_points, gather_points

    seq = open_run_sequence(ctx)
    pred_dir = ctx.store.fetch_dir(sequence_layout(ctx.seq)["outputs"], ctx.workdir / "pred")
    table: dict[str, Any] = {}
    if "points" in ctx.config.outputs.kinds:
        scores = evaluate_points(gather_points(seq, pred_dir))
        scores["semantics"] = describe_semantics(ctx.config.semantics)
        scores |= left_out_scores(ctx)
        unit_output(ctx, "evaluate", EVAL_POINTS_FILE).write_text(
            json.dumps(scores, sort_keys=True))
        table.update({f"points {name} mIoU": scores["sets"][name]["miou"] for name in TABLE_SETS
                      if name in scores["sets"]})
        table.update({f"points {name} AUGRC": scores["sets"][name]["augrc"] for name in TABLE_SETS
                      if name in scores["sets"]})
    if "occupancy" in ctx.config.outputs.kinds and occupancy_gt(seq):
        from splatlabel.eval import evaluate_occupancy

        scores = evaluate_occupancy(seq, pred_dir)
        scores["semantics"] = describe_semantics(ctx.config.semantics)
        scores |= left_out_scores(ctx)
        unit_output(ctx, "evaluate", EVAL_OCCUPANCY_FILE).write_text(
            json.dumps(scores, sort_keys=True))
        table["occupancy IoU"] = scores["accumulated"]["iou"]
        table["occupancy mIoU"] = scores["accumulated"]["miou"]
    return {"table": table}


def left_out_scores(ctx: StageContext) -> dict[str, Any]:
    """The frames the run left out (not scored), for the evaluation JSON; nothing when none."""
    left_out = ctx.params.get(LEFT_OUT_KEY)
    return {"left_out_frames": left_out} if left_out else {}


def pictures_stage(ctx: StageContext, inputs: StageInputs) -> StageMeta:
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


def sam3_needs_gpu(cfg: JobConfig) -> bool:
    """Precompute runs a foundation model only with SAM 3 (the oracle is cheap CPU work)."""
    return cfg.semantics.source == "sam3"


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
