"""The job's command line, generated from its configuration tree (pipeline.config.JobConfig).

Every setting of the tree is an option `--<dotted.path> VALUE` whose help is the field's comment;
the common ones also have a short flag (`--preset`, `--semantics`, `--voxel-size`, ...), listed
in SHORT_FLAGS with the path they set. Values apply in this order: the --demo's, a --config
file's, then the command line's in the order given.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from splatlabel.errors import ConfigError, SplatLabelError
from splatlabel.utils.configtree import (
    Leaf,
    field_docs,
    flatten,
    leaves,
    nearest_path,
    parse_text,
    type_name,
)

from .config import (
    DEFAULT_PRESET,
    TINY_JOB,
    VERIFY_MODES,
    VOXEL_SIZE_DOC,
    VOXEL_SIZE_KEY,
    JobConfig,
    build_job,
    dump_job,
    read_config_file,
)

USAGE = """Label a recorded sequence with SplatLabel on Ray: 3D point labels, confidences and
semantic occupancy.

    python jobs/label_sequence.py --sequence DATA/sequences/00 --out runs/store \\
        --semantics segmenter --segmenter-model MODEL.tflite      # the 2D source is required
    python jobs/label_sequence.py --demo --out runs/demo            # synthetic, tiny, embedded Ray
    ray job submit --working-dir . -- python jobs/label_sequence.py --sequence ... --out s3://...
        --semantics segmenter --segmenter-model s3://.../MODEL.tflite
    python jobs/label_sequence.py --config runs/store/work/00/config.yaml   # re-run a run
    python jobs/label_sequence.py status --out runs/store           # what is done / failed

