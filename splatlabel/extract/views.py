"""The camera views' own vote on each LiDAR point: the 2D cross-check of the point confidence.

The Gaussians' label of a point is checked against what the chunk's 2D soft labels say about its
place directly: every camera image of the chunk's frames votes on the world voxels of the chunk's
scans that it sees unoccluded (the multi-frame voting of ``splatlabel.baselines.voting``), and
each point takes its voxel's class, or -1 where no image saw it. `label_points` then keeps the
certainty of points where both agree and lowers it elsewhere (`ViewCheckConfig`). The labels
never change: the check only ranks.

With view fusion on (`ViewFusionConfig`), `label_points` also fuses the views' posterior with the
Gaussians' vote (`splatlabel.extract.fusion`): :func:`view_posteriors` keeps each point's
``top_k`` classes of its voxel's posterior for that.

It needs the same soft labels the chunk was trained on (the precompute stage's semantics store
in the pipeline), so its cost is one pass over the chunk's images.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from splatlabel.baselines.voting import (
    VotingConfig,
    VoxelMap,
    build_voxel_map,
    collect_votes,
    voxel_probabilities,
)

DEFAULT_VOTING = VotingConfig()
TOP_ONE = 1  # the label and confidence of a point are its posterior's first class


@dataclass(frozen=True)
class ViewPosterior:
    """The views' posterior of each point of one scan, cut to its most probable classes."""

    classes: np.ndarray  # int64 [N, k] class indices, most probable first; -1 where unseen
    probs: np.ndarray  # float32 [N, k] their posterior probabilities; 0 where unseen
    framed: np.ndarray | None = None  # bool [N] some view's image held the point, seen or
    # hidden behind nearer returns; None: not recorded

    @property
    def labels(self) -> np.ndarray:
        """int64 [N] the posterior's argmax, -1 where no view saw the point."""
        return self.classes[:, 0]

    @property
    def confidence(self) -> np.ndarray:
        """float32 [N] the posterior's maximum, NaN where no view saw the point."""
        return np.where(self.classes[:, 0] >= 0, self.probs[:, 0], np.nan).astype(np.float32)

    @property
    def hidden(self) -> np.ndarray:
        """bool [N] the points some view's image held but none saw (all False unrecorded)."""
        if self.framed is None:
            return np.zeros(len(self.classes), dtype=bool)
        return self.framed & (self.classes[:, 0] < 0)


def voxel_top_classes(vmap: VoxelMap, cfg: VotingConfig, top_k: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(int64 [V, k], float32 [V, k]) each voxel's `top_k` posterior classes and probabilities,
    most probable first (ties: the lower class first, as argmax); -1 and 0 where never seen."""
    seen, probs = voxel_probabilities(vmap, cfg)
    k = min(top_k, vmap.evidence.shape[1])
    order = np.argsort(-probs, axis=1, kind="stable")[:, :k]
    classes = np.full((vmap.keys.size, k), -1, dtype=np.int64)
    top = np.zeros((vmap.keys.size, k), dtype=np.float32)
    classes[seen] = order
    top[seen] = np.take_along_axis(probs, order, axis=1)
    return classes, top


def view_posteriors(seq: Any, source: Any, window: Sequence[int], frames: Sequence[int],
                    cfg: VotingConfig = DEFAULT_VOTING, cams: Sequence[int] | None = None,
                    top_k: int = TOP_ONE) -> dict[int, ViewPosterior]:
    """Frame position -> the `top_k` classes of the views' posterior of each point of that
    frame's scan (arguments as :func:`view_votes`)."""
    window = list(window)
    missing = sorted(set(frames) - set(window))
    if missing:
        raise ValueError(f"frames {missing} lie outside the voting window "
                         f"{window[0]}..{window[-1]}")
    vmap = build_voxel_map(seq, window, source.num_classes, cfg)
    collect_votes(seq, source, vmap, window, cfg, cams)
    classes, probs = voxel_top_classes(vmap, cfg, top_k)
    return {i: ViewPosterior(classes[vmap.point_voxel[i]], probs[vmap.point_voxel[i]],
                             vmap.framed[vmap.point_voxel[i]] > 0) for i in frames}


def view_votes(seq: Any, source: Any, window: Sequence[int], frames: Sequence[int],
               cfg: VotingConfig = DEFAULT_VOTING, cams: Sequence[int] | None = None
               ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Frame position -> (int64 [N_i] class index, float32 [N_i] posterior maximum) of each point
    of that frame's scan voted by the camera views of `window`; -1 and NaN where none saw it.

    seq: a ``splatlabel.data.Sequence``; source: a ``SemanticSource`` (the soft labels); frames:
    the frames to return, a subset of `window` (their scans are voxelised with the window's);
    cams: the cameras that vote (default every camera of the sequence; a semantics store of
    the pipeline holds only the cameras the chunk was trained on).
    """
    return {i: (posterior.labels, posterior.confidence) for i, posterior in
            view_posteriors(seq, source, window, frames, cfg, cams).items()}


def view_labels(seq: Any, source: Any, window: Sequence[int], frames: Sequence[int],
                cfg: VotingConfig = DEFAULT_VOTING, cams: Sequence[int] | None = None
                ) -> dict[int, np.ndarray]:
    """Frame position -> int64 [N_i] class index of each point of that frame's scan voted by the
    camera views of `window`, -1 where none saw it (the labels of :func:`view_votes`)."""
    return {i: label for i, (label, _) in view_votes(seq, source, window, frames, cfg,
                                                      cams).items()}
