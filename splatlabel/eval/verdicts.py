"""Verdicts of the label-quality benchmark: targets met or missed, ablations that degrade a metric,
soft against hard labels, and the spread over training seeds those verdicts are judged against.

Pure functions on plain figures: a run's figures are a mapping of metric name -> value (the
headline of ``benchmarks/quality.py``: percentages, AUGRC x 100, None where not measured); a
scene's runs map run name -> figures and hold only the runs that finished. Nothing here reads a
file or runs a labeller.

Rules:

* **Targets** are judged on means over the scenes where both runs of a comparison were measured.
* **Seed spread**: per scene and metric, mean and sample std over the SplatLabel runs that differ
  only in their training seed (at least two values).
* **An ablation degrades a metric** when its paired change for the worse (variant − full run,
  same scene and seed; a variant on several scenes: the mean change over them) exceeds
  ``DegradeRule.seed_k`` x the full run's seed std of that metric, and is at least
  ``DegradeRule.floor``. Without a measured spread the floor alone decides.
* **Soft beats hard labels** when the hard-label variant's mean change for the worse on AUGRC or
  mIoU@65.3 exceeds the mean seed std of that metric (a real-data target).
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

Figures = Mapping[str, float | None]  # metric -> value of one run
SceneRuns = Mapping[str, Figures]  # run name -> figures of the runs that finished on a scene
Spread = dict[str, float]  # {"mean", "std", "n"} of one metric over training seeds
Variance = dict[str, dict[str, Spread]]  # scene -> metric -> spread

SPLATLABEL = "splatlabel"  # run name of the full SplatLabel run (the suite's first seed)
VOTING = "voting"  # run name of the voting baseline
PROJECTION = "projection"  # run name of the single-frame projection baseline
HYBRID = "views+completion"  # run name of the no-Gaussians baseline: views, then completion
INPUT_ROW = "2D input"  # the 2D source's own labels: the projection run in the own_view domain
HARD_LABELS = "hard labels"  # ablation variant trained on one-hot 2D labels
# metrics an ablation is judged on, and whether higher is better
ABLATION_METRICS: dict[str, bool] = {"mIoU-19": True, "mIoU-19@65.3": True, "AUGRC all": False,
                                     "occ IoU": True, "occ mIoU-19": True,
                                     "trail fraction": False}
# metrics soft labels must win on (one suffices), and whether higher is better
SOFT_METRICS: dict[str, bool] = {"AUGRC all": False, "mIoU-19@65.3": True}
MIN_SEEDS = 2  # values a seed spread needs (a sample std)


@dataclass(frozen=True)
class SyntheticTargets:
    """What "the method works" means on scenes with exact ground truth."""

    augrc_ratio_max: float  # SplatLabel AUGRC(all) <= this x voting's
    miou_gain_min: float  # SplatLabel mIoU@65.3 >= voting's + this many points
    trail_fraction_max: float  # "trail metric near zero": trail voxels / actor voxels


@dataclass(frozen=True)
class RealTargets:
    """What "SplatLabel wins on real data" means, with one 2D source for all.

    Besides the thresholds: camera-domain mIoU-19 >= the 2D input's own, no sequence worse than
    voting (AUGRC(all) and mIoU-19(all)), and soft labels beat hard ones beyond the seed spread
    (see the module's rules).
    """

    augrc_ratio_max: float  # SplatLabel AUGRC(all) <= this x voting's
    miou_gain_min: float  # SplatLabel mIoU-19(all) >= voting's + this many points
    camera_augrc_ratio_max: float  # SplatLabel AUGRC(camera) <= this x voting's
    camera_miou_gain_min: float  # SplatLabel mIoU-19(camera) >= voting's + this many points
    hybrid_augrc_margin: float  # SplatLabel AUGRC(all) <= views+completion's − this many points
    hybrid_camera_miou_margin: float  # SplatLabel mIoU-19(camera) >= views+completion's + this


@dataclass(frozen=True)
class DegradeRule:
    """When an ablation's change for the worse counts as a degradation (see the module's rules)."""

    seed_k: float  # the change must exceed this many seed stds of the full run
    floor: float  # and be at least this large; the only bar where no seed spread was measured

    def degrades(self, worse_by: float, seed_std: float | None) -> bool:
        """Whether getting worse by `worse_by` degrades (`seed_std`: None where unmeasured)."""
        if worse_by < self.floor:
            return False
        return seed_std is None or worse_by > self.seed_k * seed_std

    def threshold(self, seed_std: float | None) -> float:
        """The change for the worse a degradation needs to reach (to exceed, above the floor)."""
        return self.floor if seed_std is None else max(self.floor, self.seed_k * seed_std)


@dataclass(frozen=True)
class AblationRun:
    """One ablation variant on one scene, beside the full run it is paired with."""

    scene: str  # scene name
    variant: str  # variant name, e.g. "hard labels"
    status: str  # "ok", or why the variant has no figures
    figures: Figures | None  # the variant's figures (None: it did not finish)
    full: Figures | None  # the full run's on the same scene and seed (None: absent or failed)


@dataclass(frozen=True)
class TargetCheck:
    """One target and its verdict (met None: not measured)."""

    target: str  # the target, in words, with its threshold
    splatlabel: float | None  # SplatLabel's figure
    voting: float | None  # the reference's figure (voting, or the 2D input where named)
    figure: str | None  # the compared quantity in words: "ratio 0.78", "Δ +6.00", ...
    met: bool | None  # None: not measured


def fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def worse_by(delta: float, higher_better: bool) -> float:
    """How much a change of `delta` made a metric worse (negative: it improved)."""
    return -delta if higher_better else delta


def seed_spread(values: Sequence[float]) -> Spread | None:
    """Mean, sample std and count of one metric over training seeds; None below MIN_SEEDS."""
    if len(values) < MIN_SEEDS:
        return None
    return {"mean": statistics.fmean(values), "std": statistics.stdev(values), "n": len(values)}


def seed_variance(seed_runs: Mapping[str, Sequence[Figures]], metrics: Sequence[str]) -> Variance:
    """scene -> metric -> spread over the SplatLabel runs of each scene that differ only in their
    training seed; scenes with fewer than MIN_SEEDS runs are left out."""
    out: Variance = {}
    for scene, runs in seed_runs.items():
        if len(runs) < MIN_SEEDS:
            continue
        out[scene] = {}
        for metric in metrics:
            spread = seed_spread([v for r in runs if (v := r.get(metric)) is not None])
            if spread is not None:
                out[scene][metric] = spread
    return out


def seed_std(variance: Variance, scene: str, metric: str) -> float | None:
    """The measured seed std of a metric on a scene, or None."""
    spread = variance.get(scene, {}).get(metric)
    return None if spread is None else spread["std"]


def paired_means(scenes: Mapping[str, SceneRuns], metric: str, a: str = SPLATLABEL,
                 b: str = VOTING, metric_b: str | None = None
                 ) -> tuple[float | None, float | None]:
    """Means over the scenes where run `a` measured `metric` and run `b` measured `metric_b`
    (default: the same metric)."""
    pairs = []
    for runs in scenes.values():
        fa, fb = runs.get(a), runs.get(b)
        if fa is not None and fb is not None:
            va, vb = fa.get(metric), fb.get(metric_b or metric)
            if va is not None and vb is not None:
                pairs.append((va, vb))
    if not pairs:
        return None, None
    return statistics.fmean(p[0] for p in pairs), statistics.fmean(p[1] for p in pairs)


def ablation_deltas(variant: Figures, full: Figures) -> dict[str, float | None]:
    """variant − full run per ablation metric (None where either did not measure it)."""
    return {m: (variant[m] - full[m] if variant.get(m) is not None and full.get(m) is not None
                else None) for m in ABLATION_METRICS}


def degraded_metrics(deltas: Mapping[str, float | None], stds: Mapping[str, float | None],
                     rule: DegradeRule) -> list[str]:
    """The ablation metrics that `deltas` degrade under `rule` (`stds`: metric -> seed std)."""
    return [m for m, higher_better in ABLATION_METRICS.items() if deltas.get(m) is not None
            and rule.degrades(worse_by(deltas[m], higher_better), stds.get(m))]


def ablation_rows(runs: Sequence[AblationRun], variance: Variance,
                  rule: DegradeRule) -> list[dict]:
    """Per ablation run: its deltas to the full run, the seed stds it is judged against and the
    metrics it degrades; a run without both figures keeps only its status."""
    rows = []
    for run in runs:
        row: dict = {"scene": run.scene, "variant": run.variant, "status": run.status}
        if run.figures is not None and run.full is not None:
            stds = {m: seed_std(variance, run.scene, m) for m in ABLATION_METRICS}
            row["deltas"] = ablation_deltas(run.figures, run.full)
            row["seed_std"] = stds
            row["degraded"] = degraded_metrics(row["deltas"], stds, rule)
        elif run.figures is not None:
            row["status"] = "no full run to compare with"
        rows.append(row)
    return rows


def mean_or_none(values: Sequence[float]) -> float | None:
    return statistics.fmean(values) if values else None


def variant_verdict(variant: str, rows: Sequence[dict], rule: DegradeRule) -> dict:
    """One variant over the scenes it was judged on: mean delta per metric, mean seed std of the
    full runs on those scenes (where measured), and the metrics the mean change degrades."""
    deltas, stds = {}, {}
    for m in ABLATION_METRICS:
        paired = [r for r in rows if r["deltas"][m] is not None]
        deltas[m] = mean_or_none([r["deltas"][m] for r in paired])
        stds[m] = mean_or_none([r["seed_std"][m] for r in paired if r["seed_std"][m] is not None])
    return {"variant": variant, "scenes": [r["scene"] for r in rows], "mean_deltas": deltas,
            "seed_std": stds, "degraded": degraded_metrics(deltas, stds, rule)}


def variant_verdicts(rows: Sequence[dict], rule: DegradeRule) -> list[dict]:
    """Per variant with at least one judged row (in order of appearance): its verdict."""
    judged: dict[str, list[dict]] = {}
    for row in rows:
        if "deltas" in row:
            judged.setdefault(row["variant"], []).append(row)
    return [variant_verdict(variant, its_rows, rule) for variant, its_rows in judged.items()]


def ablation_check(verdicts: Sequence[dict], rows: Sequence[dict]) -> TargetCheck:
    """"Every ablation degrades >= 1 metric": False once a judged variant degrades nothing, True
    only when every variant was judged and each degrades; None otherwise."""
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    degrading = sum(bool(v["degraded"]) for v in verdicts)
    met: bool | None = None
    if any(not v["degraded"] for v in verdicts):
        met = False
    elif verdicts and len(verdicts) == len(variants):
        met = True
    figure = (f"{degrading}/{len(verdicts)} run variants degrade; "
              f"{len(variants) - len(verdicts)} not run") if rows else "not requested (--ablations)"
    return TargetCheck("every ablation degrades ≥ 1 metric", None, None, figure, met)


def ratio_check(target: str, scenes: Mapping[str, SceneRuns], metric: str,
                ratio_max: float) -> TargetCheck:
    """SplatLabel's mean `metric` <= `ratio_max` x voting's (lower is better)."""
    sl, vote = paired_means(scenes, metric)
    if sl is None or vote is None:
        return TargetCheck(target, None, None, None, None)
    return TargetCheck(target, sl, vote, f"ratio {sl / vote:.2f}", sl <= ratio_max * vote)


def gain_check(target: str, scenes: Mapping[str, SceneRuns], metric: str, gain_min: float,
               reference: str = VOTING, reference_metric: str | None = None,
               strict: bool = False) -> TargetCheck:
    """SplatLabel's mean `metric` >= the reference's + `gain_min` (> with `strict`)."""
    sl, ref = paired_means(scenes, metric, SPLATLABEL, reference, reference_metric)
    if sl is None or ref is None:
        return TargetCheck(target, None, None, None, None)
    gain = sl - ref
    return TargetCheck(target, sl, ref, f"Δ {gain:+.2f}",
                       gain > gain_min if strict else gain >= gain_min)


def margin_check(target: str, scenes: Mapping[str, SceneRuns], metric: str, margin: float,
                 reference: str) -> TargetCheck:
    """SplatLabel's mean `metric` <= the reference's − `margin` (lower is better)."""
    sl, ref = paired_means(scenes, metric, SPLATLABEL, reference)
    if sl is None or ref is None:
        return TargetCheck(target, None, None, None, None)
    return TargetCheck(target, sl, ref, f"Δ {sl - ref:+.2f}", sl <= ref - margin)


def no_scene_worse_check(scenes: Mapping[str, SceneRuns]) -> TargetCheck:
    """On every scene where both ran: SplatLabel's AUGRC(all) <= voting's and mIoU-19(all) >=
    voting's; the figure names the scenes that are worse."""
    worse, judged = [], 0
    for name, runs in scenes.items():
        sl, vote = runs.get(SPLATLABEL), runs.get(VOTING)
        if sl is None or vote is None or None in (sl.get("AUGRC all"), vote.get("AUGRC all"),
                                                  sl.get("mIoU-19"), vote.get("mIoU-19")):
            continue
        judged += 1
        if sl["AUGRC all"] > vote["AUGRC all"] or sl["mIoU-19"] < vote["mIoU-19"]:
            worse.append(name)
    if not judged:
        return TargetCheck("no sequence worse than voting", None, None, None, None)
    figure = f"{judged - len(worse)}/{judged} not worse" + (f"; worse: {', '.join(worse)}"
                                                            if worse else "")
    return TargetCheck("no sequence worse than voting (AUGRC(all) and mIoU-19(all))", None,
                       None, figure, not worse)


