"""The job's command line: every short flag means the dotted option it stands for, the value
spellings of the tree's options, the order of values, and the errors naming what is wrong."""

from __future__ import annotations

import pytest

from pipeline.cli import job_config, main, parse_args
from pipeline.cli_flags import FLAGS, SHORT_BY_FLAG
from pipeline.config import build_job
from splatlabel.errors import ConfigError

# flag -> (its text on the command line, or None for a switch; the dotted value it sets)
SHORT_VALUES = {
    "--sequence": ("s", {"sequence": "s"}),
    "--out": ("o", {"store": "o"}),
    "--chunk-length": ("5", {"chunking.length_s": 5.0}),
    "--chunk-overlap": ("3", {"chunking.overlap_frames": 3}),
    "--semantics": ("segmenter", {"semantics.source": "segmenter"}),
    "--segmenter-model": ("m.tflite", {"semantics.segmenter_model": "m.tflite"}),
    "--segmenter-classes": ("c.yaml", {"semantics.segmenter_classes": "c.yaml"}),
    "--sam3-checkpoint": ("weights", {"semantics.sam3_checkpoint": "weights"}),
    "--oracle-noise": ("hard", {"semantics.oracle_noise": "hard"}),
    "--parquet-store": ("logits", {"semantics.parquet_store": "logits"}),
    "--semantics-seed": ("4", {"semantics.seed": 4}),
    "--seed": ("3", {"train.seed": 3}),
    "--iterations": ("30", {"train.optim.steps": 30}),
    "--no-resume": (None, {"checkpoints.resume": False}),
    "--checkpoint-every": ("5", {"train.checkpoint_every": 5}),
    "--checkpoint-upload-s": ("10", {"checkpoints.upload_every_s": 10.0}),
    "--no-checkpoint-upload": (None, {"checkpoints.upload": False}),
    "--outputs": ("points", {"outputs.kinds": ("points",)}),
    "--frames-per-batch": ("2", {"outputs.frames_per_batch": 2}),
    "--keep-probabilities": (None, {"extract.points.keep_probs": True}),
    "--no-geometry-filter": (None, {"extract.geometry_filter": False}),
    "--no-view-check": (None, {"extract.view_check.enabled": False}),
    "--no-completion": (None, {"extract.completion.enabled": False}),
    "--no-view-fusion": (None, {"extract.fusion.enabled": False}),
    "--no-shape-checks": (None, {"extract.shapes.enabled": False}),
    "--occupancy-geometry": ("gaussians", {"extract.occupancy.geometry": "gaussians"}),
    "--voxel-size": ("0.4", {"voxel_size": 0.4}),
    "--no-evaluate": (None, {"evaluate": False}),
    "--force": (None, {"force": True}),
    "--only-chunks": ("0,2", {"only_chunks": (0, 2)}),
    "--address": ("auto", {"cluster.address": "auto"}),
    "--connect-timeout": ("3", {"cluster.connect_timeout_s": 3.0}),
    "--num-cpus": ("2", {"cluster.num_cpus": 2}),
    "--train-gpus": ("0.5", {"cluster.train_gpus": 0.5}),
    "--train-cpus": ("1", {"cluster.train_cpus": 1}),
    "--max-retries": ("1", {"cluster.max_retries": 1}),
    "--verify": ("size", {"verify.mode": "size"}),
    "--wait-for-driver": (None, {"lock.wait": True}),
    "--skip-bad-frames": (None, {"skip_bad_frames": True}),
}
BASE = ["--sequence", "s", "--out", "o", "--semantics", "oracle"]


def cli_job(*argv: str):
    return job_config(parse_args(list(argv)))


def test_every_short_flag_sets_the_option_it_stands_for():
    assert set(SHORT_VALUES) == set(SHORT_BY_FLAG)
    short, dotted, values = [], [], {}
    for flag, (text, value) in SHORT_VALUES.items():
        short += [flag] + ([text] if text is not None else [])
        (path, typed), = value.items()
        dotted += [f"--{path}", text if text is not None else str(typed).lower()]
        values[path] = typed
    short += ["--preset", "tiny", "--ablation", "hard_labels", "--ablation=no_gated_mask"]
    dotted += ["--preset", "tiny", "--train.ablation.hard_labels", "true",
               "--train.ablation.no_gated_mask", "true"]
    values |= {"preset": "tiny", "train.ablation.hard_labels": True,
               "train.ablation.no_gated_mask": True}
    expected = build_job(values)
    assert cli_job(*short) == expected
    assert cli_job(*dotted) == expected


