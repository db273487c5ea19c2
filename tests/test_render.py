"""The torch renderer against the float64 brute-force reference (tests/render_reference.py)."""

from __future__ import annotations

import math

import pytest
import torch
from render_reference import reference_render  # tests/ is on sys.path (conftest rootdir)

from splatlabel.errors import ConfigError
from splatlabel.render import GSPLAT_RULES, TileConfig, rasterize
from splatlabel.render.autograd import CompositeTiles
from splatlabel.render.projection import project_gaussians
from splatlabel.render.tiles import TileLayout, depth_order

WIDTH, HEIGHT = 37, 29  # not multiples of the tile size: border tiles are partial
# several steps per tile, stops inside a step, several depth slabs
SMALL_CHUNKS = TileConfig(tile_size=8, chunk=4, first_slab=5)
PARAMS = ("means", "quats", "scales", "opacities", "features")


def camera(dtype=torch.float64):
    """K [3, 3] and a world->camera viewmat [4, 4] (rotated and shifted, not the identity)."""
    K = torch.tensor([[40.0, 0, 18.0], [0, 42.0, 15.0], [0, 0, 1]], dtype=dtype)
    angle = 0.2
    rot = torch.tensor([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                        [-math.sin(angle), 0, math.cos(angle)]], dtype=dtype)
    viewmat = torch.eye(4, dtype=dtype)
    viewmat[:3, :3] = rot
    viewmat[:3, 3] = torch.tensor([0.1, -0.2, 0.5], dtype=dtype)
    return K, viewmat


