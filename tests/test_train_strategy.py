"""Density-control operations and the MCMC strategy on tiny tensors."""

from __future__ import annotations

import math

import pytest
import torch

from splatlabel.model.params import GaussianModel, ModelConfig, param_shapes
from splatlabel.train import ops
from splatlabel.train.strategy import MCMCStrategy


def tiny_model(n: int = 10, seed: int = 0) -> GaussianModel:
    cfg = ModelConfig(poly_degree=1, fourier_degree=1, num_classes=3)
    g = torch.Generator().manual_seed(seed)
    tensors = {k: torch.randn((n, *s), generator=g) for k, s in param_shapes(cfg).items()}
    tensors["tau"] = torch.rand(n, generator=g)
    tensors["opacity_logit"] = torch.full((n,), 2.0)
    tensors["log_lifespan"] = torch.full((n,), -0.5)
    return GaussianModel.from_tensors(tensors, cfg)


def optimizers_with_state(model: GaussianModel) -> ops.Optimizers:
    opts = {k: torch.optim.Adam([p], lr=1e-2) for k, p in model.params.items()}
    loss = sum((p ** 2).sum() for p in model.params.values())
    loss.backward()
    for opt in opts.values():
        opt.step()
        opt.zero_grad()
    return opts


def moment(opts: ops.Optimizers, model: GaussianModel, key: str) -> torch.Tensor:
    return opts[key].state[model.params[key]]["exp_avg"]


def test_relocation_correction_matches_closed_forms():
    binoms = ops.binomial_table(10)
    opacity = torch.tensor([0.3, 0.3, 0.8])
    scales = torch.ones(3, 3)
    new_o, new_s = ops.relocation_correction(opacity, scales, torch.tensor([1, 2, 3]), binoms)
    # n = 1 changes nothing; n copies keep the composite opacity 1 − (1 − o')^n = o.
    assert new_o[0].item() == pytest.approx(0.3) and new_s[0, 0].item() == pytest.approx(1.0)
    assert (1 - (1 - new_o[1]) ** 2).item() == pytest.approx(0.3, rel=1e-5)
    o2 = new_o[1].item()
    denom = o2 + (o2 - o2 ** 2 / math.sqrt(2))  # i = 1 and i = 2 terms of the MCMC formula
    assert new_s[1, 0].item() == pytest.approx(0.3 / denom, rel=1e-5)
    assert (1 - (1 - new_o[2]) ** 3).item() == pytest.approx(0.8, rel=1e-5)


def test_relocate_keeps_count_moves_dead_carries_everything_and_resets_moments():
    model = tiny_model()
    opts = optimizers_with_state(model)
    before = ops.gather_rows(model, torch.arange(10))
    dead, source = torch.tensor([1, 4]), torch.tensor([7, 7])
    ops.relocate(model, opts, dead, source, ops.binomial_table(10))
    assert len(model) == 10
    after = ops.gather_rows(model, torch.arange(10))
    for key in model.params.keys():
        if key not in ("opacity_logit", "log_scales"):
            for d in (1, 4):
                assert torch.equal(after[key][d], before[key][7]), key
        untouched = [i for i in range(10) if i not in (1, 4, 7)]
        assert torch.equal(after[key][untouched], before[key][untouched]), key
        m = moment(opts, model, key)
        assert m[[1, 4, 7]].abs().sum() == 0 and m[untouched].abs().sum() > 0, key
        assert opts[key].param_groups[0]["params"][0] is model.params[key]
    o = torch.sigmoid(after["opacity_logit"][[1, 4, 7]])
    o_old = torch.sigmoid(before["opacity_logit"][7])
    assert torch.allclose(1 - (1 - o[0]) ** 3, o_old, atol=1e-5)  # three copies now
    assert torch.equal(after["opacity_logit"][1], after["opacity_logit"][7])


