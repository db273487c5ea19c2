"""Render benchmark: the torch tile backend (custom backward and plain autograd) against a dense
reference (every Gaussian against every pixel, no tiles), same scenes, same run.

    python benchmarks/render.py [--sizes 5000 20000 100000] [--repeats 5] [--dense-max 20000]

Scene: N Gaussians uniformly inside the frustum 3-50 m ahead, scales 5-50 cm, opacities 0.05-1,
320x96 pinhole (KITTI focal length scaled), D = 23 features (+ depth), float32. Each measurement
runs in a fresh process so the peak RSS it reports belongs to that renderer alone.
"""

from __future__ import annotations

import argparse
import resource
import time
from dataclasses import dataclass

import torch
from isolated import run_child

WIDTH, HEIGHT, CHANNELS = 320, 96, 23
FOCAL = 185.0  # KITTI's 718 px focal length scaled to a 320 px wide image
DENSE_BLOCK_ELEMENTS = 4_000_000  # pixels x Gaussians per block of the dense renderer


@dataclass(frozen=True)
class SceneSpec:
    """The benchmark's random scene."""

    n: int  # number of Gaussians
    depth_range: tuple[float, float] = (3.0, 50.0)  # metres ahead of the camera
    scale_range: tuple[float, float] = (0.05, 0.5)  # metres (linear scales)
    opacity_range: tuple[float, float] = (0.05, 1.0)  # post-activation
    seed: int = 0  # generator seed


def make_scene(spec: SceneSpec, dtype=torch.float32):
    """(dict of leaf tensors means/quats/scales/opacities/features, viewmat [4,4], K [3,3])."""
    g = torch.Generator().manual_seed(spec.seed)
    uniform = lambda lo, hi, *shape: torch.rand(*shape, generator=g) * (hi - lo) + lo  # noqa: E731
    z = uniform(*spec.depth_range, spec.n)
    u, v = uniform(0, WIDTH, spec.n), uniform(0, HEIGHT, spec.n)
    K = torch.tensor([[FOCAL, 0, WIDTH / 2], [0, FOCAL, HEIGHT / 2], [0, 0, 1]])
    means = torch.stack([(u - K[0, 2]) * z / FOCAL, (v - K[1, 2]) * z / FOCAL, z], dim=-1)
    scene = {"means": means, "quats": torch.randn(spec.n, 4, generator=g),
             "scales": uniform(*spec.scale_range, spec.n, 3),
             "opacities": uniform(*spec.opacity_range, spec.n),
             "features": torch.randn(spec.n, CHANNELS, generator=g)}
    scene = {k: t.to(dtype).requires_grad_(True) for k, t in scene.items()}
    return scene, torch.eye(4, dtype=dtype), K.to(dtype)


def _dense_block(pix, mean2d, conic, opac, colors):
    """features+depth [S, C] and alpha [S] of pixel centres pix [S, 2] against every Gaussian
    (depth-sorted rows of mean2d [V, 2], conic [V, 3], opac [V], colors [V, C]); no early stop."""
    from splatlabel.render.rules import GSPLAT_RULES as R

    d = mean2d[None] - pix[:, None]
    sigma = 0.5 * (conic[:, 0] * d[..., 0] ** 2 + conic[:, 2] * d[..., 1] ** 2) \
        + conic[:, 1] * d[..., 0] * d[..., 1]
    alpha = (opac * torch.exp(-sigma)).clamp_max(R.alpha_max)
    alpha = torch.where((sigma >= 0) & (alpha >= R.alpha_min), alpha, torch.zeros_like(alpha))
    after = torch.cumprod(1 - alpha, 1)
    keep = after > R.transmittance_min
    weights = torch.where(keep, alpha * after / (1 - alpha), torch.zeros_like(alpha))
    return weights @ colors, weights.sum(1)


