"""Loss terms of the chunk trainer (paper Sec. III); weights live in ``config.LossConfig``.

Images are channel-last: rendered colours [H, W, 3], rendered semantics [H, W, K] (alpha-composited
per-Gaussian class probabilities, so they sum to the pixel's alpha), depths [H, W] with 0 = no
target.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from splatlabel.model.params import GaussianModel

# Small constant inside logarithms.
LOG_EPS = 1e-6
# D-SSIM window (3DGS uses an 11-pixel Gaussian window of std 1.5).
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_C1, SSIM_C2 = 0.01 ** 2, 0.03 ** 2


def color_l1(pred: Tensor, target: Tensor) -> Tensor:
    """Mean absolute colour error; pred, target [H, W, 3]."""
    return (pred - target).abs().mean()


def _gaussian_window(channels: int, device: torch.device) -> Tensor:
    x = torch.arange(SSIM_WINDOW, device=device, dtype=torch.float32) - SSIM_WINDOW // 2
    g = torch.exp(-(x ** 2) / (2 * SSIM_SIGMA ** 2))
    g = g / g.sum()
    return (g[:, None] * g[None, :]).expand(channels, 1, SSIM_WINDOW, SSIM_WINDOW).contiguous()


def dssim(pred: Tensor, target: Tensor) -> Tensor:
    """(1 − SSIM) / 2 with an 11-px Gaussian window; pred, target [H, W, 3]."""
    x, y = pred.permute(2, 0, 1)[None], target.permute(2, 0, 1)[None]
    window = _gaussian_window(x.shape[1], x.device)

    def blur(z: Tensor) -> Tensor:
        return F.conv2d(z, window, padding=SSIM_WINDOW // 2, groups=x.shape[1])

    mu_x, mu_y = blur(x), blur(y)
    var_x, var_y = blur(x * x) - mu_x ** 2, blur(y * y) - mu_y ** 2
    cov = blur(x * y) - mu_x * mu_y
    ssim = ((2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)) / (
        (mu_x ** 2 + mu_y ** 2 + SSIM_C1) * (var_x + var_y + SSIM_C2))
    return (1.0 - ssim.mean()) / 2.0


def label_weights(target: Tensor, min_confidence: float) -> Tensor:
    """Per-pixel weight 1 − H(q)/log K of soft labels target [H, W, K], 0 below min_confidence.

    Uniform labels (no information, e.g. sky) get weight 0; confident ones weight near 1.
    """
    k = target.shape[-1]
    entropy = -(target * torch.log(target.clamp_min(LOG_EPS))).sum(-1)
    weight = 1.0 - entropy / math.log(k)
    return torch.where(weight >= min_confidence, weight, torch.zeros_like(weight))


def hard_targets(target: Tensor) -> Tensor:
    """One-hot of the argmax class; target [H, W, K] -> [H, W, K]."""
    return F.one_hot(target.argmax(-1), target.shape[-1]).to(target.dtype)


def semantic_loss(rendered: Tensor, alpha: Tensor, target: Tensor, weight: Tensor,
                  mode: str = "ce") -> Tensor:
    """Soft-semantic distillation against 2D probabilities.

    rendered [H, W, K] composited probabilities, alpha [H, W], target [H, W, K] (sums to 1),
    weight [H, W]. The uncovered share (1 − alpha) is spread uniformly, so the prediction is a
    distribution everywhere without dividing by a small alpha. mode "ce" or "kl".
    """
    k = target.shape[-1]
    pred = rendered + (1.0 - alpha)[..., None].clamp_min(0.0) / k
    log_pred = torch.log(pred.clamp_min(LOG_EPS))
    per_pixel = -(target * log_pred).sum(-1)
    if mode == "kl":
        per_pixel = per_pixel + (target * torch.log(target.clamp_min(LOG_EPS))).sum(-1)
    return (per_pixel * weight).sum() / weight.sum().clamp_min(1.0)


def depth_l1(depth: Tensor, alpha: Tensor, target: Tensor, alpha_weight: float) -> Tensor:
    """L1 (metres) between rendered and LiDAR depth at target pixels, plus alpha_weight·(1 − alpha).

    depth, alpha, target [H, W]; target 0 = no LiDAR return there.
    """
    valid = target > 0
    if not bool(valid.any()):
        return depth.sum() * 0.0
    return (depth[valid] - target[valid]).abs().mean() + alpha_weight * (1 - alpha[valid]).mean()


def mask_regularisers(mask: Tensor) -> tuple[Tensor, Tensor]:
    """(L1 sparsity, binary self-entropy) of the deformation mask mask [N] in [0, 1]."""
    m = mask.clamp(LOG_EPS, 1 - LOG_EPS)
    entropy = -(m * torch.log(m) + (1 - m) * torch.log(1 - m))
    return mask.mean(), entropy.mean()


def regularisers(model: GaussianModel, rows: Tensor | None = None) -> dict[str, Tensor]:
    """Per-Gaussian regularisers: mask L1 + entropy, trajectory L1, MCMC opacity and scale,
    averaged over ``rows`` (bool [N], e.g. the Gaussians the step rendered; None = all).

    Why restrict them: under Adam a small gradient of constant sign moves a parameter at the full
    learning rate. A Gaussian out of view gets only regulariser gradients, so averaging over all
    Gaussians drives every rarely seen one's opacity, scale, mask and trajectory to zero at full
    speed between its views.
    """
    p = model.params
    if rows is not None:
        p = {name: value[rows] for name, value in p.items()}
    if len(p["means"]) == 0:
        zero = model.params["means"].sum() * 0.0
        return {k: zero for k in ("mask_l1", "mask_entropy", "traj_l1", "opacity", "scale")}
    sparsity, entropy = mask_regularisers(torch.sigmoid(p["mask_logit"]))
    return {"mask_l1": sparsity, "mask_entropy": entropy, "traj_l1": p["traj"].abs().mean(),
            "opacity": torch.sigmoid(p["opacity_logit"]).mean(),
            "scale": torch.exp(p["log_scales"]).mean()}