def test_sample_add_appends_copies_with_zero_moments():
    model = tiny_model()
    opts = optimizers_with_state(model)
    before = ops.gather_rows(model, torch.arange(10))
    ops.sample_add(model, opts, torch.tensor([2, 5, 5]), ops.binomial_table(10))
    assert len(model) == 13
    after = ops.gather_rows(model, torch.arange(13))
    assert torch.equal(after["traj"][10], before["traj"][2])
    assert torch.equal(after["sem_logits"][12], before["sem_logits"][5])
    for key in model.params.keys():
        m = moment(opts, model, key)
        assert m.shape[0] == 13 and m[10:].abs().sum() == 0 and m[[2, 5]].abs().sum() == 0


def test_optimizer_still_steps_after_surgery():
    model = tiny_model()
    opts = optimizers_with_state(model)
    ops.sample_add(model, opts, torch.tensor([0]), ops.binomial_table(10))
    loss = sum((p ** 2).sum() for p in model.params.values())
    loss.backward()
    old = model.params["means"].detach().clone()
    opts["means"].step()
    assert not torch.equal(old, model.params["means"].detach())


def test_dead_accounts_for_temporal_existence():
    model = tiny_model(4)
    strategy = MCMCStrategy(min_opacity=0.01, min_lifespan=0.05)
    with torch.no_grad():
        model.params["mask_logit"][:] = 20.0  # fully dynamic: L_eff = L_base
        model.params["tau"][:] = torch.tensor([0.4, 0.5, 0.5, 0.5])
        model.params["log_lifespan"][:] = torch.log(torch.tensor([0.06, 0.2, 0.01, 0.2]))
        model.params["opacity_logit"][:] = torch.tensor([5.0, 5.0, 5.0, -10.0])
    frames = torch.tensor([0.0, 0.2, 0.6, 1.0])
    # 0: opaque but its window [0.34, 0.46] holds no frame; 1: alive at 0.6; 2: too short-lived;
    # 3: faint. gsplat's base-opacity rule would keep 0 and 2.
    dead = strategy.dead_mask(model, frames, sharpness=30.0)
    assert dead.tolist() == [True, False, True, True]


def test_noise_moves_faint_gaussians_only():
    model = tiny_model(2)
    visibility = torch.tensor([0.9, 0.0001])
    before = model.params["means"].detach().clone()
    ops.inject_noise(model, visibility, scale=1.0, sharpness=100.0, threshold=0.005,
                     generator=torch.Generator().manual_seed(0))
    moved = (model.params["means"].detach() - before).norm(dim=1)
    assert moved[0] < 1e-6 < moved[1]


def strategy_state(strategy: MCMCStrategy, lidar: torch.Tensor):
    return strategy.initialize_state(torch.linspace(0, 1, 5), lidar, torch.zeros(len(lidar)))


def test_refinement_relocates_dead_and_grows_to_cap():
    model = tiny_model(20)
    with torch.no_grad():
        model.params["opacity_logit"][:5] = -20.0
    opts = optimizers_with_state(model)
    strategy = MCMCStrategy(cap_max=22, growth_rate=0.5, refine_start_iter=0, refine_every=1,
                            geometry_fraction=0.0, explore_every=0, clone_every=0)
    state = strategy_state(strategy, torch.randn(8, 3))
    strategy.step_post_backward(model, opts, state, 0, {"sharpness": 5.0}, lr=1e-4)
    assert len(model) == 22 and state["last"] == {"relocated": 5, "added": 2}
    assert not strategy.dead_mask(model, state["frame_times"], 5.0)[:5].any()


def test_dynamic_weighting_prefers_dynamic_sources():
    model = tiny_model(2)
    with torch.no_grad():
        model.params["mask_logit"][:] = torch.tensor([-20.0, 20.0])
    w = MCMCStrategy(dynamic_weight=4.0).source_weights(model)
    assert w[1] / w[0] == pytest.approx(5.0, rel=1e-4)


