"""GaussianModel: the torch parameters of one chunk's 4D Gaussians and their evaluation at a time.

Parameter groups (``GaussianModel.params``, one row per Gaussian):

| key | shape | meaning |
|---|---|---|
| ``means`` | [N, 3] | base (reference) position in world metres, at time τ |
| ``log_scales`` | [N, 3] | log of the standard deviations along the local axes |
| ``quats`` | [N, 4] | rotation (w, x, y, z), normalised on use |
| ``opacity_logit`` | [N] | logit of the base spatial opacity |
| ``sh`` | [N, (d+1)², 3] | colour as spherical-harmonic coefficients of degree d |
| ``sem_logits`` | [N, K] | semantic logits over the K distilled classes |
| ``tau`` | [N] | temporal centre τ in [0, 1] (kept there by ``clamp_``) |
| ``log_lifespan`` | [N] | log of the base lifespan L_base |
| ``mask_logit`` | [N] | logit of the gated deformation mask M |
| ``traj`` | [N, B, 3] | dual deformation kernel coefficients (see ``temporal``) |
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from splatlabel.classes import NUM_CLASSES
from splatlabel.errors import ConfigError
from splatlabel.model import temporal
from splatlabel.model.state import GaussianFrameState
from splatlabel.utils.configtree import DERIVED, require

# Zeroth and first order real spherical-harmonic constants (the 3DGS convention).
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
MAX_SH_DEGREE = 1

# Where a ModelConfig sits in a job's tree (`pipeline.job_tree.JobConfig.train.model`): its checks
# run when it is built, and their errors name the fields' paths from there.
MODEL_PATH = "train.model"

PARAM_KEYS = ("means", "log_scales", "quats", "opacity_logit", "sh", "sem_logits", "tau",
              "log_lifespan", "mask_logit", "traj")


@dataclass
class ModelConfig:
    """Shape and temporal behaviour of the Gaussians (stored with the model)."""

    sh_degree: int = 0
    """Colour SH degree (0 = view-independent RGB; at most MAX_SH_DEGREE)."""
    poly_degree: int = 2
    """Polynomial degree P of the dual deformation kernel."""
    fourier_degree: int = 2
    """Fourier degree F of the dual deformation kernel."""
    num_classes: int = NUM_CLASSES
    """K semantic classes distilled."""
    # training sets the next three from its ablation switches and sharpness schedule
    # (TrainConfig.model_config), so a training config does not list them
    gated_mask: bool = field(default=True, metadata={DERIVED: "train.ablation.no_gated_mask"})
    """False = ablation "no_gated_mask": deformation applies to all."""
    coupled_lifespan: bool = field(default=True,
                                   metadata={DERIVED: "train.ablation.no_coupled_lifespan"})
    """False = ablation "no_coupled_lifespan": L_eff = L_base."""
    sharpness: float = field(default=20.0, metadata={DERIVED: "train.sharpness.k_end"})
    """Existence sharpness k used by state_at (the trainer's final k)."""

    def __post_init__(self) -> None:
        self.validate(MODEL_PATH)

    def validate(self, where: str) -> None:
        """Raise ConfigError on degrees or a class count no model can have, naming the field's
        path."""
        require(0 <= self.sh_degree <= MAX_SH_DEGREE, where, "sh_degree",
                f"must be in 0..{MAX_SH_DEGREE}", self.sh_degree)
        for name in ("poly_degree", "fourier_degree"):
            require(getattr(self, name) >= 0, where, name, "must be >= 0", getattr(self, name))
        require(self.num_classes >= 1, where, "num_classes", "must be >= 1", self.num_classes)

    @property
    def basis_size(self) -> int:
        return temporal.basis_size(self.poly_degree, self.fourier_degree)

    @property
    def sh_coeffs(self) -> int:
        return (self.sh_degree + 1) ** 2


def param_shapes(config: ModelConfig) -> dict[str, tuple[int, ...]]:
    """Per-row shape of every parameter group."""
    return {"means": (3,), "log_scales": (3,), "quats": (4,), "opacity_logit": (),
            "sh": (config.sh_coeffs, 3), "sem_logits": (config.num_classes,), "tau": (),
            "log_lifespan": (), "mask_logit": (), "traj": (config.basis_size, 3)}


def rgb_to_sh0(rgb: Tensor) -> Tensor:
    """DC SH coefficient of an RGB colour in [0, 1]; rgb [N, 3] -> [N, 3]."""
    return (rgb - 0.5) / SH_C0


def sh_to_rgb(sh: Tensor, view_dirs: Tensor | None, degree: int) -> Tensor:
    """Colour of each Gaussian; sh [N, (d+1)², 3], view_dirs [N, 3] unit (or None), -> [N, 3]."""
    rgb = 0.5 + SH_C0 * sh[:, 0]
    if degree >= 1 and view_dirs is not None:
        x, y, z = view_dirs[:, 0:1], view_dirs[:, 1:2], view_dirs[:, 2:3]
        rgb = rgb + SH_C1 * (-y * sh[:, 1] + z * sh[:, 2] - x * sh[:, 3])
    return rgb.clamp_min(0.0)


@dataclass
class GaussianEval:
    """Differentiable Gaussians at one time (torch tensors, on the model's device)."""

    means: Tensor  # [N, 3] world positions at t
    quats: Tensor  # [N, 4] normalised (w, x, y, z)
    scales: Tensor  # [N, 3] linear scales
    base_opacity: Tensor  # [N] sigmoid(opacity_logit)
    existence: Tensor  # [N] temporal existence α_t
    opacities: Tensor  # [N] base_opacity · existence
    mask: Tensor  # [N] deformation mask actually applied (ones under no_gated_mask)
    lifespan: Tensor  # [N] effective lifespan L_eff


@dataclass
class GaussianModel:
    """The 4D Gaussians of one chunk: parameters, config and chunk metadata."""

    params: torch.nn.ParameterDict  # the groups of PARAM_KEYS, see the module docstring
    config: ModelConfig = field(default_factory=ModelConfig)
    meta: dict[str, Any] = field(default_factory=dict)  # chunk metadata (JSON-serialisable)

    @classmethod
    def from_tensors(cls, tensors: dict[str, Tensor], config: ModelConfig,
                     meta: dict[str, Any] | None = None) -> GaussianModel:
        """Wrap tensors (one per PARAM_KEYS entry, rows = Gaussians) as trainable parameters."""
        shapes = param_shapes(config)
        missing = set(PARAM_KEYS) - set(tensors)
        if missing:
            raise ConfigError(f"GaussianModel: missing parameter groups {sorted(missing)}")
        n = tensors["means"].shape[0]
        for key in PARAM_KEYS:
            if tuple(tensors[key].shape) != (n, *shapes[key]):
                raise ConfigError(f"GaussianModel: {key} has shape {tuple(tensors[key].shape)}, "
                                  f"expected {(n, *shapes[key])}")
        params = torch.nn.ParameterDict(
            {k: torch.nn.Parameter(tensors[k].detach().float().clone()) for k in PARAM_KEYS})
        return cls(params, config, dict(meta or {}))

    def __len__(self) -> int:
        return int(self.params["means"].shape[0])

    @property
    def device(self) -> torch.device:
        return self.params["means"].device

    def to(self, device: torch.device | str) -> GaussianModel:
        self.params = self.params.to(device)
        return self

    def mask(self) -> Tensor:
        """Deformation mask M as applied: sigmoid(logit), or ones under ``no_gated_mask``; [N]."""
        if not self.config.gated_mask:
            return torch.ones_like(self.params["mask_logit"])
        return temporal.deformation_mask(self.params["mask_logit"])

    def lifespan(self, mask: Tensor | None = None) -> Tensor:
        """Effective lifespan L_eff [N]; mask [N] (default: the current motion mask)."""
        mask = self.mask() if mask is None else mask
        return temporal.effective_lifespan(mask, torch.exp(self.params["log_lifespan"]),
                                           self.config.coupled_lifespan)

    def positions(self, t: Tensor | float, mask: Tensor | None = None) -> Tensor:
        """World positions at t [N, 3]; mask [N] (default: the current motion mask)."""
        p, cfg = self.params, self.config
        mask = self.mask() if mask is None else mask
        return temporal.position_at(p["means"], p["traj"], mask, p["tau"], t, cfg.poly_degree,
                                    cfg.fourier_degree)

    def evaluate(self, t: float, sharpness: float | None = None) -> GaussianEval:
        """All geometric quantities at normalised time t, differentiable."""
        p = self.params
        k = self.config.sharpness if sharpness is None else sharpness
        mask = self.mask()
        lifespan = self.lifespan(mask)
        existence = temporal.temporal_existence(t, p["tau"], lifespan, k)
        base_opacity = torch.sigmoid(p["opacity_logit"])
        quats = torch.nn.functional.normalize(p["quats"], dim=-1)
        return GaussianEval(self.positions(t, mask), quats, torch.exp(p["log_scales"]),
                            base_opacity, existence, base_opacity * existence, mask, lifespan)

    def colors(self, means: Tensor, camera_center: Tensor | None) -> Tensor:
        """RGB [N, 3] of means [N, 3] seen from camera_center [3] (view direction only matters
        for degree ≥ 1)."""
        dirs = None
        if self.config.sh_degree >= 1 and camera_center is not None:
            dirs = torch.nn.functional.normalize(means - camera_center, dim=-1)
        return sh_to_rgb(self.params["sh"], dirs, self.config.sh_degree)

    @torch.no_grad()
    def clamp_(self) -> None:
        """Keep τ in [0, 1] (after each optimiser step), compensating the base so that every
        trajectory is unchanged."""
        p, cfg = self.params, self.config
        clamped = p["tau"].clamp(0.0, 1.0)
        moved = clamped != p["tau"]
        if bool(moved.any()):
            p["means"][moved] = temporal.explore_tau(
                p["means"][moved], p["traj"][moved], self.mask()[moved], p["tau"][moved],
                clamped[moved], cfg.poly_degree, cfg.fourier_degree)
            p["tau"].copy_(clamped)

    @torch.no_grad()
    def state_at(self, t: float) -> GaussianFrameState:
        """The Gaussians at normalised chunk time t as numpy float32 arrays (extraction's input)."""
        ev = self.evaluate(t)

        def arr(x: Tensor) -> np.ndarray:
            return x.detach().float().cpu().numpy().astype(np.float32, copy=False)

        probs = torch.softmax(self.params["sem_logits"], dim=-1)
        return GaussianFrameState(float(t), arr(ev.means), arr(ev.quats), arr(ev.scales),
                                  arr(ev.opacities), arr(ev.existence), arr(probs), arr(ev.mask))

    def save_parquet(self, path: str | Path) -> Path:
        from splatlabel.model.io import save_parquet
        return save_parquet(self, path)

    @classmethod
    def load_parquet(cls, path: str | Path, device: torch.device | str = "cpu") -> GaussianModel:
        from splatlabel.model.io import load_parquet
        return load_parquet(path, device=device)

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)
