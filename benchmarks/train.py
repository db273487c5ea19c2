"""Benchmark of the chunk trainer on synthetic chunks with one moving car.

Prints, per chunk length: training time per iteration and per chunk frame, the Gaussian count,
peak memory (process RSS; CUDA peak when on a GPU), the ratio of a training step to a bare
render forward+backward of the same Gaussians (baseline measured in the same run), and the
held-out rendered-semantics pixel accuracy against the noisy 2D labels it learnt from.

    python benchmarks/train.py                      # tiny preset, 20- and 60-frame chunks
    python benchmarks/train.py --frames 20 --steps 300 --json out.json
    python benchmarks/train.py --preset default --budget 240   # stop after 240 s of training

With --budget, training stops at the first step that ends past the wall budget (initialisation
included) and the model is finished as at the schedule's end; the figures then cover the steps
run. `timed_training` is also what benchmarks/gpu_check.py times the GPU and the CPU with.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from splatlabel.data import open_sequence
from splatlabel.data.chunks import split_chunks
from splatlabel.data.synthetic import generate_sequence, load_scene_info
from splatlabel.data.synthetic.config import URBAN, TrafficConfig
from splatlabel.render import rasterize
from splatlabel.semantics import get_source
from splatlabel.train import diagnostics as D
from splatlabel.train import get_preset, load_chunk_data, train_chunk
from splatlabel.train.callbacks import StepCallback, WallBudget
from splatlabel.train.trainer import PhaseClock
from splatlabel.utils.device import resolve_device

HOLDOUT_EVERY = 5  # hold out every 5th frame for the semantic accuracy figure
BASELINE_RENDERS = 10  # bare render forward+backward passes timed for the baseline
TRACE_EVERY = 25  # steps between (step, seconds, Gaussians) samples of a timed run
MAX_TRACE_POINTS = 60  # samples kept of a trace (evenly thinned, the last one kept)
ONE_CAR = dataclasses.replace(URBAN, name="one-car", traffic=TrafficConfig(
    same_direction_cars=1, oncoming_cars=0, crossing_cars=0, trucks=0, pedestrians=0,
    cyclists=0, transient_fraction=0.0))


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work so wall clocks measure it."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


@dataclass
class StepTimer:
    """A step callback that times every step and samples the Gaussian count, stopping where
    `stop` does. Seconds count from the start of the first step (the clock's "init" lap)."""

    clock: PhaseClock  # the clock given to train_chunk
    stop: StepCallback  # decides when training stops (e.g. a WallBudget)
    step_ends: list = field(default_factory=list)  # per step, seconds from the first's start
    trace: list = field(default_factory=list)  # [step, seconds, Gaussians] on logged steps
    origin: float = 0.0  # perf_counter() at the first step's start

    def __call__(self, step: int, total: int, summary: dict[str, float] | None) -> bool:
        if not self.step_ends:
            self.origin = self.clock.last_lap
        seconds = time.perf_counter() - self.origin
        self.step_ends.append(seconds)
        if summary is not None:
            self.trace.append([step, round(seconds, 2), int(summary["gaussians"])])
        return self.stop(step, total, summary)


@dataclass
class TrainRun:
    """One timed training run."""

    model: object  # the trained GaussianModel (finished even when the budget cut it)
    steps_done: int  # optimisation steps run
    schedule_steps: int  # steps of the schedule (config.optim.steps)
    cut: bool  # True when the budget stopped it before the schedule's end
    seconds_total: float  # wall time of train_chunk, initialisation and finishing included
    seconds_steps: float  # wall time from the first step's start to the last step's end
    step_ends: list  # per step, seconds from the first step's start
    trace: list  # [step, seconds, Gaussians] samples
    peak_gpu_mib: float | None  # peak CUDA memory allocated (None on the CPU)


def timed_training(data, config, budget_s: float = math.inf, reserve_s: float = 0.0) -> TrainRun:
    """Train the chunk until its schedule ends or `budget_s` (less `reserve_s`, kept for the
    finishing: semantic lifting) is spent; the config's log_every becomes TRACE_EVERY."""
    config = dataclasses.replace(config, log_every=TRACE_EVERY)
    device = resolve_device(config.device)
    start = time.perf_counter()
    clock = PhaseClock()
    timer = StepTimer(clock, WallBudget(start + max(budget_s - reserve_s, 0.0)))
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    model = train_chunk(data, None, config, clock=clock, on_step=timer)
    synchronize(device)
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None
    return TrainRun(model, clock.steps, config.optim.steps, clock.steps < config.optim.steps,
                    time.perf_counter() - start, timer.step_ends[-1] if timer.step_ends else 0.0,
                    timer.step_ends, timer.trace, peak)


def thinned(trace: list, limit: int = MAX_TRACE_POINTS) -> list:
    """At most `limit` evenly spaced samples of a trace, its last one kept."""
    if len(trace) <= limit:
        return trace
    picks = np.linspace(0, len(trace) - 1, limit).round().astype(int)
    return [trace[i] for i in sorted(set(picks.tolist()))]


def run_figures(run: TrainRun, device: torch.device, backend: str) -> dict:
    """A timed run's figures (JSON values): steps, rates, Gaussians over time, peak memory."""
    rate = run.steps_done / run.seconds_steps if run.seconds_steps > 0 else None
    return {"device": str(device), "backend": backend, "steps_done": run.steps_done,
            "schedule_steps": run.schedule_steps, "cut_by_budget": run.cut,
            "seconds_total": round(run.seconds_total, 1),
            "seconds_steps": round(run.seconds_steps, 2), "steps_per_s": rate,
            "gaussians_start": run.trace[0][2] if run.trace else None,
            "gaussians_end": len(run.model), "gaussians_trace": thinned(run.trace),
            "peak_gpu_mib": run.peak_gpu_mib, "torch_threads": torch.get_num_threads()}


def render_baseline(model, data, backend: str) -> float:
    """Seconds per bare forward+backward render of colour + semantics at the training size."""
    ev = model.evaluate(0.5)
    w, h = data.size
    viewmat = torch.as_tensor(data.viewmat(0, 0), dtype=torch.float32, device=model.device)
    K = torch.as_tensor(data.intrinsics[0], dtype=torch.float32, device=model.device)
    features = torch.rand(len(model), 3 + model.config.num_classes, device=model.device,
                          requires_grad=True)
    synchronize(model.device)
    start = time.perf_counter()
    for _ in range(BASELINE_RENDERS):
        out = rasterize(ev.means.detach(), ev.quats.detach(), ev.scales.detach(),
                        ev.opacities.detach(), features, viewmat, K, w, h, backend=backend)
        (out.features.sum() + out.depth.sum()).backward()
    synchronize(model.device)
    return (time.perf_counter() - start) / BASELINE_RENDERS


def run(frames: int, steps: int | None, preset: str, root: Path,
        budget_s: float = math.inf) -> dict:
    seq_dir = generate_sequence(root / f"f{frames}", seed=0, frames=frames, config=ONE_CAR,
                                workers=1)
    seq = open_sequence(seq_dir)
    cfg = get_preset(preset)
    cfg.data.holdout_every = HOLDOUT_EVERY
    if steps:
        cfg.optim.steps = steps
    chunk = split_chunks(seq.times, length_s=max(20.0, seq.times[-1] + 1.0))[0]
    data = load_chunk_data(seq, chunk, get_source("oracle", noise="realistic", seed=0),
                           cams=cfg.data.cams, image_scale=cfg.data.image_scale,
                           lidar_stride=cfg.data.lidar_stride)
    timed = timed_training(data, cfg, budget_s)
    model, seconds = timed.model, timed.seconds_total
    baseline = render_baseline(model, data, cfg.backend)
    rendered, noisy = [], []
    for f in D.heldout_frames(len(data), HOLDOUT_EVERY):
        gt = D.gt_index_map(seq, int(data.frames[f]), data.cams[0], data.size)
        rendered.append(D.pixel_accuracy(D.render_semantics(model, data, f, 0), gt))
        noisy.append(D.pixel_accuracy(data.soft_labels[f, 0].transpose(1, 2, 0), gt))
    car = next(a for a in load_scene_info(seq_dir).actors if a["moving"])
    poses = np.array([[np.nan] * 4 if p is None else p for p in car["poses"]], dtype=float)
    motion = D.motion_report(model, data, poses, np.array(car["size"]))
    per_it = seconds / timed.steps_done
    result = {"frames": frames, "steps": timed.steps_done, "train_s": seconds,
              "s_per_iteration": per_it, "s_per_chunk_frame": seconds / frames,
              "gaussians": len(model), "peak_rss_mb": peak_rss_mb(),
              "render_fwd_bwd_s": baseline, "step_over_render": per_it / baseline,
              "heldout_acc_rendered": float(np.mean(rendered)),
              "heldout_acc_noisy_2d": float(np.mean(noisy)),
              "image_size": list(data.size), "torch_threads": torch.get_num_threads(),
              "car_mask_mean": motion.actor_mask, "car_box_distance_median": motion.tracking_median,
              "car_motion_error_3_frames_median": motion.motion_median,
              "schedule_steps": cfg.optim.steps, "cut_by_budget": timed.cut}
    if timed.peak_gpu_mib is not None:
        result["cuda_peak_mb"] = timed.peak_gpu_mib
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[20, 60])
    parser.add_argument("--steps", type=int, default=None, help="override the preset's steps")
    parser.add_argument("--preset", default="tiny")
    parser.add_argument("--budget", type=float, default=math.inf,
                        help="wall seconds of training (default: the whole schedule)")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for frames in args.frames:
            r = run(frames, args.steps, args.preset, Path(tmp), args.budget)
            results.append(r)
            print(f"{frames:3d} frames, {r['steps']} steps: {r['train_s']:.1f} s "
                  f"({r['s_per_iteration'] * 1e3:.0f} ms/it = {r['step_over_render']:.2f}x a bare "
                  f"render fwd+bwd of {r['render_fwd_bwd_s'] * 1e3:.0f} ms; "
                  f"{r['s_per_chunk_frame']:.2f} s per chunk frame), {r['gaussians']} Gaussians, "
                  f"peak RSS {r['peak_rss_mb']:.0f} MB; held-out semantics "
                  f"{100 * r['heldout_acc_rendered']:.1f} % vs noisy 2D "
                  f"{100 * r['heldout_acc_noisy_2d']:.1f} %; moving car: mask "
                  f"{r['car_mask_mean']:.2f}, box distance {r['car_box_distance_median']:.2f} m, "
                  f"3-frame motion error {r['car_motion_error_3_frames_median']:.2f} m", flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
