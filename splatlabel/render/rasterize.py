"""`rasterize`: one entry point for the native CPU, pure-torch and gsplat backends."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from splatlabel.errors import ConfigError
from splatlabel.render import native
from splatlabel.render.autograd import composite_autograd, composite_custom
from splatlabel.render.native_project import project_native
from splatlabel.render.projection import Projection, project_gaussians
from splatlabel.render.rules import DEFAULT_TILES, GSPLAT_RULES, RenderRules, TileConfig
from splatlabel.render.tiles import TileLayout, depth_order

BACKENDS = ("auto", "native", "torch", "torch-autograd", "gsplat")


@dataclass
class RenderOutput:
    """One rendered view. Call `means2d.retain_grad()` before backward to get the 2D mean gradient
    that densification uses (gsplat's convention); `means2d.grad` is then [N, 2]."""

    features: Tensor  # [H, W, D] composited features
    alpha: Tensor  # [H, W] accumulated opacity 1 - T
    depth: Tensor  # [H, W] expected camera z = sum(w z) / alpha, 0 where alpha is 0
    means2d: Tensor  # [N, 2] projected centres (pixels), in the autograd graph
    radii: Tensor  # [N] int32 screen radius in pixels, 0 where culled
    visible: Tensor  # [N] bool (radii > 0)
    means2d_source: Tensor | None = None  # [..., N, 2] the tensor gsplat differentiates (else None)

    def retain_means2d_grad(self) -> None:
        """Call before backward so that `means2d_grad()` works afterwards."""
        source = self.means2d if self.means2d_source is None else self.means2d_source
        if source.requires_grad:
            source.retain_grad()

    def means2d_grad(self) -> Tensor | None:
        """[N, 2] dL/d means2d of the last backward (None if not retained or no gradient)."""
        source = self.means2d if self.means2d_source is None else self.means2d_source
        return None if source.grad is None else source.grad.reshape(-1, 2)


def tiles_to_image(tiles: Tensor, layout: TileLayout) -> Tensor:
    """[T, P, *rest] tile-major values -> [H, W, *rest] image (border tiles cropped)."""
    tiles_x, tiles_y, ts = layout.tiles_x, layout.tiles_y, layout.tile_size
    width, height = layout.width, layout.height
    rest = tiles.shape[2:]
    grid = tiles.reshape((tiles_y, tiles_x, ts, ts) + rest).transpose(1, 2)
    return grid.reshape((tiles_y * ts, tiles_x * ts) + rest)[:height, :width]


def _check_inputs(means, quats, scales, opacities, features, viewmat, K) -> None:
    n = means.shape[0]
    expected = {"means": (means, (n, 3)), "quats": (quats, (n, 4)), "scales": (scales, (n, 3)),
                "opacities": (opacities, (n,)), "viewmat": (viewmat, (4, 4)), "K": (K, (3, 3))}
    for name, (tensor, shape) in expected.items():
        if tuple(tensor.shape) != shape:
            raise ConfigError(f"rasterize: {name} has shape {tuple(tensor.shape)}, "
                              f"expected {shape}")
    if features.ndim != 2 or features.shape[0] != n:
        raise ConfigError(f"rasterize: features has shape {tuple(features.shape)}, "
                          f"expected ({n}, D)")
    kinds = {(t.dtype, t.device) for t in (means, quats, scales, opacities, features)}
    if len(kinds) > 1:
        raise ConfigError(f"rasterize: Gaussian tensors mix dtypes/devices "
                          f"{sorted(map(str, kinds))}")


def _check_size(width: int, height: int) -> None:
    if width < 1 or height < 1:
        raise ConfigError(f"rasterize: image size must be positive, got {width}x{height}")


def rasterize(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] (w, x, y, z), need not be normalised
    scales: Tensor,  # [N, 3] linear
    opacities: Tensor,  # [N] post-activation
    features: Tensor,  # [N, D], D may be 0 (depth/alpha only)
    viewmat: Tensor,  # [4, 4] world -> camera, OpenCV axes
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    *,
    backend: str = "auto",
    near: float = 0.01,
    far: float = 1e10,
    rules: RenderRules = GSPLAT_RULES,
    tiles: TileConfig = DEFAULT_TILES,
) -> RenderOutput:
    """Render features, alpha and expected depth of 3D Gaussians with gsplat's rules.

    Differentiable w.r.t. means, quats, scales, opacities and features. Pixel (row i, column j)
    has its centre at (j + 0.5, i + 0.5) in K's image coordinates (gsplat's convention; see
    camera.opencv_to_pixel_corner_K). Gaussians with camera z outside [near, far] are culled.
    backend: "auto" (gsplat when the tensors are on CUDA and gsplat is installed; on CPU the
    native extension where it builds, else pure torch; $SPLATLABEL_NATIVE_RENDER decides, see
    render/native.py), "native" (the C++ CPU extension, an error if it cannot be built),
    "torch" (tile compositor, recomputing backward), "torch-autograd" (same, plain autograd:
    more memory), "gsplat".
    """
    if backend not in BACKENDS:
        raise ConfigError(f"rasterize: unknown backend {backend!r}, expected one of {BACKENDS}")
    _check_inputs(means, quats, scales, opacities, features, viewmat, K)
    _check_size(width, height)
    viewmat, K = viewmat.to(means), K.to(means)  # camera matrices follow the Gaussians' dtype
    backend, module = _resolve_backend(backend, means.device)
    if backend == "gsplat":
        from splatlabel.render.gsplat_backend import rasterize_gsplat

        return rasterize_gsplat(means, quats, scales, opacities, features, viewmat, K, width,
                                height, near=near, far=far, rules=rules)
    return _rasterize_tiles(means, quats, scales, opacities, features, viewmat, K, width, height,
                            near, far, rules, tiles, backend, module)


