"""The native C++ CPU rasterizer (splatlabel/render/native.py) against the pure-torch backend and
the float64 brute-force reference, its determinism over thread counts, and its build fallback.

The extension is built at first use (about a minute on 2 cores); without a working compiler the
comparison tests skip with the build's error and the fallback tests still run.
"""

from __future__ import annotations

import warnings

import pytest
import torch
from render_reference import reference_render  # tests/ is on sys.path (conftest rootdir)
from test_render import (
    HEIGHT,
    PARAMS,
    SMALL_CHUNKS,
    WIDTH,
    camera,
    leaf_scene,
    random_scene,
    render,
    weighted_loss,
)

from splatlabel.render import GSPLAT_RULES, TileConfig, native, rasterize
from splatlabel.render.native import NativeComposite, NativeLoader, NativeUnavailable
from splatlabel.render.projection import project_gaussians
from splatlabel.render.tiles import TileLayout, depth_order

OUTPUTS = ("features", "alpha", "depth")
F32_VALUES = 5e-6  # float32: largest |native - torch| of a composited value
F32_GRADS = 2e-5  # float32: largest gradient difference relative to the largest gradient
F64_VALUES = 1e-12  # float64: the two backends differ only by summation order
F64_GRADS = 1e-10  # float64: relative, as F32_GRADS
F32_RELATIVE_ERROR = 1.5  # float32: native's error from the float64 image over torch's, at most
REFERENCE_TOL = 1e-6  # float64 against the brute-force reference (test_render's tolerance)
MANY_PER_PIXEL = 800  # Gaussians one pixel must composite in the stacked scene
BIG_WIDTH, BIG_HEIGHT = 96, 40  # many tiles, most of them busy: threads really share the work


@pytest.fixture(scope="module")
def module():
    """The extension, built once per source and torch version; skips when it cannot be built."""
    loaded = native.native_module(required=False)
    if loaded is None:
        pytest.skip(f"native CPU rasterizer unavailable (no working C++ compiler or ninja?): "
                    f"{native.LOADER.status.error}")
    return loaded


