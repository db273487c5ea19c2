"""The temporal manifold of SplatLabel's 4D Gaussians, as pure torch functions (paper Sec. III-C).

Every function takes tensors on any device and is differentiable where training needs it.
Time ``t`` is normalised chunk time in [0, 1]; it may be a Python float, a 0-d tensor or a tensor
broadcastable against the per-Gaussian leading dimension ``[N]``.

Trajectory coefficients ``coeffs [N, B, 3]`` hold, for each Gaussian and axis, the B = P + 2F
weights of the dual deformation kernel basis

    Δ(t) = Σ_{k=1..P} α_k t^k + Σ_{m=1..F} β_m sin(2πmt) + γ_m cos(2πmt)

in the order [t, t², ..., t^P, sin(2πt), cos(2πt), ..., sin(2πFt), cos(2πFt)].
Because the kernel runs on global chunk time and positions use Δ(t) − Δ(τ) (the decoupled kernel),
moving the temporal centre τ only needs the analytic base offset M·(Δ(τ′) − Δ(τ)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

# Smallest effective lifespan the existence activation divides by; keeps |t - τ| / L_eff finite.
MIN_LIFESPAN_DIVISOR = 1e-4


def basis_size(poly_degree: int, fourier_degree: int) -> int:
    """Number B of basis functions of the dual deformation kernel."""
    return poly_degree + 2 * fourier_degree


def deformation_basis(t: Tensor | float, poly_degree: int, fourier_degree: int) -> Tensor:
    """Basis values of the dual deformation kernel.

    t: float or Tensor [...]  (normalised time)
    returns Tensor [..., B] with B = poly_degree + 2 * fourier_degree
    """
    t = torch.as_tensor(t)
    if not t.is_floating_point():
        t = t.float()
    columns = [t ** k for k in range(1, poly_degree + 1)]
    for m in range(1, fourier_degree + 1):
        angle = 2.0 * math.pi * m * t
        columns += [torch.sin(angle), torch.cos(angle)]
    if not columns:
        return t.unsqueeze(-1)[..., :0]
    return torch.stack(columns, dim=-1)


def trajectory_offset(coeffs: Tensor, t: Tensor | float, poly_degree: int,
                      fourier_degree: int) -> Tensor:
    """Δ(t) for every Gaussian.

    coeffs: Tensor [N, B, 3]
    t: float, 0-d Tensor or Tensor [N]
    returns Tensor [N, 3]
    """
    t = torch.as_tensor(t, device=coeffs.device, dtype=coeffs.dtype)
    basis = deformation_basis(t, poly_degree, fourier_degree)
    if basis.dim() == 1:  # one shared time
        return torch.einsum("b,nbc->nc", basis, coeffs)
    return torch.einsum("nb,nbc->nc", basis, coeffs)


def deformation_mask(mask_logit: Tensor) -> Tensor:
    """Sigmoid-gated deformation mask M in [0, 1]; mask_logit [N] -> [N] (1 = dynamic)."""
    return torch.sigmoid(mask_logit)


def effective_lifespan(mask: Tensor, base_lifespan: Tensor, coupled: bool = True) -> Tensor:
    """L_eff = (1 − M) + M·L_base; static Gaussians (M → 0) span the whole chunk.

    mask, base_lifespan: Tensor [N]; returns Tensor [N]. ``coupled=False`` is the ablation that
    decouples lifespan from the mask (L_eff = L_base).
    """
    if not coupled:
        return base_lifespan
    return (1.0 - mask) + mask * base_lifespan


def temporal_existence(t: Tensor | float, tau: Tensor, lifespan: Tensor,
                       sharpness: float) -> Tensor:
    """α_t = sigmoid(k·(1 − |t − τ| / L_eff)).

    t: float or Tensor broadcastable to [N]; tau, lifespan: Tensor [N]; returns Tensor [N]
    """
    distance = torch.abs(torch.as_tensor(t, device=tau.device, dtype=tau.dtype) - tau)
    return torch.sigmoid(sharpness * (1.0 - distance / lifespan.clamp_min(MIN_LIFESPAN_DIVISOR)))


def position_at(base: Tensor, coeffs: Tensor, mask: Tensor, tau: Tensor, t: Tensor | float,
                poly_degree: int, fourier_degree: int) -> Tensor:
    """Decoupled kernel: position(t) = base + M·(Δ(t) − Δ(τ)).

    base: [N, 3], coeffs: [N, B, 3], mask: [N], tau: [N], t: float or [N]; returns [N, 3]
    """
    delta_t = trajectory_offset(coeffs, t, poly_degree, fourier_degree)
    delta_tau = trajectory_offset(coeffs, tau, poly_degree, fourier_degree)
    return base + mask.unsqueeze(-1) * (delta_t - delta_tau)


@dataclass(frozen=True)
class SharpnessSchedule:
    """Progressive sharpness k of the existence activation: smooth early, box-car late."""

    k_start: float = 2.0
    """k at the first step (soft window, temporal gradients flow freely)."""
    k_end: float = 20.0
    """k from the end of the ramp on (near box-car window)."""
    ramp_start: float = 0.1
    """Fraction of training where k starts to rise."""
    ramp_end: float = 0.8
    """Fraction of training where k reaches k_end."""

    def at(self, step: int, total_steps: int) -> float:
        """k at ``step`` of ``total_steps``, rising geometrically between the ramp bounds."""
        progress = step / max(total_steps, 1)
        span = max(self.ramp_end - self.ramp_start, 1e-9)
        ramp = min(max((progress - self.ramp_start) / span, 0.0), 1.0)
        return float(self.k_start * (self.k_end / self.k_start) ** ramp)


def explore_tau(base: Tensor, coeffs: Tensor, mask: Tensor, tau: Tensor, new_tau: Tensor,
                poly_degree: int, fourier_degree: int) -> Tensor:
    """New base position after moving τ to τ′ such that position(t) is unchanged for every t.

    base [N, 3], coeffs [N, B, 3], mask [N], tau [N], new_tau [N]; returns the new base [N, 3]
    """
    shift = (trajectory_offset(coeffs, new_tau, poly_degree, fourier_degree)
             - trajectory_offset(coeffs, tau, poly_degree, fourier_degree))
    return base + mask.unsqueeze(-1) * shift


def clone_segments(tau: Tensor, lifespan: Tensor, segments: int) -> tuple[Tensor, Tensor]:
    """Split each existence window [τ − L, τ + L] into ``segments`` consecutive equal windows.

    tau, lifespan: Tensor [N] (lifespan = L_eff)
    returns (centres [S, N], lifespans [S, N]): segment s covers
    [τ − L + 2sL/S, τ − L + 2(s+1)L/S], i.e. centre τ − L + (2s + 1)L/S and half-width L/S.
    """
    offsets = torch.arange(segments, device=tau.device, dtype=tau.dtype)
    half = lifespan / segments
    centres = tau - lifespan + (2.0 * offsets[:, None] + 1.0) * half
    return centres, half.expand(segments, -1).clone()


def base_lifespan_for(mask: Tensor, target_lifespan: Tensor, minimum: float) -> Tensor:
    """L_base giving L_eff = target under the coupled formula (inverse of effective_lifespan).

    mask, target_lifespan: Tensor [N]; returns Tensor [N], clamped below at ``minimum`` (for
    nearly static Gaussians the coupled formula cannot reach short windows).
    """
    base = (target_lifespan - (1.0 - mask)) / mask.clamp_min(1e-6)
    return base.clamp_min(minimum)
