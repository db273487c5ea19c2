"""Leave-one-sequence-out choice of the vote's density floor on the real sequences.

    python benchmarks/vote_density.py --work DIR/work --out DIR2 [--scales 0,0.1,...] [--json OUT]

DIR is a `benchmarks/quality.py --suite kitti-real --keep-stores` run. Its SplatLabel stores hold
each sequence's trained models; every candidate floor of ``PointLabelConfig.density_min_scale``
(0 = the paper's inverse-distance vote) re-extracts them through ``jobs/label_sequence.py
--extract.points.density_min_scale S`` into DIR2/S (a copy that hard-links the trained model and
the views, so that only extraction runs again; copies that finished are reused). Each run
is scored by the evaluator's AUGRC(all), AUGRC and mIoU-19 in the camera domain and mIoU-19(all)
as written (the fusion, completion and shape checks at their defaults). For each sequence held
out in turn, the floor with the lowest AUGRC(all), averaged over the seeds and the other
sequences, is chosen and scored on the held-out one. Prints Markdown; ``--json`` keeps every
figure.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
from pathlib import Path

from loso import FIGURES, STORE_PREFIX, lowest_mean, parse_floats, point_figures
from quality_runs import job_args, run_python
from suites import KITTI_REAL, shared_data_dir

from splatlabel.data import open_sequence
from splatlabel.eval.points import PointEvalConfig, frame_domains, gather_points, labelled_frames
from splatlabel.eval.tables import markdown_table
from splatlabel.extract.config import DEFAULT as DEFAULT_EXTRACT

DEFAULT_FLOOR = DEFAULT_EXTRACT.points.density_min_scale  # the pipeline's floor (in sample)
FLOORS = (0.0, 0.1, 0.2, 0.3, 0.5)  # the candidates, metres
FLAG = "--extract.points.density_min_scale"
HEADINGS = ("AUGRC(all)", "mIoU-19(all)", "AUGRC camera", "mIoU-19 camera")  # of FIGURES
DONE_SUFFIX = ".done"  # beside a copy whose re-extraction finished
REDONE = ("extract", "pictures", "_driver", "_plan.json")  # a copy's work entries made again


def copy_store(store: Path, seq: str, dest: Path) -> None:
    """`dest`: the store with its trained model and views hard-linked, without its extraction
    (labels, pictures, the driver's records), so that a job on it extracts again. The store
    writes every file to a temporary one renamed over the target, so the copy's writes never
    reach `store` through a link."""
    shutil.rmtree(dest, ignore_errors=True)
    try:
        shutil.copytree(store, dest, copy_function=os.link,
                        ignore=lambda folder, names: ["sequences"] if Path(folder) == store else [])
    except OSError as exc:
        raise SystemExit(f"{dest}: cannot hard-link {store} ({exc}); --out must be on the "
                         "filesystem of --work") from exc
    work = dest / "work" / seq
    for name in REDONE:
        target = work / name
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()


def reextract(scene_dir: Path, seq_dir: Path, floor: float, out: Path) -> list[Path]:
    """The scene's SplatLabel stores re-extracted at `floor` under `out` (existing ones reused)."""
    stores = []
    for store in sorted(scene_dir.glob(f"{STORE_PREFIX}*")):
        if not store.is_dir():
            continue
        dest, marker = out / store.name, out / f"{store.name}{DONE_SUFFIX}"
        if not marker.is_file():
            copy_store(store, seq_dir.name, dest)
            seed = int(store.name.removeprefix(STORE_PREFIX))
            args = job_args(seq_dir, dest, KITTI_REAL, seed, (FLAG, f"{floor:g}", "--inline"))
            result = run_python(args, out / f"{store.name}.log")
            if result.rc != 0:
                raise SystemExit(f"{dest}: re-extraction failed (exit {result.rc}): "
                                 f"{result.tail()}")
            marker.write_text(f"{result.seconds:.1f}\n")
        stores.append(dest)
    return stores


def store_figures(seq, store: Path, frames: list[int], masks: dict) -> dict[str, float]:
    """The FIGURES of one store's written labels (seq: the open sequence; masks: its frames'
    evaluation domains)."""
    points = gather_points(seq, store / "sequences" / seq.path.name, frames, masks=masks)
    return point_figures(points.gt19, points.pred19, points.confidence,
                         points.domains["camera"])


def scene_figures(work: Path, out: Path, spec, floors: tuple[float, ...]) -> dict[float, list]:
    """Floor -> the FIGURES of each SplatLabel seed on one sequence."""
    seq_dir = shared_data_dir() / spec.shared
    seq = open_sequence(seq_dir)
    frames = labelled_frames(seq)
    masks = frame_domains(seq, frames, PointEvalConfig())
    by_floor = {}
    for floor in floors:
        stores = reextract(work / spec.name, seq_dir, floor, out / f"{floor:g}" / spec.name)
        by_floor[floor] = [store_figures(seq, s, frames, masks) for s in stores]
        print(f"[vote_density] {spec.name} floor {floor:g}: {len(stores)} runs scored",
              file=sys.stderr, flush=True)
    return by_floor


def mean_of(figures: dict[str, dict[float, list]], scenes: list[str], floor: float,
            figure: str) -> float:
    """The mean of `figure` over the runs (seeds) of `scenes` at `floor`."""
    return statistics.fmean(f[figure] for s in scenes for f in figures[s][floor])


def folds(figures: dict[str, dict[float, list]], floors: tuple[float, ...],
          default: float = DEFAULT_FLOOR) -> dict:
    """Held-out sequence -> the floor the others choose (ties: the nearest to `default`), its
    figures there and those at the `default` floor (in sample)."""
    scenes = list(figures)
    out = {}
    for held in scenes:
        # one {(floor,): AUGRC(all)} per run of the other sequences, chosen as loso.py chooses
        runs = [{(f,): figures[s][f][i]["augrc_all"] for f in floors}
                for s in scenes if s != held for i in range(len(figures[s][floors[0]]))]
        (chosen,) = lowest_mean(runs, (default,))
        out[held] = {"floor": chosen,
                     "held_out": {k: mean_of(figures, [held], chosen, k) for k in FIGURES},
                     "in_sample": {k: mean_of(figures, [held], default, k)
                                   for k in FIGURES}}
    return out


def markdown(figures: dict[str, dict[float, list]], floors: tuple[float, ...], chosen: dict,
             default: float = DEFAULT_FLOOR) -> str:
    """The mean FIGURES of each floor over the sequences and seeds, then each fold's choice and
    its held-out figures."""
    scenes = list(figures)
    rows = [[f"{f:g}" + (" (pipeline)" if f == default else "")]
            + [f"{mean_of(figures, scenes, f, k):.2f}" for k in FIGURES] for f in floors]
    text = markdown_table(["floor (m), mean of all sequences", *HEADINGS], rows)
    fold_rows = [[s, f"{c['floor']:g}"] + [f"{c['held_out'][k]:.2f}" for k in FIGURES]
                 for s, c in chosen.items()]
    means = [statistics.fmean(c["held_out"][k] for c in chosen.values()) for k in FIGURES]
    fold_rows.append(["mean", "", *(f"{m:.2f}" for m in means)])
    return text + "\n\n" + markdown_table(["held out", "floor chosen", *HEADINGS], fold_rows)


def json_markdown(data: dict) -> str:
    """:func:`markdown` of a ``--json`` file's contents."""
    figures = {s: {float(f): runs for f, runs in by.items()} for s, by in data["figures"].items()}
    return markdown(figures, tuple(data["floors"]), data["folds"], data["default_floor"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--out", type=Path, required=True, help="where the re-extracted copies go")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("--scales", default=",".join(f"{c:g}" for c in FLOORS),
                   help="comma list of candidate floors, metres")
    args = p.parse_args(argv)
    floors = parse_floats(args.scales, DEFAULT_FLOOR)
    figures = {spec.name: scene_figures(args.work, args.out, spec, floors)
               for spec in KITTI_REAL.scenes if (args.work / spec.name).is_dir()}
    if len(figures) < 2:
        raise SystemExit(f"{args.work}: LOSO needs two sequences, found {len(figures)}")
    chosen = folds(figures, floors)
    print(markdown(figures, floors, chosen))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "default_floor": DEFAULT_FLOOR, "floors": floors,
            "figures": {s: {f"{f:g}": v for f, v in by.items()} for s, by in figures.items()},
            "folds": chosen}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
