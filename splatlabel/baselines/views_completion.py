"""The views+completion baseline: SplatLabel's two model-free parts, without any Gaussians.

Per chunk of the sequence (the job's chunking, :class:`splatlabel.data.chunks.ChunkConfig`):

1. **Views**: the chunk's multi-frame vote of every camera image on the world voxels of its scans
   (:func:`splatlabel.extract.views.view_votes`, the voting baseline's rule and settings as the
   pipeline's ``views`` stage uses them). A point some view saw takes its voxel's class, with the
   vote's posterior maximum as its confidence.
2. **Completion**: the points no view saw take the class of the geometric completion fitted on
   the chunk's view labels (:mod:`splatlabel.extract.completion`, the pipeline's settings), with
   confidence ``confidence_scale`` × the classifier's probability, as SplatLabel ranks them.
3. **Shape checks**: vehicles too low to be one and trunks inside the vegetation, from the
   chunk's accumulated returns (:mod:`splatlabel.extract.shapes`, the pipeline's settings).

Each frame is labelled by the chunk in which it lies most central (as SplatLabel's stitching
picks a frame's chunk). This is the cheap mode for users without a GPU, and the reference that
shows what SplatLabel's Gaussians add: both labellers share steps 1 to 3.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from splatlabel.baselines.run import RunSummary, write_frame
from splatlabel.baselines.voting import VotingConfig
from splatlabel.data.chunks import Chunk, ChunkConfig, central_chunk_for_frame, chunks_for
from splatlabel.extract.completion import CompletionConfig, complete_chunk, world_returns
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT
from splatlabel.extract.shapes import (
    ShapeConfig,
    alternative_leave_out,
    check_shapes,
    chunk_evidence,
)
from splatlabel.extract.views import view_posteriors


@dataclass(frozen=True)
class ViewsCompletionConfig:
    """Settings of the views+completion baseline (each default is the pipeline's)."""

    chunks: ChunkConfig = field(default_factory=ChunkConfig)  # how the sequence is cut
    voting: VotingConfig = DEFAULT_EXTRACT.view_check.voting  # how the views vote per voxel
    completion: CompletionConfig = DEFAULT_EXTRACT.completion  # geometry labels of unseen points
    shapes: ShapeConfig = DEFAULT_EXTRACT.shapes  # classes the chunk's geometry settles
    top_k: int = DEFAULT_EXTRACT.fusion.top_k  # the views' classes a rejected vehicle picks from


def label_chunk(seq, source, frames: list[int], targets: list[int],
                cfg: ViewsCompletionConfig, cams: tuple[int, ...] | None = None
                ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Frame position -> (class index int64 [N], confidence float32 [N]) of the `targets` among a
    chunk's `frames`: the views' vote where a view saw the point, the completion elsewhere,
    then the shape checks."""
    posteriors = view_posteriors(seq, source, frames, frames, cfg.voting, cams, cfg.top_k)
    returns = [world_returns(seq, i) for i in frames]
    done = None
    if cfg.completion.enabled:
        done = complete_chunk(returns, [posteriors[i].labels for i in frames],
                              source.num_classes, cfg.completion,
                              alternative_leave_out(cfg.shapes))
    completion = dict(zip(frames, done, strict=True)) if done is not None else {}
    evidence = (dict(zip(frames, chunk_evidence(returns, cfg.completion, cfg.shapes),
                         strict=True)) if cfg.shapes.enabled else {})
    labelled = {}
    for i in targets:
        index, confidence = posteriors[i].labels.copy(), posteriors[i].confidence.copy()
        if i in completion:
            completion[i].apply(index, confidence, posteriors[i].labels,
                                cfg.completion.confidence_scale)
        if i in evidence:
            check_shapes(index, confidence, np.asarray(seq.scan(i)), evidence[i], cfg.shapes,
                         posteriors[i], completion.get(i))
        labelled[i] = (index, confidence)
    return labelled


def frames_by_chunk(seq, frames: list[int], cfg: ChunkConfig) -> list[tuple[list[int], list[int]]]:
    """(the chunk's frames, the frames it labels) for each chunk of the `frames` window: every
    frame is labelled by the chunk in which it lies most central."""
    times = np.asarray(seq.times)[frames]
    chunks: list[Chunk] = chunks_for(times, cfg)
    owner = [central_chunk_for_frame(chunks, n).index for n in range(len(frames))]
    return [([frames[n] for n in chunk.frames],
             [frames[n] for n in chunk.frames if owner[n] == chunk.index]) for chunk in chunks]


def run_views_completion(seq, source, out_dir: str | Path, frames: list[int],
                         cfg: ViewsCompletionConfig = ViewsCompletionConfig()) -> RunSummary:
    """Views+completion labels of `frames` into ``out_dir/{predictions,confidence}``."""
    start = time.perf_counter()
    labelled = total = 0
    for window, targets in frames_by_chunk(seq, frames, cfg.chunks):
        for i, (index, confidence) in label_chunk(seq, source, window, targets, cfg).items():
            write_frame(Path(out_dir), seq.frame_ids[i], index, confidence)
            labelled, total = labelled + int((index >= 0).sum()), total + index.size
    return RunSummary(len(frames), labelled / max(total, 1), time.perf_counter() - start, 0)