@pytest.fixture
def one_thread():
    """Runs a test with one torch thread and restores the count afterwards."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def both_backends(scene, K, viewmat, seed: int, width=WIDTH, height=HEIGHT):
    """{backend: (RenderOutput, {param: grad} + "means2d")} for "torch" and "native"."""
    results = {}
    for backend in ("torch", "native"):
        leaves = leaf_scene(scene)
        out = rasterize(*leaves.values(), viewmat, K, width, height, backend=backend,
                        tiles=SMALL_CHUNKS)
        out.retain_means2d_grad()
        weighted_loss((out.features, out.alpha, out.depth), seed).backward()
        grads = {name: leaves[name].grad for name in PARAMS}
        grads["means2d"] = out.means2d_grad()
        results[backend] = (out, grads)
    return results


def assert_backends_agree(results, values_tol: float, grads_tol: float) -> None:
    (mine, my_grads), (theirs, their_grads) = results["native"], results["torch"]
    for name in OUTPUTS:
        diff = (getattr(mine, name) - getattr(theirs, name)).abs().max()
        assert diff <= values_tol, (name, float(diff))
    assert torch.equal(mine.visible, theirs.visible) and torch.equal(mine.radii, theirs.radii)
    for name, expected in their_grads.items():
        scale = expected.abs().max()
        assert scale > 0, name
        rel = (my_grads[name] - expected).abs().max() / scale
        assert rel <= grads_tol, (name, float(rel))


def cast(scene, dtype):
    return {k: v.to(dtype) for k, v in scene.items()}


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_float32_values_and_gradients_match_torch(module, one_thread, seed):
    scene, K, viewmat = random_scene(seed, d=5)
    results = both_backends(cast(scene, torch.float32), K.float(), viewmat.float(), seed)
    assert (results["torch"][0].alpha > 1 - 2e-4).sum() >= 10  # stopped pixels are exercised
    assert_backends_agree(results, F32_VALUES, F32_GRADS)


@pytest.mark.parametrize("seed", [0, 5])
def test_float64_values_and_gradients_match_torch(module, one_thread, seed):
    scene, K, viewmat = random_scene(seed, d=4)
    assert_backends_agree(both_backends(scene, K, viewmat, seed), F64_VALUES, F64_GRADS)


@pytest.mark.parametrize("seed", [0, 3])
def test_float64_matches_the_brute_force_reference(module, one_thread, seed):
    scene, K, viewmat = random_scene(seed)
    mine, theirs = leaf_scene(scene), leaf_scene(scene)
    out = render(mine, K, viewmat, backend="native")
    weighted_loss((out.features, out.alpha, out.depth), seed).backward()
    ref = reference_render(*theirs.values(), viewmat, K, WIDTH, HEIGHT)
    weighted_loss((ref["features"], ref["alpha"], ref["depth"]), seed).backward()
    for name in OUTPUTS:
        assert (getattr(out, name) - ref[name]).abs().max() <= REFERENCE_TOL, name
    for name in PARAMS:
        expected = theirs[name].grad
        rel = (mine[name].grad - expected).abs().max() / expected.abs().max()
        assert rel <= REFERENCE_TOL, (name, float(rel))


def tiny_composite_inputs(seed: int):
    """means2d [6, 2], conics [6, 3], opacities [6], colors [6, 3] (float64 leaves) and their
    DepthOrder on a 10 x 9 image of 4-pixel tiles (partial border tiles)."""
    g = torch.Generator().manual_seed(seed)
    n = 6
    means2d = (torch.rand(n, 2, generator=g, dtype=torch.float64) * 10).requires_grad_()
    conics = torch.tensor([[0.3, 0.05, 0.2]], dtype=torch.float64).repeat(n, 1).requires_grad_()
    opac = (torch.rand(n, generator=g, dtype=torch.float64) * 0.8 + 0.1).requires_grad_()
    colors = torch.randn(n, 3, generator=g, dtype=torch.float64).requires_grad_()
    covars = torch.tensor([[5.0, -1.2, 4.0]], dtype=torch.float64).repeat(n, 1) * 2
    tiles = TileConfig(tile_size=4)
    order = depth_order(means2d.detach(), covars, opac.detach(),
                        torch.rand(n, generator=g, dtype=torch.float64),
                        torch.ones(n, dtype=torch.bool), TileLayout.for_image(10, 9, 4),
                        GSPLAT_RULES, tiles)
    return (means2d, conics, opac, colors), order


def test_composite_gradcheck_float64(module, one_thread):
    inputs, order = tiny_composite_inputs(8)
    fn = lambda *x: NativeComposite.apply(*x, order, GSPLAT_RULES, 4, (10, 9), module)  # noqa: E731
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-6)


def test_rasterize_gradcheck_float64(module, one_thread):
    """The whole native path, projection included, on a tiny scene of soft Gaussians."""
    g = torch.Generator().manual_seed(14)
    n, width, height = 4, 12, 10
    K = torch.tensor([[14.0, 0, 6.0], [0, 14.0, 5.0], [0, 0, 1]], dtype=torch.float64)
    means = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.6 - 0.3
    means[:, 2] += 3.0
    leaves = (means, torch.randn(n, 4, generator=g, dtype=torch.float64),
              torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.2 + 0.3,
              torch.rand(n, generator=g, dtype=torch.float64) * 0.4 + 0.2,
              torch.randn(n, 2, generator=g, dtype=torch.float64))
    leaves = tuple(t.requires_grad_() for t in leaves)

    def fn(*x):
        out = rasterize(*x, torch.eye(4, dtype=torch.float64), K, width, height, backend="native")
        return out.features, out.alpha, out.depth

    assert torch.autograd.gradcheck(fn, leaves, eps=1e-6, atol=1e-5)


def test_empty_tiles_and_scenes(module, one_thread):
    """Gaussians in the image's left third only: the other tiles stay empty (alpha 0, no
    gradient); a scene of no Gaussians and one of only culled ones render nothing."""
    scene, K, viewmat = random_scene(15, n=30)
    cam = scene["means"] @ viewmat[:3, :3].T + viewmat[:3, 3]
    cam[:, 0] = -cam[:, 2] * K[0, 2] / K[0, 0] + (cam[:, 0] - cam[:, 0].min()) * 0.02
    scene["means"] = (cam - viewmat[:3, 3]) @ viewmat[:3, :3]
    scene["scales"] = scene["scales"].clamp_max(0.1)
    results = both_backends(scene, K, viewmat, 15)
    out = results["native"][0]
    empty_from = 3 * SMALL_CHUNKS.tile_size  # the last two tile columns
    assert float(out.alpha[:, empty_from:].abs().max()) == 0 and float(out.alpha.max()) > 0.5
    assert_backends_agree(results, F64_VALUES, F64_GRADS)
    K, viewmat = camera()
    empty = {"means": torch.zeros(0, 3), "quats": torch.zeros(0, 4), "scales": torch.zeros(0, 3),
             "opacities": torch.zeros(0), "features": torch.zeros(0, 2)}
    out = render(cast(empty, torch.float64), K, viewmat, backend="native")
    assert out.features.shape == (HEIGHT, WIDTH, 2) and float(out.alpha.abs().sum()) == 0


def test_gaussians_behind_the_camera(module, one_thread):
    scene, K, viewmat = random_scene(12)
    cam = scene["means"] @ viewmat[:3, :3].T + viewmat[:3, 3]
    cam[::2, 2] = -cam[::2, 2] - 0.5  # every other one mirrored behind the camera
    scene["means"] = (cam - viewmat[:3, 3]) @ viewmat[:3, :3]
    results = both_backends(scene, K, viewmat, 12)
    assert not results["native"][0].visible[::2].any()
    assert float(results["native"][1]["means"][::2].abs().max()) == 0
    assert_backends_agree(results, F64_VALUES, F64_GRADS)
    scene["means"] = scene["means"] - 100 * viewmat[2, :3]  # all of them behind
    leaves = leaf_scene(scene)
    out = render(leaves, K, viewmat, backend="native")
    (out.features.sum() + out.depth.sum()).backward()
    assert float(out.alpha.abs().sum()) == 0 and float(leaves["means"].grad.abs().sum()) == 0


def test_huge_and_degenerate_covariances(module, one_thread):
    """Gaussians covering the whole image (1 km scales), flat discs, needles and points (zero
    scales: only the 0.3 px² dilation is left). float64 matches torch tightly; in float32 the
    huge ones' projection alone is 2e-5 off, so there each backend is held to the float64 image
    and native may not be less accurate than torch."""
    scene, K, viewmat = random_scene(16, n=40, d=3)
    scales = scene["scales"]
    scales[0] = torch.tensor([1e3, 1e3, 1e3], dtype=scales.dtype)
    scales[1] = torch.tensor([50.0, 80.0, 1e-3], dtype=scales.dtype)
    scales[2:8, 2] = 0.0  # discs
    scales[8:14, 1:] = 0.0  # needles
    scales[14:18] = 0.0  # points
    scene["opacities"][:2] = torch.tensor([0.05, 0.1], dtype=scales.dtype)  # huge but faint
    results = both_backends(scene, K, viewmat, 16)
    out, grads = results["native"]
    assert all(torch.isfinite(g).all() for g in grads.values())
    assert float(out.alpha.min()) > 0  # the 1 km Gaussian reaches every pixel
    assert_backends_agree(results, F64_VALUES, F64_GRADS)
    single = {b: render(cast(scene, torch.float32), K.float(), viewmat.float(), backend=b)
              for b in ("torch", "native")}
    for name in OUTPUTS:
        exact = getattr(out, name).detach()
        error = {b: (getattr(o, name).double() - exact).abs().max() for b, o in single.items()}
        assert error["native"] <= max(F32_RELATIVE_ERROR * error["torch"], F32_VALUES), name


@pytest.mark.parametrize("channels", [24, 67])
def test_many_channels(module, one_thread, channels):
    scene, K, viewmat = random_scene(17, n=60, d=channels)
    results = both_backends(cast(scene, torch.float32), K.float(), viewmat.float(), 17)
    assert results["native"][0].features.shape == (HEIGHT, WIDTH, channels)
    assert_backends_agree(results, F32_VALUES, F32_GRADS)


def big_scene(seed: int, n: int = 400, channels: int = 6):
    """Float32 leaves of n Gaussians spread over a BIG_WIDTH x BIG_HEIGHT image, K, viewmat."""
    g = torch.Generator().manual_seed(seed)
    f = 60.0
    K = torch.tensor([[f, 0, BIG_WIDTH / 2], [0, f, BIG_HEIGHT / 2], [0, 0, 1]])
    z = torch.rand(n, generator=g) * 10 + 2
    u, v = torch.rand(n, generator=g) * BIG_WIDTH, torch.rand(n, generator=g) * BIG_HEIGHT
    means = torch.stack([(u - BIG_WIDTH / 2) * z / f, (v - BIG_HEIGHT / 2) * z / f, z], -1)
    scene = {"means": means, "quats": torch.randn(n, 4, generator=g),
             "scales": torch.rand(n, 3, generator=g) * 0.3 + 0.03,
             "opacities": torch.rand(n, generator=g) * 0.9 + 0.05,
             "features": torch.randn(n, channels, generator=g)}
    return scene, K, torch.eye(4)


def native_grads(scene, K, viewmat, threads: int):
    """(image [H, W, D], gradients of every parameter) of one native render with threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        leaves = leaf_scene(scene)
        out = rasterize(*leaves.values(), viewmat, K, BIG_WIDTH, BIG_HEIGHT, backend="native")
        weighted_loss((out.features, out.alpha, out.depth), 18).backward()
        return out.features.detach(), [leaves[name].grad for name in PARAMS]
    finally:
        torch.set_num_threads(before)