Re-running the same command resumes: committed units are skipped, failed ones are retried.
"""
USAGE_LINE = "label_sequence.py [-h] [--demo | --sequence SEQ] --out STORE [options]"
DEMO_FRAMES = 30  # frames of the --demo sequence: 3 chunks of about 1 s at 10 Hz
DEMO_SCENE = "urban"  # synthetic scene preset of the demo
DEMO_INPUT = "demo-input"  # the demo's sequence is generated under STORE/demo-input/
TREE_GROUP = "every setting (--<path> VALUE; bools: true/false, lists: comma-separated)"
TRAIN_PREFIX = "train."  # the settings whose defaults come from the preset


@dataclass(frozen=True)
class ShortFlag:
    """A short command-line name of one setting of the tree."""

    flag: str  # e.g. "--chunk-length"
    path: str  # the dotted path it sets, e.g. "chunking.length_s"
    const: Any = None  # a switch: the value it sets (None: the flag takes a value)
    choices: Callable[[], tuple[str, ...]] | None = None  # the values it accepts
    nargs: str | None = None  # "?" = the value may be left out (then `const`)


def presets() -> tuple[str, ...]:
    from splatlabel.train.config import PRESETS

    return tuple(PRESETS)


def sources() -> tuple[str, ...]:
    from splatlabel.semantics.config import SEMANTIC_SOURCES

    return SEMANTIC_SOURCES


def noise_presets() -> tuple[str, ...]:
    from splatlabel.semantics.noise import NOISE_PRESETS

    return tuple(NOISE_PRESETS)


def occupancy_geometries() -> tuple[str, ...]:
    from splatlabel.extract.config import OCCUPANCY_GEOMETRIES

    return OCCUPANCY_GEOMETRIES


def ablations() -> dict[str, str]:
    """The training ablation switches and their field comments."""
    from splatlabel.train.config import AblationConfig

    docs = field_docs(AblationConfig)
    return {f.name: docs.get(f.name, "") for f in fields(AblationConfig)}


ABLATION_FLAG = "--ablation"  # repeatable: --ablation NAME sets ABLATION_PATH.NAME true
ABLATION_PATH = "train.ablation"  # the training ablation switches (AblationConfig)
VOXEL_SIZE_FLAG = "--voxel-size"  # sets the occupancy grid's voxel size, keeping its extent

# Short flags: (group title, flags). Each sets the path it names (help: that field's comment).
SHORT_FLAGS: tuple[tuple[str, tuple[ShortFlag, ...]], ...] = (
    ("input and output", (
        ShortFlag("--sequence", "sequence"), ShortFlag("--out", "store"))),
    ("chunks", (
        ShortFlag("--chunk-length", "chunking.length_s"),
        ShortFlag("--chunk-overlap", "chunking.overlap_frames"))),
    ("2D semantics", (
        ShortFlag("--semantics", "semantics.source", choices=sources),
        ShortFlag("--segmenter-model", "semantics.segmenter_model"),
        ShortFlag("--segmenter-classes", "semantics.segmenter_classes"),
        ShortFlag("--sam3-checkpoint", "semantics.sam3_checkpoint"),
        ShortFlag("--oracle-noise", "semantics.oracle_noise", choices=noise_presets),
        ShortFlag("--parquet-store", "semantics.parquet_store"),
        ShortFlag("--semantics-seed", "semantics.seed"))),
    ("training", (
        ShortFlag("--preset", "preset", choices=presets),
        ShortFlag("--seed", "train.seed"),
        ShortFlag("--iterations", "train.optim.steps"),
        ShortFlag("--no-resume", "checkpoints.resume", const=False),
        ShortFlag("--checkpoint-every", "train.checkpoint_every"),
        ShortFlag("--checkpoint-upload-s", "checkpoints.upload_every_s"),
        ShortFlag("--no-checkpoint-upload", "checkpoints.upload", const=False))),
    ("outputs", (
        ShortFlag("--outputs", "outputs.kinds"),
        ShortFlag("--frames-per-batch", "outputs.frames_per_batch"),
        ShortFlag("--keep-probabilities", "extract.points.keep_probs", const=True),
        ShortFlag("--no-geometry-filter", "extract.geometry_filter", const=False),
        ShortFlag("--no-view-check", "extract.view_check.enabled", const=False),
        ShortFlag("--no-completion", "extract.completion.enabled", const=False),
        ShortFlag("--no-view-fusion", "extract.fusion.enabled", const=False),
        ShortFlag("--occupancy-geometry", "extract.occupancy.geometry",
                  choices=occupancy_geometries),
        ShortFlag("--no-evaluate", "evaluate", const=False))),
    ("running", (
        ShortFlag("--force", "force", const=True),
        ShortFlag("--only-chunks", "only_chunks"),
        ShortFlag("--address", "cluster.address"),
        ShortFlag("--connect-timeout", "cluster.connect_timeout_s"),
        ShortFlag("--num-cpus", "cluster.num_cpus"),
        ShortFlag("--train-gpus", "cluster.train_gpus"),
        ShortFlag("--train-cpus", "cluster.train_cpus"),
        ShortFlag("--max-retries", "cluster.max_retries"),
        ShortFlag("--verify", "verify.mode", const="sha256", nargs="?",
                  choices=lambda: VERIFY_MODES),
        ShortFlag("--wait-for-driver", "lock.wait", const=True),
        ShortFlag("--skip-bad-frames", "skip_bad_frames", const=True))),
)


def record(namespace: argparse.Namespace, path: str, value: Any) -> None:
    """Set `path = value` in a new settings dict (the parser's default one is shared by every
    parse)."""
    namespace.settings = {**namespace.settings, path: value}


class SetValue(argparse.Action):
    """Records `path = value` in the namespace's `settings`, the value parsed by its type."""

    def __init__(self, option_strings, dest, leaf: Leaf, const=None, **kwargs):
        self.leaf = leaf
        super().__init__(option_strings, dest, const=const, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        if values is None or self.nargs == 0:
            value = self.const
        else:
            try:
                value = parse_text(values, self.leaf.type, self.leaf.path)
            except ConfigError as exc:
                parser.error(f"{option_string}: {exc}")
        record(namespace, self.leaf.path, value)


class SwitchOn(argparse.Action):
    """`--ablation NAME`: sets train.ablation.NAME to true (repeatable)."""

    def __call__(self, parser, namespace, values, option_string=None):
        record(namespace, f"{ABLATION_PATH}.{values}", True)


class VoxelSize(argparse.Action):
    """`--voxel-size M`: recorded apart, applied after the tree (the grid keeps its extent)."""

    def __call__(self, parser, namespace, values, option_string=None):
        namespace.voxel_size = values


def default_tree() -> JobConfig:
    """The job's defaults (the default preset's training), for help texts."""
    return JobConfig()


def help_of(leaf: Leaf) -> str:
    """A setting's help: its comment and its default (the default preset's, for training)."""
    where = f"{DEFAULT_PRESET} preset: " if leaf.path.startswith(TRAIN_PREFIX) else ""
    shown = "none" if leaf.value is None else leaf.value
    doc = leaf.doc.replace("%", "%%")
    return f"{doc} [{type_name(leaf.type)}; {where}{shown}]"


def same_as(short: ShortFlag) -> str:
    """The dotted option a short flag stands for, as a help suffix ('' where it is the same)."""
    if short.const is not None and short.nargs is None:
        value = str(short.const).lower() if isinstance(short.const, bool) else short.const
        return f" (sets --{short.path} {value})"
    return "" if short.flag == f"--{short.path}" else f" (= --{short.path})"


def add_short_flags(parser: argparse.ArgumentParser, by_path: dict[str, Leaf]) -> None:
    """The SHORT_FLAGS groups, their help from the fields they set."""
    for title, flags in SHORT_FLAGS:
        group = parser.add_argument_group(title)
        for short in flags:
            leaf = by_path[short.path]
            text = help_of(leaf) + same_as(short)
            choices = short.choices() if short.choices else None
            if short.const is not None and short.nargs is None:
                group.add_argument(short.flag, action=SetValue, leaf=leaf, nargs=0,
                                   const=short.const, help=text)
            else:
                group.add_argument(short.flag, action=SetValue, leaf=leaf, nargs=short.nargs,
                                   const=short.const, choices=choices, help=text)
        if title == "training":
            switches = ablations()
            group.add_argument(ABLATION_FLAG, action=SwitchOn, choices=tuple(switches),
                               help="switch on one of the paper's training ablations "
                               f"(repeatable; = --{ABLATION_PATH}.NAME true): " + "; ".join(
                                   f"{name}: {doc}" for name, doc in switches.items()))
        if title == "outputs":
            group.add_argument(VOXEL_SIZE_FLAG, type=float, action=VoxelSize,
                               help=f"{VOXEL_SIZE_DOC} (= {VOXEL_SIZE_KEY}: in a config file)")


def build_parser() -> argparse.ArgumentParser:
    """The job's parser: run options, the short flags, then every setting of the tree."""
    p = argparse.ArgumentParser(prog="label_sequence.py", description=USAGE, usage=USAGE_LINE,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                allow_abbrev=False)
    p.set_defaults(settings={}, voxel_size=None)
    run = p.add_argument_group("run")
    run.add_argument("--demo", action="store_true", help=f"generate a {DEMO_FRAMES}-frame "
                     f"synthetic sequence (under STORE/{DEMO_INPUT}/) and label it with the tiny "
                     "preset and oracle semantics")
    run.add_argument("--config", help="YAML file of settings (nested or dotted keys), e.g. a "
                     "run's STORE/work/<seq>/config.yaml; command-line values override it")
    run.add_argument("--print-config", action="store_true", help="print the resolved settings "
                     "as YAML (a file --config reads) and exit without running")
    run.add_argument("--inline", action="store_true", help="run every stage in this process, "
                     "without Ray (debugging, overhead baseline)")
    tree = leaves(default_tree())
    add_short_flags(p, {leaf.path: leaf for leaf in tree})
    every = p.add_argument_group(TREE_GROUP)
    taken = {o for action in p._actions for o in action.option_strings}
    for leaf in (leaf for leaf in tree if f"--{leaf.path}" not in taken):
        every.add_argument(f"--{leaf.path}", action=SetValue, leaf=leaf, metavar="VALUE",
                           help=help_of(leaf))
    return p


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The parsed command line; an unknown --option is an error naming the nearest valid one."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        options = [o for a in parser._actions for o in a.option_strings]
        name = unknown[0].split("=", 1)[0]
        near = nearest_path(name, options)
        parser.error(f"unrecognized argument {unknown[0]!r}"
                     + (f"; nearest valid option: {near}" if near else ""))
    return args


def layered_values(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """(base, values): the demo's and the --config file's values, and the command line's."""
    base = dict(TINY_JOB) if args.demo else {}
    if args.config:
        base |= flatten(read_config_file(args.config))
    values = dict(args.settings)
    if args.voxel_size is not None:
        values[VOXEL_SIZE_KEY] = args.voxel_size
    return base, values


def job_config(args: argparse.Namespace, sequence: str | None = None) -> JobConfig:
    """The job the parsed command line asks for: the demo's values, the --config file's, then
    the command line's; `sequence` replaces the input when given. A demo's input is its
    generated sequence beside the store."""
    base, values = layered_values(args)
    if sequence is None and args.demo:
        sequence = str(demo_path((base | values).get("store") or ""))
    return build_job(values | ({"sequence": sequence} if sequence else {}), base)


def demo_path(store: str) -> Path:
    """Where the demo's sequence is generated: beside a local store, in the cache for S3."""
    if not store:
        raise ConfigError("--demo needs --out STORE")
    root = (Path.home() / ".cache" / "splatlabel" if "://" in store else Path(store)) / DEMO_INPUT
    return root / "sequences" / "00"


def demo_sequence(seq: Path) -> None:
    """Generate (once) the demo's synthetic sequence at `seq`, print what it holds (frames,
    points, classes, moving actors)."""
    from splatlabel.data.synthetic import generate_sequence
    from splatlabel.data.synthetic.summary import summarize_sequence

    if not (seq / "times.txt").is_file():
        generate_sequence(seq.parents[1], preset=DEMO_SCENE, seed=0, frames=DEMO_FRAMES)
    print(summarize_sequence(seq), flush=True)


def run(args: argparse.Namespace) -> int:
    """Resolve the job (generating the demo's input), run it, print its summary."""
    from .dag import connect_ray, run_job
    from .summary import print_summary

    cfg = job_config(args)
    if args.print_config:
        print(dump_job(cfg), end="")
        return 0
    if args.demo:
        demo_sequence(Path(cfg.sequence))
    print(connect_ray(cfg) if not args.inline else "running in-process (no Ray)", flush=True)
    report = run_job(cfg, executor="inline" if args.inline else "ray")
    print_summary(report, sys.stdout)
    return report.exit_code


def main(argv: list[str] | None = None) -> int:
    """`label_sequence.py [status] ...`: run a job, or print a store's status."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["status"]:
        from .status import main as status_main

        return status_main(argv[1:])
    args = parse_args(argv)
    try:
        return run(args)
    except SplatLabelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
