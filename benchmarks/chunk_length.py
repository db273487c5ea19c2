"""What the Gaussians add as the chunk grows, on the real sequences.

    python benchmarks/chunk_length.py --work DIR/work --out DIR2 [--frames 5] [--seeds 0,1]
                                      [--json OUT]

DIR is a `benchmarks/quality.py --suite kitti-real --keep-stores` run: each sequence labelled
from all its frames (one chunk). DIR2/data gets the shared sample cut to each sequence's last
`--frames` frames (links to the files; poses and times cut to match), and quality.py labels
that cut sample into DIR2/run with voting, views+completion and SplatLabel (reused when its
report exists). The same points, those of the last frames, are then scored twice: labelled from
the whole sequence (DIR) and from those frames alone (DIR2). The camera domain is each run's
own (points some camera of its chunk saw), so a shorter chunk has fewer camera points; the
class-averaged AUGRC(all) and mIoU-19(all) are over identical points. Prints per sequence and
on the mean SplatLabel's (mean of its seeds) margin over views+completion in both; ``--json``
keeps every figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from loso import STORE_PREFIX, point_figures
from quality_runs import run_python
from suites import KITTI_REAL, SHARED_DATA_ENV, shared_data_dir

from splatlabel.data import open_sequence
from splatlabel.eval.points import PointEvalConfig, frame_domains, gather_points, labelled_frames
from splatlabel.eval.selective import PERCENT
from splatlabel.eval.tables import markdown_table
from splatlabel.eval.verdicts import HYBRID

FRAMES = 5  # the cut sequences' length, frames (the shared ones have 10)
SEEDS = "0,1"  # SplatLabel's training seeds in the cut run
LABELLERS = ("voting", HYBRID, "splatlabel")  # what the cut run labels (quality.py names)
CUT_FILES = ("poses.txt", "times.txt")  # one line per frame: cut to the kept frames
SPLATLABEL = "splatlabel"
MEASURES = ("augrc_all", "miou_all", "camera_share", "augrc_camera", "miou_camera")
LENGTHS = ("whole", "cut")  # labelled from the whole sequence / from its last frames alone
DATA, RUN, MODELS, WORK = "data", "run", "models", "work"  # folders under --out (WORK: the
# run's, as quality.py writes it)
SETTINGS_FILE = "settings.json"  # under --out: the frames and seeds its cut sample was made with
PREDICTIONS = "predictions"  # a store's label folder: a store without one labelled nothing


def cut_sequence(src: Path, dest: Path, keep: int) -> list[str]:
    """`dest`: the sequence directory `src` with its last `keep` frames only: in each folder
    the files whose name starts with a kept frame id linked (the others left out), the
    per-frame text files cut to those frames' lines, the other top-level files linked. Returns
    the kept frame ids."""
    ids = open_sequence(src).frame_ids
    if keep < 1 or keep > len(ids):
        raise SystemExit(f"{src}: cannot keep {keep} of its {len(ids)} frames")
    kept = ids[-keep:]
    dest.mkdir(parents=True, exist_ok=True)
    for entry in sorted(src.iterdir()):
        target = dest / entry.name
        if entry.is_dir():
            target.mkdir(exist_ok=True)
            for file in sorted(entry.iterdir()):
                if file.name.split(".")[0] in kept and not (target / file.name).exists():
                    (target / file.name).symlink_to(file.resolve())
        elif entry.name in CUT_FILES:
            lines = [line for line in entry.read_text().splitlines() if line.strip()]
            if len(lines) != len(ids):
                raise SystemExit(f"{entry}: {len(lines)} lines for {len(ids)} frames")
            target.write_text("\n".join(lines[-keep:]) + "\n")
        elif not target.exists():
            target.symlink_to(entry.resolve())
    return kept


def check_settings(out: Path, keep: int, seeds: str) -> None:
    """Record the frames and seeds `out` is made with; SystemExit when it was made with others
    (its cut sample and run would not match the request)."""
    wanted = {"frames": keep, "seeds": seeds}
    path = out / SETTINGS_FILE
    if path.is_file():
        found = json.loads(path.read_text())
        if found != wanted:
            raise SystemExit(f"{path}: {out} was made with {found}, not {wanted}; use another "
                             "--out")
        return
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(wanted))


def cut_sample(out: Path, keep: int) -> Path:
    """out/data: every kitti-real sequence cut to its last `keep` frames, with the shared
    models linked beside it (the suite reads the segmenter from there)."""
    data = out / DATA
    for spec in KITTI_REAL.scenes:
        cut_sequence(shared_data_dir() / spec.shared, data / spec.shared, keep)
    models = out / MODELS
    if not models.exists():
        models.symlink_to((shared_data_dir().parent / "models").resolve())
    return data


def label_cut(data: Path, run: Path, seeds: str) -> None:
    """quality.py's kitti-real suite on the cut sample, unless `run` already holds its report."""
    if (run / "report.json").is_file():
        return
    args = ["benchmarks/quality.py", "--suite", KITTI_REAL.name, "--out", str(run),
            "--seeds", seeds, "--keep-stores", "--labellers", ",".join(LABELLERS)]
    result = run_python(args, run.parent / "quality.log", env={SHARED_DATA_ENV: str(data)})
    if result.rc != 0:
        raise SystemExit(f"{run}: quality.py failed (exit {result.rc}): {result.tail()}")


