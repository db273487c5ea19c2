"""Fusion of the Gaussians' vote with the camera views' posterior on the points a view saw.

Both come from the same 2D model through different evidence. The views' vote
(`splatlabel.extract.views`) counts what every image of the chunk said about the point's voxel
where it saw it unoccluded; the Gaussians' vote (`splatlabel.extract.points`) carries what the 4D
model learnt from all pixels of all frames, with colour and LiDAR depth, at the point's own place
and time. Where a view saw the point, its distribution is the product of the two experts

    p ∝ p_g^w · p_v^(1 − w)        (w = ``gaussian_weight``)

and its confidence is max p. p_v keeps the views' ``top_k`` classes of the point (the rest of its
mass spread evenly over the other classes); both are clipped to ``min_probability`` before the
log so that one expert's zero cannot veto the other. w = 1 is the Gaussians' vote alone, w = 0 the
views' vote alone. Points no view saw keep the Gaussians' vote (and then the completion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ViewFusionConfig:
    """Product of the Gaussians' and the views' distributions where a view saw the point."""

    enabled: bool = True
    """False: the Gaussians' vote labels, the views only rank (view check)."""
    gaussian_weight: float = 0.5
    """w in p_g^w · p_v^(1-w); chosen leave-one-sequence-out on the real sequences
    (benchmarks/loso.py)."""
    top_k: int = 3
    """The views' most probable classes kept per point (in the store's views unit)."""
    min_probability: float = 1e-4
    """Both distributions are clipped to this before the log."""


def view_distribution(classes: np.ndarray, probs: np.ndarray, num_classes: int) -> np.ndarray:
    """float32 [N, K]: the views' top classes classes [N, k] with probabilities probs [N, k] and
    the remaining mass spread evenly over the other K − k classes (rows of seen points)."""
    k = classes.shape[1]
    rest = np.clip(1.0 - probs.sum(axis=1), 0.0, 1.0) / max(num_classes - k, 1)
    dist = np.repeat(rest[:, None], num_classes, axis=1).astype(np.float32)
    np.put_along_axis(dist, classes, probs.astype(np.float32), axis=1)
    return dist


def fuse(gaussian_probs: np.ndarray, classes: np.ndarray, probs: np.ndarray,
         cfg: ViewFusionConfig) -> np.ndarray:
    """float32 [N, K] the normalised product of experts of the Gaussians' vote gaussian_probs
    [N, K] and the views' top classes classes [N, k] (all >= 0) with probabilities probs [N, k]."""
    views = view_distribution(classes, probs, gaussian_probs.shape[1])
    w = cfg.gaussian_weight
    log = (w * np.log(np.clip(gaussian_probs, cfg.min_probability, 1.0))
           + (1.0 - w) * np.log(np.clip(views, cfg.min_probability, 1.0)))
    log -= log.max(axis=1, keepdims=True)
    fused = np.exp(log)
    return (fused / fused.sum(axis=1, keepdims=True)).astype(np.float32)


def fuse_seen(gaussian_probs: np.ndarray, confidence: np.ndarray, classes: np.ndarray,
              probs: np.ndarray, cfg: ViewFusionConfig) -> tuple[np.ndarray, np.ndarray]:
    """(probs [N, K], confidence [N]) with the rows a view saw (classes[:, 0] >= 0, classes and
    probs [N, k] the views' top classes) fused, confidence = the fused maximum; other rows keep
    the Gaussians' gaussian_probs [N, K] and confidence [N]."""
    out, conf = gaussian_probs.copy(), confidence.copy()
    seen = np.flatnonzero(classes[:, 0] >= 0)
    if seen.size:
        out[seen] = fuse(gaussian_probs[seen], classes[seen], probs[seen], cfg)
        conf[seen] = out[seen].max(axis=1)
    return out, conf