def dense_render_and_backward(scene, viewmat, K):
    """(forward s, backward s) of the dense reference: every pixel against every Gaussian, pixel
    blocks recomputed in backward (manual checkpointing keeps memory to one block)."""
    from splatlabel.render.projection import project_gaussians
    from splatlabel.render.rules import GSPLAT_RULES as R

    start = time.perf_counter()
    proj = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["opacities"],
                             viewmat, K, WIDTH, HEIGHT)
    order = torch.argsort(torch.where(proj.visible, proj.depths, torch.inf).detach())
    order = order[proj.visible[order]]
    colors = torch.cat([scene["features"], proj.depths[:, None]], 1)
    inputs = [proj.means2d[order], proj.conics[order], scene["opacities"][order], colors[order]]
    leaves = [t.detach().requires_grad_(True) for t in inputs]
    ys, xs = torch.meshgrid(torch.arange(HEIGHT) + 0.5, torch.arange(WIDTH) + 0.5, indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1).to(proj.means2d.dtype)
    step = max(64, DENSE_BLOCK_ELEMENTS // max(len(order), 1))
    blocks = [pix[i:i + step] for i in range(0, len(pix), step)]
    with torch.no_grad():
        for block in blocks:
            _dense_block(block, *leaves)
    mid = time.perf_counter()
    for block in blocks:  # the benchmark loss is a sum over pixels, so blocks backprop separately
        out, alpha = _dense_block(block, *leaves)
        depth = out[:, -1] / alpha.clamp_min(R.depth_alpha_floor)
        (out[:, :-1].sum() + alpha.sum() + 0.01 * depth.sum()).backward()
    torch.autograd.backward(inputs, [t.grad for t in leaves])
    return mid - start, time.perf_counter() - mid


def _render_and_backward(method: str, scene, viewmat, K):
    """(forward s, backward s) of one render and the benchmark loss."""
    from splatlabel.render import rasterize

    if method == "dense":
        return dense_render_and_backward(scene, viewmat, K)
    start = time.perf_counter()
    out = rasterize(*scene.values(), viewmat, K, WIDTH, HEIGHT, backend=method)
    mid = time.perf_counter()
    (out.features.sum() + out.alpha.sum() + 0.01 * out.depth.sum()).backward()
    return mid - start, time.perf_counter() - mid


def measure(method: str, n: int, repeats: int, threads: int, queue) -> None:
    """Median forward and backward seconds and peak RSS of one renderer (run in a child process)."""
    torch.set_num_threads(threads)
    scene, viewmat, K = make_scene(SceneSpec(n))
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    fwd, bwd, cpu = [], [], []
    for _ in range(repeats + 1):  # the first run warms up
        for t in scene.values():
            t.grad = None
        start_cpu = time.process_time()
        f, b = _render_and_backward(method, scene, viewmat, K)
        fwd.append(f)
        bwd.append(b)
        cpu.append(time.process_time() - start_cpu)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    median = lambda xs: sorted(xs[1:])[len(xs[1:]) // 2]  # noqa: E731
    # ru_maxrss is in KiB on Linux
    queue.put((median(fwd), median(bwd), peak / 2**20, (peak - base_rss) / 2**20, median(cpu)))


def run_isolated(method: str, n: int, repeats: int, threads: int):
    return run_child(measure, method, n, repeats, threads)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 100000])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs after one warm-up")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (dev machine: 2)")
    parser.add_argument("--dense-repeats", type=int, default=1, help="timed runs of the dense one")
    parser.add_argument("--dense-max", type=int, default=20000,
                        help="skip the dense reference above this N (time and memory)")
    parser.add_argument("--methods", nargs="+", default=["torch", "torch-autograd", "dense"])
    args = parser.parse_args()
    print(f"{WIDTH}x{HEIGHT}, D={CHANNELS}+depth, float32, {args.threads} threads, median of "
          f"{args.repeats} ({args.dense_repeats} for dense); ms are wall-clock, cpu = process CPU "
          f"time of fwd+bwd; peak = max RSS of the process, +GB = above its state before rendering")
    print(f"{'N':>7} {'method':>15} {'fwd ms':>8} {'bwd ms':>8} {'total ms':>9} "
          f"{'peak GB':>8} {'+GB':>6} {'cpu ms':>8} {'x torch':>8}")
    for n in args.sizes:
        rows = {}
        for method in args.methods:
            if method == "dense" and n > args.dense_max:
                print(f"{n:>7} {method:>15}  skipped (N > --dense-max)")
                continue
            repeats = args.dense_repeats if method == "dense" else args.repeats
            rows[method] = run_isolated(method, n, repeats, args.threads)
            f, b, peak, extra, cpu = rows[method]
            ref = rows.get("torch")
            ratio = f"{(f + b) / sum(ref[:2]):8.2f}" if ref else f"{'':>8}"
            print(f"{n:>7} {method:>15} {f * 1e3:8.1f} {b * 1e3:8.1f} {(f + b) * 1e3:9.1f} "
                  f"{peak:8.2f} {extra:6.2f} {cpu * 1e3:8.1f} {ratio}", flush=True)


if __name__ == "__main__":
    main()
