"""The render scene at the trainer's size, one forward+backward pass through a backend, and its
timing: shared by tests/test_cuda_parity.py (gsplat against our tile backend, values and
gradients) and benchmarks/gpu_check.py's `render_speed` step (milliseconds per pass).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import torch
from train import synchronize  # benchmarks/train.py (benchmarks/ is on sys.path)

from splatlabel.render import RenderRules, rasterize

TRAINING_GAUSSIANS = 200_000  # Gaussians of the training-size render scene
TRAINING_SIZE = (620, 188)  # (w, h): KITTI's 1241x376 at the presets' image_scale 0.5
TRAINING_CHANNELS = 22  # colour + 19 semantic channels, as the trainer renders
SCENE_SEED = 0  # of the scene's Gaussians
NEAR_M, FAR_M = 2.0, 40.0  # depth range the Gaussians are spread over
OFF_SCREEN_MARGIN = 0.1  # share of the image width / height the centres may lie beyond each side
FOCAL_PER_WIDTH = 0.9  # focal length in pixels per image width
DEPTH_LOSS_WEIGHT = 0.01  # of the depth term in squared_loss


def training_scene(device: torch.device, gaussians: int = TRAINING_GAUSSIANS,
                   size: tuple[int, int] = TRAINING_SIZE, channels: int = TRAINING_CHANNELS
                   ) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """(leaves, K [3, 3], viewmat [4, 4]): `gaussians` seeded Gaussians with `channels` features
    spread through the frustum of a (w, h) camera at NEAR_M-FAR_M, some off-screen, as leaf
    tensors on device (means, quats, scales, opacities, features)."""
    width, height = size
    n, g = gaussians, torch.Generator().manual_seed(SCENE_SEED)
    focal = FOCAL_PER_WIDTH * width
    z = torch.rand(n, generator=g) * (FAR_M - NEAR_M) + NEAR_M
    spread = 1 + 2 * OFF_SCREEN_MARGIN
    u = (torch.rand(n, generator=g) * spread - OFF_SCREEN_MARGIN) * width
    v = (torch.rand(n, generator=g) * spread - OFF_SCREEN_MARGIN) * height
    means = torch.stack([(u - width / 2) * z / focal, (v - height / 2) * z / focal, z], -1)
    tensors = {"means": means, "quats": torch.randn(n, 4, generator=g),
               "scales": torch.rand(n, 3, generator=g) * 0.45 + 0.05,
               "opacities": torch.rand(n, generator=g) * 0.95 + 0.05,
               "features": torch.rand(n, channels, generator=g)}
    K = torch.tensor([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    leaves = {k: t.to(device).requires_grad_(True) for k, t in tensors.items()}
    return leaves, K.to(device), torch.eye(4, device=device)


def squared_loss(out) -> torch.Tensor:
    """Squared features, alpha and a little depth: every output gets a gradient of one sign."""
    return out.features.square().sum() + out.alpha.sum() + DEPTH_LOSS_WEIGHT * out.depth.sum()


def render_and_grads(leaves: dict, K: torch.Tensor, viewmat: torch.Tensor, width: int,
                     height: int, backend: str, loss: Callable = squared_loss,
                     rules: RenderRules | None = None):
    """(features [h, w, C], alpha [h, w], depth [h, w], gradients by name) of one
    forward+backward pass of loss(render); leaves: means [N, 3], quats [N, 4], scales [N, 3],
    opacities [N], features [N, C]; K [3, 3]; viewmat [4, 4]."""
    for t in leaves.values():
        t.grad = None
    extra = {} if rules is None else {"rules": rules}
    out = rasterize(*leaves.values(), viewmat, K, width, height, backend=backend, **extra)
    out.retain_means2d_grad()
    loss(out).backward()
    grads = {k: t.grad.clone() for k, t in leaves.items()} | {"means2d": out.means2d_grad()}
    return out.features.detach(), out.alpha.detach(), out.depth.detach(), grads


def seconds_per_pass(scene: tuple[dict, torch.Tensor, torch.Tensor], size: tuple[int, int],
                     backend: str, repeats: int) -> float:
    """Median wall seconds of a render_and_grads pass of `scene` (training_scene's) at size
    (w, h) through backend, over `repeats` passes after one warm-up."""
    leaves, K, viewmat = scene
    render_and_grads(leaves, K, viewmat, *size, backend)
    times = []
    for _ in range(repeats):
        synchronize(K.device)
        start = time.perf_counter()
        render_and_grads(leaves, K, viewmat, *size, backend)
        synchronize(K.device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)