def test_geometry_guided_spawns_at_uncovered_lidar_points():
    model = tiny_model(6)
    with torch.no_grad():
        model.params["means"][:] = 0.0
        model.params["mask_logit"][:] = -20.0
        model.params["opacity_logit"][0] = -20.0  # one dead Gaussian to recycle
    opts = optimizers_with_state(model)
    strategy = MCMCStrategy(refine_start_iter=0, refine_every=1, geometry_fraction=1.0,
                            growth_rate=0.0, coverage_radius=0.5, explore_every=0, clone_every=0,
                            noise_lr=0.0)
    far = torch.tensor([[10.0, 0.0, 0.0]])
    state = strategy_state(strategy, torch.cat([torch.zeros(3, 3), far]))
    strategy.step_post_backward(model, opts, state, 0, {"sharpness": 5.0}, lr=1e-4)
    torch.testing.assert_close(model.params["means"][0].detach(), far[0])
    assert moment(opts, model, "means")[0].abs().sum() == 0


def test_explore_and_clone_keep_trajectories():
    model = tiny_model(6)
    with torch.no_grad():
        model.params["mask_logit"][:] = 6.0
        model.params["log_lifespan"][:] = math.log(0.4)
        model.params["tau"][:] = 0.5
    opts = optimizers_with_state(model)
    times = torch.linspace(0, 1, 9)
    before = torch.stack([model.positions(t).detach() for t in times])
    ops.explore(model, opts, torch.arange(6), torch.full((6,), 0.45))
    after = torch.stack([model.positions(t).detach() for t in times])
    assert (before - after).abs().max() < 1e-5
    half_windows = model.lifespan().detach()[[0, 3]] / 2
    ops.clone_in_time(model, opts, torch.tensor([0, 3]), segments=2, min_lifespan=1e-3)
    assert len(model) == 8
    clones = torch.stack([model.positions(t).detach()[[6, 7]] for t in times])
    assert (clones - before[:, [0, 3]]).abs().max() < 1e-5
    life = model.lifespan().detach()
    torch.testing.assert_close(life[[0, 3]], half_windows)
    torch.testing.assert_close(life[[6, 7]], half_windows)
    tau = model.params["tau"].detach()
    torch.testing.assert_close(tau[[6, 7]] - tau[[0, 3]], 2 * half_windows)  # consecutive


# --- trainer building blocks: losses and virtual cameras (tiny tensors too) -------------------

def test_virtual_rig_covers_360_and_projects_lidar_points():
    import numpy as np

    from splatlabel.train.config import VirtualConfig
    from splatlabel.train.virtual import covered_azimuth_fraction, sparse_depth, virtual_rig

    cfg = VirtualConfig(count=4, fov_deg=90.0, width=64, height=32, pitch_deg=0.0)
    assert covered_azimuth_fraction(cfg) > 0.99
    assert covered_azimuth_fraction(VirtualConfig(count=3, fov_deg=90.0)) < 0.8
    rig = virtual_rig(cfg)
    # A point 10 m ahead (LiDAR +x) lands in the centre of camera 0 and behind camera 2;
    # a nearer point on the same ray wins the pixel.
    points = np.array([[10.0, 0.0, 0.0], [5.0, 0.0, 0.0], [0.1, 10.0, 0.0]])
    front = sparse_depth(points, rig[0])
    assert front[16, 32] == pytest.approx(5.0) and (front > 0).sum() == 1
    assert (sparse_depth(points, rig[2]) > 0).sum() == 0
    left = sparse_depth(points, rig[1])  # yaw 90°: looks along LiDAR +y
    assert left[16, 32] == pytest.approx(10.0)


def test_semantic_loss_prefers_the_target_and_hard_labels_are_one_hot():
    from splatlabel.train import losses as L

    target = torch.tensor([[[0.7, 0.2, 0.1]]])  # [1, 1, K]
    weight = torch.ones(1, 1)
    alpha = torch.ones(1, 1)
    good = L.semantic_loss(target.clone(), alpha, target, weight, "kl")
    bad = L.semantic_loss(torch.tensor([[[0.1, 0.2, 0.7]]]), alpha, target, weight, "kl")
    assert good.item() == pytest.approx(0.0, abs=1e-5) and bad.item() > 0.5
    assert torch.equal(L.hard_targets(target), torch.tensor([[[1.0, 0.0, 0.0]]]))
    uniform = torch.full((1, 1, 3), 1 / 3)
    assert L.label_weights(uniform, 0.05).item() == 0.0
    assert L.label_weights(L.hard_targets(target), 0.05).item() == pytest.approx(1.0)