def random_scene(seed: int, n: int = 40, d: int = 3, dtype=torch.float64):
    """Gaussians in camera space mapped back to world: a dense opaque cluster (saturated pixels,
    early stops), some behind the camera or at the near plane, some off-screen, a few huge."""
    g = torch.Generator().manual_seed(seed)
    K, viewmat = camera(dtype)
    cam = torch.rand(n, 3, generator=g, dtype=dtype) * torch.tensor([6.0, 5.0, 8.0], dtype=dtype)
    cam = cam - torch.tensor([3.0, 2.5, 0.0], dtype=dtype)
    cam[:, 2] += 1.0
    cam[: n // 4, :2] *= 0.08  # the cluster
    cam[n // 4: n // 4 + 3, 2] = torch.tensor([-1.0, -0.2, 0.005], dtype=dtype)  # behind / at near
    cam[n // 4 + 3: n // 4 + 6, 0] = torch.tensor([-9.0, 8.0, 30.0], dtype=dtype)  # off-screen
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.3 + 0.02
    scales[-2:] = torch.rand(2, 3, generator=g, dtype=dtype) * 3 + 2  # huge
    cam[-2:, 0] = torch.tensor([-4.0, 5.0], dtype=dtype)  # huge ones at the sides
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.6 + 0.4
    opac[: n // 4] = 0.999  # clamped alpha
    opac[-2:] = 0.3
    scales[: n // 4] += 0.2
    opac[-6] = 0.5 / 255  # never visible
    world = (cam - viewmat[:3, 3]) @ viewmat[:3, :3]
    scene = {"means": world, "quats": torch.randn(n, 4, generator=g, dtype=dtype) * 2,
             "scales": scales, "opacities": opac,
             "features": torch.randn(n, d, generator=g, dtype=dtype)}
    return scene, K, viewmat


def render(scene, K, viewmat, backend="torch", tiles=SMALL_CHUNKS):
    return rasterize(scene["means"], scene["quats"], scene["scales"], scene["opacities"],
                     scene["features"], viewmat, K, WIDTH, HEIGHT, backend=backend, tiles=tiles)


def leaf_scene(scene):
    return {k: v.clone().requires_grad_(True) for k, v in scene.items()}


def weighted_loss(images, seed: int):
    """A random linear functional of features, alpha and depth (so every output gets a gradient)."""
    g = torch.Generator().manual_seed(seed)
    feats, alpha, depth = images
    wf = torch.randn(feats.shape, generator=g, dtype=feats.dtype)
    wa = torch.randn(alpha.shape, generator=g, dtype=alpha.dtype)
    wd = torch.randn(depth.shape, generator=g, dtype=depth.dtype)
    return (feats * wf).sum() + (alpha * wa).sum() + 0.1 * (depth * wd).sum()


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("backend", ["torch", "torch-autograd"])
def test_images_match_reference(seed, backend):
    scene, K, viewmat = random_scene(seed)
    out = render(scene, K, viewmat, backend)
    ref = reference_render(*scene.values(), viewmat, K, WIDTH, HEIGHT)
    assert out.features.shape == (HEIGHT, WIDTH, 3)
    assert (ref["alpha"] > 1 - 2e-4).sum() >= 10  # pixels stopped by the transmittance rule
    for name in ("features", "alpha", "depth"):
        assert (getattr(out, name) - ref[name]).abs().max() <= 1e-6, name


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("backend", ["torch", "torch-autograd"])
def test_gradients_match_reference(seed, backend):
    scene, K, viewmat = random_scene(seed)
    mine, theirs = leaf_scene(scene), leaf_scene(scene)
    out = render(mine, K, viewmat, backend)
    out.retain_means2d_grad()
    weighted_loss((out.features, out.alpha, out.depth), seed).backward()
    ref = reference_render(*theirs.values(), viewmat, K, WIDTH, HEIGHT)
    weighted_loss((ref["features"], ref["alpha"], ref["depth"]), seed).backward()
    for name in PARAMS:
        expected = theirs[name].grad
        assert expected.abs().max() > 0, name
        rel = (mine[name].grad - expected).abs().max() / expected.abs().max()
        assert rel <= 1e-6, (name, float(rel))
    rel2d = (out.means2d_grad() - ref["means2d"].grad).abs().max() / ref["means2d"].grad.abs().max()
    assert rel2d <= 1e-6


def test_float32_matches_float64():
    scene, K, viewmat = random_scene(4)
    exact = render(scene, K, viewmat)
    single = render({k: v.float() for k, v in scene.items()}, K.float(), viewmat.float())
    assert single.features.dtype == torch.float32
    assert (single.features.double() - exact.features).abs().max() <= 1e-4
    assert (single.alpha.double() - exact.alpha).abs().max() <= 1e-4


def test_tiling_and_chunking_do_not_change_the_image():
    scene, K, viewmat = random_scene(5)
    base = render(scene, K, viewmat, tiles=TileConfig(tile_size=8, chunk=1))
    for tiles in (TileConfig(tile_size=16, chunk=64), TileConfig(tile_size=4, chunk=7),
                  TileConfig(first_slab=1), TileConfig(first_slab=10**6)):
        other = render(scene, K, viewmat, tiles=tiles)
        assert (other.features - base.features).abs().max() <= 1e-12
        assert (other.depth - base.depth).abs().max() <= 1e-12


def test_depth_only_render():
    scene, K, viewmat = random_scene(6)
    full = render(scene, K, viewmat)
    scene["features"] = scene["features"][:, :0]
    depth_only = render(scene, K, viewmat)
    assert depth_only.features.shape == (HEIGHT, WIDTH, 0)
    # The same compositing; only the width of the vectorised blend differs, which may change
    # float64 rounding on some CPUs (1.8e-15 seen), never more.
    assert (depth_only.depth - full.depth).abs().max() <= 1e-12
    assert (depth_only.alpha - full.alpha).abs().max() <= 1e-12


def test_radii_and_visibility():
    scene, K, viewmat = random_scene(7)
    out = render(scene, K, viewmat)
    ref = reference_render(*scene.values(), viewmat, K, WIDTH, HEIGHT)
    n = len(scene["opacities"])
    behind, off_screen, faint = range(n // 4, n // 4 + 2), range(n // 4 + 3, n // 4 + 6), n - 6
    assert not out.visible[list(behind)].any() and not out.visible[list(off_screen)].any()
    assert not out.visible[faint]
    assert torch.equal(out.visible, out.radii > 0)
    assert out.radii.dtype == torch.int32
    shown = out.visible
    assert torch.equal(out.radii[shown].long(), ref["radius"][shown])


def test_composite_gradcheck():
    g = torch.Generator().manual_seed(8)
    n, c = 6, 2
    means2d = (torch.rand(n, 2, generator=g, dtype=torch.float64) * 10).requires_grad_()
    conics = torch.tensor([[0.3, 0.05, 0.2]], dtype=torch.float64).repeat(n, 1).requires_grad_()
    opac = (torch.rand(n, generator=g, dtype=torch.float64) * 0.8 + 0.1).requires_grad_()
    colors = torch.randn(n, c, generator=g, dtype=torch.float64).requires_grad_()
    covars = torch.tensor([[5.0, -1.2, 4.0]], dtype=torch.float64).repeat(n, 1) * 2
    depths = torch.rand(n, generator=g, dtype=torch.float64)
    tiles = TileConfig(tile_size=4, chunk=2, first_slab=2)
    order = depth_order(means2d.detach(), covars, opac.detach(), depths,
                        torch.ones(n, dtype=torch.bool), TileLayout.for_image(10, 9, 4),
                        GSPLAT_RULES, tiles)
    fn = lambda *x: CompositeTiles.apply(*x, order, GSPLAT_RULES, tiles)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (means2d, conics, opac, colors), eps=1e-6, atol=1e-6)


def test_projection_is_differentiable_and_culls_behind():
    scene, K, viewmat = random_scene(9)
    proj = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["opacities"],
                             viewmat, K, WIDTH, HEIGHT)
    assert torch.isfinite(proj.conics).all() and torch.isfinite(proj.means2d).all()
    assert not proj.visible[proj.depths < 0.01].any()


def test_bad_inputs_raise_config_error():
    scene, K, viewmat = random_scene(10)
    with pytest.raises(ConfigError, match="quats"):
        rasterize(scene["means"], scene["quats"][:, :3], scene["scales"], scene["opacities"],
                  scene["features"], viewmat, K, WIDTH, HEIGHT)
    with pytest.raises(ConfigError, match="backend"):
        render(scene, K, viewmat, backend="opengl")
    with pytest.raises(ConfigError, match="dtypes"):
        render(dict(scene, features=scene["features"].float()), K, viewmat)
    assert render(scene, K.float(), viewmat).features.dtype == torch.float64  # K follows
    with pytest.raises(ConfigError, match="size"):
        rasterize(*scene.values(), viewmat, K, 0, HEIGHT)


def test_look_at_viewmat_axes():
    from splatlabel.render.camera import look_at_viewmat

    eye = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    viewmat = look_at_viewmat(eye, eye + torch.tensor([0.0, 5.0, 0.0], dtype=torch.float64),
                              torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    probe = torch.tensor([[1.0, 7.0, 3.0], [2.0, 2.0, 3.0], [1.0, 2.0, 4.0]], dtype=torch.float64)
    cam = probe @ viewmat[:3, :3].T + viewmat[:3, 3]
    # looking along +y with z up: ahead -> +z, world +x is to the right -> +x, world up -> -y
    expected = torch.tensor([[0.0, 0.0, 5.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]],
                            dtype=torch.float64)
    assert torch.allclose(cam, expected, atol=1e-12)


def test_virtual_ring_sees_every_direction_and_renders_lidar_depth():
    from splatlabel.render.camera import VirtualCameraConfig, depth_image, virtual_cameras

    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, 3] = torch.tensor([5.0, -3.0, 1.5], dtype=torch.float64)
    config = VirtualCameraConfig(count=4, fov_x_deg=100.0, width=64, height=24, pitch_deg=0.0)
    cams = virtual_cameras(pose, config)
    angles = torch.linspace(0, 2 * math.pi, 37, dtype=torch.float64)[:-1]
    ring = torch.stack([8 * torch.cos(angles), 8 * torch.sin(angles), torch.zeros_like(angles)], 1)
    points = ring + pose[:3, 3]
    seen = torch.zeros(len(points), dtype=torch.bool)
    for cam in cams:
        cam_pts = points @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
        u = cam.K[0, 0] * cam_pts[:, 0] / cam_pts[:, 2] + cam.K[0, 2]
        seen |= (cam_pts[:, 2] > 0) & (u >= 0) & (u < cam.width)
        depth = depth_image(points, cam.viewmat, cam.K, cam.width, cam.height)
        assert ((depth == 0) | ((depth > 5) & (depth <= 8 + 1e-9))).all()
    assert seen.all()
    # a small opaque Gaussian at a point renders its depth where depth_image puts the point
    cam = cams[0]
    point = pose[:3, 3] + torch.tensor([[8.0, 0.3, 0.2]], dtype=torch.float64)  # off pixel corners
    depth = depth_image(point, cam.viewmat, cam.K, cam.width, cam.height)
    f64 = {"dtype": torch.float64}
    out = rasterize(point, torch.tensor([[1.0, 0, 0, 0]], **f64), torch.full((1, 3), 0.01, **f64),
                    torch.tensor([0.99], **f64), torch.zeros(1, 0, **f64), cam.viewmat, cam.K,
                    cam.width, cam.height)
    row, col = divmod(int(torch.argmax(out.alpha)), cam.width)
    assert depth[row, col] > 0 and out.depth[row, col] == pytest.approx(float(depth[row, col]))


def test_depth_only_gradients_match_reference():
    scene, K, viewmat = random_scene(11, d=0)
    mine, theirs = leaf_scene(scene), leaf_scene(scene)
    out = render(mine, K, viewmat)
    (out.depth * torch.linspace(0, 1, WIDTH, dtype=torch.float64)).sum().backward()
    ref = reference_render(*theirs.values(), viewmat, K, WIDTH, HEIGHT)
    (ref["depth"] * torch.linspace(0, 1, WIDTH, dtype=torch.float64)).sum().backward()
    for name in ("means", "quats", "scales", "opacities"):
        expected = theirs[name].grad
        assert (mine[name].grad - expected).abs().max() <= 1e-6 * expected.abs().max(), name


def test_empty_and_fully_culled_scenes():
    K, viewmat = camera()
    empty = {"means": torch.zeros(0, 3), "quats": torch.zeros(0, 4), "scales": torch.zeros(0, 3),
             "opacities": torch.zeros(0), "features": torch.zeros(0, 2)}
    out = render({k: v.double() for k, v in empty.items()}, K, viewmat)
    assert out.features.shape == (HEIGHT, WIDTH, 2) and float(out.alpha.abs().sum()) == 0
    scene, K, viewmat = random_scene(12)
    scene["means"] = scene["means"] - 100 * viewmat[2, :3]  # everything behind the camera
    leaves = leaf_scene(scene)
    out = render(leaves, K, viewmat)
    (out.features.sum() + out.depth.sum()).backward()
    assert float(out.alpha.abs().sum()) == 0 and not out.visible.any()
    assert float(leaves["means"].grad.abs().sum()) == 0


def test_float32_long_thin_gaussians():
    """3 m x 5 mm needles: a float32 projection alone put pixels 4e-3 off."""
    g = torch.Generator().manual_seed(13)
    n, width, height = 200, 320, 96
    K = torch.tensor([[185.0, 0, 160], [0, 185, 48], [0, 0, 1]], dtype=torch.float64)
    rand = lambda *shape: torch.rand(*shape, generator=g, dtype=torch.float64)  # noqa: E731
    scene = [torch.stack([rand(n) * 8 - 4, rand(n) * 2 - 1, rand(n) * 10 + 3], 1),
             torch.randn(n, 4, generator=g, dtype=torch.float64),
             torch.tensor([0.005, 0.005, 3.0], dtype=torch.float64).repeat(n, 1),
             rand(n) * 0.5 + 0.5, rand(n, 3)]
    viewmat = torch.eye(4, dtype=torch.float64)
    exact = rasterize(*scene, viewmat, K, width, height)
    single = rasterize(*[t.float() for t in scene], viewmat.float(), K.float(), width, height)
    assert (single.features.double() - exact.features).abs().max() <= 1e-3
    assert (single.alpha.double() - exact.alpha).abs().max() <= 1e-3
