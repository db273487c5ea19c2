"""Density control of the 4D Gaussians: ``MCMCStrategy``, a ``Strategy`` (strategy_base.py).

Built on 3DGS-MCMC (Kheradmand et al. 2024): dead Gaussians are relocated onto live ones with the
opacity/scale correction (``ops.relocation_correction``), the count grows by births up to a cap,
and SGLD noise shaped by each covariance pushes faint Gaussians around. Temporal extensions:

* "dead" means base opacity × max over the chunk's frame times of α_t below ``min_opacity`` (an
  opaque Gaussian that exists at no frame is dead), or L_eff below ``min_lifespan``;
* geometry-guided sampling: a share of every relocation/birth is placed at LiDAR points that no
  live Gaussian covers at that point's time, or at pixels with a large depth residual (the
  trainer passes each step's in ``info["residuals"]``);
* dynamic-weighted relocation: live sources are drawn with probability ∝ opacity · (1 + w·M);
* temporal exploration (perturb τ with exact compensation) and spatiotemporal cloning of dynamic
  Gaussians with long windows.

Hook order per step (as in gsplat): ``step_pre_backward`` before ``loss.backward()``,
``step_post_backward`` after ``optimizer.step()``; the latter first records the step's depth
residuals, then refines, so a refinement at step s may place Gaussians at step s's residuals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from splatlabel.model import temporal
from splatlabel.model.params import GaussianModel
from splatlabel.train import ops
from splatlabel.train.strategy_base import Strategy

# Largest number of copies one relocation may make of a single source (binomial table size).
MAX_COPIES = 51
# State tensors a checkpoint keeps: the residual buffer. LiDAR, frame times and the binomial
# table are rebuilt from the chunk on resume.
RESUMED_TENSORS = ("residual_points", "residual_times")


@dataclass
class MCMCStrategy(Strategy):
    """3DGS-MCMC density control with temporal existence, geometry and motion priors."""

    cap_max: int = 1_000_000
    """Most Gaussians ever (growth stops here)."""
    growth_rate: float = 0.05
    """Births per refinement as a fraction of the current count."""
    refine_start_iter: int = 500
    """First step that relocates/grows."""
    refine_stop_iter: int = 25_000
    """No relocation/growth from this step on."""
    refine_every: int = 100
    """Steps between refinements."""
    min_opacity: float = 0.005
    """Dead below this visibility (opacity · max_t α_t)."""
    min_lifespan: float = 0.02
    """Dead below this effective lifespan (fraction of the chunk)."""
    noise_lr: float = 5e3
    """SGLD noise scale, multiplied by the position learning rate. Not 3DGS-MCMC's 5e5, which is for
    scenes normalised to unit size: here the noise is shaped by covariances in square metres, and at
    5e5 faint Gaussians jump metres per step."""
    noise_sharpness: float = 100.0
    """Steepness of the faintness gate of the noise."""
    noise_threshold: float = 0.005
    """Visibility where the noise gate is one half."""
    dynamic_weight: float = 2.0
    """w in p(source) ∝ opacity · (1 + w·M)."""
    geometry_fraction: float = 0.3
    """Share of relocations/births placed at LiDAR candidates."""
    geometry_samples: int = 2048
    """LiDAR points tested for coverage per refinement."""
    geometry_frames: int = 4
    """Frames those points are drawn from (one model evaluation each)."""
    coverage_radius: float = 0.4
    """m: a LiDAR point with no live Gaussian this close is uncovered."""
    max_residual_points: int = 4096
    """Depth-residual candidates kept between refinements."""
    spawn: ops.SpawnConfig = field(default_factory=lambda: ops.SpawnConfig(mask_logit=0.0))
    """Geometry spawns fill LiDAR returns no Gaussian explains at their time, often a moving actor:
    they start undecided (mask logit 0, M = 0.5) and the mask losses settle them."""
    explore_every: int = 200
    """Steps between temporal explorations (0 = never)."""
    explore_std: float = 0.05
    """Std of the τ perturbation (normalised time)."""
    explore_min_mask: float = 0.5
    """Only Gaussians with M above this explore / clone."""
    clone_every: int = 500
    """Steps between spatiotemporal clonings (0 = never)."""
    clone_min_lifespan: float = 0.3
    """Only windows longer than this are split."""
    clone_fraction: float = 0.05
    """Share of eligible Gaussians cloned each time."""
    clone_segments: int = 2
    """Pieces each cloned window is split into."""
    verbose: bool = False
    """Print counts at each refinement."""

    def initialize_state(self, frame_times: Tensor, lidar_points: Tensor, lidar_times: Tensor,
                         seed: int = 0) -> dict[str, Any]:
        """State shared across steps.

        frame_times [F] normalised times of the chunk's frames; lidar_points [P, 3] world;
        lidar_times [P] normalised time of each point's sweep.
        """
        return {"binoms": ops.binomial_table(MAX_COPIES), "frame_times": frame_times,
                "lidar_points": lidar_points, "lidar_times": lidar_times,
                "lidar_frame_times": torch.unique(lidar_times),
                "residual_points": lidar_points[:0], "residual_times": lidar_times[:0],
                "generator": torch.Generator().manual_seed(seed), "last": {}}

    def checkpoint_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The generator's state and the residual buffer (see ``RESUMED_TENSORS``)."""
        return {"generator": state["generator"].get_state(),
                "tensors": {key: state[key].cpu() for key in RESUMED_TENSORS}}

    def restore_state(self, state: dict[str, Any], saved: dict[str, Any],
                      device: torch.device) -> None:
        for key, value in saved["tensors"].items():
            state[key] = value.to(device)
        state["generator"].set_state(saved["generator"])

    def record_residuals(self, state: dict[str, Any], points: Tensor, times: Tensor) -> None:
        """Keep world points [M, 3] at times [M] where rendered depth disagrees with LiDAR (the
        newest max_residual_points of them)."""
        pts = torch.cat([state["residual_points"], points.detach()])[-self.max_residual_points:]
        state["residual_points"] = pts
        state["residual_times"] = torch.cat([state["residual_times"], times.detach()])[
            -self.max_residual_points:]

    def step_pre_backward(self, model: GaussianModel, optimizers: ops.Optimizers,
                          state: dict[str, Any], step: int, info: dict[str, Any]) -> None:
        """Nothing to do before backward: MCMC needs no gradient statistics."""

    def step_post_backward(self, model: GaussianModel, optimizers: ops.Optimizers,
                           state: dict[str, Any], step: int, info: dict[str, Any],
                           lr: float) -> None:
        """Record the step's depth residuals, refine (relocate + grow), explore/clone in time,
        then inject SGLD noise."""
        if "residuals" in info:
            self.record_residuals(state, info["residuals"], info["residual_times"])
        sharpness = float(info.get("sharpness", model.config.sharpness))
        in_window = self.refine_start_iter <= step < self.refine_stop_iter
        if in_window and step % self.refine_every == 0:
            state["last"] = {"relocated": self._relocate(model, optimizers, state, sharpness),
                             "added": self._grow(model, optimizers, state, sharpness)}
            if self.verbose:
                print(f"step {step}: {len(model)} Gaussians, {state['last']}")
        if in_window and self.explore_every and step % self.explore_every == 0:
            self._explore(model, optimizers, state)
        if in_window and self.clone_every and step % self.clone_every == 0:
            self._clone(model, optimizers, state)
        visibility = self.visibility(model, state["frame_times"], sharpness)
        ops.inject_noise(model, visibility, lr * self.noise_lr, self.noise_sharpness,
                         self.noise_threshold, state["generator"])

    # --- helpers ---------------------------------------------------------------------------

    @torch.no_grad()
    def visibility(self, model: GaussianModel, frame_times: Tensor, sharpness: float) -> Tensor:
        """Base opacity × max over frame times [F] of the existence α_t; returns [N]."""
        lifespan = model.lifespan()
        tau = model.params["tau"]
        alpha = temporal.temporal_existence(frame_times.to(tau)[:, None], tau[None, :],
                                            lifespan[None, :], sharpness)  # [F, N]
        return torch.sigmoid(model.params["opacity_logit"]) * alpha.max(dim=0).values

    @torch.no_grad()
    def dead_mask(self, model: GaussianModel, frame_times: Tensor, sharpness: float) -> Tensor:
        """bool [N]: Gaussians to recycle (invisible at every frame, or too short-lived)."""
        faint = self.visibility(model, frame_times, sharpness) <= self.min_opacity
        return faint | (model.lifespan() < self.min_lifespan)

    def source_weights(self, model: GaussianModel) -> Tensor:
        """Relocation/birth probability weights [N]: opacity, boosted along dynamic Gaussians."""
        opacity = torch.sigmoid(model.params["opacity_logit"].detach())
        return opacity * (1.0 + self.dynamic_weight * model.mask().detach())

    def _sample_sources(self, weights: Tensor, count: int, generator: torch.Generator) -> Tensor:
        if count <= 0 or float(weights.sum()) <= 0.0:
            return torch.zeros(0, dtype=torch.long, device=weights.device)
        probs = (weights / weights.sum()).cpu()
        return torch.multinomial(probs, count, replacement=True, generator=generator).to(
            weights.device)

    @torch.no_grad()
    def _relocate(self, model: GaussianModel, optimizers: ops.Optimizers, state: dict[str, Any],
                  sharpness: float) -> int:
        dead = self.dead_mask(model, state["frame_times"], sharpness)
        n_dead = int(dead.sum())
        if n_dead == 0 or n_dead == len(model):
            return 0
        dead_idx = torch.nonzero(dead).squeeze(1)
        points, times = self.geometry_candidates(model, state, sharpness,
                                                 round(n_dead * self.geometry_fraction))
        geo_idx, mcmc_idx = dead_idx[: len(points)], dead_idx[len(points):]
        if len(geo_idx):
            ops.write_rows(model, optimizers, geo_idx,
                           ops.fresh_rows(points, times, model, self.spawn))
        weights = self.source_weights(model) * (~dead)
        source = self._sample_sources(weights, len(mcmc_idx), state["generator"])
        ops.relocate(model, optimizers, mcmc_idx[: len(source)], source, state["binoms"])
        return n_dead

    @torch.no_grad()
    def _grow(self, model: GaussianModel, optimizers: ops.Optimizers, state: dict[str, Any],
              sharpness: float) -> int:
        n_add = max(0, min(self.cap_max, int(len(model) * (1 + self.growth_rate))) - len(model))
        if n_add == 0:
            return 0
        points, times = self.geometry_candidates(model, state, sharpness,
                                                 round(n_add * self.geometry_fraction))
        source = self._sample_sources(self.source_weights(model), n_add - len(points),
                                      state["generator"])
        ops.sample_add(model, optimizers, source, state["binoms"])
        if len(points):
            ops.append_rows(model, optimizers, ops.fresh_rows(points, times, model, self.spawn))
        return n_add

    @torch.no_grad()
    def geometry_candidates(self, model: GaussianModel, state: dict[str, Any], sharpness: float,
                            count: int) -> tuple[Tensor, Tensor]:
        """Up to ``count`` spawn sites: depth-residual points first, then uncovered LiDAR points.

        returns (points [M, 3], times [M]); the residual buffer is consumed.
        """
        if count <= 0:
            return state["lidar_points"][:0], state["lidar_times"][:0]
        res_pts, res_t = state["residual_points"][:count], state["residual_times"][:count]
        state["residual_points"] = state["residual_points"][:0]
        state["residual_times"] = state["residual_times"][:0]
        lidar, lidar_t = self._lidar_sample(state)
        uncovered = self._uncovered(model, lidar, lidar_t, sharpness)
        points = torch.cat([res_pts, lidar[uncovered]])[:count]
        times = torch.cat([res_t, lidar_t[uncovered]])[:count]
        return points, times

    def _lidar_sample(self, state: dict[str, Any]) -> tuple[Tensor, Tensor]:
        """Up to geometry_samples LiDAR points [M, 3] (with times [M]) of geometry_frames frames."""
        lidar, lidar_t = state["lidar_points"], state["lidar_times"]
        if len(lidar) == 0:
            return lidar, lidar_t
        generator = state["generator"]
        frame_times = state["lidar_frame_times"]
        chosen = frame_times[torch.randperm(len(frame_times), generator=generator)[
            : self.geometry_frames].to(frame_times.device)]
        candidates = torch.nonzero(torch.isin(lidar_t, chosen.to(lidar_t))).squeeze(1)
        if len(candidates) == 0:
            return lidar[:0], lidar_t[:0]
        pick = torch.randint(len(candidates), (self.geometry_samples,), generator=generator)
        index = torch.unique(candidates[pick.to(candidates.device)])
        return lidar[index], lidar_t[index]

    @torch.no_grad()
    def _uncovered(self, model: GaussianModel, points: Tensor, times: Tensor, sharpness: float
                   ) -> Tensor:
        """bool [M]: points [M, 3] at times [M] with no live Gaussian within coverage_radius."""
        out = torch.ones(len(points), dtype=torch.bool, device=points.device)
        for t in torch.unique(times):
            at_t = times == t
            ev = model.evaluate(float(t), sharpness)
            live = ev.means[ev.opacities > self.min_opacity]
            if len(live):
                nearest = torch.cdist(points[at_t], live).min(dim=1).values
                out[at_t] = nearest > self.coverage_radius
        return out

    @torch.no_grad()
    def _explore(self, model: GaussianModel, optimizers: ops.Optimizers,
                 state: dict[str, Any]) -> None:
        index = torch.nonzero(model.mask() > self.explore_min_mask).squeeze(1)
        if index.numel():
            noise = torch.randn(index.numel(), generator=state["generator"]).to(index.device)
            new_tau = (model.params["tau"][index] + self.explore_std * noise).clamp(0.0, 1.0)
            ops.explore(model, optimizers, index, new_tau)

    @torch.no_grad()
    def _clone(self, model: GaussianModel, optimizers: ops.Optimizers,
               state: dict[str, Any]) -> None:
        eligible = (model.mask() > self.explore_min_mask) & \
            (model.lifespan() > self.clone_min_lifespan)
        index = torch.nonzero(eligible).squeeze(1)
        room = (self.cap_max - len(model)) // max(self.clone_segments - 1, 1)
        count = min(int(index.numel() * self.clone_fraction + 0.5), room)
        if count > 0:
            pick = torch.randperm(index.numel(), generator=state["generator"])[:count]
            ops.clone_in_time(model, optimizers, index[pick.to(index.device)],
                              self.clone_segments, self.min_lifespan)
