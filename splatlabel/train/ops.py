"""Small pure-ish operations on the Gaussians' parameters and their optimisers (density control).

Every operation carries EVERY per-Gaussian parameter group of ``GaussianModel.params`` and resets
the Adam moments of the rows it changes, so a moved Gaussian does not inherit stale momentum.
Optimisers are a ``dict[str, torch.optim.Optimizer]`` with one optimiser per parameter group (one
param group holding one parameter), as the trainer builds them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from splatlabel.model import temporal
from splatlabel.model.params import GaussianModel, rgb_to_sh0

Optimizers = dict[str, torch.optim.Optimizer]
# Largest base opacity a relocated Gaussian may get (keeps logit finite).
MAX_OPACITY = 1.0 - 1e-6


def _swap_parameter(model: GaussianModel, optimizers: Optimizers, key: str,
                    param_fn: Callable[[Tensor], Tensor], state_fn: Callable[[Tensor], Tensor]
                    ) -> None:
    """Replace parameter ``key`` by param_fn(old) and its optimiser moments by state_fn(old)."""
    old = model.params[key]
    new = torch.nn.Parameter(param_fn(old.detach()), requires_grad=old.requires_grad)
    optimizer = optimizers.get(key)
    if optimizer is not None:
        state = optimizer.state.pop(old, {})
        for name, value in state.items():
            if torch.is_tensor(value) and value.dim() > 0:  # skip Adam's scalar "step"
                state[name] = state_fn(value)
        optimizer.param_groups[0]["params"] = [new]
        if state:
            optimizer.state[new] = state
    model.params[key] = new


def write_rows(model: GaussianModel, optimizers: Optimizers, index: Tensor,
               rows: dict[str, Tensor]) -> None:
    """Overwrite rows ``index [M]`` of every group with ``rows[key] [M, ...]``; reset their moments.

    Groups absent from ``rows`` keep their values but still get their moments reset.
    """
    for key in model.params.keys():
        def put(old: Tensor, key: str = key) -> Tensor:
            new = old.clone()
            if key in rows:
                new[index] = rows[key].to(new)
            return new

        def zero(moment: Tensor) -> Tensor:
            moment = moment.clone()
            moment[index] = 0.0
            return moment

        _swap_parameter(model, optimizers, key, put, zero)


def append_rows(model: GaussianModel, optimizers: Optimizers, rows: dict[str, Tensor]) -> None:
    """Append rows (one tensor [M, ...] per group, all groups required); new moments are zero."""
    for key in model.params.keys():
        extra = rows[key]

        def grow(old: Tensor, extra: Tensor = extra) -> Tensor:
            return torch.cat([old, extra.to(old)], dim=0)

        def grow_zero(moment: Tensor, extra: Tensor = extra) -> Tensor:
            return torch.cat([moment, torch.zeros_like(extra, dtype=moment.dtype,
                                                       device=moment.device)], dim=0)

        _swap_parameter(model, optimizers, key, grow, grow_zero)


def gather_rows(model: GaussianModel, index: Tensor) -> dict[str, Tensor]:
    """Detached copies of rows ``index [M]`` of every group."""
    return {key: value.detach()[index].clone() for key, value in model.params.items()}


def binomial_table(n_max: int) -> Tensor:
    """Pascal's triangle C(n, k) for n, k < n_max as float32 [n_max, n_max]."""
    table = torch.zeros(n_max, n_max)
    for n in range(n_max):
        for k in range(n + 1):
            table[n, k] = math.comb(n, k)
    return table