def _resolve_backend(backend: str, device: torch.device):
    """(backend, extension module for "native" else None) with "auto" decided."""
    if backend == "auto":
        from splatlabel.render.gsplat_backend import gsplat_usable

        if gsplat_usable(device):
            return "gsplat", None
        module = native.auto_native() if device.type == "cpu" else None
        return ("native", module) if module is not None else ("torch", None)
    if backend == "native":
        if device.type != "cpu":
            raise ConfigError(f"rasterize: backend 'native' renders CPU tensors, got {device}")
        return backend, native.native_module(required=True)
    return backend, None


def _project_precise(means, quats, scales, opacities, viewmat, K, width, height, near, far,
                     rules) -> Projection:
    """project_gaussians in float64, results in the inputs' dtype (shapes as in rasterize).

    The 2D covariance of a long thin Gaussian cancels almost completely, so float32 renders
    a needle visibly off; the cost is O(N).
    """
    if means.dtype == torch.float64:
        return project_gaussians(means, quats, scales, opacities, viewmat, K, width, height,
                                 near, far, rules)
    exact = [t.double() for t in (means, quats, scales, opacities, viewmat, K)]
    proj = project_gaussians(*exact, width, height, near, far, rules)
    dtype = means.dtype
    return Projection(proj.means2d.to(dtype), proj.conics.to(dtype), proj.covars2d.to(dtype),
                      proj.depths.to(dtype), proj.radii, proj.visible)


def _project(means, quats, scales, opacities, viewmat, K, width, height, near, far, rules,
             module) -> Projection:
    """The native extension's projection where it applies (module given), else pure torch's."""
    if module is not None:
        proj = project_native(means, quats, scales, opacities, viewmat, K, width, height, near,
                              far, rules, module)
        if proj is not None:
            return proj
    return _project_precise(means, quats, scales, opacities, viewmat, K, width, height, near,
                            far, rules)


def _rasterize_tiles(means, quats, scales, opacities, features, viewmat, K, width, height,
                     near, far, rules, tiles, backend: str, module) -> RenderOutput:
    proj = _project(means, quats, scales, opacities, viewmat, K, width, height, near, far, rules,
                    module)
    layout = TileLayout.for_image(width, height, tiles.tile_size)
    order = depth_order(proj.means2d.detach(), proj.covars2d.detach(), opacities.detach(),
                        proj.depths.detach(), proj.visible, layout, rules, tiles)
    # depth rides along as one more channel, as in gsplat's "RGB+ED"
    colors = torch.cat([features, proj.depths[:, None]], dim=1)
    if backend == "native":
        image, alpha = native.composite_native(proj.means2d, proj.conics, opacities, colors, order,
                                               rules, tiles.tile_size, width, height, module)
    else:
        composite = composite_custom if backend == "torch" else composite_autograd
        tile_colors, tile_alpha = composite(proj.means2d, proj.conics, opacities, colors, order,
                                            rules, tiles)
        image = tiles_to_image(tile_colors, layout)
        alpha = tiles_to_image(tile_alpha, layout)
    depth = image[..., -1] / alpha.clamp_min(rules.depth_alpha_floor)
    return RenderOutput(image[..., :-1], alpha, depth, proj.means2d, proj.radii, proj.visible)