def synthetic_target_checks(scenes: Mapping[str, SceneRuns], verdicts: Sequence[dict],
                            rows: Sequence[dict], t: SyntheticTargets) -> list[TargetCheck]:
    """The synthetic targets on suite means (SplatLabel's full run against the voting baseline)."""
    sl, vote = paired_means(scenes, "trail fraction")
    trails = TargetCheck(f"trail fraction near zero (≤ {t.trail_fraction_max})", sl, vote, None,
                         None if sl is None else sl <= t.trail_fraction_max)
    return [ratio_check(f"AUGRC(All) ≤ {t.augrc_ratio_max} × voting", scenes, "AUGRC all",
                        t.augrc_ratio_max),
            gain_check(f"mIoU@65.3 ≥ voting + {t.miou_gain_min:g}", scenes, "mIoU-19@65.3",
                       t.miou_gain_min),
            gain_check("occupancy mIoU > aggregated-LiDAR baseline (voting voxels)", scenes,
                       "occ mIoU-19", 0.0, strict=True),
            trails, ablation_check(verdicts, rows)]


def soft_versus_hard(rows: Sequence[dict], variance: Variance) -> dict:
    """Mean gain of soft over hard labels per metric (the hard-label variant's mean change for
    the worse), against the mean seed std of the full runs on the same scenes."""
    hard = [r for r in rows if r.get("variant") == HARD_LABELS and "deltas" in r]
    out: dict = {"scenes": len(hard)}
    for metric, higher_better in SOFT_METRICS.items():
        gains = [worse_by(r["deltas"][metric], higher_better) for r in hard
                 if r["deltas"].get(metric) is not None]
        spreads = [s for r in hard if (s := seed_std(variance, r["scene"], metric)) is not None]
        out[metric] = {"gain": mean_or_none(gains), "seed_std": mean_or_none(spreads)}
    return out


