"""The job presets (one registry of complete trees), the voxel size as a field, each config's own
checks naming the dotted path, and the stage hashes of the default and the demo jobs pinned."""

from __future__ import annotations

import dataclasses

import pytest

from pipeline.cli import job_config, parse_args
from pipeline.config import build_job, dump_job, read_config_file, stage_hashes, tiny_job
from pipeline.job_tree import DEFAULT_PRESET, JobConfig
from pipeline.presets import DEMO_PRESET, JOB_PRESETS, preset_tree
from splatlabel.data.grid import SSC_GRID
from splatlabel.errors import ConfigError
from splatlabel.model.params import ModelConfig
from splatlabel.train.config import OptimConfig, TrainConfig, get_preset

STAGES = ("split", "precompute", "train", "views", "transients", "extract", "stitch",
          "evaluate", "pictures")
# The stage hashes of the default job and of the demo's (tiny_job), as every store written so far
# recorded them: a change here makes every existing store recompute (or changes results).
DEFAULT_JOB_HASHES = {
    "split": "e03f8b44edb6bebc5e5b1bfd502b797f9cb7b3822f770fbcfa232de48c0ea8ba",
    "precompute": "5ef31a8ded8445a10d1db285ac684778dd284ea11233c2d400981b8c633467a3",
    "train": "ca0c234485cdc6ac1bc4e6272008902db4ab4cf9588069bb81d1934196cea00b",
    "views": "875e45d57e3a7c499f1556faba5c3b6e124367121a47a4051ab57d081e302cb9",
    "transients": "680e60f77b54c68c5cb30f43f03238effe206522cca089c969eba659eda15297",
    "extract": "607ac4d7e66ad27d43d058323f7688e71c4fff6de5adbd654d6162e8e69999b8",
    "stitch": "607ac4d7e66ad27d43d058323f7688e71c4fff6de5adbd654d6162e8e69999b8",
    "evaluate": "44136fa355b3678a1146ad16f7e8649e94fb4fc21fe77e8310c060f61caaff8a",
    "pictures": "48718305b7e1f4d8ecb1c007cebc45a32691f66665119cf4d3104e18ded1c5e9",
}
DEMO_JOB_HASHES = DEFAULT_JOB_HASHES | {
    "split": "bd646e33283301d15cf5ae4ba639e8853f8809cc3beadcc200e59b10d5039bad",
    "precompute": "f062c0d6fe846876943319722378380f5b6d540337d3295cc8ff71398bd8f996",
    "train": "bfa0e85ac0a0925d8eef7f312a7a4e1c6bcb7e4f4b5421d608276e8255adcfd8",
    "views": "0de82fc2fabe37407e45d545f3711dbf9f2e7f77c0c0d9d844210658af6f836a",
}


def job(values: dict | None = None, **fields) -> JobConfig:
    return build_job({"sequence": "seq", "store": "store", "semantics.source": "oracle",
                      **(values or {}), **fields})


def test_stage_hashes_of_the_default_and_the_demo_job_are_pinned():
    assert stage_hashes(job(), STAGES) == DEFAULT_JOB_HASHES
    assert stage_hashes(tiny_job("seq", "store"), STAGES) == DEMO_JOB_HASHES
    demo = job_config(parse_args(["--demo", "--out", "store"]), "seq")
    assert stage_hashes(demo, STAGES) == DEMO_JOB_HASHES


def test_the_registry_holds_complete_trees_that_record_their_name():
    assert set(JOB_PRESETS) == {"small", "tiny", "default", DEMO_PRESET}
    for name, preset in JOB_PRESETS.items():
        assert preset.name == name and preset.config.preset == name
        assert isinstance(preset.config.train, TrainConfig) and "\n" not in preset.description
    assert JOB_PRESETS[DEFAULT_PRESET].config == JobConfig()  # one source of the defaults
    assert preset_tree("small") is not JOB_PRESETS["small"].config  # a copy to modify
    with pytest.raises(ConfigError, match="unknown job preset 'huge'"):
        preset_tree("huge")


def test_the_training_presets_differ_from_the_default_job_in_training_only():
    for name in ("small", "tiny", "default"):
        tree = JOB_PRESETS[name].config
        assert tree.train == get_preset(name)
        assert dataclasses.replace(tree, preset=DEFAULT_PRESET, train=get_preset("small")) == \
            JobConfig()


def test_the_demo_preset_is_the_tiny_job_of_the_demo_and_the_tests():
    demo = JOB_PRESETS[DEMO_PRESET].config
    assert demo.train == get_preset("tiny") and demo.semantics.source == "oracle"
    assert (demo.chunking.length_s, demo.chunking.overlap_frames) == (1.0, 2)
    assert demo.outputs.frames_per_batch == 4
    assert tiny_job("seq", "store").preset == DEMO_PRESET


