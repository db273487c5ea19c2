"""The elementwise heart of a compositing step (forward weights and their backward).

Every mask is a float 0/1 built from clamp/floor/ceil: on CPU, bool masks in where() or in
products cost far more than a float multiply at these sizes. Shapes: [Ta, P, B] = (active
tiles, pixels per tile, Gaussians per step) unless noted.
"""

from __future__ import annotations

import torch
from torch import Tensor

# exp(-80) ~ 2e-35 is still a normal float32 and far below any alpha_min: clamping the exponent
# there changes no composited value, while denormal tails would slow every later op badly
EXPONENT_FLOOR = -80.0


def alpha_weights(exponent: Tensor, cap: Tensor, t_in: Tensor, inv_alpha_min: float,
                  inv_t_min: float):
    """(raw, alpha, one_minus, t_after, incl, weights), all [Ta, P, B].

    exponent: log(opacity) - sigma; cap: [Ta, 1, B] min(opacity, alpha_max), which also absorbs
    rounding where sigma < 0; t_in: [Ta, P] transmittance before the step (0 = stopped pixel).
    A Gaussian is composited while T after it stays above t_min; the first one that would take
    T to or below it is skipped (gsplat's exclusive rule), and so are all behind it.
    """
    raw = torch.exp(exponent.clamp_min(EXPONENT_FLOOR))
    alpha = torch.minimum(raw, cap)
    alpha = alpha * torch.floor((alpha * inv_alpha_min).clamp_max(1.0))
    one_minus = 1.0 - alpha
    t_after = torch.cumprod(one_minus, dim=-1) * t_in[..., None]
    incl = torch.ceil((t_after * inv_t_min - 1.0).clamp(0.0, 1.0))
    weights = alpha * t_after * incl / one_minus
    return raw, alpha, one_minus, t_after, incl, weights


def exponent_gradient(raw: Tensor, cap: Tensor, alpha: Tensor, one_minus: Tensor,
                      t_after: Tensor, incl: Tensor, weights: Tensor, q: Tensor, g_rest0: Tensor,
                      g_alpha_t_final: Tensor):
    """(dL/d exponent [Ta, P, B], dL/dC · colour of this step [Ta, P]).

    q: dL/dC · c_j; g_rest0: [Ta, P] dL/dC · (colour composited from this step on);
    g_alpha_t_final: [Ta, P] dL/dA times the final T. Uses dC/d alpha_j = T_j c_j - (colour
    behind j) / (1 - alpha_j) and dA/d alpha_j = T_final / (1 - alpha_j); clamped alphas pass none.
    """
    cum_wq = torch.cumsum(weights * q, dim=-1)
    rest = g_rest0[..., None] - cum_wq
    g_alpha = incl * (t_after * q + g_alpha_t_final[..., None] - rest) / one_minus
    unclamped = torch.ceil((cap - raw).clamp(0.0, 1.0))
    return g_alpha * alpha * unclamped, cum_wq[..., -1]
