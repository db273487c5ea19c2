"""The verdict rules of the label-quality benchmark (splatlabel.eval.verdicts), at their edges."""

from __future__ import annotations

import pytest

from splatlabel.eval import verdicts
from splatlabel.eval.verdicts import (
    AblationRun,
    DegradeRule,
    RealTargets,
    SyntheticTargets,
)

RULE = DegradeRule(seed_k=2.0, floor=0.1)
SYNTHETIC = SyntheticTargets(augrc_ratio_max=0.8, miou_gain_min=6.0, trail_fraction_max=0.05)
REAL = RealTargets(augrc_ratio_max=0.85, miou_gain_min=3.0, camera_augrc_ratio_max=0.9,
                   camera_miou_gain_min=3.0, hybrid_augrc_margin=1.0,
                   hybrid_camera_miou_margin=1.0)
EPS = 1e-6  # just above / below a threshold


def spread(std: float) -> dict:
    return {"mean": 0.0, "std": std, "n": 3}


def check(checks, word: str):
    return next(c for c in checks if c.target.startswith(word))


def test_a_change_degrades_only_beyond_k_seed_stds_and_the_floor():
    assert RULE.degrades(0.6 + EPS, seed_std=0.3)
    assert not RULE.degrades(0.6 - EPS, seed_std=0.3)
    assert not RULE.degrades(0.6, seed_std=0.3)  # exceeding is needed, reaching is not enough
    # a std near zero (two seeds that agree by chance) leaves the floor as the bar
    assert not RULE.degrades(0.1 - EPS, seed_std=0.0)
    assert RULE.degrades(0.1, seed_std=0.0)
    # without a measured spread the floor alone decides
    assert RULE.degrades(0.1, seed_std=None) and not RULE.degrades(0.1 - EPS, seed_std=None)
    assert RULE.threshold(0.3) == pytest.approx(0.6) and RULE.threshold(None) == 0.1
    assert RULE.threshold(0.01) == 0.1


def test_ablation_rows_judge_each_metric_in_its_own_direction_against_its_scene_spread():
    full = {"mIoU-19": 40.0, "AUGRC all": 30.0, "mIoU-19@65.3": 50.0}
    variant = {"mIoU-19": 39.0, "AUGRC all": 30.5, "mIoU-19@65.3": 51.0}
    variance = {"urban": {"mIoU-19": spread(0.4), "AUGRC all": spread(0.3)}}
    (row,) = verdicts.ablation_rows([AblationRun("urban", "hard labels", "ok", variant, full)],
                                    variance, RULE)
    assert row["deltas"]["mIoU-19"] == pytest.approx(-1.0)
    assert row["deltas"]["occ IoU"] is None  # not measured by either run
    # mIoU-19 fell by 1.0 > 2 x 0.4; AUGRC rose by 0.5 < 2 x 0.3; mIoU@65.3 improved
    assert row["degraded"] == ["mIoU-19"]
    assert row["seed_std"]["AUGRC all"] == 0.3 and row["seed_std"]["mIoU-19@65.3"] is None


def test_ablation_rows_keep_the_reason_when_a_side_is_missing():
    rows = verdicts.ablation_rows([AblationRun("urban", "−gated mask", "failed: exit 1", None,
                                               {"mIoU-19": 1.0}),
                                   AblationRun("urban", "hard labels", "ok", {"mIoU-19": 1.0},
                                               None)], {}, RULE)
    assert rows[0] == {"scene": "urban", "variant": "−gated mask", "status": "failed: exit 1"}
    assert rows[1]["status"] == "no full run to compare with" and "deltas" not in rows[1]


