"""The native CPU backend: a C++ torch extension for the projection (csrc/project.cpp) and for
tile binning and the compositor's forward and backward (csrc/rasterize.cpp), built just in time
at first use.

Which path renders on CPU: `rasterize(backend="native")` (or the config key `train.backend`)
forces the extension and fails if it cannot be built; `backend="torch"` forces pure torch;
`backend="auto"` follows $SPLATLABEL_NATIVE_RENDER: "auto" (the default: native when it builds,
else pure torch after one warning), "on" (native or an error), "off" (pure torch, nothing is
built).

The build lands in $SPLATLABEL_NATIVE_BUILD_DIR, else $TORCH_EXTENSIONS_DIR/splatlabel, else
~/.cache/splatlabel/native, in a folder named by the torch version, the Python version and a hash
of the sources and flags, so a changed source or torch never loads a stale library. An flock
(released by the kernel when its holder dies) serialises builds between processes; torch's own
lock file, which a killed build leaves behind and which would make every later build wait
forever, is removed by whoever holds the flock. A finished build is marked by a file written
after the library imported once; later processes import it directly, without the compiler.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import re
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import torch
from torch import Tensor

from splatlabel.errors import ConfigError, SplatLabelError
from splatlabel.render.rules import RenderRules
from splatlabel.render.tiles import DepthOrder

MODE_ENV = "SPLATLABEL_NATIVE_RENDER"  # "auto" | "on" | "off": what backend="auto" uses on CPU
DEFAULT_MODE = "auto"  # without the variable: native where it builds (docs/DECISIONS.md)
BUILD_DIR_ENV = "SPLATLABEL_NATIVE_BUILD_DIR"  # where builds go (else the defaults above)
MODES = {"auto": "auto", "": "auto", "on": "on", "1": "on", "true": "on", "native": "on",
         "off": "off", "0": "off", "false": "off", "torch": "off"}
CSRC = Path(__file__).parent / "csrc"
SOURCES = tuple(CSRC / name for name in ("rasterize.cpp", "project.cpp", "bindings.cpp"))
HEADERS = (CSRC / "ops.h",)  # not compiled alone, but part of the build's digest
EXTENSION_PREFIX = "splatlabel_raster"
HASH_CHARS = 12  # of the sources-and-flags digest in the folder name
# -O3 for speed; no fused multiply-add, so forward and backward round alpha and transmittance
# the same way and stop at the same Gaussian
BASE_CFLAGS = ("-O3", "-ffp-contract=off")
OPENMP_FLAGS = ("-fopenmp", "-DAT_PARALLEL_OPENMP")  # only when torch's pool is OpenMP
BUILD_WAIT_S = 900.0  # longest wait for another process's build before falling back
LOCK_POLL_S = 0.5  # seconds between tries for another process's build lock
REASON_CHARS = 600  # of a build's error kept in the warning
ERROR_LINES = 3  # compiler lines naming an error kept in it
ERROR_WORDS = ("error", "not found", "no such file")  # what marks such a line (lower case)
NINJA_PROGRESS = ": ["  # where ninja's "[1/2] c++ ..." starts inside torch's build error
MARKER_SUFFIX = ".ok"


class NativeUnavailable(SplatLabelError):
    """The native rasterizer was required (backend or $SPLATLABEL_NATIVE_RENDER) but cannot load."""


def native_mode() -> str:
    """$SPLATLABEL_NATIVE_RENDER as "auto", "on" or "off"."""
    value = os.environ.get(MODE_ENV, DEFAULT_MODE).strip().lower()
    if value not in MODES:
        raise ConfigError(f"{MODE_ENV}={value!r}: expected auto, on or off")
    return MODES[value]


def torch_uses_openmp() -> bool:
    return "parallel backend: OpenMP" in torch.__config__.parallel_info()


def compile_flags() -> list[str]:
    return list(BASE_CFLAGS) + (list(OPENMP_FLAGS) if torch_uses_openmp() else [])


def link_flags() -> list[str]:
    return ["-fopenmp"] if torch_uses_openmp() else []


def extension_name() -> str:
    """The library's name: torch and Python versions plus a digest of the sources and flags."""
    digest = hashlib.sha256()
    for path in SOURCES + HEADERS:
        digest.update(path.read_bytes())
    digest.update(" ".join(compile_flags() + link_flags()).encode())
    tag = re.sub(r"\W", "_", f"t{torch.__version__}_py{sys.version_info[0]}{sys.version_info[1]}")
    return f"{EXTENSION_PREFIX}_{tag}_{digest.hexdigest()[:HASH_CHARS]}"


