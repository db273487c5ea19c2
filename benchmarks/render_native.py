"""Native C++ CPU rasterizer against the pure-torch tile backend: forward + backward time and peak
memory of both, same scenes, one run.

    python benchmarks/render_native.py [--threads 2] [--repeats 5] [--json OUT]

Scenes: N = 18k Gaussians uniformly inside the frustum 3-50 m ahead, scales 5-50 cm, opacities
0.05-1 (benchmarks/render.py's SceneSpec), D = 24 feature channels plus depth composited (and
alpha), float32, at the training width 320x97 (KITTI's 718 px focal length scaled) and at KITTI's
full 1241x376. Loss: sum of features + sum of alpha + 0.01 x sum of depth.

Time: one child process per image size renders with both backends in alternating order, one
warm-up round then --repeats timed rounds; the figure is each backend's median wall-clock
forward + backward. Both backends share the machine's load in the same rounds, so their ratio is
the figure to compare on a busy machine. Memory: a fresh child process per (size, backend) runs
one forward + backward; peak = ru_maxrss (the process's RSS high-water mark) after it minus
ru_maxrss just before it (scene built, extension loaded). `uptime` before and after is recorded.
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from isolated import run_child
from render import SceneSpec  # benchmarks/render.py: the scene's ranges
from run_record import close_record, uptime

KITTI_FOCAL, KITTI_WIDTH = 718.0, 1241  # KITTI's camera: focal length (px) at full width
BACKENDS = ("torch", "native")
CHANNELS = 24  # feature channels (colour + semantic logits + spare); depth is composited too
GAUSSIANS = 18_000
DEPTH_WEIGHT = 0.01  # weight of the depth term in the benchmark loss
KIB_PER_MIB = 1024  # ru_maxrss is in KiB on Linux


@dataclass(frozen=True)
class ImageSize:
    """One benchmark image: its size and the KITTI focal length scaled to its width."""

    width: int
    height: int

    @property
    def focal(self) -> float:
        return KITTI_FOCAL * self.width / KITTI_WIDTH

    def label(self) -> str:
        return f"{self.width}x{self.height}"


SIZES = (ImageSize(320, 97), ImageSize(1241, 376))


def make_scene(spec: SceneSpec, size: ImageSize, channels: int):
    """(dict of float32 leaf tensors means/quats/scales/opacities/features, viewmat, K)."""
    g = torch.Generator().manual_seed(spec.seed)

    def uniform(lo, hi, *shape):
        return torch.rand(*shape, generator=g) * (hi - lo) + lo

    z = uniform(*spec.depth_range, spec.n)
    u, v = uniform(0, size.width, spec.n), uniform(0, size.height, spec.n)
    f = size.focal
    K = torch.tensor([[f, 0, size.width / 2], [0, f, size.height / 2], [0, 0, 1]])
    means = torch.stack([(u - K[0, 2]) * z / f, (v - K[1, 2]) * z / f, z], dim=-1)
    scene = {"means": means, "quats": torch.randn(spec.n, 4, generator=g),
             "scales": uniform(*spec.scale_range, spec.n, 3),
             "opacities": uniform(*spec.opacity_range, spec.n),
             "features": torch.randn(spec.n, channels, generator=g)}
    return {k: t.requires_grad_(True) for k, t in scene.items()}, torch.eye(4), K


def render_once(backend: str, scene, viewmat, K, size: ImageSize):
    """(forward + backward seconds, features [H, W, D]) of one render and the benchmark loss."""
    from splatlabel.render import rasterize

    for t in scene.values():
        t.grad = None
    start = time.perf_counter()
    out = rasterize(*scene.values(), viewmat, K, size.width, size.height, backend=backend)
    (out.features.sum() + out.alpha.sum() + DEPTH_WEIGHT * out.depth.sum()).backward()
    return time.perf_counter() - start, out.features.detach()


def prepare(threads: int, size: ImageSize, n: int, channels: int):
    """Threads set, extension loaded (its build is not measured), the scene built."""
    from splatlabel.render import native

    torch.set_num_threads(threads)
    native.native_module(required=True)
    return make_scene(SceneSpec(n), size, channels)


def time_child(size: ImageSize, n: int, channels: int, repeats: int, threads: int, queue):
    """Alternating rounds of both backends; puts {backend: [seconds]} and the largest pixel
    difference between their images."""
    scene, viewmat, K = prepare(threads, size, n, channels)
    seconds = {b: [] for b in BACKENDS}
    images = {}
    for round_ in range(repeats + 1):  # round 0 warms up
        order = BACKENDS if round_ % 2 == 0 else BACKENDS[::-1]
        for backend in order:
            s, images[backend] = render_once(backend, scene, viewmat, K, size)
            if round_ > 0:
                seconds[backend].append(s)
    diff = float((images["native"] - images["torch"]).abs().max())
    queue.put({"seconds": seconds, "max_abs_diff": diff})


def memory_child(backend: str, size: ImageSize, n: int, channels: int, threads: int, queue):
    """Puts the RSS growth (MiB) of one forward + backward in this fresh process."""
    scene, viewmat, K = prepare(threads, size, n, channels)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    render_once(backend, scene, viewmat, K, size)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    queue.put({"peak_mib": (after - before) / KIB_PER_MIB, "rss_mib": after / KIB_PER_MIB})


def build_note() -> str:
    """How long the extension's first build took (its marker file), built now if needed."""
    from splatlabel.render import native

    native.native_module(required=True)
    status = native.LOADER.status
    if status.build_seconds is not None:
        return f"built in this run in {status.build_seconds:.1f} s"
    marker = status.folder / f"{status.folder.name}{native.MARKER_SUFFIX}"
    return marker.read_text().strip() if marker.exists() else "build time unknown"


