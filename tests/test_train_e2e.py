"""End-to-end training on a synthetic chunk with one moving car.

The fast tests (default run) train a few dozen steps: losses fall, progress is reported, results
are deterministic for a seed, an interrupted run resumes from its checkpoint to the same model,
ablation switches run, a step callback stops training with a finished model, and the trainer
drives any ``Strategy`` through its hooks alone. The slow test trains the ``tiny`` preset fully
and checks the method's claims: the moving car's Gaussians open their mask and follow it, road
and buildings stay static, and rendered semantics on held-out frames beat the noisy 2D labels
they were learnt from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import pytest
import torch

from splatlabel.classes import SEMANTICKITTI19, raw_to_index
from splatlabel.data import open_sequence
from splatlabel.data.chunks import split_chunks
from splatlabel.data.synthetic import generate_sequence, load_scene_info
from splatlabel.data.synthetic.config import URBAN, TrafficConfig
from splatlabel.model import PARAM_KEYS, load_parquet
from splatlabel.semantics import get_source
from splatlabel.train import diagnostics as D
from splatlabel.train import get_preset, load_chunk_data, train_chunk
from splatlabel.train.init import init_model
from splatlabel.train.strategy_base import CHECKPOINT_PREFIX, Strategy
from splatlabel.train.trainer import PhaseClock, build_views, step_losses

HOLDOUT_EVERY = 5  # frames 2, 7, 12, 17 of 20 are held out from image supervision
ONE_CAR = dataclasses.replace(URBAN, name="one-car", traffic=TrafficConfig(
    same_direction_cars=1, oncoming_cars=0, crossing_cars=0, trucks=0, pedestrians=0,
    cyclists=0, transient_fraction=0.0))


@pytest.fixture(scope="module")
def one_car(tmp_path_factory):
    """(sequence, moving actor dict) of a 20-frame urban scene whose only mover is one car."""
    root = tmp_path_factory.mktemp("one_car")
    seq_dir = generate_sequence(root, seed=0, frames=20, config=ONE_CAR, workers=1)
    movers = [a for a in load_scene_info(seq_dir).actors if a["moving"]]
    assert len(movers) == 1 and movers[0]["kind"] == "car"
    return open_sequence(seq_dir), movers[0]


def chunk_data(seq, config):
    chunk = split_chunks(seq.times, length_s=20.0)[0]
    source = get_source("oracle", noise="realistic", seed=0)
    return load_chunk_data(seq, chunk, source, cams=config.data.cams,
                           image_scale=config.data.image_scale,
                           lidar_stride=config.data.lidar_stride)


def smoke_config(steps: int = 24):
    cfg = get_preset("tiny")
    cfg.optim.steps = steps
    cfg.init.max_gaussians = 1500
    cfg.strategy.refine_start_iter, cfg.strategy.refine_every = 8, 8
    cfg.strategy.explore_every, cfg.strategy.clone_every = 8, 16
    cfg.log_every, cfg.checkpoint_every = 4, 10
    return cfg


def fixed_view_loss(model, data, cfg) -> float:
    """Depth + virtual-depth + colour loss summed over fixed views (frames 0, 10, 19)."""
    views = build_views(data, cfg, torch.device("cpu"))
    background = torch.full((3,), 0.5)
    total = 0.0
    with torch.no_grad():
        for f in (0, 10, 19):
            terms, _ = step_losses(model, views, background, f, 0, [0, 1, 2, 3], 2.0, cfg,
                                   torch.Generator().manual_seed(0))
            total += sum(float(v) for k, v in terms.items()
                         if k == "color" or "depth" in k)
    return total


def test_smoke_training_reports_progress_and_lowers_the_loss(one_car):
    seq, _ = one_car
    cfg = smoke_config()
    data = chunk_data(seq, cfg)
    assert data.images.shape == (20, 1, 47, 155, 3)
    assert data.soft_labels.shape == (20, 1, len(SEMANTICKITTI19), 47, 155)
    calls = []
    model = train_chunk(data, None, cfg, progress=lambda s, n, losses: calls.append((s, losses)))
    assert [s for s, _ in calls] == [0, 4, 8, 12, 16, 20, 23]
    assert all(np.isfinite(v) for _, losses in calls for v in losses.values())
    initial = init_model(data, cfg.init, cfg.model_config(), cfg.seed)
    assert fixed_view_loss(model, data, cfg) < fixed_view_loss(initial, data, cfg)
    assert len(model) >= 1500 and model.meta["chunk"] == 0 and model.meta["frames"][0] == 0
    state = model.state_at(0.5)
    assert state.sem_probs.shape == (len(model), len(SEMANTICKITTI19))
    assert np.isfinite(state.means).all() and (state.existence <= 1).all()


def test_same_seed_same_model_and_resume_matches(one_car, tmp_path):
    seq, _ = one_car
    cfg = smoke_config()
    data = chunk_data(seq, cfg)
    reference = train_chunk(data, None, cfg)
    again = train_chunk(data, None, cfg)
    for key in PARAM_KEYS:
        assert torch.equal(reference.params[key], again.params[key]), key

    class Crash(Exception):
        pass

    def crash_at_15(step, total, losses):
        if step >= 15:
            raise Crash

    with pytest.raises(Crash):
        train_chunk(data, None, cfg, progress=crash_at_15, checkpoint_dir=tmp_path)
    assert (tmp_path / "checkpoint.pt").is_file()  # written at step 10
    resumed = train_chunk(data, None, cfg, checkpoint_dir=tmp_path)
    for key in PARAM_KEYS:
        assert torch.equal(reference.params[key], resumed.params[key]), key
    path = resumed.save_parquet(tmp_path / "chunk.parquet")
    assert torch.equal(load_parquet(path).params["traj"], resumed.params["traj"])


def test_a_step_callback_stops_training_with_a_finished_model(one_car, tmp_path):
    seq, _ = one_car
    cfg = smoke_config()
    data = chunk_data(seq, cfg)
    stop_at = cfg.checkpoint_every  # the checkpoint then holds the parameters at the stop
    seen = []

    def stop(step, total, summary):
        seen.append((step, total, summary is not None))
        return step + 1 >= stop_at

    clock = PhaseClock()
    model = train_chunk(data, None, cfg, checkpoint_dir=tmp_path, clock=clock, on_step=stop)
    total = cfg.optim.steps
    assert seen == [(s, total, s % cfg.log_every == 0) for s in range(stop_at)]
    assert clock.steps == stop_at and list(clock.seconds) == ["views", "init", "steps", "lift"]
    assert model.config.sharpness == cfg.sharpness.at(stop_at, total)
    assert 0 < model.meta["lifted_share"] <= 1 and len(model.meta["background"]) == 3
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert saved["step"] == stop_at
    for key in PARAM_KEYS:
        if key != "sem_logits":  # lifting rewrote the semantics after the last step
            assert torch.equal(model.params[key], saved["params"][key]), key


@dataclass
class RecordingStrategy(Strategy):
    """No density control; records each hook call as (hook, step, info keys)."""

    calls: list = field(default_factory=list)

    def step_pre_backward(self, model, optimizers, state, step, info):
        self.calls.append(("pre", step, sorted(info)))

    def step_post_backward(self, model, optimizers, state, step, info, lr):
        residuals, times = info["residuals"], info["residual_times"]
        assert residuals.shape == (len(times), 3) and not residuals.requires_grad
        self.calls.append(("post", step, sorted(info)))


def test_the_trainer_drives_any_strategy_through_its_hooks(one_car, tmp_path):
    seq, _ = one_car
    cfg = smoke_config(steps=4)
    cfg.strategy, cfg.checkpoint_every = RecordingStrategy(), 2
    data = chunk_data(seq, cfg)
    model = train_chunk(data, None, cfg, checkpoint_dir=tmp_path)
    post_keys = ["residual_times", "residuals", "sharpness"]
    assert cfg.strategy.calls == [call for s in range(4)
                                  for call in (("pre", s, ["sharpness"]), ("post", s, post_keys))]
    assert len(model) == len(init_model(data, cfg.init, cfg.model_config(), cfg.seed))
    payload = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert payload["step"] == 4 and not any(k.startswith(CHECKPOINT_PREFIX) for k in payload)


@pytest.mark.parametrize("switch", ["hard_labels", "no_virtual_depth", "no_gated_mask",
                                    "no_coupled_lifespan"])
def test_each_ablation_switch_removes_its_own_term(one_car, switch):
    seq, _ = one_car
    cfg = smoke_config(steps=6)
    cfg.log_every = 1
    setattr(cfg.ablation, switch, True)
    data = chunk_data(seq, cfg)
    logged: list[dict] = []
    model = train_chunk(data, None, cfg, progress=lambda step, total, terms: logged.append(terms))
    state = model.state_at(0.3)
    assert np.isfinite(state.means).all()
    labels = build_views(data, cfg, torch.device("cpu")).labels
    one_hot = bool(((labels == 0) | (labels == 1)).all() and torch.allclose(
        labels.sum(-1), torch.ones(())))
    assert one_hot == (switch == "hard_labels")  # the soft targets are gone, only there
    assert all(("virtual_depth" in t) == (switch != "no_virtual_depth") for t in logged)
    assert (state.motion_mask == 1).all() == (switch == "no_gated_mask")
    base = torch.exp(model.params["log_lifespan"])
    half_open = model.lifespan(torch.full_like(base, 0.5))  # coupled: 0.5 + 0.5 L_base
    assert torch.allclose(half_open, base) == (switch == "no_coupled_lifespan")
    assert model.config.coupled_lifespan == (switch != "no_coupled_lifespan")


@pytest.mark.slow
def test_tiny_preset_separates_the_moving_car_and_beats_the_2d_labels(one_car):
    seq, car = one_car
    cfg = get_preset("tiny")
    cfg.data.holdout_every = HOLDOUT_EVERY
    data = chunk_data(seq, cfg)
    model = train_chunk(data, None, cfg)

    poses = np.array([[np.nan] * 4 if p is None else p for p in car["poses"]], dtype=float)
    report = D.motion_report(model, data, poses, np.array(car["size"]))
    print(report)  # figures for the closing note (pytest -s)
    assert report.actor_count > 5
    assert report.actor_mask > 0.5
    assert report.tracking_median < 0.5
    # they follow it: 0.20-0.22 m (1-2 threads) since the motion-aware initialisation, 1.6 m
    # before, when short-lived static Gaussians along the path explained the car
    assert report.motion_count > 0 and report.motion_median < 0.6

    points, frame_index = data.world_points()
    stride = cfg.data.lidar_stride
    classes = np.concatenate([raw_to_index(seq.semantic(int(i)))[::stride] for i in data.frames])
    road, building = SEMANTICKITTI19.index("road"), SEMANTICKITTI19.index("building")
    assert D.class_mask_mean(model, data, classes, points, {road, building}) < 0.2

    rendered, noisy = [], []
    for f in D.heldout_frames(len(data), HOLDOUT_EVERY):
        gt = D.gt_index_map(seq, int(data.frames[f]), data.cams[0], data.size)
        rendered.append(D.pixel_accuracy(D.render_semantics(model, data, f, 0), gt))
        noisy.append(D.pixel_accuracy(data.soft_labels[f, 0].transpose(1, 2, 0), gt))
    print(f"held-out rendered semantics {np.mean(rendered):.3f} vs noisy 2D {np.mean(noisy):.3f}")
    assert np.mean(rendered) > np.mean(noisy)