def test_depth_and_mask_regularisers():
    from splatlabel.train import losses as L

    depth, alpha = torch.tensor([[2.0, 5.0]]), torch.tensor([[1.0, 0.5]])
    target = torch.tensor([[3.0, 0.0]])  # second pixel: no LiDAR return
    assert L.depth_l1(depth, alpha, target, 0.1).item() == pytest.approx(1.0)
    sparsity, entropy = L.mask_regularisers(torch.tensor([0.0, 1.0, 0.5]))
    assert sparsity.item() == pytest.approx(0.5)
    assert entropy.item() == pytest.approx(math.log(2) / 3, rel=1e-3)
    x = torch.rand(8, 8, 3)
    assert L.dssim(x, x).item() == pytest.approx(0.0, abs=1e-4)


def test_regularisers_of_rendered_rows_leave_unseen_gaussians_without_gradient():
    from splatlabel.train import losses as L

    model = tiny_model(6)
    seen = torch.tensor([True, False, True, False, False, True])
    reg = L.regularisers(model, seen)
    subset = GaussianModel.from_tensors(
        {k: v.detach()[seen] for k, v in model.params.items()}, model.config)
    for name, value in L.regularisers(subset).items():
        assert reg[name].item() == pytest.approx(value.item(), rel=1e-6), name
    sum(reg.values()).backward()
    for key in ("opacity_logit", "log_scales", "mask_logit", "traj"):
        grad = model.params[key].grad.reshape(6, -1)
        assert torch.all(grad[~seen] == 0), key
        assert torch.all(grad[seen].abs().sum(dim=1) > 0), key
    none_seen = L.regularisers(model, torch.zeros(6, dtype=torch.bool))
    assert all(v.item() == 0.0 for v in none_seen.values())


def test_init_from_lidar_voxelises_colours_and_starts_static():
    import numpy as np

    from splatlabel.model.params import ModelConfig, sh_to_rgb
    from splatlabel.train.config import InitConfig
    from splatlabel.train.data import ChunkData
    from splatlabel.train.init import init_model

    # Camera looking along LiDAR +x (OpenCV axes), image entirely red; a 2 m grid of points ahead
    # (seen) and one point behind (unseen).
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)
    K = np.array([[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]])
    ahead = np.array([[10.0, y, z] for y in (-2.0, 0.0, 2.0) for z in (-1.0, 1.0)])
    sweep = np.concatenate([ahead, ahead + 0.01, [[-10.0, 0.0, 0.0]]]).astype(np.float32)
    images = np.zeros((2, 1, 16, 32, 3), np.float32)
    images[..., 0] = 1.0
    data = ChunkData(np.array([0.0, 1.0]), np.array([0, 1]), (2,), (32, 16), images, K[None],
                     T[None], np.stack([np.eye(4), np.eye(4)]), [sweep, sweep[:0]],
                     meta={"chunk": 7})
    cfg = InitConfig(voxel_size=0.5)
    model = init_model(data, cfg, ModelConfig(num_classes=4))
    assert len(model) == 7 and model.meta["chunk"] == 7  # near-duplicates merge per voxel
    rgb = sh_to_rgb(model.params["sh"].detach(), None, 0)
    behind = model.params["means"][:, 0] < 0
    assert torch.allclose(rgb[~behind], torch.tensor([1.0, 0.0, 0.0]), atol=1e-5)
    assert torch.allclose(rgb[behind], torch.full((1, 3), cfg.spawn.gray), atol=1e-5)
    state = model.state_at(0.5)
    assert (state.motion_mask < 0.1).all()  # closed: static
    np.testing.assert_allclose(state.sem_probs, 0.25, atol=1e-6)  # uniform semantics
    np.testing.assert_allclose(model.params["tau"].detach().numpy(), 0.0)  # all from frame 0


