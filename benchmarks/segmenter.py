"""The segmenter source against the projected LiDAR ground truth: agreement, temperature, speed.

    python benchmarks/segmenter.py --model FILE.tflite [--sequences DIR ...] [--crop-px 376,188]
                                   [--temperatures 1,2,3,4,5,6,8] [--frame-stride 1] [--json OUT]

For every crop size, every sequence (default: the shared SemanticKITTI sequences), every frame
(``--frame-stride``) and both cameras, the model's logits are computed once per image and read at
the pixels of the frame's visible labelled LiDAR points (:mod:`splatlabel.eval.semantics2d`).
Each temperature turns them into the 19-class distribution of the source; printed per sequence
and pooled: argmax accuracy, mIoU over the classes present, mean NLL per temperature and the
temperature of least NLL (the fit of ``segmenter.FITTED_TEMPERATURE``), and seconds per image.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from suites import shared_data_dir

from splatlabel.classes import SEMANTICKITTI19
from splatlabel.data import open_sequence
from splatlabel.eval.semantics2d import PixelSamples, agreement, visible_labelled
from splatlabel.semantics import get_source

SHARED = shared_data_dir() / "semantickitti-mini"  # $SPLATLABEL_SHARED_DATA or ../shared/data
CAMS = (2, 3)
REPORTED = ("road", "sidewalk", "building", "vegetation", "terrain", "car", "parking", "trunk")


def parse_floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def gathered_logits(source, seq, frames: list[int]) -> tuple[np.ndarray, np.ndarray, float]:
    """Model logits [M, K_model] at the visible labelled points, their classes [M], s/image."""
    logits, gts, seconds, images = [], [], 0.0, 0
    for i in frames:
        for cam in CAMS:
            row, col, gt = visible_labelled(seq, i, cam)
            start = time.perf_counter()
            full = source.logits(seq.image(i, cam))
            seconds, images = seconds + time.perf_counter() - start, images + 1
            logits.append(full[row, col])
            gts.append(gt)
    return np.concatenate(logits), np.concatenate(gts).astype(np.int64), seconds / images


def scores_at(source, logits: np.ndarray, gt: np.ndarray, temperature: float) -> dict:
    """agreement() of the source's distribution at one temperature."""
    tuned = replace(source.config, temperature=temperature)
    source.config = tuned
    probs = source.probabilities(logits[:, None, :])[:, :, 0].T
    return agreement(PixelSamples(gt, probs))


def sequence_report(source, seq_dir: Path, stride: int, temps: list[float]) -> dict:
    seq = open_sequence(seq_dir)
    logits, gt, per_image = gathered_logits(source, seq, list(range(0, len(seq), stride)))
    by_t = {t: scores_at(source, logits, gt, t) for t in temps}
    best = min(temps, key=lambda t: by_t[t]["nll"])
    return {"logits": logits, "gt": gt, "seconds_per_image": per_image,
            "nll": {t: by_t[t]["nll"] for t in temps}, "best_temperature": best,
            "scores": by_t[best]}


def print_report(name: str, rep: dict, temps: list[float]) -> None:
    s = rep["scores"]
    recalls = ", ".join(f"{c} {s['recall'][SEMANTICKITTI19.index(c)]:.0f}" for c in REPORTED)
    nll = " ".join(f"{rep['nll'][t]:.3f}" for t in temps)
    print(f"  {name:<10} points {s['points']:>7}  acc {s['accuracy']:.1f}  mIoU(present) "
          f"{s['miou_present']:.1f}  best T {rep['best_temperature']:g}  NLL[{nll}]  "
          f"{rep['seconds_per_image']:.2f} s/image")
    print(f"             recall: {recalls}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="the .tflite segmentation model")
    p.add_argument("--classes", help="class map file (default: the shipped Cityscapes map)")
    p.add_argument("--sequences", nargs="*", type=Path, help="sequence directories")
    p.add_argument("--crop-px", default="0", help="comma list of crop sizes (0 = image height)")
    p.add_argument("--temperatures", default="1,2,3,4,5,6,8", type=parse_floats)
    p.add_argument("--frame-stride", type=int, default=1)
    p.add_argument("--json", type=Path, help="write the figures here")
    args = p.parse_args(argv)
    seqs = args.sequences or sorted((SHARED / "sequences").iterdir())
    temps = args.temperatures
    out: dict = {}
    for crop in (int(v) for v in args.crop_px.split(",")):
        source = get_source("segmenter", model=args.model, class_map=args.classes,
                            crop_px=crop or None)
        print(f"crop {crop or 'image height'} px:")
        reports = {s.name: sequence_report(source, s, args.frame_stride, temps) for s in seqs}
        for name, rep in reports.items():
            print_report(name, rep, temps)
        pooled_logits = np.concatenate([r["logits"] for r in reports.values()])
        pooled_gt = np.concatenate([r["gt"] for r in reports.values()])
        nll = {t: scores_at(source, pooled_logits, pooled_gt, t)["nll"] for t in temps}
        best = min(temps, key=nll.get)
        pooled = {"logits": pooled_logits, "gt": pooled_gt, "nll": nll, "best_temperature": best,
                  "scores": scores_at(source, pooled_logits, pooled_gt, best),
                  "seconds_per_image": float(np.mean([r["seconds_per_image"]
                                                      for r in reports.values()]))}
        print_report("pooled", pooled, temps)
        out[str(crop or "height")] = {
            name: {k: v for k, v in r.items() if k not in ("logits", "gt")}
            for name, r in {**reports, "pooled": pooled}.items()}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
