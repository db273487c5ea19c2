"""The label-quality benchmark harness (benchmarks/quality.py): the smoke suite and its verdicts."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import quality  # noqa: E402
import quality_runs  # noqa: E402
from suites import SMOKE, TARGETS  # noqa: E402

from splatlabel.errors import ConfigError  # noqa: E402

# SplatLabel's lead over voting on the smoke scene after the test's 40 training steps: about half
# the lead measured there (docs/DECISIONS.md), so a thread count's rounding passes and a lost
# advantage fails.
SMOKE_MIOU_LEAD = 2.5  # mIoU-19 points above voting's
SMOKE_AUGRC_LEAD = 1.0  # AUGRC(all) points below voting's (lower is better)


def read_report(out: Path) -> tuple[str, dict]:
    return (out / "report.md").read_text(), json.loads((out / "report.json").read_text())


def test_smoke_suite_with_the_baselines(tmp_path):
    out = tmp_path / "smoke"
    assert quality.main(["--suite", "smoke", "--out", str(out),
                         "--labellers", "projection,voting"]) == 0
    markdown, report = read_report(out)
    (scene,) = SMOKE.scenes
    runs = {r["name"]: r for r in report["scenes"][scene.name]["runs"]}
    assert set(runs) == {"projection", "voting"}
    for run in runs.values():
        assert run["status"] == "ok"
        head = run["headline"]
        assert 0 < head["mIoU-19"] <= 100 and 0 < head["AUGRC all"] <= 50
        assert head["mIoU-19@65.3"] >= head["mIoU-19"]  # the most confident points are easier
        assert run["points"]["num_points"] > 0
    # voting multi-view labels beat single-frame projection on the same 2D labels
    assert runs["voting"]["headline"]["mIoU-19"] > runs["projection"]["headline"]["mIoU-19"]
    # aggregated LiDAR keeps what moving actors left behind: a trail, measured on the GT frames
    trails = runs["voting"]["trails"]
    assert trails["frames"] >= 1 and trails["trail_voxels"] > 0
    assert "occ mIoU-19" in runs["voting"]["headline"] and runs["projection"]["occupancy"] is None
    for figure in report["scenes"][scene.name]["figures"]:
        assert (out / figure).stat().st_size > 0
    assert "not SAM 3" in markdown and "| voting |" in markdown


def test_missing_job_is_reported_not_faked(tmp_path, monkeypatch):
    monkeypatch.setattr(quality_runs, "JOB_SCRIPT", tmp_path / "jobs" / "label_sequence.py")
    run = quality.LabellerRun("splatlabel", quality.FULL, tmp_path, seed=0, frames=3)
    run = quality.run_splatlabel(run, tmp_path / "seq", tmp_path / "store", SMOKE)
    assert run.status.startswith("not available:") and "missing" in run.status
    assert not run.ok and quality.headline(run) == {}


def fake_points(miou: float, miou_653: float, augrc: float) -> dict:
    """The parts of an `eval points` JSON that the harness reads."""
    at = {"miou": miou_653, "recall": 65.3, "iou": {}}
    one = {"miou": miou, "iou": {}, "augrc": augrc, "at_recall": {"65.3": at, "47.32": at}}
    return {"sets": {"semantickitti19": one, "merged11": one, "categories6": one},
            "domains": {"all": {"augrc": augrc}}}


def fake_run(name: str, role: str = "main", **scores) -> quality.LabellerRun:
    return quality.LabellerRun(name.split()[0], name, Path("."), role=role, frames=10,
                               variant=name.removeprefix("splatlabel ") if role == "ablation"
                               else None, points=fake_points(**scores))


def test_targets_and_ablation_verdicts():
    scene = quality.SceneResult(SMOKE.scenes[0], Path("."), 0.0, runs=[
        fake_run("voting", miou=30.0, miou_653=40.0, augrc=30.0),
        fake_run("splatlabel", miou=40.0, miou_653=47.0, augrc=20.0),
        fake_run("splatlabel hard labels", "ablation", miou=35.0, miou_653=47.0, augrc=20.0),
        fake_run("splatlabel −gated mask", "ablation", miou=40.0, miou_653=47.0, augrc=20.0),
    ])
    ablations = quality.ablation_results([scene])
    by_variant = {a["variant"]: a for a in ablations}
    assert by_variant["hard labels"]["degraded"] == ["mIoU-19"]
    assert by_variant["hard labels"]["deltas"]["mIoU-19"] == pytest.approx(-5.0)
    assert by_variant["−gated mask"]["degraded"] == []
    checks = {c["target"].split()[0]: c for c in quality.target_checks([scene], ablations)}
    assert checks["AUGRC(All)"]["met"] is True  # 20 <= 0.8 x 30
    assert checks["AUGRC(All)"]["figure"] == f"ratio {20 / 30:.2f}" and TARGETS.augrc_ratio_max
    assert checks["mIoU@65.3"]["met"] is True  # 47 - 40 = 7 >= 6 points
    assert checks["every"]["met"] is False  # the gated-mask variant degrades nothing
    assert checks["occupancy"]["met"] is None  # no occupancy measured: no verdict


def test_degradations_are_judged_against_the_seed_spread_and_reports_rerender(tmp_path):
    runs = [fake_run("voting", miou=30.0, miou_653=40.0, augrc=30.0),
            fake_run("splatlabel", miou=40.0, miou_653=47.0, augrc=20.0)]
    runs += [fake_run(f"splatlabel seed {k}", "seed", miou=40.0 + d, miou_653=47.0, augrc=20.0)
             for k, d in ((1, 1.0), (2, -1.0))]  # mIoU-19 std over the 3 seeds: 1.0
    runs += [fake_run("splatlabel hard labels", "ablation", miou=39.5, miou_653=45.0,
                      augrc=20.0)]
    scene = quality.SceneResult(SMOKE.scenes[0], Path("."), 1.5, runs=runs)
    variance = quality.seed_variance([scene])
    (row,) = quality.ablation_results([scene], variance)
    # mIoU-19: -0.5 is within 2 x its seed std of 1.0; mIoU@65.3 (seed std 0): -2.0 >= the floor
    assert row["degraded"] == ["mIoU-19@65.3"]
    assert row["seed_std"]["mIoU-19"] == pytest.approx(1.0)
    assert "| mIoU-19@65.3 |" in quality.ablation_table([row])
    first = quality.write_report(SMOKE, [scene], tmp_path, 12.0)
    assert quality.main(["--suite", "smoke", "--out", str(tmp_path), "--rerender"]) == 0
    again = json.loads((tmp_path / "report.json").read_text())
    assert again["targets"] == first["targets"] and again["ablations"] == first["ablations"]
    assert again["scenes"] == json.loads(json.dumps(first["scenes"]))
    (tmp_path / "report.json").write_text("{}")
    assert quality.main(["--suite", "smoke", "--out", str(tmp_path), "--rerender"]) == 2


def test_every_ablation_variant_reaches_the_job_config(tmp_path):
    """The variants' job command lines switch their ablation on (each switch is trained in
    test_train_e2e; the ablation table is built in test_targets_and_ablation_verdicts)."""
    sys.path.insert(0, str(quality.JOB_SCRIPT.parent))
    import label_sequence

    for variant in quality.ABLATIONS:
        args = label_sequence.parse_args(quality.job_args(tmp_path, tmp_path / "store", SMOKE, 0,
                                                          variant.flags)[1:])
        cfg = label_sequence.job_config(args, str(tmp_path))
        switched_off = {"--no-geometry-filter": cfg.extract.geometry_filter,
                        "--no-view-check": cfg.extract.view_check.enabled,
                        "--no-completion": cfg.extract.completion.enabled,
                        "--no-shape-checks": cfg.extract.shapes.enabled}
        ablations = {name for name, on in vars(cfg.train.ablation).items() if on}
        if variant.flags[0] == "--ablation":
            assert ablations == {variant.flags[1]}, variant.name
        else:
            assert not switched_off[variant.flags[0]], variant.name
            assert not ablations and not variant.retrains, variant.name


def test_ablations_are_chosen_by_key():
    assert quality.chosen_ablations(None) == ()
    assert quality.chosen_ablations(("all",)) == quality.ABLATIONS
    assert quality.ablation_key(quality.ABLATIONS[-1]) == "no-shape-checks"
    picked = quality.chosen_ablations(("no-geometry-filter", "hard-labels"))
    assert [v.name for v in picked] == ["hard labels", "−geometry filter"]
    with pytest.raises(ConfigError, match="no-virtual-depth"):
        quality.chosen_ablations(("virtual-depth",))


@pytest.mark.slow
def test_smoke_suite_with_splatlabel(tmp_path):
    # Of the ablations only the geometry filter: it re-extracts the full run's trained model.
    # The four training variants would add about 4 minutes to CI for the code paths that the
    # test above and the unit tests of the table already cover.
    out = tmp_path / "smoke"
    assert quality.main(["--suite", "smoke", "--out", str(out), "--iterations", "40",
                         "--job-inline", "--ablations", "no-geometry-filter"]) == 0
    markdown, report = read_report(out)
    runs = {r["name"]: r for r in report["scenes"][SMOKE.scenes[0].name]["runs"]}
    assert runs[quality.FULL]["status"] == "ok", runs[quality.FULL]["status"]
    ours, voting = runs[quality.FULL]["headline"], runs["voting"]["headline"]
    assert ours["mIoU-19"] >= voting["mIoU-19"] + SMOKE_MIOU_LEAD, (ours, voting)
    assert ours["AUGRC all"] <= voting["AUGRC all"] - SMOKE_AUGRC_LEAD, (ours, voting)
    assert "train" in runs[quality.FULL]["stages"]
    ablation_name = "−geometry filter"
    # its time table counts only what it ran: the copied training was resumed
    assert "train" not in runs[f"splatlabel {ablation_name}"]["stages"]
    [ablation] = report["ablations"]
    assert ablation["variant"] == ablation_name and "degraded" in ablation
    work = out / "work" / SMOKE.scenes[0].name
    trained = sorted((work / "store-seed0" / "work").glob("*/train/*/_manifest.json"))
    reused = sorted((work / "store-ablation0" / "work").glob("*/train/*/_manifest.json"))
    # the variant's job resumed the copied training: its train manifests are the full run's
    assert trained and [m.read_bytes() for m in reused] == [m.read_bytes() for m in trained]
    extracts = [sorted((work / s / "work").glob("*/extract/*/_manifest.json"))
                for s in ("store-seed0", "store-ablation0")]
    assert extracts[0] and extracts[0][0].read_bytes() != extracts[1][0].read_bytes()


def test_real_data_targets():
    from suites import KITTI_REAL

    def run(name, role="main", miou=10.0, augrc=40.0, camera=20.0, own=18.0, miou_653=20.0):
        r = fake_run(name, role, miou=miou, miou_653=miou_653, augrc=augrc)
        r.points["domains"] |= {"camera": {"augrc": augrc, "miou": camera},
                                "own_view": {"augrc": augrc, "miou": own}}
        return r

    seeds = [run(f"splatlabel seed {k}", "seed", miou=14.0 + d, augrc=33.0 + d)
             for k, d in ((1, 0.5), (2, -0.5))]  # std over the 3 seeds: 0.5
    scene = quality.SceneResult(KITTI_REAL.scenes[0], Path("."), 0.0, runs=[
        run("projection", own=17.0), run("voting", miou=10.0, augrc=40.0, camera=15.0),
        run("views+completion", miou=13.0, augrc=34.5, camera=18.5),
        run("splatlabel", miou=14.0, augrc=33.0, camera=19.0), *seeds,
        run("splatlabel hard labels", "ablation", miou=13.0, augrc=34.0, miou_653=20.0)])
    variance = quality.seed_variance([scene])
    checks = quality.real_target_checks([scene], quality.ablation_results([scene], variance),
                                        variance)
    def verdict(start: str) -> bool | None:
        return next(c["met"] for c in checks if c["target"].startswith(start))

    assert verdict("AUGRC(all) ≤ 0.85") is True  # 33 <= 0.85 x 40
    assert verdict("mIoU-19(all)") is True  # 14 >= 10 + 3
    assert verdict("mIoU-19(camera) ≥ 2D") is True  # 19 >= the 2D input's own 17
    assert verdict("mIoU-19(camera) ≥ voting") is True  # 19 >= 15 + 3
    assert verdict("AUGRC(all) ≤ views+completion") is True  # 33 <= 34.5 − 1
    # judged on the mean over the three seeds (19, 20, 20: 19.67 >= 18.5 + 1), though the first
    # seed alone (19) is not
    assert verdict("mIoU-19(camera) ≥ views+completion") is True
    first_seed_only = quality.real_target_checks(
        [quality.SceneResult(KITTI_REAL.scenes[0], Path("."), 0.0, runs=[
            r for r in scene.runs if r.role != "seed"])], [], variance)
    assert next(c["met"] for c in first_seed_only
                if c["target"].startswith("mIoU-19(camera) ≥ views+completion")) is False
    assert verdict("no sequence") is True
    assert verdict("soft") is True  # AUGRC: hard is 1.0 worse, beyond the seed std 0.5
    table = quality.mean_table([scene])
    assert "| 2D input | – | – | 17.00 |" in table


def test_job_args_reach_every_splatlabel_job(tmp_path):
    """--job-args: a variant's options go to each job's command line, and the report names
    them beside the preset."""
    from quality_report import stamp_now

    args = quality.build_parser().parse_args(
        ["--suite", "smoke", "--out", str(tmp_path), "--job-args",
         "--train.data.max_width none --train.strategy.cap_max 72000"])
    suite, _ = quality.configure(args)
    command = quality.job_args(tmp_path, tmp_path / "store", suite, 0, ())
    assert command[-4:] == ["--train.data.max_width", "none", "--train.strategy.cap_max",
                            "72000"]
    assert stamp_now(suite).preset.endswith("--train.data.max_width none "
                                            "--train.strategy.cap_max 72000")
