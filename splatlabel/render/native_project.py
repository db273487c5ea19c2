"""The projection of the native CPU backend: projection.project_gaussians computed by the
extension (csrc/project.cpp), each Gaussian in double precision, with its own backward."""

from __future__ import annotations

from types import ModuleType

import torch
from torch import Tensor

from splatlabel.render.projection import Projection
from splatlabel.render.rules import RenderRules


class NativeProject(torch.autograd.Function):
    """(means [N,3], quats [N,4], scales [N,3], opacities [N]) -> (means2d [N,2], conics [N,3],
    covars2d [N,3], depths [N], radii [N] int32, visible [N] bool).

    Differentiable w.r.t. means, quats and scales (opacities only decide visibility); viewmat
    [4,4] and K [3,3] are constants (`project_native` leaves cameras that need gradients to
    pure torch)."""

    @staticmethod
    def forward(ctx, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor,
                viewmat: Tensor, K: Tensor, size: tuple[int, int], depth_range: tuple[float, float],
                rules: RenderRules, module: ModuleType):
        width, height = size
        inputs = [t.detach().contiguous() for t in (means, quats, scales, opacities)]
        camera = (viewmat.detach(), K.detach())
        outputs = module.project_forward(*inputs, *camera, width, height, *depth_range,
                                         rules.eps2d, rules.fov_clamp, rules.radius_sigmas,
                                         rules.alpha_min)
        ctx.save_for_backward(*inputs[:3], *camera)
        ctx.args = (width, height, *depth_range, rules.eps2d, rules.fov_clamp)
        ctx.module = module
        ctx.mark_non_differentiable(outputs[4], outputs[5])
        return tuple(outputs)

    @staticmethod
    def backward(ctx, g_means2d, g_conics, g_covars2d, g_depths, _g_radii, _g_visible):
        means, quats, scales, viewmat, K = ctx.saved_tensors
        n, dtype = means.shape[0], means.dtype
        grads = [torch.zeros(n, *shape, dtype=dtype) if g is None else g.contiguous()
                 for g, shape in ((g_means2d, (2,)), (g_conics, (3,)), (g_covars2d, (3,)),
                                  (g_depths, ()))]
        g_means, g_quats, g_scales = ctx.module.project_backward(means, quats, scales, viewmat,
                                                                 K, *grads, *ctx.args)
        return g_means, g_quats, g_scales, None, None, None, None, None, None, None


def project_native(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor,
                   viewmat: Tensor, K: Tensor, width: int, height: int, near: float, far: float,
                   rules: RenderRules, module: ModuleType) -> Projection | None:
    """projection.project_gaussians by the extension (shapes as there), or None where it does
    not apply: a camera that needs gradients, or tensors that are not float32/float64 on CPU."""
    if viewmat.requires_grad or K.requires_grad or means.device.type != "cpu":
        return None
    if means.dtype not in (torch.float32, torch.float64):
        return None
    outs = NativeProject.apply(means, quats, scales, opacities, viewmat, K, (width, height),
                               (near, far), rules, module)
    return Projection(*outs)