def relocation_correction(opacity: Tensor, scales: Tensor, counts: Tensor, binoms: Tensor
                          ) -> tuple[Tensor, Tensor]:
    """3DGS-MCMC opacity/scale correction when one Gaussian becomes ``counts`` copies of itself.

    opacity [M] in (0, 1), scales [M, 3] linear, counts [M] int >= 1, binoms [n_max, n_max];
    returns (new_opacity [M], new_scales [M, 3]) with
    o' = 1 − (1 − o)^(1/n) and s' = o·s / Σ_{i=1..n} Σ_{k=0..i−1} C(i−1, k)(−1)^k o'^(k+1)/√(k+1),
    so that the n copies composite to the original's opacity profile (Kheradmand et al. 2024).
    """
    n_max = binoms.shape[0]
    counts = counts.clamp(1, n_max).to(opacity.dtype)
    new_opacity = 1.0 - (1.0 - opacity) ** (1.0 / counts)
    i = torch.arange(1, n_max + 1, device=opacity.device, dtype=opacity.dtype)  # [n_max]
    k = torch.arange(0, n_max, device=opacity.device, dtype=opacity.dtype)  # [n_max]
    signs = (-1.0) ** k / torch.sqrt(k + 1.0)  # [n_max]
    valid = (k[None, :] < i[:, None]).to(opacity.dtype)  # [i, k]: k ≤ i − 1
    coeff = binoms.to(opacity)[: n_max, : n_max] * signs[None, :] * valid  # [i, k], row i−1
    powers = new_opacity[:, None] ** (k[None, :] + 1.0)  # [M, k]
    per_i = powers @ coeff.T  # [M, i]
    in_range = (i[None, :] <= counts[:, None]).to(opacity.dtype)
    denom = (per_i * in_range).sum(dim=1)
    new_scales = scales * (opacity / denom.clamp_min(1e-12))[:, None]
    return new_opacity.clamp(1e-6, MAX_OPACITY), new_scales


def _corrected_rows(model: GaussianModel, source: Tensor, counts: Tensor, binoms: Tensor
                    ) -> dict[str, Tensor]:
    """Rows of ``source`` [M] with opacity/scale corrected for ``counts`` [M] copies each."""
    rows = gather_rows(model, source)
    opacity = torch.sigmoid(rows["opacity_logit"])
    new_opacity, new_scales = relocation_correction(opacity, torch.exp(rows["log_scales"]),
                                                    counts, binoms)
    rows["opacity_logit"] = torch.logit(new_opacity)
    rows["log_scales"] = torch.log(new_scales)
    return rows


def relocate(model: GaussianModel, optimizers: Optimizers, dead: Tensor, source: Tensor,
             binoms: Tensor) -> None:
    """Move dead Gaussians ``dead [D]`` onto copies of live ``source [D]`` (sampled with repeats).

    Both the sources and their new copies get the corrected opacity/scale; all other groups are
    copied from the source; optimiser moments of all touched rows are reset.
    """
    if dead.numel() == 0:
        return
    unique, inverse, counts = torch.unique(source, return_inverse=True, return_counts=True)
    corrected = _corrected_rows(model, unique, counts + 1, binoms)
    copies = {key: value[inverse] for key, value in corrected.items()}
    write_rows(model, optimizers, unique, corrected)
    write_rows(model, optimizers, dead, copies)


def sample_add(model: GaussianModel, optimizers: Optimizers, source: Tensor, binoms: Tensor
               ) -> None:
    """Grow by one copy per entry of ``source [A]`` (MCMC birth), correcting the sources too."""
    if source.numel() == 0:
        return
    unique, inverse, counts = torch.unique(source, return_inverse=True, return_counts=True)
    corrected = _corrected_rows(model, unique, counts + 1, binoms)
    write_rows(model, optimizers, unique, corrected)
    append_rows(model, optimizers, {key: value[inverse] for key, value in corrected.items()})


@dataclass(frozen=True)
class SpawnConfig:
    """Parameters of Gaussians created from LiDAR points (initialisation, geometry spawns)."""

    scale: float = 0.2
    """m, initial standard deviation when no neighbour distance is known."""
    opacity: float = 0.5
    """Initial base opacity."""
    lifespan: float = 0.2
    """Initial base lifespan L_base (only matters once the mask opens)."""
    mask_logit: float = -3.0
    """Initial deformation-mask logit: closed (static), M ≈ 0.05."""
    gray: float = 0.5
    """Colour where no image sees the point."""


