"""The configuration tree: field docstrings as help, typed values, a resolved config that
round-trips (file -> job -> identical stage hashes), and the command line derived from it."""

from __future__ import annotations

import io

import pytest
import yaml
from test_pipeline import FAKE_STAGES, fake_sequence, job  # noqa: F401,F811 - fixture

from pipeline.cli import job_config, parse_args
from pipeline.config import STAGE_HASHES_KEY, build_job, dump_job, stage_hashes
from pipeline.files import CONFIG_FILE
from pipeline.job import run_job
from pipeline.manifest import SKIPPED
from pipeline.status import main as status_main
from splatlabel.errors import ConfigError
from splatlabel.utils.configtree import format_text, leaves, parse_text

STAGES = ("split", "precompute", "train", "views", "transients", "extract", "stitch",
          "evaluate", "pictures")
UNUSUAL = {"preset": "tiny", "voxel_size": 0.4, "train.ablation.hard_labels": True,
           "train.data.cams": (2, 3), "extract.points.k": 5, "outputs.kinds": ("points",),
           "only_chunks": (0, 2), "semantics.oracle_noise": "hard"}


def base_job(values: dict | None = None):
    return build_job({"sequence": "seq", "store": "store", "semantics.source": "oracle",
                      **(values or {})})


def help_words(capsys) -> str:
    """The job's --help, its words joined by single spaces (tyro draws boxes and wraps lines)."""
    with pytest.raises(SystemExit) as done:
        parse_args(["--help"])
    assert done.value.code == 0
    return " ".join(capsys.readouterr().out.replace("\u2502", " ").split())


def test_field_docstrings_are_the_help_each_one_paragraph(capsys):
    text = help_words(capsys)
    # the tree's preset is set by the run option --preset, so it is not listed twice
    assert "--preset NAME" in text and "--preset STR" not in text
    assert "--chunking.length_s FLOAT Target chunk duration, seconds. (default: 20.0)" in text
    # a library config's docstring is shown whole, not only its first line
    assert ("--train.losses.regularise_rendered_only BOOL Per-Gaussian regularisers average over "
            "the step's rendered Gaussians only (see splatlabel.train.losses.regularisers); "
            "False = over all. (default: true)") in text


def test_derived_model_fields_are_neither_listed_nor_settable():
    paths = {leaf.path for leaf in leaves(base_job())}
    assert "train.model.poly_degree" in paths and "train.ablation.no_gated_mask" in paths
    assert not {"train.model.gated_mask", "train.model.sharpness"} & paths
    with pytest.raises(ConfigError, match="unknown configuration key 'train.model.sharpness'"):
        base_job({"train.model.sharpness": 3.0})
    with pytest.raises(SystemExit):
        parse_args(["--out", "x", "--train.model.sharpness", "3"])


def test_command_line_text_is_parsed_by_the_field_type():
    assert parse_text("off", bool, "x") is False and parse_text("Yes", bool, "x") is True
    assert parse_text("2, 3", tuple[int, ...], "x") == (2, 3)
    assert parse_text("none", int | None, "x") is None and parse_text("7", int | None, "x") == 7
    with pytest.raises(ConfigError, match="x must have 3 comma-separated items"):
        parse_text("1,2", tuple[float, float, float], "x")
    with pytest.raises(ConfigError, match="x must be true or false"):
        parse_text("maybe", bool, "x")
    for value, tp in ((None, int | None), (False, bool), ((2, 3), tuple[int, ...]), (0.25, float)):
        assert parse_text(format_text(value), tp, "x") == value  # --help's defaults read back


def test_a_resolved_config_reads_back_to_the_same_job_and_stage_hashes(tmp_path):
    cfg = base_job(UNUSUAL)
    assert cfg.extract.occupancy.grid.voxel_size == 0.4 and cfg.train.ablation.hard_labels
    path = tmp_path / "config.yaml"
    path.write_text(dump_job(cfg, stage_hashes(cfg, STAGES)))
    again = job_config(parse_args(["--config", str(path)]))
    assert again == cfg
    assert stage_hashes(again, STAGES) == yaml.safe_load(path.read_text())[STAGE_HASHES_KEY]
    override = job_config(parse_args(["--config", str(path), "--seed", "3"]))
    assert override.train.seed == 3 and override.extract == cfg.extract  # the command line wins


def test_a_run_records_its_config_and_a_rerun_from_it_skips_everything(fake_sequence,  # noqa: F811
                                                                       tmp_path):
    store = tmp_path / "store"
    cfg = job(fake_sequence, store, {"extract.points.k": 5})
    assert run_job(cfg, FAKE_STAGES, executor="inline", stream=io.StringIO()).exit_code == 0
    written = store / "work" / "00" / CONFIG_FILE
    recorded = yaml.safe_load(written.read_text())
    assert recorded["extract"]["points"]["k"] == 5
    rerun = job_config(parse_args(["--config", str(written)]))
    assert stage_hashes(rerun, tuple(FAKE_STAGES)) == recorded[STAGE_HASHES_KEY]
    again = run_job(rerun, FAKE_STAGES, executor="inline", stream=io.StringIO())
    assert {r.status for r in again.results.values()} == {SKIPPED}
    brief, full = io.StringIO(), io.StringIO()
    status_main(["--out", str(store)], out=brief)
    assert f"config: work/00/{CONFIG_FILE}" in brief.getvalue()
    assert f"train={recorded[STAGE_HASHES_KEY]['train'][:12]}" in brief.getvalue()
    status_main(["--out", str(store), "--config"], out=full)
    assert "        k: 5" in full.getvalue()


def test_every_setting_of_the_tree_is_an_option_with_its_help(capsys):
    tree = leaves(base_job())
    text = help_words(capsys)
    assert [leaf.path for leaf in tree if f"--{leaf.path} " not in text] == []
    assert "--train.strategy.noise_lr FLOAT" in text


def test_every_setting_reads_back_its_own_value_from_the_command_line():
    """Each leaf given as the text --help shows for it parses to the value it had: every type's
    spelling round-trips through the command line."""
    cfg = base_job(UNUSUAL)
    argv = [word for leaf in leaves(cfg) for word in (f"--{leaf.path}", format_text(leaf.value))]
    assert job_config(parse_args(argv)) == cfg


def test_an_unknown_option_names_the_nearest_valid_one(capsys):
    with pytest.raises(SystemExit):
        parse_args(["--out", "x", "--train.optim.stepz", "3"])
    assert "nearest valid option: --train.optim.steps" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--out", "x", "--train.steps", "3"])  # a field in the wrong group
    assert "nearest valid option: --train.optim.steps" in capsys.readouterr().err


def test_an_unknown_key_in_the_wrong_group_names_the_field_where_it_lives():
    with pytest.raises(ConfigError, match="nearest valid key: train.strategy.cap_max"):
        base_job({"train.optim.cap_max": 100})
    with pytest.raises(ConfigError, match="nearest valid key: train.optim.steps"):
        base_job({"train.optim.stpes": 100})