def test_backward_is_bitwise_identical_for_any_thread_count(module):
    scene, K, viewmat = big_scene(18)
    image1, grads1 = native_grads(scene, K, viewmat, threads=1)
    for threads in (2, 3):
        image, grads = native_grads(scene, K, viewmat, threads)
        assert torch.equal(image, image1), threads
        for name, mine, theirs in zip(PARAMS, grads, grads1, strict=True):
            assert torch.equal(mine, theirs), (threads, name)


def test_no_cap_on_gaussians_per_tile(module, one_thread):
    """3000 Gaussians of opacity 0.01 stacked just beside one pixel centre (on it, whether alpha
    meets the opacity cap is a rounding tie): that pixel composites some 900 of them, far more
    than any cap on a tile's list would allow, and stops where the transmittance rule says."""
    n, opacity = 3000, 0.01
    K, viewmat = camera()
    z = torch.linspace(2.0, 6.0, n, dtype=torch.float64)
    pixel = (18, 15)  # (column, row)
    target = torch.tensor([pixel[0] + 0.55, pixel[1] + 0.5], dtype=torch.float64)
    cam = torch.stack([(target[0] - K[0, 2]) / K[0, 0] * z, (target[1] - K[1, 2]) / K[1, 1] * z,
                       z], -1)
    scene = {"means": (cam - viewmat[:3, 3]) @ viewmat[:3, :3],
             "quats": torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64).repeat(n, 1),
             "scales": torch.tensor([[0.05, 0.03, 0.04]], dtype=torch.float64).repeat(n, 1),
             "opacities": torch.full((n,), opacity, dtype=torch.float64),
             "features": torch.randn(n, 2, generator=torch.Generator().manual_seed(19),
                                     dtype=torch.float64)}
    results = both_backends(scene, K, viewmat, 19)
    # the pixel's own front-to-back product, from the projection alone
    proj = project_gaussians(*(scene[k] for k in ("means", "quats", "scales", "opacities")),
                             viewmat, K, WIDTH, HEIGHT)
    d = proj.means2d.detach() - target.new_tensor([pixel[0] + 0.5, pixel[1] + 0.5])
    a, b, c = proj.conics.detach().unbind(-1)
    sigma = 0.5 * (a * d[:, 0] ** 2 + c * d[:, 1] ** 2) + b * d[:, 0] * d[:, 1]
    after = torch.cumprod(1 - opacity * torch.exp(-sigma), 0)  # z ascending: already in order
    used = int((after > GSPLAT_RULES.transmittance_min).sum())
    assert MANY_PER_PIXEL <= used < n
    trans = 1 - results["native"][0].alpha[pixel[1], pixel[0]]
    assert float(trans) == pytest.approx(float(after[used - 1]), rel=1e-9)
    assert_backends_agree(results, F64_VALUES, F64_GRADS)


