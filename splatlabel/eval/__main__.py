"""``python -m splatlabel.eval points|occupancy|report`` (see docs/FORMATS.md, "Command lines").

points:    python -m splatlabel.eval points --gt SEQ --pred DIR [--recall 65.3 47.32] [--json OUT]
occupancy: python -m splatlabel.eval occupancy --gt SEQ --pred DIR [--json OUT]
report:    python -m splatlabel.eval report --gt SEQ --pred NAME=DIR [NAME=DIR ...] --out REPORT_DIR
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from splatlabel.errors import ConfigError, SplatLabelError
from splatlabel.eval.domains import DomainConfig
from splatlabel.eval.occupancy import evaluate_occupancy
from splatlabel.eval.points import DEFAULT_RECALLS, PointEvalConfig, evaluate_points, gather_points
from splatlabel.eval.tables import (
    class_table,
    domain_table,
    occupancy_frame_table,
    occupancy_table,
    summary_table,
)


def parse_frames(text: str | None, count: int) -> list[int] | None:
    """Frame positions from "START:STOP" (Python slice of the sequence's frames), or None."""
    if text is None:
        return None
    try:
        start, stop = (int(v) if v else None for v in text.split(":"))
    except ValueError as exc:
        raise ConfigError(f"--frames must look like START:STOP, got {text!r}") from exc
    return list(range(count))[slice(start, stop)]


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--gt", required=True, type=Path, help="ground-truth sequence directory")
    parser.add_argument("--frames", help="evaluate frames START:STOP only (positions)")
    parser.add_argument("--json", type=Path, help="write the results as JSON here")


def _point_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recall", type=float, nargs="+", default=list(DEFAULT_RECALLS),
                        help="recall levels in percent (default: 65.3 47.32)")
    parser.add_argument("--no-domains", action="store_true",
                        help="skip the camera / unoccluded domains")
    parser.add_argument("--domain-stride", type=int, default=DomainConfig().candidate_stride,
                        help="test the camera views of every n-th frame for the domains")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m splatlabel.eval", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    points = sub.add_parser("points", help="point labels: IoU, recall levels, AUGRC, domains")
    _common(points)
    points.add_argument("--pred", required=True, type=Path, help="prediction directory")
    _point_options(points)
    occ = sub.add_parser("occupancy", help="SSC occupancy: IoU, precision, recall, mIoU 19/18")
    _common(occ)
    occ.add_argument("--pred", required=True, type=Path, help="prediction directory (voxels/)")
    report = sub.add_parser("report", help="Markdown + JSON + PNG report over several labellers")
    _common(report)
    report.add_argument("--pred", required=True, nargs="+", metavar="NAME=DIR",
                        help="labellers to compare, each NAME=PRED_DIR")
    report.add_argument("--out", required=True, type=Path, help="report directory")
    report.add_argument("--bev-frame", type=int,
                        help="frame position of the BEV / occupancy figures")
    _point_options(report)
    return parser


def point_config(args: argparse.Namespace) -> PointEvalConfig:
    for r in args.recall:
        if not 0 <= r <= 100:
            raise ConfigError(f"--recall {r} is not a percentage in [0, 100]")
    if args.domain_stride < 1:
        raise ConfigError(f"--domain-stride must be >= 1, got {args.domain_stride}")
    return PointEvalConfig(recalls=tuple(args.recall), with_domains=not args.no_domains,
                           domain=replace(DomainConfig(), candidate_stride=args.domain_stride))


def _write_json(path: Path | None, payload: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=1))


def run_points(args: argparse.Namespace) -> None:
    from splatlabel.data import open_sequence

    seq = open_sequence(args.gt)
    cfg = point_config(args)
    frames = parse_frames(args.frames, len(seq))
    result = evaluate_points(gather_points(seq, args.pred, frames, cfg), cfg)
    name = args.pred.name or str(args.pred)
    print(f"{result['num_points']} evaluated points in {result['frames']} frames of {seq.path}\n")
    print(summary_table({name: result}) + "\n")
    print(domain_table({name: result}) + "\n")
    print(class_table({name: result}))
    _write_json(args.json, with_semantics(result, args.pred))


def with_semantics(result: dict, pred_dir: Path) -> dict:
    """The scores plus the 2D source the labeller recorded beside its predictions (if any)."""
    from splatlabel.eval.predictions import read_semantics_note
    from splatlabel.semantics.base import describe_line

    note = read_semantics_note(pred_dir)
    if note is not None:
        print(f"2D semantics of {pred_dir}: {describe_line(note)}")
    return {**result, "semantics": note}


def run_occupancy(args: argparse.Namespace) -> None:
    from splatlabel.data import open_sequence

    seq = open_sequence(args.gt)
    result = evaluate_occupancy(seq, args.pred, parse_frames(args.frames, len(seq)))
    print(occupancy_table({args.pred.name or str(args.pred): result}) + "\n")
    print(occupancy_frame_table(result))
    _write_json(args.json, with_semantics(result, args.pred))


def parse_labellers(items: list[str]) -> dict[str, Path]:
    """{name: directory} from NAME=DIR items (a bare DIR is named after its folder)."""
    labellers: dict[str, Path] = {}
    for item in items:
        name, _, path = item.partition("=") if "=" in item else ("", "", item)
        name = name or Path(path).name
        if name in labellers:
            raise ConfigError(f"labeller name {name!r} given twice in --pred")
        labellers[name] = Path(path)
    return labellers


def run_report(args: argparse.Namespace) -> None:
    from splatlabel.data import open_sequence
    from splatlabel.eval.report import ReportConfig, write_report

    seq = open_sequence(args.gt)
    cfg = ReportConfig(points=point_config(args), bev_frame=args.bev_frame)
    paths = write_report(seq, parse_labellers(args.pred), args.out,
                         parse_frames(args.frames, len(seq)), cfg)
    print(paths["markdown"].read_text())
    if args.json is not None:
        _write_json(args.json, json.loads(paths["json"].read_text()))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    commands = {"points": run_points, "occupancy": run_occupancy, "report": run_report}
    try:
        commands[args.command](args)
    except SplatLabelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
