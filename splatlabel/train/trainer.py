"""``train_chunk``: fit one chunk's 4D Gaussians to its images, 2D soft labels and LiDAR.

Each step samples one (frame, camera) view of the training frames, renders colour + semantics +
depth with ``splatlabel.render.rasterize`` at the frame's normalised time, adds virtual 360° depth
views of the same frame, steps one Adam per parameter group, keeps τ in [0, 1] and calls the
density-control strategy's hooks (``splatlabel.train.strategy_base``). Deterministic for
``config.seed``; with ``checkpoint_dir`` it writes ``checkpoint.pt`` every
``config.checkpoint_every`` steps and resumes from it when present. A step callback
(``splatlabel.train.callbacks``) may stop it early.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from splatlabel.errors import ConfigError
from splatlabel.model.params import GaussianModel, ModelConfig
from splatlabel.render import rasterize
from splatlabel.train import losses as L
from splatlabel.train.callbacks import StepCallback
from splatlabel.train.config import TrainConfig
from splatlabel.train.data import ChunkData
from splatlabel.train.init import init_model
from splatlabel.train.lifting import lift_semantics
from splatlabel.train.strategy_base import CHECKPOINT_PREFIX, Strategy
from splatlabel.train.virtual import PinholeView, sparse_depth, virtual_rig
from splatlabel.utils.device import resolve_device

log = logging.getLogger(__name__)
Progress = Callable[[int, int, dict[str, float]], None]
CHECKPOINT_NAME = "checkpoint.pt"
# Depth-residual pixels reported to the strategy per view (keeps its buffer fresh and small).
RESIDUALS_PER_VIEW = 64
RESIDUAL_MIN_ALPHA = 0.5  # a LiDAR pixel rendered less opaque than this has no surface
LR_KEYS = {"means": "means_lr", "log_scales": "log_scales_lr", "quats": "quats_lr",
           "opacity_logit": "opacity_lr", "sh": "sh_lr", "sem_logits": "sem_lr", "tau": "tau_lr",
           "log_lifespan": "lifespan_lr", "mask_logit": "mask_lr", "traj": "traj_lr"}


@dataclass
class Views:
    """Supervision tensors on the training device."""

    train_frames: list[int]  # frames whose images/labels supervise
    times: Tensor  # [F] normalised frame times
    images: Tensor  # [F, C, h, w, 3]
    labels: Tensor | None  # [F, C, h, w, K] targets (soft or one-hot)
    label_weights: Tensor | None  # [F, C, h, w]
    depth: Tensor  # [F, C, h, w] LiDAR depth in the real cameras, 0 = none
    K: Tensor  # [C, 3, 3]
    viewmats: Tensor  # [F, C, 4, 4] world -> camera
    virtual_K: Tensor  # [3, 3]
    virtual_viewmats: Tensor  # [F, V, 4, 4]
    virtual_depth: Tensor  # [F, V, hv, wv]


def build_views(data: ChunkData, config: TrainConfig, device: torch.device) -> Views:
    """Move images/labels to the device and project every sweep into real and virtual cameras."""
    F_, C = len(data), len(data.cams)
    w, h = data.size
    real = [PinholeView(data.intrinsics[c], data.T_cam_lidar[c], w, h) for c in range(C)]
    rig = virtual_rig(config.virtual)
    depth = np.stack([[sparse_depth(data.sweeps[f], real[c]) for c in range(C)]
                      for f in range(F_)])
    vdepth = np.stack([[sparse_depth(data.sweeps[f], v) for v in rig] for f in range(F_)])
    viewmats = np.stack([[data.viewmat(f, c) for c in range(C)] for f in range(F_)])
    world_to_lidar = np.linalg.inv(data.lidar_poses)
    vviews = np.stack([[v.T_cam_lidar @ world_to_lidar[f] for v in rig] for f in range(F_)])
    every = config.data.holdout_every
    train_frames = [f for f in range(F_) if not every or f % every != every // 2]
    labels = weights = None
    if data.soft_labels is not None:
        soft = torch.from_numpy(data.soft_labels).permute(0, 1, 3, 4, 2).contiguous()
        weights = L.label_weights(soft, config.losses.min_label_confidence).to(device)
        labels = (L.hard_targets(soft) if config.ablation.hard_labels else soft).to(device)

    def t(x: np.ndarray) -> Tensor:
        return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=device)

    return Views(train_frames, t(data.times), t(data.images), labels, weights, t(depth),
                 t(data.intrinsics), t(viewmats), t(rig[0].K), t(vviews), t(vdepth))


def make_optimizers(model: GaussianModel, config: TrainConfig) -> dict[str, torch.optim.Adam]:
    """One Adam per parameter group (the strategy's ops rely on that layout)."""
    return {key: torch.optim.Adam([model.params[key]], lr=getattr(config.optim, LR_KEYS[key]),
                                  eps=1e-15) for key in model.params.keys()}


def means_lr(config: TrainConfig, step: int) -> float:
    """Exponentially decaying position learning rate."""
    o = config.optim
    return o.means_lr * o.means_lr_final ** (step / max(o.steps, 1))


def render_view(model: GaussianModel, t: float, k: float, viewmat: Tensor, K: Tensor, width: int,
                height: int, semantic: bool, backend: str):
    """Render colour (+ semantics) and depth of the model at time t -> (RenderOutput, eval).

    viewmat: [4, 4] world -> camera; K: [3, 3] intrinsics; width, height: pixels.
    """
    ev = model.evaluate(t, k)
    if semantic:
        center = torch.linalg.inv(viewmat)[:3, 3]
        features = torch.cat([model.colors(ev.means, center),
                              torch.softmax(model.params["sem_logits"], dim=-1)], dim=-1)
    else:
        features = ev.means.new_zeros(len(model), 0)
    out = rasterize(ev.means, ev.quats, ev.scales, ev.opacities, features, viewmat, K, width,
                    height, backend=backend)
    return out, ev


def residual_points(out, target: Tensor, viewmat: Tensor, K: Tensor, threshold: float,
                    generator: torch.Generator) -> Tensor:
    """World points [M, 3] of LiDAR pixels the render misses (depth off or no surface).

    target: [h, w] LiDAR depth (0 = none); viewmat: [4, 4] world -> camera; K: [3, 3].
    """
    with torch.no_grad():
        off = (out.depth - target).abs() > threshold
        bad = (target > 0) & (off | (out.alpha < RESIDUAL_MIN_ALPHA))
        v, u = torch.nonzero(bad, as_tuple=True)
        if len(v) > RESIDUALS_PER_VIEW:
            pick = torch.randperm(len(v), generator=generator)[:RESIDUALS_PER_VIEW].to(v.device)
            v, u = v[pick], u[pick]
        z = target[v, u]
        pix = torch.stack([u + 0.5, v + 0.5, torch.ones_like(z)], dim=-1)
        cam = (pix @ torch.linalg.inv(K).T) * z[:, None]
        cam_to_world = torch.linalg.inv(viewmat)
        return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def step_losses(model: GaussianModel, views: Views, background: Tensor, f: int, c: int,
                v: list[int], k: float, config: TrainConfig, generator: torch.Generator
                ) -> tuple[dict[str, Tensor], Tensor]:
    """Weighted loss terms of one step (frame f, camera c, virtual cameras v) and the world
    points [M, 3] where the real view's depth disagrees with the LiDAR."""
    lc, t = config.losses, float(views.times[f])
    h, w = views.images.shape[2:4]
    out, ev = render_view(model, t, k, views.viewmats[f, c], views.K[c], w, h, True,
                          config.backend)
    rgb = out.features[..., :3] + (1.0 - out.alpha)[..., None] * background
    target = views.images[f, c]
    terms = {"color": lc.color * (1 - lc.ssim_lambda) * L.color_l1(rgb, target)}
    if lc.ssim_lambda > 0:
        terms["dssim"] = lc.color * lc.ssim_lambda * L.dssim(rgb, target)
    if views.labels is not None:
        terms["semantic"] = lc.semantic * L.semantic_loss(
            out.features[..., 3:], out.alpha, views.labels[f, c], views.label_weights[f, c],
            lc.semantic_mode)
    terms["depth"] = lc.depth * L.depth_l1(out.depth, out.alpha, views.depth[f, c],
                                           lc.depth_alpha)
    residuals = residual_points(out, views.depth[f, c], views.viewmats[f, c], views.K[c],
                                lc.residual_threshold, generator)
    hv, wv = views.virtual_depth.shape[2:]
    rendered = out.visible.clone()
    for j in v:
        vout, _ = render_view(model, t, k, views.virtual_viewmats[f, j], views.virtual_K, wv, hv,
                              False, config.backend)
        terms[f"virtual_depth_{j}"] = lc.depth_virtual / len(v) * L.depth_l1(
            vout.depth, vout.alpha, views.virtual_depth[f, j], lc.depth_alpha)
        rendered |= vout.visible
    reg = L.regularisers(model, rendered if lc.regularise_rendered_only else None)
    terms.update({"mask_l1": lc.mask_l1 * reg["mask_l1"],
                  "mask_entropy": lc.mask_entropy * reg["mask_entropy"],
                  "traj_l1": lc.traj_l1 * reg["traj_l1"], "opacity_reg": lc.opacity_reg *
                  reg["opacity"], "scale_reg": lc.scale_reg * reg["scale"]})
    return terms, residuals


def _sample_view(views: Views, config: TrainConfig, generator: torch.Generator
                 ) -> tuple[int, int, list[int]]:
    frames = views.train_frames
    f = frames[int(torch.randint(len(frames), (1,), generator=generator))]
    c = int(torch.randint(views.images.shape[1], (1,), generator=generator))
    if config.ablation.no_virtual_depth:
        return f, c, []
    count = views.virtual_depth.shape[1]
    v = torch.randperm(count, generator=generator)[: config.virtual.per_step].tolist()
    return f, c, v


def _optimizer_step(model: GaussianModel, optimizers: dict, bg_optimizer, config: TrainConfig
                    ) -> None:
    """Step every optimiser, gate trajectory steps by the mask, keep τ in [0, 1]."""
    gate = config.optim.mask_gated_traj_lr and model.config.gated_mask
    if gate:
        old_traj = model.params["traj"].detach().clone()
        mask = model.mask().detach()[:, None, None]
    for opt in (*optimizers.values(), bg_optimizer):
        opt.step()
        opt.zero_grad(set_to_none=True)
    if gate:
        with torch.no_grad():
            traj = model.params["traj"]
            traj.copy_(old_traj + mask * (traj - old_traj))
    model.clamp_()


def _summarise(terms: dict[str, Tensor]) -> dict[str, float]:
    out: dict[str, float] = {}
    for name, value in terms.items():
        key = "virtual_depth" if name.startswith("virtual_depth") else name
        out[key] = out.get(key, 0.0) + float(value.detach())
    out["total"] = sum(float(v.detach()) for v in terms.values())
    return out


@dataclass
class TrainingRun:
    """What the steps change: the model, its optimisers, the background, the random states."""

    model: GaussianModel  # the chunk's Gaussians
    optimizers: dict[str, torch.optim.Adam]  # one per parameter group (make_optimizers)
    background: Tensor  # [3] learnt background colour (a Parameter)
    bg_optimizer: torch.optim.Optimizer  # Adam of the background
    strategy_state: dict  # what config.strategy.initialize_state returned, updated per step
    generator: torch.Generator  # view sampling and residual picks
    start: int  # first step to run: 0, or the resumed checkpoint's step


def _checkpoint_payload(step: int, run: TrainingRun, strategy: Strategy) -> dict:
    model = run.model
    saved = strategy.checkpoint_state(run.strategy_state)
    return {"step": step, "params": {k: v.detach().cpu() for k, v in model.params.items()},
            "config": model.config_dict(), "meta": model.meta,
            "optimizers": {k: o.state_dict() for k, o in run.optimizers.items()},
            "background": run.background.detach().cpu(),
            "bg_optimizer": run.bg_optimizer.state_dict(), "generator": run.generator.get_state(),
            **{CHECKPOINT_PREFIX + key: value for key, value in saved.items()}}


def save_checkpoint(directory: Path, payload: dict) -> None:
    """Write atomically (temp file + rename) so a crash never leaves a torn checkpoint."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / (CHECKPOINT_NAME + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(directory / CHECKPOINT_NAME)


def _restore(payload: dict, device: torch.device, config: TrainConfig, strategy_state: dict):
    model = GaussianModel.from_tensors(payload["params"], ModelConfig(**payload["config"]),
                                       payload["meta"]).to(device)
    optimizers = make_optimizers(model, config)
    for key, opt in optimizers.items():
        opt.load_state_dict(payload["optimizers"][key])
    background = torch.nn.Parameter(payload["background"].to(device))
    bg_optimizer = torch.optim.Adam([background], lr=config.optim.background_lr)
    bg_optimizer.load_state_dict(payload["bg_optimizer"])
    saved = {key[len(CHECKPOINT_PREFIX):]: value for key, value in payload.items()
             if key.startswith(CHECKPOINT_PREFIX)}
    config.strategy.restore_state(strategy_state, saved, device)
    return model, optimizers, background, bg_optimizer


def _setup(data: ChunkData, config: TrainConfig, device: torch.device, views: Views,
           checkpoint_dir: Path | None) -> TrainingRun:
    """A fresh run, or the one resumed from ``checkpoint_dir``'s checkpoint when present."""
    points, frame_index = data.world_points()
    strategy_state = config.strategy.initialize_state(
        views.times, torch.from_numpy(points).to(device),
        views.times[torch.from_numpy(frame_index).to(device)], seed=config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    path = None if checkpoint_dir is None else checkpoint_dir / CHECKPOINT_NAME
    if path is not None and path.is_file():
        payload = torch.load(path, map_location="cpu", weights_only=False)
        generator.set_state(payload["generator"])
        restored = _restore(payload, device, config, strategy_state)
        return TrainingRun(*restored, strategy_state, generator, int(payload["step"]))
    model = init_model(data, config.init, config.model_config(), config.seed, device)
    model.meta.update({"frames": [int(i) for i in data.frames],
                       "times": [float(t) for t in data.times], "seed": config.seed,
                       "steps": config.optim.steps})
    background = torch.nn.Parameter(torch.full((3,), 0.5, device=device))
    bg_optimizer = torch.optim.Adam([background], lr=config.optim.background_lr)
    return TrainingRun(model, make_optimizers(model, config), background, bg_optimizer,
                       strategy_state, generator, 0)


def _train_step(run: TrainingRun, views: Views, config: TrainConfig, step: int
                ) -> dict[str, float] | None:
    """One optimisation step; returns its summary on logged steps, else None (reading the
    losses as floats syncs a GPU: not every step)."""
    total, strategy = config.optim.steps, config.strategy
    model, optimizers, state = run.model, run.optimizers, run.strategy_state
    k = config.sharpness.at(step, total)
    lr = means_lr(config, step)
    optimizers["means"].param_groups[0]["lr"] = lr
    f, c, v = _sample_view(views, config, run.generator)
    info = {"sharpness": k}
    strategy.step_pre_backward(model, optimizers, state, step, info)
    terms, residuals = step_losses(model, views, run.background, f, c, v, k, config,
                                   run.generator)
    sum(terms.values()).backward()
    _optimizer_step(model, optimizers, run.bg_optimizer, config)
    info.update(residuals=residuals, residual_times=views.times[f].expand(len(residuals)))
    strategy.step_post_backward(model, optimizers, state, step, info, lr)
    if step % config.log_every != 0 and step != total - 1:
        return None
    summary = _summarise(terms) | {"gaussians": float(len(model)), "sharpness": k}
    log.info("step %d/%d loss %.4f (%d Gaussians)", step, total, summary["total"], len(model))
    return summary


def _run_steps(run: TrainingRun, views: Views, config: TrainConfig, checkpoint_dir: Path | None,
               progress: Progress | None, on_checkpoint: Callable[[int, Path], None] | None,
               on_step: StepCallback | None) -> int:
    """Steps from run.start until the schedule's end or until on_step stops; returns the number
    of steps reached (the schedule's length when none stopped)."""
    total = config.optim.steps
    for step in range(run.start, total):
        summary = _train_step(run, views, config, step)
        if summary is not None and progress is not None:
            progress(step, total, summary)
        if checkpoint_dir is not None and (step + 1) % config.checkpoint_every == 0:
            save_checkpoint(checkpoint_dir, _checkpoint_payload(step + 1, run, config.strategy))
            if on_checkpoint is not None:
                on_checkpoint(step + 1, checkpoint_dir / CHECKPOINT_NAME)
        if on_step is not None and on_step(step, total, summary):
            return step + 1
    return total


def _finish(run: TrainingRun, views: Views, config: TrainConfig, steps_reached: int) -> None:
    """What the model gets after its last step, whether the schedule ended or a callback stopped
    it: the schedule's sharpness at the step reached, the learnt background, lifted semantics."""
    model = run.model
    model.config.sharpness = config.sharpness.at(steps_reached, config.optim.steps)
    model.meta["background"] = [float(x) for x in run.background.detach().cpu()]
    model.meta["lifted_share"] = lift_semantics(model, views, model.config.sharpness,
                                                config.backend, config.lift)


def _fill_labels(chunk_data: ChunkData, semantics, config: TrainConfig) -> None:
    """Soft labels from ``semantics`` when the chunk has none; ConfigError on a class-count
    mismatch with the model."""
    if chunk_data.soft_labels is None and semantics is not None:
        from splatlabel.data import open_sequence
        chunk_data.fill_labels(open_sequence(chunk_data.meta["sequence_path"]), semantics)
    if chunk_data.soft_labels is not None and \
            chunk_data.soft_labels.shape[2] != config.model.num_classes:
        raise ConfigError(f"soft labels have {chunk_data.soft_labels.shape[2]} classes, "
                          f"config.model.num_classes is {config.model.num_classes}")


def train_chunk(chunk_data: ChunkData, semantics=None, config: TrainConfig | None = None, *,
                progress: Progress | None = None, checkpoint_dir: str | Path | None = None,
                clock: PhaseClock | None = None,
                on_checkpoint: Callable[[int, Path], None] | None = None,
                on_step: StepCallback | None = None) -> GaussianModel:
    """Fit the chunk's Gaussians; returns the model (``model.config.sharpness`` = final k).

    semantics: None when ``chunk_data.soft_labels`` is filled, else a SemanticSource used with the
    sequence at ``chunk_data.meta['sequence_path']``. progress(step, total, losses) is called
    every ``config.log_every`` steps and at the end. clock: a PhaseClock to read the phases'
    wall seconds and the steps run from afterwards. on_checkpoint(step, path) is called after
    each checkpoint is written (the pipeline copies it to its shared store). on_step (a
    StepCallback) is called after every step, after progress and the checkpoint; when it
    returns True training stops there and the model is finished as at the schedule's end.
    """
    config = config or TrainConfig()
    _fill_labels(chunk_data, semantics, config)
    device = resolve_device(config.device)
    torch.manual_seed(config.seed)
    clock = clock or PhaseClock()
    views = build_views(chunk_data, config, device)
    clock.lap("views")
    ckpt = None if checkpoint_dir is None else Path(checkpoint_dir)
    run = _setup(chunk_data, config, device, views, ckpt)
    config.strategy.check_sanity(run.model, run.optimizers)
    clock.lap("init")
    steps_reached = _run_steps(run, views, config, ckpt, progress, on_checkpoint, on_step)
    clock.lap("steps")
    _finish(run, views, config, steps_reached)
    clock.lap("lift")
    clock.steps = steps_reached - run.start
    return run.model


class PhaseClock:
    """Wall seconds of consecutive phases (what a chunk's training time goes to): views,
    init, steps, lift; ``steps`` = the optimisation steps run (fewer after a resume or a stop)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.steps = 0
        self.last_lap = time.perf_counter()  # when the latest phase ended (steps start at "init")

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.seconds[phase] = round(now - self.last_lap, 3)
        self.last_lap = now