def test_a_variant_on_several_scenes_is_judged_on_its_paired_mean_change():
    full = {"AUGRC all": 30.0}
    runs = [AblationRun("a", "hard labels", "ok", {"AUGRC all": 31.0}, full),  # worse by 1.0
            AblationRun("b", "hard labels", "ok", {"AUGRC all": 29.4}, full)]  # better by 0.6
    variance = {"a": {"AUGRC all": spread(0.1)}, "b": {"AUGRC all": spread(0.1)}}
    rows = verdicts.ablation_rows(runs, variance, RULE)
    assert [r["degraded"] for r in rows] == [["AUGRC all"], []]
    (verdict,) = verdicts.variant_verdicts(rows, RULE)
    assert verdict["mean_deltas"]["AUGRC all"] == pytest.approx(0.2)
    assert verdict["seed_std"]["AUGRC all"] == pytest.approx(0.1)
    assert verdict["degraded"] == []  # a mean of +0.2 does not exceed 2 x 0.1
    runs[1] = AblationRun("b", "hard labels", "ok", {"AUGRC all": 29.8}, full)  # better by 0.2
    (verdict,) = verdicts.variant_verdicts(verdicts.ablation_rows(runs, variance, RULE), RULE)
    assert verdict["degraded"] == ["AUGRC all"] and verdict["scenes"] == ["a", "b"]  # +0.4


def test_every_ablation_must_degrade_and_unrun_variants_leave_it_open():
    full = {"mIoU-19": 40.0}
    degrading = AblationRun("u", "−gated mask", "ok", {"mIoU-19": 30.0}, full)
    harmless = AblationRun("u", "hard labels", "ok", {"mIoU-19": 40.05}, full)
    failed = AblationRun("u", "−view check", "failed: exit 1", None, full)

    def verdict(*runs):
        rows = verdicts.ablation_rows(list(runs), {}, RULE)
        return verdicts.ablation_check(verdicts.variant_verdicts(rows, RULE), rows)

    assert verdict(degrading).met is True
    assert verdict(degrading, harmless).met is False
    assert verdict(degrading, harmless).figure == "1/2 run variants degrade; 0 not run"
    assert verdict(degrading, failed).met is None
    assert verdict(degrading, failed).figure == "1/1 run variants degrade; 1 not run"
    assert verdict().met is None and verdict().figure == "not requested (--ablations)"


def synthetic_scene(sl_augrc: float, sl_miou653: float, **extra) -> dict:
    return {"voting": {"AUGRC all": 40.0, "mIoU-19@65.3": 30.0, "occ mIoU-19": 10.0,
                       "trail fraction": 1.0},
            "splatlabel": {"AUGRC all": sl_augrc, "mIoU-19@65.3": sl_miou653, **extra}}


def test_the_augrc_ratio_and_the_miou_gain_are_met_at_their_thresholds_and_not_beyond():
    def checks(augrc, miou653, **extra):
        return verdicts.synthetic_target_checks({"s": synthetic_scene(augrc, miou653, **extra)},
                                                [], [], SYNTHETIC)

    met = checks(32.0 - EPS, 36.0, **{"occ mIoU-19": 10.0 + EPS, "trail fraction": 0.05})
    assert check(met, "AUGRC").met is True and check(met, "AUGRC").figure == "ratio 0.80"
    assert check(met, "mIoU@65.3").met is True  # a gain of exactly 6 points is enough
    assert check(met, "occupancy").met is True and check(met, "trail").met is True
    missed = checks(32.0 + 1e-3, 36.0 - EPS, **{"occ mIoU-19": 10.0, "trail fraction": 0.051})
    assert check(missed, "AUGRC").met is False and check(missed, "mIoU@65.3").met is False
    assert check(missed, "occupancy").met is False  # a tie is not above the baseline
    assert check(missed, "trail").met is False
    assert check(missed, "every").met is None  # no ablations requested


def test_targets_are_means_over_the_scenes_where_both_were_measured():
    scenes = {"a": {"voting": {"AUGRC all": 40.0}, "splatlabel": {"AUGRC all": 30.0}},
              "b": {"voting": {"AUGRC all": 20.0}, "splatlabel": {"AUGRC all": None}},
              "c": {"voting": {"AUGRC all": 10.0}}}
    assert verdicts.paired_means(scenes, "AUGRC all") == (30.0, 40.0)
    none = verdicts.synthetic_target_checks({"c": scenes["c"]}, [], [], SYNTHETIC)
    assert check(none, "AUGRC").met is None and check(none, "AUGRC").splatlabel is None


def real_scene(sl: dict, **voting) -> dict:
    return {"projection": {"mIoU-19 own_view": 20.0},
            "voting": {"AUGRC all": 40.0, "mIoU-19": 10.0, "AUGRC camera": 30.0,
                       "mIoU-19 camera": 17.0, **voting},
            "views+completion": {"AUGRC all": 35.0, "mIoU-19 camera": 19.0},
            "splatlabel": sl}


