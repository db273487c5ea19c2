"""Label quality of SplatLabel against the projection, voting and views+completion baselines.

    python benchmarks/quality.py --suite smoke|standard|kitti-mini|kitti-real --out DIR
                                 [--labellers projection,voting,splatlabel] [--ablations]
                                 [--seeds 0,1,2] [--iterations N] [--job-inline] [--max-scenes N]

For each scene of the suite (``benchmarks/suites.py``): generate it (synthetic) or locate it (the
shared real sample), label it with the baselines (``python -m splatlabel.baselines``) and with
SplatLabel through the pipeline users run (``jobs/label_sequence.py``), all from the same 2D soft
labels (``quality_runs``); score every labeller with ``python -m splatlabel.eval points|occupancy
--json`` and the trail metric (``quality_scoring``); judge the targets, the ablations and the seed
spread (``quality_judging``, rules in :mod:`splatlabel.eval.verdicts`); write ``DIR/report.md`` +
``DIR/report.json`` with the tables, the targets next to the figures, and per-scene pictures
(``quality_report``, ``quality_pictures``). A labeller that cannot run is reported with its
reason; no number is ever made up.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path

from quality_judging import ablation_results, real_target_checks, seed_variance, target_checks
from quality_pictures import scene_pictures
from quality_report import ablation_table, load_report, mean_table, write_report
from quality_runs import (
    FULL,
    JOB_SCRIPT,
    LabellerRun,
    SceneResult,
    job_args,
    label_scene,
    run_splatlabel,
)
from quality_scoring import headline, score_scene
from suites import ABLATIONS, LABELLERS, SUITES, AblationVariant, Suite

from splatlabel.errors import ConfigError, DataError

# the harness' API beside its command line (tests drive it through this module)
__all__ = ["ABLATIONS", "FULL", "JOB_SCRIPT", "LabellerRun", "SceneResult", "ablation_key",
           "ablation_results", "ablation_table", "build_parser", "chosen_ablations", "headline",
           "job_args", "main", "mean_table", "real_target_checks", "run_splatlabel", "run_suite",
           "seed_variance", "target_checks", "write_report"]


def parse_list(text: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in text.split(",") if p.strip())


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/quality.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", required=True, choices=sorted(SUITES), help="suite to run")
    p.add_argument("--out", required=True, type=Path, help="report directory (work files inside)")
    p.add_argument("--labellers", type=parse_list, help=f"comma list of {','.join(LABELLERS)} "
                   "(default: the suite's)")
    p.add_argument("--ablations", nargs="?", const=("all",), type=parse_list, metavar="KEYS",
                   help="also run the ablation variants: all, or a comma list of "
                   f"{','.join(ablation_key(v) for v in ABLATIONS)}")
    p.add_argument("--seeds", type=parse_list, help="SplatLabel training seeds, e.g. 0,1,2 "
                   "(default: the suite's)")
    p.add_argument("--iterations", type=int, help="override the training preset's steps")
    p.add_argument("--preset", help="training preset of the job (default: the suite's)")
    p.add_argument("--train-cpus", type=int, help="torch threads per training (default: the job's "
                   "rule, the node's CPUs); 1 lets two benchmark processes share two cores")
    p.add_argument("--job-args", type=shlex.split, default=(), metavar="OPTIONS",
                   help="more options for every SplatLabel job, one quoted string (a variant to "
                   "measure, e.g. \"--train.data.max_width none\"); the report names them")
    p.add_argument("--job-inline", action="store_true", help="run the job with --inline (no Ray)")
    p.add_argument("--keep-stores", action="store_true", help="continue SplatLabel runs from their "
                   "stores (the job skips what it finished) and keep finished baselines, instead "
                   "of starting them afresh")
    p.add_argument("--max-scenes", type=int, help="only the first N scenes of the suite")
    p.add_argument("--scenes", type=parse_list, help="only these scenes of the suite, by name "
                   "(comma list; ablations run on the first of them)")
    p.add_argument("--rerender", action="store_true", help="only re-write report.md and "
                   "report.json from OUT/report.json of a finished run (figures are kept)")
    return p


def configure(args: argparse.Namespace) -> tuple[Suite, tuple[str, ...]]:
    """The suite with the command line's overrides, and the labellers to run."""
    suite = SUITES[args.suite]
    labellers = args.labellers or suite.labellers
    if set(labellers) - set(LABELLERS):
        raise ConfigError(f"--labellers must be a subset of {LABELLERS}, got {labellers}")
    s = suite.splatlabel
    try:
        seeds = tuple(int(v) for v in args.seeds) if args.seeds else s.seeds
    except ValueError as exc:
        raise ConfigError(f"--seeds wants integers, got {args.seeds}") from exc
    if not seeds or (args.iterations is not None and args.iterations < 1):
        raise ConfigError("--seeds needs at least one seed and --iterations must be >= 1")
    s = replace(s, seeds=seeds, iterations=args.iterations or s.iterations,
                preset=args.preset or s.preset, inline=args.job_inline or s.inline,
                keep_stores=args.keep_stores, train_cpus=args.train_cpus or s.train_cpus,
                job_flags=s.job_flags + tuple(args.job_args))
    return replace(suite, splatlabel=s, scenes=chosen_scenes(suite, args)), labellers


def chosen_scenes(suite: Suite, args: argparse.Namespace) -> tuple:
    """The suite's scenes that --scenes names (all by default), then the first --max-scenes."""
    scenes = suite.scenes
    if args.scenes:
        unknown = set(args.scenes) - {s.name for s in scenes}
        if unknown:
            raise ConfigError(f"--scenes: suite {suite.name} has no scene {sorted(unknown)}; "
                              f"it has {[s.name for s in scenes]}")
        scenes = tuple(s for s in scenes if s.name in args.scenes)
    return scenes[:args.max_scenes] if args.max_scenes else scenes


def ablation_key(variant: AblationVariant) -> str:
    """Command-line name of a variant: "−virtual depth" -> no-virtual-depth."""
    return variant.name.replace("−", "no ").strip().replace(" ", "-")


def chosen_ablations(keys: tuple[str, ...] | None) -> tuple[AblationVariant, ...]:
    """The variants --ablations names (none without the flag, every one for `all`)."""
    if not keys:
        return ()
    if tuple(keys) == ("all",):
        return ABLATIONS
    by_key = {ablation_key(v): v for v in ABLATIONS}
    unknown = set(keys) - set(by_key)
    if unknown:
        raise ConfigError(f"--ablations: no variant {sorted(unknown)}; "
                          f"choose from {sorted(by_key)}")
    return tuple(v for k, v in by_key.items() if k in keys)


def run_suite(suite: Suite, labellers: tuple[str, ...], out: Path,
              ablations: tuple[AblationVariant, ...]) -> dict:
    """Run and score every scene of the suite, draw its pictures and write the report."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    scenes = []
    for k, spec in enumerate(suite.scenes):
        variants = ablations if k < suite.ablation_scenes else ()
        scene = label_scene(spec, suite, labellers, out / "work", variants)
        score_scene(scene, out / "work")
        scene_pictures(scene, out)
        scenes.append(scene)
    return write_report(suite, scenes, out, time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        suite, labellers = configure(args)
        if args.rerender:
            report = load_report(suite, args.out / "report.json")
            write_report(suite, report.scenes, args.out, report.seconds, report.stamp)
        else:
            run_suite(suite, labellers, args.out, chosen_ablations(args.ablations))
    except (ConfigError, DataError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