def test_a_preset_picks_the_whole_tree_and_values_apply_on_top():
    tiny = job({"preset": "tiny", "train.optim.steps": 7})
    assert tiny.preset == "tiny" and tiny.train.optim.steps == 7
    assert tiny.train.init == get_preset("tiny").init
    assert job({"preset": "demo"}).chunking.length_s == 1.0
    # a value named in the later layer wins, the preset included
    assert build_job({"preset": "small"}, {"preset": "tiny", "sequence": "s", "store": "o",
                                           "semantics.source": "oracle"}).preset == "small"


def test_command_line_preset_over_the_config_file_and_the_demo(tmp_path, capsys):
    path = tmp_path / "settings.yaml"
    path.write_text("preset: tiny\nchunking: {length_s: 3.0}\nsemantics.source: oracle\n")
    from_file = job_config(parse_args(["--config", str(path), "--sequence", "s", "--out", "o"]))
    assert from_file.preset == "tiny" and from_file.chunking.length_s == 3.0
    named = job_config(parse_args(["--config", str(path), "--preset", "default", "--sequence",
                                   "s", "--out", "o"]))
    assert named.preset == "default" and named.train == get_preset("default")
    assert named.chunking.length_s == 3.0  # the file's values apply over the named preset
    assert job_config(parse_args(["--demo", "--preset", "demo", "--out", "o"])).preset == "demo"
    with pytest.raises(SystemExit):
        parse_args(["--demo", "--preset", "small", "--out", "o"])
    assert "--demo runs the demo preset and --preset small" in capsys.readouterr().err


def test_voxel_size_is_a_field_that_keeps_the_grid_extent(tmp_path):
    cfg = job(voxel_size=0.4)
    assert cfg.voxel_size == 0.4 and cfg.extract.occupancy.grid == SSC_GRID.with_voxel_size(0.4)
    assert job().voxel_size is None and job().extract.occupancy.grid == SSC_GRID
    assert dataclasses.replace(cfg, force=True).extract == cfg.extract  # applied once, idempotent
    path = tmp_path / "config.yaml"
    path.write_text(dump_job(cfg))
    assert read_config_file(str(path))["voxel_size"] == 0.4
    assert job_config(parse_args(["--config", str(path)])) == cfg
    short = job_config(parse_args(["--sequence", "seq", "--out", "store", "--semantics",
                                   "oracle", "--voxel-size", "0.4"]))
    assert short == cfg
    with pytest.raises(ConfigError, match="voxel_size must be > 0 m, got -1.0"):
        job(voxel_size=-1)


@pytest.mark.parametrize("values, message", [
    ({"sequence": ""}, "sequence and store must be set"),
    ({"chunking.length_s": -1}, "chunking.length_s must be > 0 s, got -1.0"),
    ({"chunking.overlap_frames": -1}, "chunking.overlap_frames must be >= 0 frames, got -1"),
    ({"semantics.source": "camera"}, "semantics.source must be one of"),
    ({"outputs.kinds": ("meshes",)}, "outputs.kinds must be a non-empty subset of"),
    ({"outputs.frames_per_batch": 0}, "outputs.frames_per_batch must be >= 1, got 0"),
    ({"cluster.train_cpus": 0}, "cluster.train_cpus must be >= 1, got 0"),
    ({"cluster.connect_timeout_s": 0}, "cluster.connect_timeout_s must be > 0 s, got 0.0"),
    ({"verify.mode": "md5"}, "verify.mode must be one of"),
    ({"train.checkpoint_every": 0}, "train.checkpoint_every must be >= 1 step, got 0"),
    ({"train.optim.steps": 0}, "train.optim.steps must be >= 1, got 0"),
    ({"train.losses.semantic_mode": "mse"}, "train.losses.semantic_mode must be 'ce' or 'kl'"),
    ({"train.virtual.count": 3}, "train.virtual cameras cover 270.0° < 360°"),
    ({"train.model.sh_degree": 5}, "train.model.sh_degree must be in 0..1, got 5"),
    ({"checkpoints.upload_every_s": -1}, "checkpoints.upload_every_s must be >= 0 s"),
    ({"lock.lease_s": 0}, "lock.lease_s must be > 0 s"),
    ({"lock.poll_s": 0}, "lock.poll_s must be > 0 s"),
    ({"extract.points.k": 0}, "extract.points.k must be >= 1, got 0"),
    ({"extract.carry.free_space.window": 2}, "extract.carry.free_space.window must be odd"),
    ({"extract.completion.radii": ()}, "extract.completion.radii must be a non-empty list"),
])
def test_each_config_checks_itself_naming_the_dotted_path(values, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        job(values)


def test_a_training_config_built_alone_checks_itself_naming_its_path_in_a_job():
    with pytest.raises(ConfigError, match="train.optim.steps must be >= 1, got 0"):
        dataclasses.replace(get_preset("tiny"), optim=OptimConfig(steps=0))
    with pytest.raises(ConfigError, match="train.model.poly_degree must be >= 0, got -1"):
        ModelConfig(poly_degree=-1)
