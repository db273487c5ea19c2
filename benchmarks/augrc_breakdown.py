"""Where the class-averaged AUGRC of one or more labellers comes from.

    python benchmarks/augrc_breakdown.py --gt SEQ --pred NAME=DIR [NAME=DIR ...]
                                         [--coverage 0.05 0.3]

For each labeller (a prediction directory with predictions/ and confidence/, e.g. the quality
benchmark's `work/SCENE/voting` or `work/SCENE/store-seed0/sequences/00`): its AUGRC and the
what-ifs of `splatlabel.eval.breakdown` (oracle ranking; labels right in / outside the cameras),
1 − mIoU_c at a few coverages, per-class AUGRC, and the classes counted at the given coverages
with their TP / FP / FN. Prints Markdown tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from splatlabel.classes import CLASS_SETS
from splatlabel.data import open_sequence
from splatlabel.errors import ConfigError
from splatlabel.eval.breakdown import (
    COVERAGES,
    classes_at_coverage,
    counterfactuals,
    miou_risk_at,
)
from splatlabel.eval.points import PointEvalConfig, evaluation_frames, frame_domains, gather_points
from splatlabel.eval.selective import iou_risk_curves, rank_points

CLASSES = CLASS_SETS["semantickitti19"].classes


def parse_named(items: list[str]) -> dict[str, Path]:
    named = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"--pred takes NAME=DIR, got {item!r}")
        named[name] = Path(path)
    return named


def row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header: list[str], rows: list[list]) -> str:
    return "\n".join([row(header), row(["---"] * len(header)), *(row(r) for r in rows)])


def report(named: dict[str, Path], seq, coverages: list[float]) -> str:
    frames = evaluation_frames(seq, None)
    masks = frame_domains(seq, frames, PointEvalConfig())
    gathered = {name: gather_points(seq, path, frames, masks=masks) for name, path in named.items()}
    what_ifs = {name: counterfactuals(p, len(CLASSES)) for name, p in gathered.items()}
    columns = list(next(iter(what_ifs.values())))
    parts = ["## Class-averaged AUGRC x 100 and what-ifs",
             table(["labeller", *columns],
                   [[n, *(f"{v[c]:.2f}" for c in columns)] for n, v in what_ifs.items()])]
    results = {n: iou_risk_curves(p.gt19, p.pred19, rank_points(p.confidence), len(CLASSES))
               for n, p in gathered.items()}
    parts += ["## 1 − mIoU_c at coverage c",
              table(["labeller", *(f"{c:g}" for c in COVERAGES)],
                    [[n, *(f"{v:.3f}" for v in miou_risk_at(r.curve))]
                     for n, r in results.items()]),
              "## Per-class AUGRC x 100",
              table(["class", *results],
                    [[c, *(f"{r.per_class_augrc[k]:.1f}" for r in results.values())]
                     for k, c in enumerate(CLASSES)])]
    for name, p in gathered.items():
        for coverage in coverages:
            counted = classes_at_coverage(p.gt19, p.pred19, p.confidence, coverage, len(CLASSES))
            parts += [f"## {name}: classes counted at coverage {coverage:g}",
                      table(["class", "TP", "FP", "FN", "IoU"],
                            [[CLASSES[c.index], c.tp, c.fp, c.fn, f"{c.iou:.2f}"]
                             for c in counted])]
    return "\n\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--gt", required=True, type=Path, help="sequence folder with labels/")
    parser.add_argument("--pred", required=True, nargs="+", help="NAME=DIR prediction folders")
    parser.add_argument("--coverage", nargs="*", type=float, default=[0.05, 0.3],
                        help="coverages at which the counted classes are listed")
    args = parser.parse_args()
    print(report(parse_named(args.pred), open_sequence(args.gt), args.coverage))


if __name__ == "__main__":
    main()