def build_root() -> Path:
    if os.environ.get(BUILD_DIR_ENV):
        return Path(os.environ[BUILD_DIR_ENV])
    if os.environ.get("TORCH_EXTENSIONS_DIR"):
        return Path(os.environ["TORCH_EXTENSIONS_DIR"]) / "splatlabel"
    return Path.home() / ".cache" / "splatlabel" / "native"


@contextlib.contextmanager
def exclusive(lock_path: Path, timeout_s: float | None = None):
    """Holds an flock on lock_path (waiting at most timeout_s, default BUILD_WAIT_S); the kernel
    drops it if this process dies."""
    import fcntl

    timeout_s = BUILD_WAIT_S if timeout_s is None else timeout_s
    with open(lock_path, "a+") as handle:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise NativeUnavailable(f"another process held {lock_path} for over "
                                            f"{timeout_s:.0f} s") from None
                time.sleep(LOCK_POLL_S)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def ninja_on_path():
    """The `ninja` wheel's binary on PATH (a venv's bin is not on PATH unless activated)."""
    try:
        import ninja

        extra = [ninja.BIN_DIR]
    except (ImportError, AttributeError):
        extra = []
    extra.append(str(Path(sys.executable).parent))
    before = os.environ.get("PATH", "")
    os.environ["PATH"] = os.pathsep.join(extra + [before])
    try:
        yield
    finally:
        os.environ["PATH"] = before


