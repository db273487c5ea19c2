"""The job's configuration tree: its values reach the trainer and extraction, and only the
stages they concern re-run (stage hashes)."""

from __future__ import annotations

import dataclasses
import os
from types import SimpleNamespace

import pytest

from pipeline.config import build_job, stage_config_hash
from pipeline.stage_inputs import extract_config, train_preset
from splatlabel.errors import ConfigError


def job(values: dict | None = None, **fields):
    """A job over a placeholder sequence and store, oracle semantics, with dotted `values`."""
    return build_job({"sequence": "seq", "store": "store", "semantics.source": "oracle",
                      **(values or {}), **fields})


def trained(cfg):
    return train_preset(SimpleNamespace(config=cfg))


def extracted(cfg):
    return extract_config(SimpleNamespace(config=cfg))


def test_training_ablations_switch_the_train_config():
    cfg = job({"preset": "tiny", "train.ablation.hard_labels": True,
               "train.ablation.no_gated_mask": True})
    config = trained(cfg)
    assert config.ablation.hard_labels and config.ablation.no_gated_mask
    assert not config.ablation.no_virtual_depth and not config.ablation.no_coupled_lifespan
    assert not any(dataclasses.asdict(trained(job({"preset": "tiny"})).ablation).values())


def test_geometry_filter_switch_reaches_extraction():
    assert extracted(job()).geometry_filter
    assert not extracted(job({"extract.geometry_filter": False})).geometry_filter


def test_occupancy_geometry_reaches_extraction_and_only_its_hash():
    ellipsoids = job({"extract.occupancy.geometry": "gaussians"})
    assert extracted(ellipsoids).occupancy.geometry == "gaussians"
    assert extracted(job()).occupancy.geometry == "lidar"
    assert stage_config_hash(job(), "extract") != stage_config_hash(ellipsoids, "extract")
    assert stage_config_hash(job(), "train") == stage_config_hash(ellipsoids, "train")
    with pytest.raises(ConfigError, match="occupancy.geometry"):
        job({"extract.occupancy.geometry": "voxels"})


def test_ablations_change_only_their_stage_hash():
    base, ablated = job(), job({"train.ablation.no_virtual_depth": True})
    assert stage_config_hash(base, "train") != stage_config_hash(ablated, "train")
    assert stage_config_hash(base, "split") == stage_config_hash(ablated, "split")
    unfiltered = job({"extract.geometry_filter": False})
    assert stage_config_hash(base, "extract") != stage_config_hash(unfiltered, "extract")
    assert stage_config_hash(base, "train") == stage_config_hash(unfiltered, "train")
    # overlap frames are labelled with the same settings: a changed setting redoes them too
    assert stage_config_hash(base, "stitch") != stage_config_hash(unfiltered, "stitch")


def test_an_unknown_key_is_an_error_naming_the_nearest_valid_one():
    with pytest.raises(ConfigError, match="no_such_thing.*nearest valid key: train.ablation"):
        job({"train.ablation.no_such_thing": True})
    with pytest.raises(ConfigError, match="'train.optim.stepz'.*nearest valid key: "
                       "train.optim.steps"):
        job({"train": {"optim": {"stepz": 3}}})
    with pytest.raises(ConfigError, match="train.optim.steps must be int"):
        job({"train.optim.steps": "many"})
    with pytest.raises(ConfigError, match="group of settings"):
        job({"train.optim": 3})


def test_the_default_preset_is_the_measured_small_one():
    from pipeline.config import DEFAULT_PRESET
    from splatlabel.train.config import SMALL

    assert DEFAULT_PRESET == "small" and job().preset == "small"
    assert trained(job()) == SMALL


def test_small_preset_is_tiny_with_both_cameras_and_more_gaussians():
    small, tiny = trained(job({"preset": "small"})), trained(job({"preset": "tiny"}))
    assert small.data.cams == (2, 3) and tiny.data.cams == (2,)
    assert small.init.max_gaussians > tiny.init.max_gaussians
    assert small.strategy.cap_max > tiny.strategy.cap_max
    assert small.optim == tiny.optim and small.losses == tiny.losses
    assert small.init.motion.enabled and tiny.init.motion.enabled