def test_surfel_init_lies_flat_on_the_lidar_plane():
    import numpy as np

    from splatlabel.model.params import ModelConfig
    from splatlabel.train.config import InitConfig
    from splatlabel.train.data import ChunkData
    from splatlabel.train.init import init_model
    from splatlabel.train.ops import covariances

    # a tilted, slightly rough plane z = 0.3 x (1 cm noise), seen by no camera
    rng = np.random.default_rng(0)
    xy = rng.uniform(-4.0, 4.0, (6000, 2))
    plane = np.c_[xy, 0.3 * xy[:, 0] + rng.normal(0.0, 0.01, 6000)].astype(np.float32)
    T = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], dtype=float)
    K = np.array([[20.0, 0, 16], [0, 20.0, 8], [0, 0, 1]])
    data = ChunkData(np.array([0.0]), np.array([0]), (2,), (32, 16),
                     np.zeros((1, 1, 16, 32, 3), np.float32), K[None], T[None],
                     np.eye(4)[None], [plane])
    balls = init_model(data, InitConfig(voxel_size=1.0), ModelConfig(num_classes=3))
    discs = init_model(data, InitConfig(voxel_size=1.0, surfel=True), ModelConfig(num_classes=3))
    torch.testing.assert_close(discs.params["means"], balls.params["means"])
    normal = torch.tensor([-0.3, 0.0, 1.0]) / math.hypot(0.3, 1.0)
    ev = discs.evaluate(0.0)
    cov = covariances(ev.quats, ev.scales)
    across = torch.sqrt(torch.einsum("i,nij,j->n", normal, cov, normal))  # std along the normal
    along = torch.sqrt(torch.einsum("nii->n", cov) - across ** 2)
    ball_std = balls.evaluate(0.0).scales[:, 0]
    assert torch.all(across < 0.05) and torch.all(across >= InitConfig().min_scale - 1e-6)
    torch.testing.assert_close(along, ball_std * math.sqrt(2), rtol=1e-3, atol=1e-4)


def test_sh_degree_one_is_view_dependent():
    from splatlabel.model.params import SH_C1, sh_to_rgb

    sh = torch.zeros(1, 4, 3)
    sh[0, 2] = 0.5  # the z-aligned first-order coefficient
    up, down = torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[0.0, 0.0, -1.0]])
    assert torch.allclose(sh_to_rgb(sh, up, 1), torch.full((1, 3), 0.5 + 0.5 * SH_C1))
    assert torch.allclose(sh_to_rgb(sh, down, 1), torch.full((1, 3), 0.5 - 0.5 * SH_C1))
    assert torch.allclose(sh_to_rgb(sh, up, 0), torch.full((1, 3), 0.5))


def test_check_sanity_rejects_optimisers_the_ops_cannot_follow():
    from splatlabel.errors import ConfigError
    from splatlabel.train import get_preset
    from splatlabel.train.strategy_base import Strategy
    from splatlabel.train.trainer import make_optimizers

    model_config = ModelConfig(num_classes=3)
    model = GaussianModel.from_tensors(
        {k: torch.zeros((2, *s)) for k, s in param_shapes(model_config).items()}, model_config)
    optimizers = make_optimizers(model, get_preset("tiny"))
    for strategy in (Strategy(), MCMCStrategy()):
        strategy.check_sanity(model, optimizers)
    missing = {k: o for k, o in optimizers.items() if k != "tau"}
    with pytest.raises(ConfigError, match="same names"):
        Strategy().check_sanity(model, missing)
    shared = optimizers | {"means": torch.optim.Adam([model.params["means"],
                                                      model.params["tau"]])}
    with pytest.raises(ConfigError, match="'means'"):
        Strategy().check_sanity(model, shared)