def figures(points) -> dict[str, float]:
    """MEASURES of one labeller's gathered points."""
    camera = points.domains["camera"]
    found = point_figures(points.gt19, points.pred19, points.confidence, camera) | {
        "camera_share": PERCENT * float(camera.mean())}
    return {k: found[k] for k in MEASURES}


def store_names(scene_dir: Path) -> set[str]:
    """The SplatLabel stores of a scene's work folder that hold labels."""
    return {s.name for s in scene_dir.glob(f"{STORE_PREFIX}*")
            if (s / "sequences").is_dir() and any((s / "sequences").glob(f"*/{PREDICTIONS}"))}


def scene_labellers(seq, scene_dir: Path, stores: list[str], frames: list[int],
                    masks: dict) -> dict[str, list[dict[str, float]]]:
    """{labeller: [figures per run]} of the SplatLabel `stores` (folder names) and
    views+completion of one scene's work folder on `frames` (masks: their domains)."""
    seq_name = seq.path.name
    dirs = {SPLATLABEL: [scene_dir / name / "sequences" / seq_name for name in stores],
            HYBRID: [scene_dir / HYBRID]}
    return {name: [figures(gather_points(seq, d, frames, masks=masks)) for d in pred_dirs]
            for name, pred_dirs in dirs.items()}


def matching_frames(whole_ids: list[str], frames: list[int], cut_ids: list[str]) -> list[int]:
    """The positions in `frames` (labelled frames of the whole sequence, whose ids are
    whole_ids) of the frames the cut sequence labels (cut_ids, in order); SystemExit when the
    cut holds a frame the whole sequence does not label."""
    position = {whole_ids[i]: n for n, i in enumerate(frames)}
    missing = [f for f in cut_ids if f not in position]
    if missing:
        raise SystemExit(f"the cut sequence labels frames {missing} the whole one does not")
    return [position[f] for f in cut_ids]