def test_a_changed_extraction_value_re_runs_extraction_only():
    before = {stage: stage_config_hash(job(), stage) for stage in ("train", "extract")}
    changed = job({"extract.points.fallback_k": 3})
    assert extracted(changed).points.fallback_k == 3
    assert stage_config_hash(changed, "extract") != before["extract"]
    assert stage_config_hash(changed, "train") == before["train"]


def test_a_changed_training_value_re_runs_training_and_not_for_its_cadence():
    tiny = job({"preset": "tiny"})
    before = {stage: stage_config_hash(tiny, stage) for stage in ("train", "extract")}
    steps = trained(tiny).optim.steps + 1
    changed = job({"preset": "tiny", "train.optim.steps": steps})
    assert trained(changed).optim.steps == steps
    assert stage_config_hash(changed, "train") != before["train"]
    assert stage_config_hash(changed, "extract") == before["extract"]
    cadence = job({"preset": "tiny", "train.checkpoint_every": 7, "train.log_every": 3})
    assert stage_config_hash(cadence, "train") == before["train"]  # no result changes


def test_views_hash_follows_the_voting_settings_and_the_training_cameras():
    tiny, small = job({"preset": "tiny"}), job({"preset": "small"})
    assert stage_config_hash(tiny, "views") != stage_config_hash(small, "views")  # cameras (2,3)
    shorter = job({"preset": "tiny", "train.optim.steps": 5})
    assert stage_config_hash(tiny, "views") == stage_config_hash(shorter, "views")
    coarse = job(voxel_size=0.4)  # the occupancy grid, not the vote
    assert stage_config_hash(job(), "views") == stage_config_hash(coarse, "views")
    before = {stage: stage_config_hash(job(), stage) for stage in ("train", "views", "extract")}
    wide = job({"extract.view_check.voting.label_width": 320})
    assert stage_config_hash(wide, "views") != before["views"]
    assert stage_config_hash(wide, "extract") != before["extract"]
    assert stage_config_hash(wide, "train") == before["train"]


def test_views_stage_runs_for_the_view_check_the_fusion_the_completion_or_the_shapes():
    from pipeline.config import views_enabled

    assert views_enabled(job())
    assert views_enabled(job({"extract.view_check.enabled": False}))  # completion reads it
    assert views_enabled(job({"extract.completion.enabled": False}))
    assert views_enabled(job({"extract.view_check.enabled": False,
                              "extract.completion.enabled": False}))  # the fusion reads it
    assert views_enabled(job({"extract.view_check.enabled": False,
                              "extract.completion.enabled": False,
                              "extract.fusion.enabled": False}))  # the shape evidence
    assert not views_enabled(job({"extract.view_check.enabled": False,
                                  "extract.completion.enabled": False,
                                  "extract.fusion.enabled": False,
                                  "extract.shapes.enabled": False}))
    assert not views_enabled(job({"outputs.kinds": ("occupancy",)}))


def test_fusion_stores_its_top_classes_in_the_views_unit_and_weighs_them_in_extraction():
    base = {stage: stage_config_hash(job(), stage) for stage in ("train", "views", "extract")}
    off = job({"extract.fusion.enabled": False})
    assert extracted(off).fusion.enabled is False
    assert stage_config_hash(off, "views") != base["views"]  # no top classes stored
    assert stage_config_hash(job({"extract.fusion.top_k": 2}), "views") != base["views"]
    weighted = job({"extract.fusion.gaussian_weight": 0.7})
    assert stage_config_hash(weighted, "views") == base["views"]  # the weight: extraction only
    assert stage_config_hash(weighted, "extract") != base["extract"]
    assert stage_config_hash(weighted, "train") == base["train"]


def test_shape_evidence_enters_the_views_hash_and_the_thresholds_only_extraction():
    base = {stage: stage_config_hash(job(), stage) for stage in ("train", "views", "extract")}
    off = job({"extract.shapes.enabled": False})
    assert extracted(job()).shapes.enabled and not extracted(off).shapes.enabled
    assert stage_config_hash(off, "views") != base["views"]  # no evidence stored
    assert stage_config_hash(job({"extract.shapes.column_outer_m": 2.0}), "views") != base["views"]
    lower = job({"extract.shapes.vehicle_min_height_m": 0.9})
    assert stage_config_hash(lower, "views") == base["views"]
    assert stage_config_hash(lower, "extract") != base["extract"]
    assert stage_config_hash(lower, "train") == base["train"]


