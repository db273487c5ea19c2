"""The job's run options and short flags, and how a command line is rewritten onto the options
of the configuration tree (`split_arguments`).

A run option (`--demo`, `--config`, `--print-config`, `--inline`, `--preset`) concerns the run,
not one setting. A short flag stands for one dotted option of the tree (SHORT_FLAGS):
`--iterations 30` for `--train.optim.steps 30`, the switch `--no-view-fusion` for
`--extract.fusion.enabled false`, `--ablation NAME` for `--train.ablation.NAME true`,
`--verify [MODE]` for `--verify.mode MODE`. The rewritten command line keeps the order given, so
that a later value of a setting replaces an earlier one whichever spelling each uses.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from splatlabel.utils.configtree import config_path, format_text

from .presets import DEMO_PRESET, JOB_PRESETS
from .settings import VERIFY_MODES

PROG = "label_sequence.py"
USAGE_LINE = f"{PROG} [-h] [--demo | --sequence SEQ] --out STORE [options]"
DEMO_FRAMES = 30  # frames of the --demo sequence: 3 chunks of about 1 s at 10 Hz
DEMO_INPUT = "demo-input"  # the demo's sequence is generated under STORE/demo-input/
HELP_COLUMN = 28  # where the help of a run option or a short flag starts in --help


@dataclass(frozen=True)
class RunOption:
    """An option of the run, not of the tree."""

    flag: str
    """E.g. "--config"."""
    key: str
    """The CommandLine field it sets."""
    metavar: str | None
    """The value it takes (None: a switch)."""
    help: str
    """One line for --help."""


RUN_OPTIONS = (
    RunOption("--demo", "demo", None, f"generate a {DEMO_FRAMES}-frame synthetic sequence (under "
              f"STORE/{DEMO_INPUT}/) and label it with the {DEMO_PRESET} preset"),
    RunOption("--config", "config", "FILE", "YAML file of settings (nested or dotted keys), e.g. "
              "a run's STORE/work/<seq>/config.yaml; command-line values override it"),
    RunOption("--print-config", "print_config", None, "print the resolved settings as YAML "
              "(a file --config reads) and exit without running"),
    RunOption("--inline", "inline", None, "run every stage in this process, without Ray "
              "(debugging, overhead baseline)"),
    RunOption("--preset", "preset", "NAME", "the job preset the tree starts from (a --config "
              "file's preset, else the demo's, else small); every value given replaces its own"),
)


@dataclass(frozen=True)
class ShortFlag:
    """A short command-line name of one setting of the tree."""

    flag: str
    """E.g. "--chunk-length"."""
    path: str
    """The dotted path it sets, e.g. "chunking.length_s"."""
    const: Any = None
    """A switch: the value it sets (None: the flag takes a value)."""
    choices: Callable[[], tuple[str, ...]] | None = None
    """The values it accepts."""
    nargs: str | None = None
    """"?" = the value may be left out (then `const`); a switch otherwise, where `const` is
    set."""


def sources() -> tuple[str, ...]:
    from splatlabel.semantics.config import SEMANTIC_SOURCES

    return SEMANTIC_SOURCES


def noise_presets() -> tuple[str, ...]:
    from splatlabel.semantics.noise import NOISE_PRESETS

    return tuple(NOISE_PRESETS)


def occupancy_geometries() -> tuple[str, ...]:
    from splatlabel.extract.config import OCCUPANCY_GEOMETRIES

    return OCCUPANCY_GEOMETRIES


def ablations() -> tuple[str, ...]:
    """The training ablation switches (AblationConfig's fields)."""
    from splatlabel.train.config import AblationConfig

    return tuple(f.name for f in dataclasses.fields(AblationConfig))


ABLATION_FLAG = "--ablation"  # repeatable: --ablation NAME sets ABLATION_PATH.NAME true
ABLATION_PATH = "train.ablation"  # the training ablation switches (AblationConfig)

# Short flags: (group title, flags). Each stands for the option of the path it names.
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
        ShortFlag("--no-shape-checks", "extract.shapes.enabled", const=False),
        ShortFlag("--occupancy-geometry", "extract.occupancy.geometry",
                  choices=occupancy_geometries),
        ShortFlag("--voxel-size", "voxel_size"),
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
SHORT_BY_FLAG = {short.flag: short for _, flags in SHORT_FLAGS for short in flags}
RUN_BY_FLAG = {option.flag: option for option in RUN_OPTIONS}
FLAGS = (*RUN_BY_FLAG, *SHORT_BY_FLAG, ABLATION_FLAG)  # every option that is not a tree path


def usage_error(message: str) -> SystemExit:
    """Print the usage line and `message` (argparse's form); the exit to raise."""
    print(f"usage: {USAGE_LINE}\n{PROG}: error: {message}", file=sys.stderr)
    return SystemExit(2)


def take_value(argv: Sequence[str], at: int, flag: str,
               optional: bool = False) -> tuple[str | None, int]:
    """The value of the option at `argv[at]` (`--flag=V` or `--flag V`; None where `optional`
    and none follows), and where the next argument starts."""
    _, equals, inline = argv[at].partition("=")
    if equals:
        return inline, at + 1
    following = argv[at + 1] if at + 1 < len(argv) else None
    if following is None or following.startswith("-" if optional else "--"):
        if optional:
            return None, at + 1
        raise usage_error(f"argument {flag}: expected one argument")
    return following, at + 2


def take_switch(argv: Sequence[str], at: int, flag: str) -> int:
    """Where the argument after the switch at `argv[at]` starts (a switch takes no value)."""
    if "=" in argv[at]:
        raise usage_error(f"argument {flag}: ignored explicit argument")
    return at + 1


def checked(flag: str, value: str, choices: Callable[[], Sequence[str]] | None) -> str:
    """`value`, where it is one of `choices` (argparse's error otherwise)."""
    allowed = choices() if choices else None
    if allowed is not None and value not in allowed:
        raise usage_error(f"argument {flag}: invalid choice: {value!r} (choose from "
                          f"{', '.join(allowed)})")
    return value


def is_switch(short: ShortFlag) -> bool:
    """Whether the short flag takes no value. A switch spelled as the option it stands for
    (`--force`) takes that option's value where one follows."""
    return short.const is not None and short.nargs is None and short.flag != f"--{short.path}"


def short_option(argv: Sequence[str], at: int, short: ShortFlag) -> tuple[list[str], int]:
    """The dotted option and its value that the short flag at `argv[at]` stands for, and where
    the next argument starts."""
    if is_switch(short):
        return [f"--{short.path}", format_text(short.const)], take_switch(argv, at, short.flag)
    value, after = take_value(argv, at, short.flag, optional=short.const is not None)
    text = format_text(short.const) if value is None else checked(short.flag, value, short.choices)
    return [f"--{short.path}", text], after


def split_arguments(argv: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    """(the run options, the tree's arguments): the run options taken out, each short flag
    written as the dotted option it stands for, in the order given."""
    run: dict[str, Any] = {}
    tree: list[str] = []
    at = 0
    while at < len(argv):
        flag = argv[at].partition("=")[0]
        if flag in RUN_BY_FLAG and RUN_BY_FLAG[flag].metavar is None:
            run[RUN_BY_FLAG[flag].key], at = True, take_switch(argv, at, flag)
        elif flag in RUN_BY_FLAG:
            run[RUN_BY_FLAG[flag].key], at = take_value(argv, at, flag)
        elif flag == ABLATION_FLAG:
            name, at = take_value(argv, at, flag)
            tree += [f"--{config_path(ABLATION_PATH, checked(flag, name, ablations))}",
                     format_text(True)]
        elif flag in SHORT_BY_FLAG:
            option_args, at = short_option(argv, at, SHORT_BY_FLAG[flag])
            tree += option_args
        else:
            tree.append(argv[at])
            at += 1
    return run, tree


def help_line(left: str, right: str) -> str:
    """One line of a table in --help."""
    return f"  {left:<{HELP_COLUMN}} {right}"


def short_help(short: ShortFlag) -> str:
    """A short flag's line of --help: the option it stands for, and the values it accepts."""
    if is_switch(short):
        return help_line(short.flag, f"= --{short.path} {format_text(short.const)}")
    optional = short.const is not None
    value = "[VALUE]" if optional else "VALUE"
    notes = ([f"alone: {format_text(short.const)}"] if optional else []) + (
        [f"one of: {', '.join(short.choices())}"] if short.choices else [])
    return help_line(f"{short.flag} {value}", f"= --{short.path} VALUE"
                     + (f" ({'; '.join(notes)})" if notes else ""))


def flags_help() -> str:
    """What --help shows above the tree's options: the run options, the job presets and the
    short flags (indented lines: tyro keeps them as they are)."""
    lines = [" run options:"]
    lines += [help_line(f"{o.flag} {o.metavar or ''}".strip(), o.help) for o in RUN_OPTIONS]
    lines += ["", " job presets (--preset NAME):"]
    lines += [help_line(name, preset.description) for name, preset in JOB_PRESETS.items()]
    lines += ["", " short flags: each stands for the option after '=', whose help is below"]
    for title, flags in SHORT_FLAGS:
        lines += [f" {title}:"]
        lines += [short_help(short) for short in flags]
        if title == "training":
            lines.append(help_line(f"{ABLATION_FLAG} NAME", f"= --{ABLATION_PATH}.NAME true "
                                   f"(repeatable; NAME: {', '.join(ablations())})"))
    return "\n".join(lines)
