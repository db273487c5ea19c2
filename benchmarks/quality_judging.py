"""The verdicts of a label-quality report: the scored runs handed to the rules of
:mod:`splatlabel.eval.verdicts` as plain figures, with the suite's targets."""

from __future__ import annotations

import statistics
from dataclasses import asdict, dataclass

from quality_runs import SceneResult
from quality_scoring import headline
from suites import DEGRADE_RULE, REAL_TARGETS, TARGETS, Suite

from splatlabel.eval import verdicts
from splatlabel.eval.verdicts import AblationRun, TargetCheck, Variance

VARIANCE_METRICS = ("mIoU-19", "mIoU-19 camera", "mIoU-19@65.3", "AUGRC all", "occ IoU",
                    "occ mIoU-19", "trail fraction")  # metrics of the seed-spread table


@dataclass(frozen=True)
class Judgement:
    """Everything a report decides about its runs."""

    variance: Variance  # scene -> metric -> spread over training seeds
    ablations: list[dict]  # per ablation run: deltas, seed stds, degraded metrics
    variant_verdicts: list[dict]  # per variant: mean deltas over its scenes, degraded metrics
    checks: list[dict]  # the suite's targets, as report.json stores them (TargetCheck fields)


def scene_runs(scenes: list[SceneResult]) -> dict[str, dict[str, dict]]:
    """scene -> run name -> figures, for the runs that finished."""
    return {s.spec.name: {r.name: headline(r) for r in s.runs if r.ok} for s in scenes}


def seed_mean_runs(scenes: list[SceneResult]) -> dict[str, dict[str, dict]]:
    """`scene_runs` with SplatLabel's figures the mean over its training seeds (the real
    targets are judged on that mean; a figure some seed lacks is left out)."""
    out = scene_runs(scenes)
    for s in scenes:
        seeds = [headline(r) for r in s.runs if r.ok and r.labeller == "splatlabel"
                 and r.role != "ablation"]
        if len(seeds) > 1:
            shared = set.intersection(*(set(k for k, v in f.items() if v is not None)
                                        for f in seeds))
            out[s.spec.name][verdicts.SPLATLABEL] = {
                k: statistics.fmean(f[k] for f in seeds) for k in shared}
    return out


def seed_variance(scenes: list[SceneResult]) -> Variance:
    """scene -> metric -> {mean, std, n} over SplatLabel's training seeds."""
    seed_runs = {s.spec.name: [headline(r) for r in s.runs if r.ok and r.labeller == "splatlabel"
                               and r.role != "ablation"] for s in scenes}
    return verdicts.seed_variance(seed_runs, VARIANCE_METRICS)


def ablation_runs(scenes: list[SceneResult]) -> list[AblationRun]:
    """Every ablation run beside the full run of its scene."""
    runs = []
    for s in scenes:
        full = s.run(verdicts.SPLATLABEL)
        full_figures = headline(full) if full is not None and full.ok else None
        runs += [AblationRun(s.spec.name, r.variant, r.status, headline(r) if r.ok else None,
                             full_figures) for r in s.runs if r.role == "ablation"]
    return runs


def ablation_results(scenes: list[SceneResult], variance: Variance | None = None) -> list[dict]:
    """Per ablation run: deltas to the full run and the metrics it degrades (DEGRADE_RULE)."""
    return verdicts.ablation_rows(ablation_runs(scenes), variance or {}, DEGRADE_RULE)


def target_checks(scenes: list[SceneResult], ablations: list[dict]) -> list[dict]:
    """The synthetic targets (as report.json stores them)."""
    judged = verdicts.variant_verdicts(ablations, DEGRADE_RULE)
    checks = verdicts.synthetic_target_checks(scene_runs(scenes), judged, ablations, TARGETS)
    return [check_json(c) for c in checks]


def real_target_checks(scenes: list[SceneResult], ablations: list[dict],
                       variance: Variance) -> list[dict]:
    """The real-data targets (as report.json stores them), SplatLabel's figures the mean over its
    training seeds."""
    checks = verdicts.real_target_checks(seed_mean_runs(scenes), ablations, variance,
                                         REAL_TARGETS)
    return [check_json(c) for c in checks]


def check_json(check: TargetCheck) -> dict:
    return asdict(check)


def judge(suite: Suite, scenes: list[SceneResult]) -> Judgement:
    """Seed variance, ablation rows and verdicts, and the suite's target checks."""
    variance = seed_variance(scenes)
    ablations = ablation_results(scenes, variance)
    checks = (real_target_checks(scenes, ablations, variance) if suite.targets == "real"
              else target_checks(scenes, ablations))
    return Judgement(variance, ablations, verdicts.variant_verdicts(ablations, DEGRADE_RULE),
                     checks)
