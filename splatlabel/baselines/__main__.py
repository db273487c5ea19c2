"""``python -m splatlabel.baselines projection|voting|views+completion --sequence SEQ --out DIR
--semantics S ...``

Writes ``DIR/predictions`` and ``DIR/confidence`` (and, for ``voting``, the aggregated-LiDAR
occupancy ``DIR/voxels``) so that ``python -m splatlabel.eval points --pred DIR`` scores it, and
``DIR/semantics.json``, the description of the 2D source (the evaluator copies it into its JSON).
The 2D source takes the job's flags (``--semantics segmenter --segmenter-model FILE.tflite
[--segmenter-classes MAP]``); other options go as ``--semantics-option KEY=VALUE`` (e.g.
``noise=realistic``, ``seed=0`` for the oracle, ``checkpoint=DIR`` for SAM 3).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from splatlabel.baselines.projection import ProjectionConfig
from splatlabel.baselines.run import run_projection, run_voting
from splatlabel.baselines.voting import VotingConfig
from splatlabel.errors import ConfigError, SplatLabelError
from splatlabel.eval.__main__ import parse_frames
from splatlabel.eval.predictions import write_semantics_note
from splatlabel.semantics.noise import NOISE_PRESETS
from splatlabel.semantics.oracle import DEFAULT_NOISE, DEFAULT_SEED

METHODS = ("projection", "voting", "views+completion")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m splatlabel.baselines", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("method", choices=METHODS, help="projection: each point's own frame; "
                        "voting: multi-frame vote; views+completion: the vote where a camera "
                        "saw the point, the geometric completion elsewhere (no Gaussians)")
    parser.add_argument("--sequence", required=True, type=Path, help="sequence directory")
    parser.add_argument("--out", required=True, type=Path, help="prediction directory to write")
    parser.add_argument("--semantics", required=True, help="2D semantic source: segmenter, "
                        "sam3, parquet, or oracle (ground truth + noise, for benchmarks)")
    parser.add_argument("--segmenter-model", help="the .tflite segmentation model (segmenter)")
    parser.add_argument("--segmenter-classes", help="its class map (segmenter; default: the "
                        "shipped Cityscapes map)")
    parser.add_argument("--oracle-noise", default=DEFAULT_NOISE, choices=tuple(NOISE_PRESETS),
                        help="noise preset of the oracle source")
    parser.add_argument("--semantics-seed", type=int, default=DEFAULT_SEED,
                        help="seed of the oracle noise")
    parser.add_argument("--semantics-option", action="append", default=[], metavar="KEY=VALUE",
                        help="option of the semantic source (repeatable)")
    parser.add_argument("--frames", help="label frames START:STOP only (positions)")
    parser.add_argument("--label-width", type=int, default=ProjectionConfig().label_width,
                        help="request soft labels at most this many pixels wide")
    parser.add_argument("--view-stride", type=int, default=VotingConfig().view_stride,
                        help="voting: use the images of every n-th frame")
    parser.add_argument("--no-occupancy", action="store_true", help="voting: skip voxels/")
    return parser


def source_options(name: str, items: list[str], args: argparse.Namespace | None = None
                   ) -> dict[str, object]:
    """Keyword options of the semantic source from its flags and KEY=VALUE items (ints
    converted)."""
    options: dict[str, object] = {}
    if name == "oracle":
        options |= {"noise": DEFAULT_NOISE, "seed": DEFAULT_SEED} if args is None else {
            "noise": args.oracle_noise, "seed": args.semantics_seed}
    if name == "segmenter" and args is not None:
        options |= {"model": args.segmenter_model, "class_map": args.segmenter_classes}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--semantics-option must be KEY=VALUE, got {item!r}")
        options[key] = int(value) if value.lstrip("-").isdigit() else value
    if "seed" in options:
        options["seed"] = int(options["seed"])
    return options


def run_hybrid(seq, source, args: argparse.Namespace, frames: list[int]):
    """The views+completion baseline with the command line's voting settings."""
    from splatlabel.baselines.views_completion import ViewsCompletionConfig, run_views_completion

    cfg = ViewsCompletionConfig()
    voting = replace(cfg.voting, label_width=args.label_width, view_stride=args.view_stride)
    return run_views_completion(seq, source, args.out, frames, replace(cfg, voting=voting))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        from splatlabel.data import open_sequence
        from splatlabel.semantics import get_source

        if args.label_width < 1 or args.view_stride < 1:
            raise ConfigError("--label-width and --view-stride must be >= 1")
        seq = open_sequence(args.sequence)
        source = get_source(args.semantics,
                            **source_options(args.semantics, args.semantics_option, args))
        frames = parse_frames(args.frames, len(seq)) or list(range(len(seq)))
        if args.method == "projection":
            cfg = replace(ProjectionConfig(), label_width=args.label_width)
            summary = run_projection(seq, source, args.out, frames, cfg)
        elif args.method == "views+completion":
            summary = run_hybrid(seq, source, args, frames)
        else:
            cfg = replace(VotingConfig(), label_width=args.label_width,
                          view_stride=args.view_stride)
            summary = run_voting(seq, source, args.out, frames, cfg, not args.no_occupancy)
        write_semantics_note(args.out, source.describe())
    except SplatLabelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    share = 100 * summary.labelled_fraction
    print(f"{args.method}: {summary.frames} frames, {share:.1f}% of points "
          f"labelled, {summary.voxel_frames} voxel frames, {summary.seconds:.1f} s "
          f"({summary.seconds_per_frame:.2f} s/frame) -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
