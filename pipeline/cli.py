"""The job's command line: tyro's options of the configuration tree (pipeline.job_tree.JobConfig),
the run options, and short flags.

Every setting of the tree is an option `--<dotted.path> VALUE` whose help is the field's
docstring (`splatlabel.utils.configtree.tree_cli`). The common settings also have a short flag
(`--semantics`, `--iterations`, `--no-view-fusion`, ...; pipeline/cli_flags.py): the command
line is rewritten to the options they stand for before tyro reads it, in the order given. The
tree starts from a job preset (`--preset`, else a --config file's `preset`, else the `demo`
preset with --demo, else `small`); then the --config file's values apply, then the command
line's.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from splatlabel.errors import ConfigError, SplatLabelError
from splatlabel.utils.configtree import flatten, leaves, nearest_path, tree_cli

from .cli_flags import (
    DEMO_FRAMES,
    DEMO_INPUT,
    FLAGS,
    PROG,
    checked,
    flags_help,
    split_arguments,
    usage_error,
)
from .config import PRESET_KEY, JobConfig, dump_job, read_config_file, resolve_job
from .presets import DEMO_PRESET, JOB_PRESETS

VOXEL_SIZE_KEY = "voxel_size"  # the field a config file and --voxel-size set
VOXEL_SIZE_OPTIONS = (f"--{VOXEL_SIZE_KEY}", f"--{VOXEL_SIZE_KEY.replace('_', '-')}")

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
Values (bools: true/false, lists: comma-separated, none for an unset optional value) apply in
this order: the preset's, a --config file's, then the command line's.
"""
DEMO_SCENE = "urban"  # synthetic scene preset of the demo


@dataclass(frozen=True)
class CommandLine:
    """A parsed command line."""

    job: JobConfig
    """The tree with every value set, not yet checked (`job_config` checks it)."""
    demo: bool = False
    """--demo: label a generated synthetic sequence."""
    config: str | None = None
    """--config FILE."""
    print_config: bool = False
    """--print-config: print the resolved tree instead of running it."""
    inline: bool = False
    """--inline: run without Ray."""
    preset: str | None = None
    """--preset NAME, when given."""


def start_tree(run: Mapping[str, Any], tree_args: Sequence[str] = ()) -> JobConfig:
    """The tree the command line's values apply to: the preset it names (else the --config
    file's, else the demo's, else the default), with the --config file's values. A voxel size
    on the command line replaces the file's before the grid is sized, so that the grid is
    resized once, from the grid the file gives."""
    named = run.get("preset")
    if named is not None:
        checked("--preset", named, lambda: tuple(JOB_PRESETS))
        refuse_demo_preset(run, named, "--preset")
    base = {PRESET_KEY: DEMO_PRESET} if run.get("demo") else {}
    if run.get("config"):
        values = flatten(read_config_file(run["config"]))
        refuse_demo_preset(run, values.get(PRESET_KEY, DEMO_PRESET), f"{run['config']}'s preset:")
        if sets_voxel_size(tree_args):
            values.pop(VOXEL_SIZE_KEY, None)
        base |= values
    return resolve_job({PRESET_KEY: named} if named else {}, base)


def sets_voxel_size(tree_args: Sequence[str]) -> bool:
    """Whether the tree's arguments set the voxel size (either spelling of its option)."""
    return any(arg.partition("=")[0] in VOXEL_SIZE_OPTIONS for arg in tree_args)


def refuse_demo_preset(run: Mapping[str, Any], named: str, where: str) -> None:
    """--demo picks the demo preset's whole tree: another preset would replace all of it."""
    if run.get("demo") and named != DEMO_PRESET:
        raise usage_error(f"--demo runs the {DEMO_PRESET} preset and {where} {named} would "
                          "replace its whole tree; set single values instead (--iterations, "
                          "--train.<path>), or label the demo's input without --demo: "
                          f"--sequence STORE/{DEMO_INPUT}/sequences/00 --preset {named} "
                          "--semantics oracle ...")


def unknown_argument(argument: str, job: JobConfig) -> SystemExit:
    """The error for an argument that is no option, naming the nearest valid one."""
    options = [f"--{leaf.path}" for leaf in leaves(job)] + list(FLAGS)
    near = nearest_path(argument.partition("=")[0], options)
    return usage_error(f"unrecognized argument {argument!r}"
                       + (f"; nearest valid option: {near}" if near else ""))


def parse_args(argv: Sequence[str]) -> CommandLine:
    """The parsed command line (--help prints the help and exits). An unknown argument is an
    error naming the nearest valid option; ConfigError on a value a config refuses."""
    run, tree_args = split_arguments(argv)
    job, unknown = tree_cli(start_tree(run, tree_args), tree_args, PROG, f"{USAGE}\n{flags_help()}")
    if unknown:
        raise unknown_argument(unknown[0], job)
    return CommandLine(job=job, **run)


def job_config(args: CommandLine, sequence: str | None = None) -> JobConfig:
    """The checked job the parsed command line asks for; `sequence` replaces the input when
    given. A demo's input is its generated sequence beside the store."""
    cfg = args.job
    if sequence is None and args.demo:
        sequence = str(demo_path(cfg.store or ""))
    if sequence:
        cfg = dataclasses.replace(cfg, sequence=sequence)
    cfg.validate()
    return cfg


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


def run(args: CommandLine) -> int:
    """Resolve the job (generating the demo's input), run it, print its summary."""
    from .job import connect_ray, run_job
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
    try:
        return run(parse_args(argv))
    except SplatLabelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
