"""Semantic lifting: after training, each Gaussian's semantics = what the 2D labels say it renders.

Training fits rendered pixels, not individual Gaussians: a pixel's colour of soft labels is a blend
of many Gaussians, so a Gaussian's own argmax can be wrong where the rendered semantics are right.
Point labels and occupancy read Gaussians one by one, so they would inherit those errors.

Lifting replaces each Gaussian's probabilities by the mean of the 2D soft labels over every
training view, weighted by the Gaussian's compositing weight w_i = α_i·T_i at each pixel (the
weight it has in the rendered image, occlusion included, at the view's time, so a moving actor is
lifted only where it is). The weights come from one differentiable render per view: with zero
features f [N, K + 1] and the loss Σ_pixels f_rendered · [label, 1], the gradient w.r.t. f_i is
[Σ w_i·label, Σ w_i]. Gaussians no view saw keep their trained logits.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from splatlabel.model.params import GaussianModel
from splatlabel.render import rasterize


@dataclass(frozen=True)
class LiftConfig:
    """Post-training semantic lifting (see the module docstring)."""

    enabled: bool = True
    """False keeps the trained semantic logits as they are."""
    min_weight: float = 1e-3
    """Total compositing weight below which a Gaussian keeps its logits."""
    min_prob: float = 1e-4
    """Probabilities are floored here before the log (finite logits)."""


def accumulate_label_weights(model: GaussianModel, views, sharpness: float,
                             backend: str) -> Tensor:
    """[N, K + 1] per Gaussian: Σ over training views and pixels of w·label (K) and of w (1).

    views: the trainer's `Views` (labels [F, C, h, w, K], label_weights [F, C, h, w]).
    """
    num, classes = len(model), views.labels.shape[-1]
    height, width = views.labels.shape[2:4]
    acc = torch.zeros(num, classes + 1, device=views.labels.device)
    for f in views.train_frames:
        with torch.no_grad():
            ev = model.evaluate(float(views.times[f]), sharpness)
        for c in range(views.labels.shape[1]):
            features = torch.zeros(num, classes + 1, device=acc.device, requires_grad=True)
            out = rasterize(ev.means, ev.quats, ev.scales, ev.opacities, features,
                            views.viewmats[f, c], views.K[c], width, height, backend=backend)
            weight = views.label_weights[f, c].unsqueeze(-1)  # [h, w, 1]
            target = torch.cat([views.labels[f, c] * weight, weight], dim=-1)
            (out.features * target).sum().backward()
            acc += features.grad
    return acc


@torch.no_grad()
def lift_semantics(model: GaussianModel, views, sharpness: float, backend: str,
                   config: LiftConfig) -> float:
    """Replace the semantic logits of every seen Gaussian by its lifted distribution (in place).

    Returns the share of Gaussians that were lifted.
    """
    if not config.enabled or views.labels is None or len(model) == 0:
        return 0.0
    with torch.enable_grad():
        acc = accumulate_label_weights(model, views, sharpness, backend)
    weight = acc[:, -1]
    seen = weight > config.min_weight
    probs = acc[:, :-1] / weight.clamp_min(config.min_weight).unsqueeze(-1)
    logits = model.params["sem_logits"]
    lifted = torch.log(probs.clamp_min(config.min_prob)).to(logits.dtype)
    logits.copy_(torch.where(seen.unsqueeze(-1), lifted, logits))
    return float(seen.float().mean())
