"""The compositing rules shared by all backends (gsplat 1.5's constants) and the CPU speed knobs."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class RenderRules:
    """What a Gaussian contributes where; identical for the torch and gsplat backends."""

    eps2d: float = 0.3  # px² added to the 2D covariance diagonal (gsplat's anti-aliasing dilation)
    radius_sigmas: float = 3.33  # reported radius = ceil(this * sqrt(largest 2D eigenvalue))
    alpha_min: float = 1.0 / 255.0  # a Gaussian with alpha below this skips the pixel
    alpha_max: float = 0.999  # alpha = min(alpha_max, opacity * exp(-sigma))
    transmittance_min: float = 1e-4  # a pixel stops before the Gaussian taking T to <= this
    fov_clamp: float = 0.3  # Jacobian evaluated at means clamped to 1.3x the half field of view
    depth_alpha_floor: float = 1e-10  # expected depth = accumulated depth / max(alpha, this)

    @property
    def log_transmittance_min(self) -> float:
        """log of transmittance_min: the compositor sums log(1 - alpha) instead of multiplying."""
        return math.log(self.transmittance_min)


GSPLAT_RULES = RenderRules()


@dataclass(frozen=True)
class TileConfig:
    """How the torch backend splits the work; changes speed and memory, never the image."""

    tile_size: int = 8  # square tiles of tile_size² pixels (8 is faster than 16 on CPU)
    chunk: int = 32  # Gaussians per tile composited per step, front to back, before a tile may stop
    bound_margin: float = 1.001  # tile bounds widened by this factor: rounding never drops a pixel
    bound_margin_px: float = 1e-3  # ... and by this many pixels
    first_slab: int = 2048  # Gaussians binned in the first depth slab; later slabs double in size


DEFAULT_TILES = TileConfig()