def test_real_targets_at_their_thresholds():
    sl = {"AUGRC all": 34.0, "mIoU-19": 13.0, "mIoU-19 camera": 20.0, "AUGRC camera": 27.0}
    checks = verdicts.real_target_checks({"k": real_scene(sl)}, [], {}, REAL)
    assert check(checks, "AUGRC(all) ≤ 0.85").met is True  # 34 = 0.85 x 40
    assert check(checks, "mIoU-19(all)").met is True  # 13 = 10 + 3
    assert check(checks, "AUGRC(camera)").met is True  # 27 = 0.9 x 30
    assert check(checks, "mIoU-19(camera) ≥ voting").met is True  # 20 = 17 + 3
    assert check(checks, "AUGRC(all) ≤ views").met is True  # 34 = 35 − 1
    assert check(checks, "mIoU-19(camera) ≥ views").met is True  # 20 = 19 + 1
    camera = check(checks, "mIoU-19(camera) ≥ 2D")
    assert camera.met is True and camera.voting == 20.0  # the 2D input's own_view figure
    assert check(checks, "no sequence").met is True
    assert check(checks, "soft").met is None  # no hard-label ablation: not measured
    worse = {"AUGRC all": 34.0 + 1e-3, "mIoU-19": 13.0 - EPS, "mIoU-19 camera": 20.0 - EPS,
             "AUGRC camera": 27.0 + 1e-3}
    checks = verdicts.real_target_checks({"k": real_scene(worse)}, [], {}, REAL)
    assert all(c.met is False for c in checks if not c.target.startswith(("soft", "no seq")))


def test_no_sequence_may_be_worse_than_voting_on_either_metric():
    good = {"AUGRC all": 30.0, "mIoU-19": 20.0}
    scenes = {"a": real_scene(good), "b": real_scene({**good, "mIoU-19": 10.0 - EPS}),
              "c": real_scene({**good, "AUGRC all": 40.0 + EPS})}
    verdict = verdicts.no_scene_worse_check(scenes)
    assert verdict.met is False and verdict.figure == "1/3 not worse; worse: b, c"
    assert verdicts.no_scene_worse_check({"a": scenes["a"]}).met is True
    assert verdicts.no_scene_worse_check({"a": {"voting": {}}}).met is None


def soft_check(augrc_gain: float, std: float | None) -> verdicts.TargetCheck:
    full = {"AUGRC all": 30.0, "mIoU-19@65.3": 40.0}
    hard = {"AUGRC all": 30.0 + augrc_gain, "mIoU-19@65.3": 40.0}
    rows = verdicts.ablation_rows([AblationRun("k", "hard labels", "ok", hard, full)], {}, RULE)
    variance = {} if std is None else {"k": {"AUGRC all": spread(std),
                                              "mIoU-19@65.3": spread(0.2)}}
    return verdicts.soft_check(rows, variance)


def test_soft_labels_must_win_by_more_than_the_seed_spread():
    assert soft_check(0.5 + EPS, std=0.5).met is True
    assert soft_check(0.5 - EPS, std=0.5).met is False
    assert soft_check(0.5, std=0.5).met is False  # a gain equal to the spread is no win
    assert soft_check(2.0, std=None).met is None  # no seed spread measured: no verdict
    assert soft_check(0.7, std=0.12).figure == ("AUGRC all: gain 0.70 vs seed std 0.12; "
                                                "mIoU-19@65.3: gain 0.00 vs seed std 0.20")


def test_the_seed_spread_needs_two_values_per_scene_and_metric():
    runs = {"one seed": [{"mIoU-19": 40.0}],
            "three seeds": [{"mIoU-19": 40.0, "AUGRC all": 30.0}, {"mIoU-19": 41.0},
                            {"mIoU-19": 39.0, "AUGRC all": None}]}
    variance = verdicts.seed_variance(runs, ("mIoU-19", "AUGRC all"))
    assert variance == {"three seeds": {"mIoU-19": {"mean": 40.0, "std": 1.0, "n": 3}}}
    assert verdicts.seed_std(variance, "three seeds", "AUGRC all") is None
    assert verdicts.seed_std(variance, "one seed", "mIoU-19") is None
