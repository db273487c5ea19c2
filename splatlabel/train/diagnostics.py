"""Quality checks of a trained chunk used by tests and benchmarks: rendered semantics on held-out
frames, and (on synthetic scenes with known actors) motion-mask and tracking figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from splatlabel.classes import raw_to_index
from splatlabel.model.params import GaussianModel
from splatlabel.train.data import ChunkData
from splatlabel.train.trainer import render_view

# A Gaussian counts as present at a frame when opacity × existence reaches this.
PRESENT_OPACITY = 0.1
# Motion mask M above which a Gaussian counts as dynamic.
DYNAMIC_MASK = 0.5
# m above the bottom of an actor's box below which Gaussians are taken for the road under it.
GROUND_CLEARANCE = 0.25


def heldout_frames(count: int, every: int) -> list[int]:
    """Frame indices the trainer holds out for ``holdout_every = every`` (same rule)."""
    return [f for f in range(count) if every and f % every == every // 2]


@torch.no_grad()
def render_semantics(model: GaussianModel, data: ChunkData, f: int, c: int,
                     backend: str = "auto") -> np.ndarray:
    """Rendered class probabilities float32 [h, w, K] of frame f, camera c (uncovered → 0)."""
    w, h = data.size
    device = model.device
    viewmat = torch.as_tensor(data.viewmat(f, c), dtype=torch.float32, device=device)
    K = torch.as_tensor(data.intrinsics[c], dtype=torch.float32, device=device)
    out, _ = render_view(model, float(data.times[f]), model.config.sharpness, viewmat, K, w, h,
                         True, backend)
    return out.features[..., 3:].cpu().numpy()


def pixel_accuracy(probs: np.ndarray, gt_index: np.ndarray) -> float:
    """Share of pixels with ground truth (gt_index [h, w] ≥ 0) whose argmax class matches;
    probs [h, w, K] (channel-last)."""
    valid = gt_index >= 0
    return float((probs.argmax(-1)[valid] == gt_index[valid]).mean()) if valid.any() else 0.0


def gt_index_map(seq, frame: int, cam: int, size: tuple[int, int]) -> np.ndarray:
    """Ground-truth class indices int64 [h, w] (-1 = none) of a synthetic frame at ``size``."""
    import cv2
    raw = seq.semantic_image(frame, cam)
    raw = cv2.resize(raw, size, interpolation=cv2.INTER_NEAREST)
    return raw_to_index(raw)


def box_distance(points: np.ndarray, pose: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Distance (m) of points [N, 3] to an actor's box (0 inside); pose [4] x, y, z, yaw of the
    box centre; size [3] length, width, height."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    d = points - pose[:3]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    outside = np.maximum(np.abs(local) - np.asarray(size) / 2, 0.0)
    return np.linalg.norm(outside, axis=1)


@dataclass
class MotionReport:
    """How the Gaussians separate one moving actor from the static scene."""

    actor_mask: float  # mean M of Gaussians present inside the actor's box (over frames)
    actor_count: float  # mean number of such Gaussians per frame
    tracking_median: float  # m, median distance to the box of present dynamic Gaussians near it
    motion_median: float  # m, median error of their motion over ``lag`` frames vs the box's
    motion_count: int  # Gaussians the motion error is measured on


def _box_to_world(pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[3]), np.sin(pose[3])
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = pose[:3]
    return T


def motion_errors(model: GaussianModel, data: ChunkData, poses: np.ndarray, size: np.ndarray,
                  lag: int) -> np.ndarray:
    """Per Gaussian and frame pair (f, f + lag): distance between where the model moves a dynamic
    Gaussian inside the box at f and where the box's rigid motion takes it (m).

    poses: [F, 4] box centre (x, y, z, yaw) per chunk frame (NaN rows = absent); size: [3].
    """
    errors = []
    for f in range(len(data) - lag):
        g = f + lag
        if np.isnan(poses[f]).any() or np.isnan(poses[g]).any():
            continue
        a, b = model.state_at(float(data.times[f])), model.state_at(float(data.times[g]))
        pick = (a.opacities >= PRESENT_OPACITY) & (a.motion_mask > DYNAMIC_MASK) & \
            (box_distance(a.means, poses[f], size) <= 0.0)
        rigid = _box_to_world(poses[g]) @ np.linalg.inv(_box_to_world(poses[f]))
        expected = a.means[pick] @ rigid[:3, :3].T + rigid[:3, 3]
        errors.append(np.linalg.norm(b.means[pick] - expected, axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)


def motion_report(model: GaussianModel, data: ChunkData, poses: np.ndarray, size: np.ndarray,
                  margin: float = 0.1, near: float = 3.0, lag: int = 3) -> MotionReport:
    """Mask and tracking of one actor; poses [F, 4] per chunk frame (NaN rows = absent), box
    size [3] (length, width, height).

    "Inside" = within ``margin`` of the box and above its bottom by GROUND_CLEARANCE (so the road
    under the actor does not count); tracking uses present Gaussians with M > DYNAMIC_MASK within
    ``near``.
    """
    masks, counts, dists = [], [], []
    for f in range(len(data)):
        if np.isnan(poses[f]).any():
            continue
        state = model.state_at(float(data.times[f]))
        present = state.opacities >= PRESENT_OPACITY
        dist = box_distance(state.means, poses[f], size)
        above = state.means[:, 2] > poses[f][2] - size[2] / 2 + GROUND_CLEARANCE
        inside = present & (dist <= margin) & above
        masks.extend(state.motion_mask[inside])
        counts.append(int(inside.sum()))
        dynamic = present & (state.motion_mask > DYNAMIC_MASK) & (dist <= near)
        dists.extend(dist[dynamic])
    motion = motion_errors(model, data, poses, size, lag)
    return MotionReport(float(np.mean(masks)) if masks else float("nan"),
                        float(np.mean(counts)) if counts else 0.0,
                        float(np.median(dists)) if dists else float("inf"),
                        float(np.median(motion)) if len(motion) else float("inf"), len(motion))


def class_mask_mean(model: GaussianModel, data: ChunkData, points_index: np.ndarray,
                    points: np.ndarray, classes: set[int], radius: float = 0.3) -> float:
    """Mean M of Gaussians present at t = 0.5 whose nearest LiDAR point (within radius) has one
    of ``classes`` (class indices); points [P, 3] world with class index points_index [P].

    Only present Gaussians count: one outside its window sits wherever its trajectory
    extrapolates to (a car's, on the road ahead of it) without being part of the scene then."""
    from scipy.spatial import cKDTree
    state = model.state_at(0.5)
    dist, nearest = cKDTree(points).query(state.means)
    pick = ((dist <= radius) & np.isin(points_index[nearest], list(classes))
            & (state.opacities >= PRESENT_OPACITY))
    return float(state.motion_mask[pick].mean()) if pick.any() else float("nan")