def measure_size(size: ImageSize, args) -> dict:
    timing = run_child(time_child, size, args.gaussians, args.channels, args.repeats, args.threads)
    row = {"size": size.label(), "max_abs_diff": timing["max_abs_diff"]}
    for backend in BACKENDS:
        memory = run_child(memory_child, backend, size, args.gaussians, args.channels,
                           args.threads)
        row[backend] = {"median_s": statistics.median(timing["seconds"][backend]),
                        "seconds": timing["seconds"][backend], **memory}
    row["speedup"] = row["torch"]["median_s"] / row["native"]["median_s"]
    row["memory_ratio"] = row["native"]["peak_mib"] / max(row["torch"]["peak_mib"], 1e-9)
    return row


def print_row(row: dict) -> None:
    t, n = row["torch"], row["native"]
    print(f"{row['size']:>9} {t['median_s'] * 1e3:10.1f} {n['median_s'] * 1e3:10.1f} "
          f"{row['speedup']:8.2f}x {t['peak_mib']:9.1f} {n['peak_mib']:9.1f} "
          f"{row['max_abs_diff']:9.1e}", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=2, help="torch threads (dev machine: 2)")
    p.add_argument("--repeats", type=int, default=5, help="timed rounds after one warm-up")
    p.add_argument("--gaussians", type=int, default=GAUSSIANS)
    p.add_argument("--channels", type=int, default=CHANNELS, help="feature channels")
    p.add_argument("--json", type=Path, help="write the results here")
    args = p.parse_args()
    result = {"build": build_note(), "uptime_before": uptime(), "threads": args.threads,
              "repeats": args.repeats, "gaussians": args.gaussians, "channels": args.channels,
              "torch": torch.__version__, "machine": platform.processor() or platform.machine(),
              "sizes": [asdict(s) for s in SIZES], "rows": []}
    print(f"N={args.gaussians}, D={args.channels}+depth, float32, {args.threads} threads, median "
          f"of {args.repeats} alternating rounds; fwd+bwd wall-clock ms; peak = ru_maxrss growth "
          f"of one fwd+bwd in a fresh process (MiB); diff = max |native - torch| of the features")
    print(f"uptime before: {result['uptime_before']}\nextension: {result['build']}")
    print(f"{'size':>9} {'torch ms':>10} {'native ms':>10} {'speedup':>9} {'torch MiB':>9} "
          f"{'nat. MiB':>9} {'diff':>9}")
    for size in SIZES:
        row = measure_size(size, args)
        result["rows"].append(row)
        print_row(row)
    close_record(result, args.json)


if __name__ == "__main__":
    main()