def import_library(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compile_library(name: str, folder: Path) -> ModuleType:
    """Builds with torch.utils.cpp_extension (call holding the flock); torch's own warnings
    (e.g. about a compiler it cannot run) are folded into the error if the build fails."""
    from torch.utils import cpp_extension

    baton = folder / "lock"
    baton.unlink(missing_ok=True)  # only the flock holder builds: a leftover is a dead build's
    with ninja_on_path(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            return cpp_extension.load(name=name, sources=[str(p) for p in SOURCES],
                                      extra_cflags=compile_flags(), extra_ldflags=link_flags(),
                                      build_directory=str(folder), verbose=False)
        except Exception as exc:
            notes = "; ".join(str(w.message) for w in caught)
            raise NativeUnavailable(build_error_summary(exc)
                                    + (f" ({notes})" if notes else "")) from exc


def build_error_summary(exc: Exception) -> str:
    """The first line of a failed build's error and its compiler's first error lines (the full
    command lines before them would fill the warning without saying what went wrong)."""
    lines = str(exc).splitlines() or [""]
    head = lines[0].split(NINJA_PROGRESS, 1)[0]  # torch's message, before ninja's first command
    errors = [line.strip() for line in lines[1:]
              if any(word in line.lower() for word in ERROR_WORDS)]
    return "; ".join([f"{type(exc).__name__}: {head}"] + errors[:ERROR_LINES])


@dataclass
class NativeStatus:
    """What loading the extension did in this process."""

    module: ModuleType | None = None
    error: str | None = None  # why it is unavailable
    build_seconds: float | None = None  # compile time when this process built it, else None
    folder: Path | None = None


class NativeLoader:
    """Loads (building at most once) the extension; one per process, see `LOADER`."""

    def __init__(self, root: Path | None = None) -> None:
        self.root = root
        self.status: NativeStatus | None = None
        self.warned = False

    def load(self, required: bool) -> ModuleType | None:
        """The extension module; None (after one warning per process) when it cannot be had,
        or NativeUnavailable when required."""
        if self.status is None:
            self.status = self._load()
        if self.status.module is None:
            if required:
                raise NativeUnavailable(f"native CPU rasterizer unavailable: {self.status.error}")
            if not self.warned:
                self.warned = True
                warnings.warn(f"splatlabel: the native CPU rasterizer is unavailable "
                              f"({self.status.error}); rendering with the pure-torch backend "
                              f"(slower). Set {MODE_ENV}=off to skip the build, or =on to make "
                              "this an error.", RuntimeWarning, stacklevel=3)
        return self.status.module

    def _load(self) -> NativeStatus:
        name = extension_name()
        folder = (self.root or build_root()) / name
        try:
            folder.mkdir(parents=True, exist_ok=True)
            library, marker = folder / f"{name}.so", folder / f"{name}{MARKER_SUFFIX}"
            if marker.exists() and library.exists():
                return NativeStatus(import_library(name, library), folder=folder)
            with exclusive(folder.parent / f"{name}.lock"):
                if marker.exists() and library.exists():  # built while this process waited
                    return NativeStatus(import_library(name, library), folder=folder)
                return self._build(name, folder, marker)
        except (OSError, ImportError, NativeUnavailable) as exc:
            return NativeStatus(error=str(exc)[:REASON_CHARS], folder=folder)

    @staticmethod
    def _build(name: str, folder: Path, marker: Path) -> NativeStatus:
        print(f"splatlabel: compiling the native CPU rasterizer into {folder} (once per torch "
              "version and source; about a minute)", file=sys.stderr, flush=True)
        start = time.perf_counter()
        module = compile_library(name, folder)
        seconds = time.perf_counter() - start
        marker.write_text(f"built in {seconds:.1f} s with torch {torch.__version__}\n")
        print(f"splatlabel: native CPU rasterizer built in {seconds:.1f} s", file=sys.stderr,
              flush=True)
        return NativeStatus(module, build_seconds=seconds, folder=folder)


LOADER = NativeLoader()


def native_module(required: bool) -> ModuleType | None:
    """The process's extension (see NativeLoader.load)."""
    return LOADER.load(required)


def auto_native() -> ModuleType | None:
    """The extension if backend="auto" should use it on CPU ($SPLATLABEL_NATIVE_RENDER)."""
    mode = native_mode()
    if mode == "off":
        return None
    return native_module(required=mode == "on")


def tile_rectangles(order: DepthOrder) -> tuple[Tensor, Tensor]:
    """order's tile rectangles (lo, hi) [V, 2] int64, contiguous, clamped into the grid: lo to
    0..tiles, hi to -1..tiles - 1, so an empty rectangle stays empty and a corrupt one (a NaN
    bound cast to int64) can never send the extension's loops outside the grid."""
    layout = order.layout
    last = torch.tensor([layout.tiles_x - 1, layout.tiles_y - 1], dtype=torch.long)
    lo = torch.minimum(order.lo.clamp_min(0), last + 1).contiguous()
    hi = torch.minimum(order.hi.clamp_min(-1), last).contiguous()
    return lo, hi


class NativeComposite(torch.autograd.Function):
    """(means2d [N,2], conics [N,3], opacities [N], colors [N,C]) -> (image [H,W,C], alpha [H,W]).

    The non-tensor arguments (DepthOrder, RenderRules, tile size, image size, module) get no
    gradient. Forward keeps the tile lists; backward recomputes each pixel front to back."""

    @staticmethod
    def forward(ctx, means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor,
                order: DepthOrder, rules: RenderRules, tile_size: int, size: tuple[int, int],
                module: ModuleType):
        width, height = size
        inputs = [t.detach().contiguous() for t in (means2d, conics, opacities, colors)]
        ids, lo, hi = order.ids.contiguous(), *tile_rectangles(order)
        tile_start, tile_ids, pair_start, pair_rank = module.bin_tiles(
            ids, lo, hi, tile_size, width, height)
        thresholds = (rules.alpha_min, rules.alpha_max, rules.transmittance_min)
        image, trans, used = module.forward(*inputs, tile_start, tile_ids, tile_size, width,
                                            height, *thresholds)
        ctx.save_for_backward(*inputs, image, trans)
        ctx.bins = (tile_start, tile_ids, used, ids, lo, hi, pair_start, pair_rank)
        ctx.args = (tile_size, width, height, *thresholds)
        ctx.module = module
        return image, 1.0 - trans

    @staticmethod
    def backward(ctx, g_image: Tensor, g_alpha: Tensor):
        means2d, conics, opacities, colors, image, trans = ctx.saved_tensors
        g_image = torch.zeros_like(image) if g_image is None else g_image.contiguous()
        g_alpha = torch.zeros_like(trans) if g_alpha is None else g_alpha.contiguous()
        g_means, g_conics, g_log_o, g_colors = ctx.module.backward(
            means2d, conics, opacities, colors, image, trans, g_image, g_alpha, *ctx.bins,
            *ctx.args)
        g_opac = g_log_o / opacities.clamp_min(torch.finfo(opacities.dtype).tiny)
        return g_means, g_conics, g_opac, g_colors, None, None, None, None, None


def composite_native(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor,
                     order: DepthOrder, rules: RenderRules, tile_size: int, width: int,
                     height: int, module: ModuleType):
    """Image colors [H, W, C] and alpha [H, W] composited by the extension.

    means2d [N, 2], conics [N, 3], opacities [N], colors [N, C] (one dtype: float32 or float64).
    """
    if means2d.device.type != "cpu":
        raise ConfigError(f"backend 'native' renders CPU tensors, got {means2d.device}")
    return NativeComposite.apply(means2d, conics, opacities, colors, order, rules, tile_size,
                                 (width, height), module)
