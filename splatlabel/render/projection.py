"""EWA projection of 3D Gaussians into a pinhole camera, following gsplat's fused projection.

Differentiable with plain autograd (its cost is O(N), negligible beside compositing).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from splatlabel.render.rules import GSPLAT_RULES, RenderRules


@dataclass
class Projection:
    """The Gaussians as seen by one camera."""

    means2d: Tensor  # [N, 2] pixel coordinates of the projected centres (pixel centres at +0.5)
    conics: Tensor  # [N, 3] (a, b, c) of the inverse dilated 2D covariance
    # (sigma = a/2 dx² + b dx dy + c/2 dy² with d = mean - pixel centre)
    covars2d: Tensor  # [N, 3] (xx, xy, yy) of the dilated 2D covariance
    depths: Tensor  # [N] camera-space z of the centres
    radii: Tensor  # [N] int32 ceil(3.33 sqrt(largest eigenvalue)), 0 where not visible
    visible: Tensor  # [N] bool: in the depth range, on screen, opacity able to reach alpha_min


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices [N, 3, 3] from quaternions [N, 4] (w, x, y, z), normalised here."""
    # explicit norm: F.normalize's vector_norm is much slower here on [N, 4] float64
    unit = quats * torch.rsqrt((quats * quats).sum(-1, keepdim=True).clamp_min(1e-24))
    w, x, y, z = unit.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(quats.shape[:-1] + (3, 3))


def covariance_3d(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariances [N, 3, 3] = R S Sᵀ Rᵀ from quats [N, 4] and linear scales [N, 3]."""
    m = quat_to_rotmat(quats) * scales[:, None, :]
    return m @ m.transpose(1, 2)


def _screen_factor(means_cam: Tensor, scale_rot_cam: Tensor, K: Tensor, width: int, height: int,
                   rules: RenderRules) -> Tensor:
    """J (R S) [N, 2, 3], so that the 2D covariance is its Gram matrix (J Σ Jᵀ, Σ = R S Sᵀ Rᵀ).

    means_cam: [N, 3] with z > 0; scale_rot_cam: [N, 3, 3] camera-frame R S. J is the perspective
    Jacobian taken at the mean clamped to 1.3x the field of view (gsplat's rule: it keeps far
    off-screen Gaussians from exploding into huge screen-space ellipses). Written out row by row
    because J is sparse: much cheaper than batched 3x3 matrix products.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y, z = means_cam.unbind(-1)
    lim_x_pos = (width - cx) / fx + rules.fov_clamp * 0.5 * width / fx
    lim_x_neg = cx / fx + rules.fov_clamp * 0.5 * width / fx
    lim_y_pos = (height - cy) / fy + rules.fov_clamp * 0.5 * height / fy
    lim_y_neg = cy / fy + rules.fov_clamp * 0.5 * height / fy
    tx = torch.clamp(x / z, min=-lim_x_neg, max=lim_x_pos)
    ty = torch.clamp(y / z, min=-lim_y_neg, max=lim_y_pos)
    rows = scale_rot_cam  # rows 0, 1, 2 = camera x, y, z components of the three scaled axes
    row_u = (fx / z)[:, None] * (rows[:, 0] - tx[:, None] * rows[:, 2])
    row_v = (fy / z)[:, None] * (rows[:, 1] - ty[:, None] * rows[:, 2])
    return torch.stack([row_u, row_v], dim=1)


def project_gaussians(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] (w, x, y, z), any norm
    scales: Tensor,  # [N, 3] linear
    opacities: Tensor,  # [N] post-activation
    viewmat: Tensor,  # [4, 4] world -> camera (OpenCV axes)
    K: Tensor,  # [3, 3] pinhole intrinsics
    width: int,
    height: int,
    near: float = 0.01,
    far: float = 1e10,
    rules: RenderRules = GSPLAT_RULES,
) -> Projection:
    """Project Gaussians: 2D means, dilated 2D covariances and conics, depths, radii, visibility."""
    rot, trans = viewmat[:3, :3], viewmat[:3, 3]
    means_cam = means @ rot.T + trans
    depths = means_cam[:, 2]
    in_range = (depths >= near) & (depths <= far)
    # culled Gaussians get a harmless stand-in depth so no inf/NaN reaches the backward pass
    safe_cam = torch.where(in_range[:, None], means_cam, means_cam.new_tensor([0.0, 0.0, 1.0]))
    scale_rot_cam = torch.matmul(rot, quat_to_rotmat(quats) * scales[:, None, :])
    factor = _screen_factor(safe_cam, scale_rot_cam, K, width, height, rules)
    row_u, row_v = factor.unbind(1)
    xx = (row_u * row_u).sum(-1) + rules.eps2d
    xy = (row_u * row_v).sum(-1)
    yy = (row_v * row_v).sum(-1) + rules.eps2d
    det = xx * yy - xy * xy
    ok = in_range & (det > 0)
    safe_det = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack([yy / safe_det, -xy / safe_det, xx / safe_det], dim=-1)
    u = K[0, 0] * safe_cam[:, 0] / safe_cam[:, 2] + K[0, 2]
    v = K[1, 1] * safe_cam[:, 1] / safe_cam[:, 2] + K[1, 2]
    means2d = torch.stack([u, v], dim=-1)
    radii, visible = _radii_and_visibility(means2d.detach(), xx.detach(), xy.detach(), yy.detach(),
                                           ok, opacities.detach(), width, height, rules)
    covars2d = torch.stack([xx, xy, yy], dim=-1)
    return Projection(means2d, conics, covars2d, depths, radii, visible)


def _radii_and_visibility(means2d: Tensor, xx: Tensor, xy: Tensor, yy: Tensor, ok: Tensor,
                          opacities: Tensor, width: int, height: int, rules: RenderRules):
    """radii [N] int32 (gsplat's 3.33-sigma circle) and visible [N] bool (on screen, can show)."""
    half_trace = 0.5 * (xx + yy)
    lam_max = half_trace + torch.sqrt((0.5 * (xx - yy)) ** 2 + xy * xy)
    radius = torch.ceil(rules.radius_sigmas * torch.sqrt(lam_max.clamp_min(0)))
    radius = torch.where(ok, radius, torch.zeros_like(radius))
    u, v = means2d.unbind(-1)
    on_screen = (u + radius > 0) & (u - radius < width) & (v + radius > 0) & (v - radius < height)
    visible = ok & on_screen & (radius > 0) & (opacities >= rules.alpha_min)
    radii = torch.where(visible, radius, torch.zeros_like(radius)).to(torch.int32)
    return radii, visible
