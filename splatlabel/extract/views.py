"""The camera views' own vote on each LiDAR point: the 2D cross-check of the point confidence.

The Gaussians' label of a point is checked against what the chunk's 2D soft labels say about its
place directly: every camera image of the chunk's frames votes on the world voxels of the chunk's
scans that it sees unoccluded (the multi-frame voting of ``splatlabel.baselines.voting``), and
each point takes its voxel's class, or -1 where no image saw it. `label_points` then keeps the
certainty of points where both agree and lowers it elsewhere (`ViewCheckConfig`). The labels
never change: the check only ranks.

It needs the same soft labels the chunk was trained on (the precompute stage's semantics store
in the pipeline), so its cost is one pass over the chunk's images.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from splatlabel.baselines.voting import (
    VotingConfig,
    build_voxel_map,
    collect_votes,
    voxel_posterior,
)

DEFAULT_VOTING = VotingConfig()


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
    window = list(window)
    missing = sorted(set(frames) - set(window))
    if missing:
        raise ValueError(f"frames {missing} lie outside the voting window "
                         f"{window[0]}..{window[-1]}")
    vmap = build_voxel_map(seq, window, source.num_classes, cfg)
    collect_votes(seq, source, vmap, window, cfg, cams)
    voxel_class, voxel_conf = voxel_posterior(vmap, cfg)
    return {i: (voxel_class[vmap.point_voxel[i]], voxel_conf[vmap.point_voxel[i]])
            for i in frames}


def view_labels(seq: Any, source: Any, window: Sequence[int], frames: Sequence[int],
                cfg: VotingConfig = DEFAULT_VOTING, cams: Sequence[int] | None = None
                ) -> dict[int, np.ndarray]:
    """Frame position -> int64 [N_i] class index of each point of that frame's scan voted by the
    camera views of `window`, -1 where none saw it (the labels of :func:`view_votes`)."""
    return {i: label for i, (label, _) in view_votes(seq, source, window, frames, cfg,
                                                      cams).items()}