# ---------------------------------------------------------------- building and falling back


@pytest.fixture
def fresh_loader(tmp_path, monkeypatch):
    """A NativeLoader building into tmp_path, in place of the process's one."""
    loader = NativeLoader(root=tmp_path / "build")
    monkeypatch.setattr(native, "LOADER", loader)
    monkeypatch.setenv(native.MODE_ENV, "auto")  # build when asked, fall back when that fails
    return loader


def broken_sources(tmp_path, monkeypatch) -> None:
    """Points the build at a source file that cannot compile."""
    source = tmp_path / "broken.cpp"
    source.write_text("this is not C++;\n")
    monkeypatch.setattr(native, "SOURCES", (source,))


def fail_if_compiled(*args, **kwargs):
    raise AssertionError("nothing should be compiled")


@pytest.mark.parametrize("failure", ["broken source", "missing compiler"])
def test_failing_build_falls_back_to_torch_with_one_warning(tmp_path, monkeypatch, fresh_loader,
                                                            failure):
    if failure == "broken source":
        broken_sources(tmp_path, monkeypatch)
        reason = "broken.cpp:1:1: error"
    else:
        monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
        reason = "no-such-compiler: not found"
    scene, K, viewmat = random_scene(20)
    with pytest.warns(RuntimeWarning, match="native CPU rasterizer is unavailable") as caught:
        first = render(scene, K, viewmat, backend="auto")
    assert len([w for w in caught if "native" in str(w.message)]) == 1
    assert "Error building extension" in str(caught[0].message) and reason in str(caught[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a second render warns no more
        second = render(scene, K, viewmat, backend="auto")
    reference = render(scene, K, viewmat, backend="torch")
    for out in (first, second):
        assert torch.equal(out.features, reference.features)


def test_mode_off_builds_nothing(monkeypatch, fresh_loader):
    monkeypatch.setenv(native.MODE_ENV, "off")
    monkeypatch.setattr(native, "compile_library", fail_if_compiled)
    scene, K, viewmat = random_scene(21)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = render(scene, K, viewmat, backend="auto")
    assert fresh_loader.status is None and not fresh_loader.root.exists()
    assert torch.equal(out.features, render(scene, K, viewmat, backend="torch").features)


def test_mode_on_or_backend_native_with_a_failing_build_raise(tmp_path, monkeypatch,
                                                               fresh_loader):
    broken_sources(tmp_path, monkeypatch)
    scene, K, viewmat = random_scene(22)
    monkeypatch.setenv(native.MODE_ENV, "on")
    with pytest.raises(NativeUnavailable, match="native CPU rasterizer unavailable"):
        render(scene, K, viewmat, backend="auto")
    monkeypatch.delenv(native.MODE_ENV)
    with pytest.raises(NativeUnavailable, match="native CPU rasterizer unavailable"):
        render(scene, K, viewmat, backend="native")
    monkeypatch.setenv(native.MODE_ENV, "sometimes")
    with pytest.raises(native.ConfigError, match=native.MODE_ENV):
        render(scene, K, viewmat, backend="auto")


class FakeExtension:
    """What compile_library returns in place of a real build."""


def test_a_dead_builds_lock_never_blocks_the_build(tmp_path, monkeypatch, fresh_loader):
    """torch's own lock file left by a killed build is removed by the flock holder; a finished
    build is marked and imported by later loaders without compiling."""
    from torch.utils import cpp_extension

    name = native.extension_name()
    folder = fresh_loader.root / name
    folder.mkdir(parents=True)
    (folder / "lock").write_text("")  # what a killed torch build leaves

    def fake_load(name, build_directory, **kwargs):
        assert not (tmp_path / "build" / name / "lock").exists()
        (tmp_path / "build" / name / f"{name}.so").write_bytes(b"")
        return FakeExtension()

    monkeypatch.setattr(cpp_extension, "load", fake_load)
    assert isinstance(fresh_loader.load(required=True), FakeExtension)
    assert fresh_loader.status.build_seconds is not None
    monkeypatch.setattr(native, "compile_library", fail_if_compiled)
    monkeypatch.setattr(native, "import_library", lambda name, path: FakeExtension())
    later = NativeLoader(root=fresh_loader.root)
    assert isinstance(later.load(required=True), FakeExtension)
    assert later.status.build_seconds is None


def test_a_build_held_too_long_by_another_process_falls_back(tmp_path, monkeypatch,
                                                              fresh_loader):
    """flock conflicts between two open files even in one process: the holder stands in for
    another process's build that never ends."""
    import fcntl

    monkeypatch.setattr(native, "BUILD_WAIT_S", 0.2)
    monkeypatch.setattr(native, "compile_library", fail_if_compiled)
    fresh_loader.root.mkdir(parents=True)
    with open(fresh_loader.root / f"{native.extension_name()}.lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(NativeUnavailable, match="for over"):
            fresh_loader.load(required=True)


def test_build_folder_is_keyed_by_torch_version_and_sources(tmp_path, monkeypatch):
    name = native.extension_name()
    assert name.startswith(native.EXTENSION_PREFIX) and "t" + torch.__version__[:1] in name
    edited = tmp_path / "edited.cpp"
    edited.write_text(native.SOURCES[0].read_text() + "\n// edited\n")
    monkeypatch.setattr(native, "SOURCES", (edited,))
    assert native.extension_name() != name
    monkeypatch.setattr(torch, "__version__", "0.0.0")
    assert "t0_0_0" in native.extension_name()


# ---------------------------------------------------------------- projection

def awkward_scene(n: int, seed: int, dtype=torch.float64):
    """(means, quats, scales, opacities) in front of the camera of `camera()`, with Gaussians
    behind it, far off screen, of zero quaternion, needle-thin and faint among them."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g, dtype=dtype) * 2 - 1
    means[:, 2] = means[:, 2].abs() * 4 + 1.5
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.2 + 0.01
    opacities = torch.rand(n, generator=g, dtype=dtype)
    k = n // 6
    means[:k, 2] *= -1  # behind the camera
    means[k:2 * k, 0] += 50.0  # far off screen: the Jacobian's clamp acts
    quats[2 * k:2 * k + 2] = 0.0  # the norm's floor
    scales[3 * k:4 * k, 0] = 1e-7  # needles
    opacities[4 * k:5 * k] = 1e-3  # below alpha_min: never visible
    return means, quats, scales, opacities


PROJECTED = ("means2d", "conics", "covars2d", "depths")  # the projection's differentiable outputs


def projected_grads(project, leaves, seed: int):
    """(Projection, grads of means/quats/scales) of project(*leaves) under a random linear loss
    of its differentiable outputs."""
    params = [t.detach().clone().requires_grad_(i < 3) for i, t in enumerate(leaves)]
    proj = project(*params)
    g = torch.Generator().manual_seed(seed)
    outputs = [getattr(proj, name) for name in PROJECTED]
    sum((t * torch.randn(t.shape, generator=g, dtype=t.dtype)).sum() for t in outputs).backward()
    return proj, [p.grad for p in params[:3]]


def project_both(module, leaves, seed: int):
    """{name: (Projection, grads of means/quats/scales)} of the extension and pure torch."""
    from splatlabel.render.native_project import project_native

    K, viewmat = camera()
    K, viewmat = K.to(leaves[0].dtype), viewmat.to(leaves[0].dtype)
    runs = {"native": lambda *x: project_native(*x, viewmat, K, WIDTH, HEIGHT, 0.01, 1e10,
                                                GSPLAT_RULES, module),
            "torch": lambda *x: project_gaussians(*x, viewmat, K, WIDTH, HEIGHT, 0.01, 1e10,
                                                  GSPLAT_RULES)}
    return {name: projected_grads(fn, leaves, seed) for name, fn in runs.items()}


@pytest.mark.parametrize("seed", [0, 1])
def test_projection_matches_torch_in_float64(module, seed):
    results = project_both(module, awkward_scene(120, seed), seed)
    (mine, my_grads), (theirs, their_grads) = results["native"], results["torch"]
    for name in PROJECTED:
        a, b = getattr(mine, name), getattr(theirs, name)
        assert torch.allclose(a, b, rtol=F64_VALUES, atol=F64_VALUES), name
    assert torch.equal(mine.radii, theirs.radii) and torch.equal(mine.visible, theirs.visible)
    assert not mine.visible[:20].any()  # behind the camera
    for a, b in zip(my_grads, their_grads, strict=True):
        assert (a - b).abs().max() <= F64_GRADS * b.abs().max()


def test_float32_projection_equals_the_precise_torch_path(module):
    """In float32 both compute in double and round once: the same bits."""
    from splatlabel.render.rasterize import _project_precise

    leaves = awkward_scene(300, 5, torch.float32)
    mine, my_grads = project_both(module, leaves, 5)["native"]
    K, viewmat = camera(torch.float32)
    theirs, their_grads = projected_grads(
        lambda *x: _project_precise(*x, viewmat, K, WIDTH, HEIGHT, 0.01, 1e10, GSPLAT_RULES),
        leaves, 5)
    for name in (*PROJECTED, "radii", "visible"):
        assert torch.equal(getattr(mine, name), getattr(theirs, name)), name
    for a, b in zip(my_grads, their_grads, strict=True):
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-6 * float(b.abs().max()))


def test_projection_gradcheck_float64(module):
    from splatlabel.render.native_project import NativeProject

    means, quats, scales, opacities = awkward_scene(16, 9)
    # in front of the camera, away from the Jacobian's clamp and the quaternion norm's floor
    # (where the gradient has a kink), neither needle nor faint
    keep = slice(2, 14)
    means, quats, opacities = means[keep].abs() + 0.5, quats[keep] + 0.5, opacities[keep]
    means[:, 0] = means[:, 0].clamp(max=0.5)
    scales = scales[keep].clamp_min(0.05)
    K, viewmat = camera()
    leaves = tuple(t.detach().clone().requires_grad_() for t in (means, quats, scales))

    def fn(m, q, s):
        outs = NativeProject.apply(m, q, s, opacities, viewmat, K,
                                   (WIDTH, HEIGHT), (0.01, 1e10), GSPLAT_RULES, module)
        return outs[:4]

    assert torch.autograd.gradcheck(fn, leaves, eps=1e-6, atol=1e-6)


def test_a_camera_with_gradients_is_projected_by_torch(module):
    from splatlabel.render.native_project import project_native

    K, viewmat = camera()
    leaves = awkward_scene(10, 3, torch.float32)
    assert project_native(*leaves, viewmat.requires_grad_(), K, WIDTH, HEIGHT, 0.01, 1e10,
                          GSPLAT_RULES, module) is None