def test_completion_switch_reaches_extraction_and_the_views_hash():
    off = job({"extract.completion.enabled": False})
    assert extracted(job()).completion.enabled
    assert not extracted(off).completion.enabled
    assert stage_config_hash(off, "views") != stage_config_hash(job(), "views")
    assert stage_config_hash(off, "train") == stage_config_hash(job(), "train")


def test_transients_hash_follows_only_the_carry_count_settings():
    base = stage_config_hash(job(), "transients")
    for other in ({"voxel_size": 0.4}, {"extract.view_check.enabled": False},
                  {"extract.geometry_filter": False}, {"outputs.frames_per_batch": 3},
                  {"preset": "tiny"},  # no model is read: training is no input
                  # still_tolerance decides what is carried, not how often a return was seen
                  # through
                  {"extract.carry.still_tolerance": 0.3}):
        assert stage_config_hash(job(other), "transients") == base, other
    before = {stage: stage_config_hash(job(), stage) for stage in ("train", "views", "extract")}
    for changed in ({"extract.carry.stride": 2}, {"extract.carry.free_space.sweep_window": 10}):
        cfg = job(changed)
        assert stage_config_hash(cfg, "transients") != base
        assert stage_config_hash(cfg, "extract") != before["extract"]
        assert stage_config_hash(cfg, "train") == before["train"]
        assert stage_config_hash(cfg, "views") == before["views"]


def test_transients_stage_runs_only_for_lidar_occupancy_carved_by_free_space():
    from pipeline.config import transients_enabled

    assert transients_enabled(job())
    assert transients_enabled(job({"outputs.kinds": ("occupancy",)}))
    assert not transients_enabled(job({"outputs.kinds": ("points",)}))
    assert not transients_enabled(job({"extract.occupancy.geometry": "gaussians"}))
    assert not transients_enabled(job({"extract.carry.carve_free_space": False}))


def test_a_job_must_name_its_2d_source():
    with pytest.raises(ConfigError, match="semantics.source is not set: name the 2D semantic "
                       "source"):
        build_job({"sequence": "seq", "store": "store"})
    with pytest.raises(ConfigError, match="semantics.source segmenter needs "
                       "semantics.segmenter_model: .*--segmenter-model"):
        job({"semantics.source": "segmenter"})


def test_job_command_line_has_no_silent_oracle(capsys):
    from jobs.label_sequence import job_config, main, parse_args

    assert parse_args(["--sequence", "s", "--out", "o"]).job.semantics.source is None
    assert main(["--sequence", "s", "--out", "o"]) == 2
    assert "name the 2D semantic source" in capsys.readouterr().err
    demo = job_config(parse_args(["--demo", "--out", "o"]), "s")
    assert demo.semantics.source == "oracle"  # the demo's synthetic renders: named as such


def test_precompute_hash_follows_model_and_class_map_contents(tmp_path):
    model, classes = tmp_path / "m.tflite", tmp_path / "map.yaml"
    model.write_bytes(b"model one")
    classes.write_text("model_classes: [a]\nmap: {a: road}\n")
    cfg = job({"semantics.source": "segmenter", "semantics.segmenter_model": str(model),
               "semantics.segmenter_classes": str(classes)})
    before = stage_config_hash(cfg, "precompute")
    assert stage_config_hash(cfg, "train") == stage_config_hash(cfg, "train")
    model.write_bytes(b"model two")  # same path, new content
    os.utime(model, ns=(1, 1))  # a new mtime, as any rewrite gives
    after_model = stage_config_hash(cfg, "precompute")
    classes.write_text("model_classes: [a]\nmap: {a: sidewalk}\n")
    os.utime(classes, ns=(2, 2))
    assert len({before, after_model, stage_config_hash(cfg, "precompute")}) == 3
