"""Parity of our CUDA path with gsplat's kernels (skipped without a CUDA GPU and gsplat).

Our MCMC relocation correction against gsplat's ``compute_relocation``; our torch tile backend
against gsplat's rasterizer at the trainer's size (the paper-scale preset's image, colour + 19
semantic channels) and on the CPU renderer tests' scenes (tests/test_render.py), values and
gradients. The training-size scene and the render pass are benchmarks/render_scene.py's, which
benchmarks/gpu_check.py's `render_speed` step times; it runs these tests with ``pytest -m cuda``.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from splatlabel.render import RenderRules
from splatlabel.train.ops import binomial_table, relocation_correction
from splatlabel.train.strategy import MAX_COPIES
from splatlabel.utils.device import default_device

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from render_scene import (  # noqa: E402  (benchmarks/render_scene.py)
    TRAINING_SIZE,
    render_and_grads,
    squared_loss,
    training_scene,
)

pytestmark = [
    pytest.mark.cuda,
    pytest.mark.skipif(importlib.util.find_spec("gsplat") is None, reason="needs gsplat"),
]
RELOCATION_COUNT = 100_000  # Gaussians of the relocation batch
RELOCATION_MAX_COUNT = 8  # copies per source (float32 series stay exact this far)
RELOCATION_TOLERANCE = {"opacity": 1e-4, "scales": 1e-3}  # max relative error, ours vs gsplat
IMAGE_TOL = 1e-3  # per value, except rare float32 flips of which Gaussian first takes T < 1e-4
IMAGE_FLIP_SHARE = 1e-3  # ...that may touch at most this share of the values
IMAGE_FLIP_MAX = 0.05  # ...and move a value at most this much (alpha · T before the flip)
GRAD_REL_TOL = 1e-2  # |ours - gsplat| / |gsplat| per parameter's gradient
COVERED_ALPHA = 0.5  # depths are compared where our alpha exceeds this


@pytest.fixture
def device() -> torch.device:
    """The CUDA device gsplat runs on; the test is skipped without one."""
    device = default_device()
    if device.type != "cuda":
        pytest.skip("needs a CUDA GPU")
    return device


def assert_images_close(ours: torch.Tensor, theirs: torch.Tensor) -> None:
    """Within IMAGE_TOL except rare float32 flips (IMAGE_FLIP_SHARE, IMAGE_FLIP_MAX)."""
    diff = (ours - theirs).abs()
    if diff.numel() == 0:
        return
    assert (diff > IMAGE_TOL).double().mean() <= IMAGE_FLIP_SHARE, float(diff.max())
    assert diff.max() <= IMAGE_FLIP_MAX, float(diff.max())


def assert_renders_agree(ours: tuple, theirs: tuple) -> None:
    """(features, alpha, depth, gradients) of two backends: images within the flip bounds (depth
    relative, where we are opaque), every gradient within GRAD_REL_TOL."""
    assert_images_close(ours[0], theirs[0])
    assert_images_close(ours[1], theirs[1])
    covered = ours[1] > COVERED_ALPHA
    assert_images_close(theirs[2][covered] / ours[2][covered], torch.ones_like(ours[2][covered]))
    for name, mine in ours[3].items():
        reference = theirs[3][name]
        assert (mine - reference).norm() <= GRAD_REL_TOL * reference.norm().clamp_min(1e-12), name


def seeded_linear_loss(seed: int) -> Callable:
    """A seeded random linear functional of features and alpha, plus the accumulated depth
    (alpha * depth: smooth where alpha -> 0, unlike the expected depth)."""
    def loss(out) -> torch.Tensor:
        g = torch.Generator().manual_seed(seed)
        weights = [torch.randn(x.shape, generator=g).to(x) for x in (out.features, out.alpha)]
        return ((out.features * weights[0]).sum() + (out.alpha * weights[1]).sum()
                + 0.01 * (out.alpha * out.depth).sum())
    return loss


def test_relocation_correction_matches_gsplat_kernel(device):
    from gsplat.relocation import compute_relocation

    g = torch.Generator().manual_seed(0)
    opacity = (torch.rand(RELOCATION_COUNT, generator=g) * 0.98 + 0.01).to(device)
    scales = (torch.rand(RELOCATION_COUNT, 3, generator=g) * 0.5 + 0.01).to(device)
    counts = torch.randint(1, RELOCATION_MAX_COUNT + 1, (RELOCATION_COUNT,), generator=g)
    binoms = binomial_table(MAX_COPIES).to(device)
    ours = relocation_correction(opacity, scales, counts.to(device), binoms)
    # gsplat clamps the counts in place: give it a copy
    theirs = compute_relocation(opacity, scales, counts.to(device, torch.int32).clone(), binoms)
    for name, mine, reference in zip(("opacity", "scales"), ours, theirs, strict=True):
        relative = (mine.double() - reference.double()).abs() / reference.double().abs().clamp_min(
            1e-12)
        assert float(relative.max()) <= RELOCATION_TOLERANCE[name], name


def test_torch_backend_matches_gsplat_at_training_size(device):
    leaves, K, viewmat = training_scene(device)
    ours = render_and_grads(leaves, K, viewmat, *TRAINING_SIZE, "torch", squared_loss)
    theirs = render_and_grads(leaves, K, viewmat, *TRAINING_SIZE, "gsplat", squared_loss)
    assert_renders_agree(ours, theirs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gsplat_matches_torch_backend_on_cpu_renderer_scenes(device, seed):
    """tests/test_render.py's random_scene (partial tiles, an opaque cluster, Gaussians behind
    the camera and at the near plane, off-screen and huge ones) in float32 on the GPU."""
    from test_render import HEIGHT, WIDTH, random_scene  # tests/ is on sys.path (rootdir)

    from splatlabel.render.gsplat_backend import installed_max_alpha

    scene, K, viewmat = random_scene(seed)
    leaves = {k: v.float().to(device).requires_grad_(True) for k, v in scene.items()}
    K, viewmat = K.float().to(device), viewmat.float().to(device)
    rules = RenderRules(alpha_max=installed_max_alpha())
    loss = seeded_linear_loss(seed)
    ours = render_and_grads(leaves, K, viewmat, WIDTH, HEIGHT, "torch", loss, rules)
    theirs = render_and_grads(leaves, K, viewmat, WIDTH, HEIGHT, "gsplat", loss, rules)
    assert_renders_agree(ours, theirs)