def test_the_value_spellings_of_the_tree_options():
    cfg = cli_job(*BASE, "--extract.geometry_filter", "off", "--evaluate", "0", "--pictures", "no",
                  "--force", "Yes", "--skip_bad_frames", "on", "--lock.wait", "TRUE",
                  "--extract.points.keep_probs", "1", "--train.data.cams", "2, 3",
                  "--cluster.num_cpus", "none", "--only_chunks", "4", "--train.virtual.pitch_deg",
                  "-4.5", "--extract.occupancy.grid.dims=128,128,16")
    assert not cfg.extract.geometry_filter and not cfg.evaluate and not cfg.pictures
    assert cfg.force and cfg.skip_bad_frames and cfg.lock.wait and cfg.extract.points.keep_probs
    assert cfg.train.data.cams == (2, 3) and cfg.cluster.num_cpus is None
    assert cfg.only_chunks == (4,) and cfg.train.virtual.pitch_deg == -4.5
    assert cfg.extract.occupancy.grid.dims == (128, 128, 16)


def test_optional_values_and_the_order_of_spellings():
    assert cli_job(*BASE, "--verify").verify.mode == "sha256"
    assert cli_job(*BASE, "--verify", "--force").verify.mode == "sha256"
    assert cli_job(*BASE, "--force", "false", "--verify=auto").force is False
    assert cli_job(*BASE, "--iterations", "5", "--train.optim.steps", "7").train.optim.steps == 7
    assert cli_job(*BASE, "--train.optim.steps", "7", "--iterations", "5").train.optim.steps == 5
    assert cli_job(*BASE, "--no-view-fusion", "--extract.fusion.enabled", "yes").extract.fusion \
        .enabled


@pytest.mark.parametrize("argv, message", [
    (["--semantics", "camera"], "argument --semantics: invalid choice: 'camera'"),
    (["--ablation", "no_such"], "argument --ablation: invalid choice: 'no_such'"),
    (["--preset", "huge"], "argument --preset: invalid choice: 'huge'"),
    (["--iterations"], "argument --iterations: expected one argument"),
    (["--no-view-fusion=1"], "argument --no-view-fusion: ignored explicit argument"),
    (["--iterations", "many"], "--train.optim.steps: the value must be int, got 'many'"),
    (["--train.optim.stepz", "3"], "nearest valid option: --train.optim.steps"),
    (["--no-view-fusions"], "nearest valid option: --no-view-fusion"),
])
def test_a_bad_command_line_exits_naming_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as done:
        parse_args([*BASE, *argv])
    assert done.value.code == 2
    assert message in " ".join(capsys.readouterr().err.replace("\u2502", " ").split())


def test_a_value_a_config_refuses_is_an_error_naming_its_path(capsys):
    assert main(["--demo", "--out", "o", "--extract.points.k", "0"]) == 2
    assert "error: extract.points.k must be >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="chunking.length_s must be > 0 s, got -1.0"):
        cli_job("--demo", "--out", "o", "--chunk-length", "-1")


def test_help_lists_every_flag_and_run_option(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert [flag for flag in FLAGS if flag not in text] == []
    assert "= --extract.fusion.enabled false" in text and "--train.optim.steps INT" in text


def test_a_command_line_voxel_size_replaces_the_files_before_the_grid_is_sized(tmp_path):
    config = tmp_path / "job.yaml"
    config.write_text("voxel_size: 0.3\n")
    base = ["--sequence", "s", "--out", "o", "--semantics", "oracle", "--config", str(config)]
    from_file = job_config(parse_args(base)).extract.occupancy.grid
    both = job_config(parse_args(base + ["--voxel-size", "0.5"])).extract.occupancy.grid
    alone = job_config(parse_args(base[:6] + ["--voxel-size", "0.5"]))
    assert from_file.voxel_size == pytest.approx(0.3)
    assert both == alone.extract.occupancy.grid  # sized once, from the file's (default) grid


def test_demo_refuses_a_config_files_other_preset(tmp_path, capsys):
    config = tmp_path / "job.yaml"
    config.write_text("preset: small\n")
    with pytest.raises(SystemExit):
        parse_args(["--demo", "--out", "o", "--config", str(config)])
    assert "replace its whole tree" in capsys.readouterr().err
    config.write_text("preset: demo\n")
    assert parse_args(["--demo", "--out", "o", "--config", str(config)]).job.preset == "demo"
