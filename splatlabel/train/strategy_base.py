"""The density-control interface the trainer calls: a ``Strategy`` with four hooks.

The design of gsplat's strategies (``gsplat.strategy.Strategy``): a dataclass holding only its
settings, a state dict the trainer keeps between steps, and two step hooks. Per step the trainer
calls ``step_pre_backward`` before rendering and ``loss.backward()``, then ``step_post_backward``
after ``optimizer.step()``, each with an ``info`` dict:

* ``info["sharpness"]`` (float): the temporal sharpness k of this step's render, in both hooks;
* ``info["residuals"]`` (Tensor [M, 3], world, detached): LiDAR points of the step's view where
  the rendered depth disagrees with the LiDAR, only in ``step_post_backward``;
* ``info["residual_times"]`` (Tensor [M]): the normalised time of each of those points.

The model and the optimisers follow the layout ``splatlabel.train.ops`` relies on: one Adam per
parameter group of ``model.params``, each with one param group holding that group's tensor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from splatlabel.errors import ConfigError
from splatlabel.model.params import GaussianModel
from splatlabel.train.ops import Optimizers

# Checkpoint keys of a strategy's saved state: "strategy_" + each key of ``checkpoint_state``.
CHECKPOINT_PREFIX = "strategy_"


@dataclass
class Strategy:
    """Base of the density-control strategies: the hooks the trainer calls, doing nothing."""

    def check_sanity(self, model: GaussianModel, optimizers: Optimizers) -> None:
        """Raise ConfigError unless the optimisers have the layout the strategy's ops assume.

        model: the chunk's Gaussians (``model.params``: one [N, ...] tensor per group);
        optimizers: group name -> its optimiser. Every trainable group must have exactly one
        optimiser, with one param group holding exactly that group's tensor.
        """
        trainable = {key for key, param in model.params.items() if param.requires_grad}
        if trainable != set(optimizers):
            raise ConfigError(f"trainable groups {sorted(trainable)} and optimisers "
                              f"{sorted(optimizers)} must have the same names")
        for key, optimizer in optimizers.items():
            groups = optimizer.param_groups
            if len(groups) != 1 or len(groups[0]["params"]) != 1 or \
                    groups[0]["params"][0] is not model.params[key]:
                raise ConfigError(f"the optimiser of {key!r} must have one param group holding "
                                  f"model.params[{key!r}] alone")

    def initialize_state(self, frame_times: Tensor, lidar_points: Tensor, lidar_times: Tensor,
                         seed: int = 0) -> dict[str, Any]:
        """The running state the trainer keeps for this strategy across steps.

        frame_times: [F] normalised times of the chunk's frames; lidar_points: [P, 3] world
        points of every sweep; lidar_times: [P] normalised time of each point's sweep;
        seed: seeds the strategy's own random draws (same seed, same model).
        """
        return {}

    def step_pre_backward(self, model: GaussianModel, optimizers: Optimizers,
                          state: dict[str, Any], step: int, info: dict[str, Any]) -> None:
        """Called before the step's render and ``loss.backward()``.

        state: what ``initialize_state`` returned, updated in place; step: the step index
        (0-based); info: ``{"sharpness": k}`` (see the module docstring).
        """

    def step_post_backward(self, model: GaussianModel, optimizers: Optimizers,
                           state: dict[str, Any], step: int, info: dict[str, Any],
                           lr: float) -> None:
        """Called after ``optimizer.step()``: the place to change the Gaussians.

        state, step: as in ``step_pre_backward``; info: sharpness and the step's depth
        residuals (see the module docstring); lr: this step's learning rate of the means.
        """

    def checkpoint_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """What of ``state`` a checkpoint keeps (CPU tensors and plain values; the rest is
        rebuilt by ``initialize_state`` on resume). Empty: nothing."""
        return {}

    def restore_state(self, state: dict[str, Any], saved: dict[str, Any],
                      device: torch.device) -> None:
        """Put ``saved`` (what ``checkpoint_state`` returned) back into a fresh ``state``, its
        tensors on ``device``."""