def soft_check(rows: Sequence[dict], variance: Variance) -> TargetCheck:
    """Soft labels beat hard ones on one SOFT_METRICS metric by more than the seed spread."""
    soft = soft_versus_hard(rows, variance)
    won = [m for m in SOFT_METRICS if soft[m]["gain"] is not None
           and soft[m]["seed_std"] is not None and soft[m]["gain"] > soft[m]["seed_std"]]
    measured = soft["scenes"] and all(soft[m]["seed_std"] is not None for m in SOFT_METRICS)
    figure = "; ".join(f"{m}: gain {fmt(soft[m]['gain'])} vs seed std {fmt(soft[m]['seed_std'])}"
                       for m in SOFT_METRICS)
    return TargetCheck("soft beats hard labels beyond the seed spread (AUGRC or mIoU@65.3)",
                       None, None, figure, bool(won) if measured else None)


def real_target_checks(scenes: Mapping[str, SceneRuns], rows: Sequence[dict],
                       variance: Variance, t: RealTargets) -> list[TargetCheck]:
    """The real-data targets on the means over the real sequences (one 2D source for all)."""
    return [ratio_check(f"AUGRC(all) ≤ {t.augrc_ratio_max} × voting", scenes, "AUGRC all",
                        t.augrc_ratio_max),
            gain_check(f"mIoU-19(all) ≥ voting + {t.miou_gain_min:g}", scenes, "mIoU-19",
                       t.miou_gain_min),
            no_scene_worse_check(scenes),
            ratio_check(f"AUGRC(camera) ≤ {t.camera_augrc_ratio_max} × voting", scenes,
                        "AUGRC camera", t.camera_augrc_ratio_max),
            gain_check(f"mIoU-19(camera) ≥ voting + {t.camera_miou_gain_min:g}", scenes,
                       "mIoU-19 camera", t.camera_miou_gain_min),
            margin_check(f"AUGRC(all) ≤ {HYBRID} − {t.hybrid_augrc_margin:g}", scenes,
                         "AUGRC all", t.hybrid_augrc_margin, HYBRID),
            gain_check(f"mIoU-19(camera) ≥ {HYBRID} + {t.hybrid_camera_miou_margin:g}", scenes,
                       "mIoU-19 camera", t.hybrid_camera_miou_margin, HYBRID),
            gain_check(f"mIoU-19(camera) ≥ {INPUT_ROW} mIoU-19", scenes, "mIoU-19 camera", 0.0,
                       PROJECTION, "mIoU-19 own_view"),
            soft_check(rows, variance)]