def fresh_rows(positions: Tensor, times: Tensor, model: GaussianModel, spawn: SpawnConfig,
               scales: Tensor | None = None, colors: Tensor | None = None,
               quats: Tensor | None = None) -> dict[str, Tensor]:
    """Rows of new Gaussians at ``positions [M, 3]`` and times ``times [M]``.

    scales [M] (isotropic std, m) or [M, 3] (per axis), colors [M, 3] RGB in [0, 1] and quats
    [M, 4] (w, x, y, z) are optional; semantics start uniform (zero logits), trajectories at
    zero, rotation identity unless given.
    """
    m, cfg, device = positions.shape[0], model.config, positions.device
    scales = torch.full((m,), spawn.scale, device=device) if scales is None else scales
    colors = torch.full((m, 3), spawn.gray, device=device) if colors is None else colors
    sh = torch.zeros(m, cfg.sh_coeffs, 3, device=device)
    sh[:, 0] = rgb_to_sh0(colors.float())
    if quats is None:
        quats = torch.zeros(m, 4, device=device)
        quats[:, 0] = 1.0
    per_axis = scales.float() if scales.ndim == 2 else scales.float()[:, None].repeat(1, 3)
    return {
        "means": positions.float(), "log_scales": torch.log(per_axis),
        "quats": quats.float(),
        "opacity_logit": torch.full((m,), math.log(spawn.opacity / (1 - spawn.opacity)),
                                    device=device),
        "sh": sh, "sem_logits": torch.zeros(m, cfg.num_classes, device=device),
        "tau": times.float().clamp(0.0, 1.0),
        "log_lifespan": torch.full((m,), math.log(spawn.lifespan), device=device),
        "mask_logit": torch.full((m,), spawn.mask_logit, device=device),
        "traj": torch.zeros(m, cfg.basis_size, 3, device=device)}


def covariances(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariances R·S²·Rᵀ; quats [N, 4] (w, x, y, z), scales [N, 3] -> [N, 3, 3]."""
    w, x, y, z = quats.unbind(-1)
    rot = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], dim=-1).view(-1, 3, 3)
    scaled = rot * scales[:, None, :]
    return scaled @ scaled.transpose(1, 2)


@torch.no_grad()
def inject_noise(model: GaussianModel, visibility: Tensor, scale: float, sharpness: float,
                 threshold: float, generator: torch.Generator | None = None) -> None:
    """SGLD exploration: add covariance-shaped noise to base positions, strongest where faint.

    visibility [N]: opacity used to gate the noise (base opacity × max existence over the chunk);
    the gate is sigmoid(sharpness · (threshold − visibility)); ``scale`` = lr × noise_lr.
    """
    params = model.params
    quats = torch.nn.functional.normalize(params["quats"], dim=-1)
    cov = covariances(quats, torch.exp(params["log_scales"]))
    gate = torch.sigmoid(sharpness * (threshold - visibility))
    eps = torch.randn(params["means"].shape, generator=generator,
                      device=params["means"].device if generator is None else "cpu")
    noise = torch.einsum("nij,nj->ni", cov, eps.to(params["means"])) * gate[:, None] * scale
    params["means"].add_(noise)


@torch.no_grad()
def explore(model: GaussianModel, optimizers: Optimizers, index: Tensor, new_tau: Tensor) -> None:
    """Temporal exploration: move τ of ``index [M]`` to ``new_tau [M]``, keeping trajectories."""
    p, cfg = model.params, model.config
    mask = model.mask()[index]
    new_base = temporal.explore_tau(p["means"][index], p["traj"][index], mask, p["tau"][index],
                                    new_tau, cfg.poly_degree, cfg.fourier_degree)
    write_rows(model, optimizers, index, {"means": new_base, "tau": new_tau})


@torch.no_grad()
def clone_in_time(model: GaussianModel, optimizers: Optimizers, index: Tensor, segments: int,
                  min_lifespan: float) -> None:
    """Spatiotemporal cloning: split the window of ``index [M]`` into ``segments`` pieces.

    The original keeps the first segment, segments − 1 clones are appended; every piece keeps the
    trajectory (base compensated for its new τ) and all other parameters.
    """
    if index.numel() == 0 or segments < 2:
        return
    p, cfg = model.params, model.config
    mask = model.mask()[index]
    centres, halves = temporal.clone_segments(p["tau"][index], model.lifespan()[index], segments)
    pieces = []
    for s in range(segments):
        rows = gather_rows(model, index)
        rows["means"] = temporal.explore_tau(rows["means"], rows["traj"], mask, rows["tau"],
                                             centres[s], cfg.poly_degree, cfg.fourier_degree)
        rows["tau"] = centres[s]
        base = temporal.base_lifespan_for(mask, halves[s], min_lifespan) if cfg.coupled_lifespan \
            else halves[s].clamp_min(min_lifespan)
        rows["log_lifespan"] = torch.log(base)
        pieces.append(rows)
    write_rows(model, optimizers, index, pieces[0])
    append_rows(model, optimizers, {k: torch.cat([r[k] for r in pieces[1:]]) for k in pieces[0]})