def scene_lengths(spec, work: Path, cut_run: Path, cut_data: Path) -> dict:
    """{length: {labeller: [figures]}} of the frames one sequence's cut labels, labelled from
    the whole sequence (its whole chunk's camera domain) and from those frames alone (the
    cut's), with the SplatLabel seeds both runs have."""
    whole, cut = (open_sequence(shared_data_dir() / spec.shared),
                  open_sequence(cut_data / spec.shared))
    frames, cut_frames = labelled_frames(whole), labelled_frames(cut)
    masks = frame_domains(whole, frames, PointEvalConfig())  # over the whole chunk
    chosen = matching_frames(whole.frame_ids, frames, [cut.frame_ids[i] for i in cut_frames])
    last = {name: [parts[n] for n in chosen] for name, parts in masks.items()}
    long_dir, cut_dir = work / spec.name, cut_run / WORK / spec.name
    stores = sorted(store_names(long_dir) & store_names(cut_dir))
    if not stores:
        raise SystemExit(f"{long_dir}, {cut_dir}: no SplatLabel store (with {PREDICTIONS}) "
                         "of the same seed in both")
    return {"whole": scene_labellers(whole, long_dir, stores, [frames[n] for n in chosen], last),
            "cut": scene_labellers(cut, cut_dir, stores, cut_frames,
                                   frame_domains(cut, cut_frames, PointEvalConfig()))}


def mean_run(runs: list[dict]) -> dict[str, float]:
    """The mean of each measure over runs (dicts of MEASURES)."""
    return {k: statistics.fmean(r[k] for r in runs) for k in MEASURES}


def margins(by_length: dict) -> dict[str, dict[str, float]]:
    """{length: SplatLabel's seed mean minus views+completion, per measure (the camera share:
    SplatLabel's)}."""
    out = {}
    for length in LENGTHS:
        ours, theirs = mean_run(by_length[length][SPLATLABEL]), mean_run(by_length[length][HYBRID])
        out[length] = {k: ours[k] - theirs[k] for k in MEASURES} | {
            "camera_share": ours["camera_share"]}
    return out


def markdown(results: dict, keep: int) -> str:
    """Per sequence and on the mean: the camera share and SplatLabel's margins over
    views+completion, labelled from the whole sequence / from its last `keep` frames."""
    rows, table = [], {s: margins(r) for s, r in results.items()}
    for scene, m in [*table.items(), ("mean", {
            length: {k: statistics.fmean(t[length][k] for t in table.values())
                     for k in MEASURES} for length in LENGTHS})]:
        rows.append([scene, *(" / ".join(f"{m[length][k]:{fmt}}" for length in LENGTHS)
                              for k, fmt in (("camera_share", ".0f"), ("augrc_all", "+.2f"),
                                             ("miou_all", "+.2f"), ("augrc_camera", "+.2f"),
                                             ("miou_camera", "+.2f")))])
    header = ["sequence", "% points in the camera domain", "Δ AUGRC(all)", "Δ mIoU-19(all)",
              "Δ AUGRC camera", "Δ mIoU-19 camera"]
    return (f"The last {keep} frames of each sequence labelled from the whole sequence / from\n"
            f"those {keep} frames alone; Δ = SplatLabel (mean of its seeds) − views+completion."
            "\n\n" + markdown_table(header, rows))


def json_markdown(data: dict) -> str:
    """:func:`markdown` of a ``--json`` file's contents."""
    return markdown(data["figures"], data["frames"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="quality.py OUT/work directory")
    p.add_argument("--out", type=Path, required=True, help="where the cut sample and run go")
    p.add_argument("--frames", type=int, default=FRAMES, help="frames kept per sequence")
    p.add_argument("--seeds", default=SEEDS, help="SplatLabel's seeds in the cut run")
    p.add_argument("--json", type=Path, help="write every figure here")
    args = p.parse_args(argv)
    scenes = [spec for spec in KITTI_REAL.scenes if (args.work / spec.name).is_dir()]
    if not scenes:
        raise SystemExit(f"{args.work}: no {KITTI_REAL.name} sequence folder (expected "
                         f"{', '.join(spec.name for spec in KITTI_REAL.scenes)})")
    check_settings(args.out, args.frames, args.seeds)
    data = cut_sample(args.out, args.frames)
    run = args.out / RUN
    label_cut(data, run, args.seeds)
    results = {spec.name: scene_lengths(spec, args.work, run, data) for spec in scenes}
    print(markdown(results, args.frames))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"frames": args.frames, "seeds": args.seeds,
                                         "figures": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
