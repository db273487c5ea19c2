"""Suites of the label-quality benchmark (``benchmarks/quality.py``) as named dataclass instances.

A suite lists its scenes (synthetic preset + seed + frame count, or a shared real sequence), the
labellers compared on them, and how SplatLabel is run (job preset, training seeds for the variance
over seeds, chunking). The ablation variants, the issues' targets and the degradation rule of the
ablations live here too; :mod:`splatlabel.eval.verdicts` applies them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from splatlabel.eval.verdicts import DegradeRule, RealTargets, SyntheticTargets

REPO_ROOT = Path(__file__).resolve().parents[1]
LABELLERS = ("projection", "voting", "views+completion", "splatlabel")  # every labeller the
# harness knows; views+completion is SplatLabel without Gaussians (what they add is the gap)
SHARED_DATA_ENV = "SPLATLABEL_SHARED_DATA"  # same override as tests/conftest.py
# The real pretrained Cityscapes DeepLab, under the shared models directory beside shared/data.
CITYSCAPES_MODEL = "deeplab-cityscapes/deeplab_mobilenet_edgetpu_slim_cityscapes_quant.tflite"


def shared_data_dir() -> Path:
    """Where ../shared/data lives (SPLATLABEL_SHARED_DATA overrides), as in tests/conftest.py."""
    override = os.environ.get(SHARED_DATA_ENV)
    return Path(override) if override else REPO_ROOT.parent / "shared" / "data"


@dataclass(frozen=True)
class SemanticsSpec:
    """The one 2D source every labeller of a suite reads (job and baselines take its flags)."""

    source: str = "oracle"  # --semantics
    oracle_noise: str = "realistic"  # --oracle-noise (oracle)
    seed: int = 0  # --semantics-seed (oracle)
    model: str | None = None  # --segmenter-model, relative to the shared models directory

    def flags(self) -> list[str]:
        """The command-line flags of this source, as the job and the baselines take them."""
        if self.source == "oracle":
            return ["--semantics", "oracle", "--oracle-noise", self.oracle_noise,
                    "--semantics-seed", str(self.seed)]
        flags = ["--semantics", self.source]
        if self.model is not None:
            flags += ["--segmenter-model", str(shared_data_dir().parent / "models" / self.model)]
        return flags


@dataclass(frozen=True)
class SceneSpec:
    """One scene of a suite: a synthetic sequence to generate, or a shared real one."""

    preset: str  # synthetic preset (urban | highway | crowded), or a label for a real sequence
    seed: int = 0  # generator seed
    frames: int = 20  # frames to generate (10 Hz)
    shared: str | None = None  # path under the shared data dir of a real sequence (no generation)

    @property
    def name(self) -> str:
        if self.shared is not None:
            return self.preset
        return f"{self.preset}-s{self.seed}-f{self.frames}"


@dataclass(frozen=True)
class SplatLabelSettings:
    """How the harness runs ``jobs/label_sequence.py`` (the pipeline users run)."""

    preset: str = "tiny"  # training preset of the job (tiny / small on CPU; default needs a GPU)
    seeds: tuple[int, ...] = (0,)  # training seeds; the first is the "full" run, all give variance
    chunk_length_s: float | None = None  # --chunk-length (None: the job's default, 20 s)
    chunk_overlap: int | None = None  # --chunk-overlap (None: the job's default)
    iterations: int | None = None  # --iterations override of the preset's steps (None: preset's)
    inline: bool = False  # --inline: every stage in one process, without Ray (tests, debugging)
    num_cpus: int | None = 2  # --num-cpus of the embedded Ray (None: all)
    train_cpus: int | None = None  # --train-cpus, torch threads per training (None: the job's rule)
    keep_probabilities: bool = False  # --keep-probabilities: the stores keep the per-point
    # distributions `loso.py` refits the fusion from
    keep_stores: bool = False  # reuse a run's store (the job resumes what it finished) and the
    # baselines that finished, instead of deleting them first: continue a benchmark that was
    # stopped, on unchanged code
    job_flags: tuple[str, ...] = ()  # more options of every SplatLabel job (a variant to measure)


@dataclass(frozen=True)
class Suite:
    """A named set of scenes and labellers."""

    name: str  # suite name on the command line
    scenes: tuple[SceneSpec, ...]  # scenes, each labelled by every labeller
    labellers: tuple[str, ...] = LABELLERS  # default labellers (subset of LABELLERS)
    splatlabel: SplatLabelSettings = field(default_factory=SplatLabelSettings)  # job settings
    semantics: SemanticsSpec = field(default_factory=SemanticsSpec)  # the 2D source of all
    ablation_scenes: int = 1  # ablations run on this many first scenes (they cost a job each)
    note: str = ""  # printed at the top of the report
    targets: str = "synthetic"  # which targets are judged: synthetic | real


@dataclass(frozen=True)
class AblationVariant:
    """One row of the paper's ablation table: a job run with extra command-line flags."""

    name: str  # row name in the report
    flags: tuple[str, ...]  # extra arguments of jobs/label_sequence.py
    retrains: bool = True  # False: only extraction changes; the full run's trained store is reused


def oracle_note(noise: str) -> str:
    """The report's line on an oracle suite's 2D source."""
    return (f"2D soft labels: the oracle source (ground truth + `{noise}` noise), the same for "
            "every labeller. These are **not SAM 3 numbers**.")


ORACLE_NOTE = oracle_note("realistic")
# The standard suite's 2D errors follow the real segmenter's statistics (persistent per surface,
# its confusions and missing classes), so that a synthetic win predicts a real one.
CALIBRATED_NOISE = "kitti-calibrated"

SMOKE = Suite(
    name="smoke",
    scenes=(SceneSpec("urban", seed=0, frames=10),),
    note="One short synthetic scene: checks that every part of the benchmark runs. " + ORACLE_NOTE,
)

# The figures to publish: several presets and seeds, SplatLabel with 3 training seeds. Chunking is
# the job's default (20 s): a 40-frame scene is one chunk, so SplatLabel sees the same frames as
# the voting baseline. With 2 s chunks, the forward camera never saw what the 360° LiDAR sees
# behind the car within a chunk, and those points got unsupervised (uniform) semantics.
STANDARD = Suite(
    name="standard",
    scenes=(SceneSpec("urban", seed=0, frames=40), SceneSpec("highway", seed=1, frames=40),
            SceneSpec("crowded", seed=2, frames=40)),
    splatlabel=SplatLabelSettings(preset="small", seeds=(0, 1, 2)),
    semantics=SemanticsSpec(oracle_noise=CALIBRATED_NOISE),
    note="Synthetic scenes with exact ground truth. " + oracle_note(CALIBRATED_NOISE),
)

KITTI_MINI = Suite(
    name="kitti-mini",
    scenes=(SceneSpec("semantickitti-00-mini", shared="semantickitti-mini/sequences/00"),),
    splatlabel=SplatLabelSettings(preset="small", seeds=(0, 1, 2)),
    note=("The real SemanticKITTI sample (sequence 00, frames 0-9). 2D soft labels: the oracle "
          "source built from the LiDAR ground truth projected into the images + `realistic` noise; "
          "**these are not SAM 3 numbers**. The sample has no voxel labels: no occupancy scores."),
)

REAL_SEQUENCES = ("00", "01", "03", "04", "06", "07", "09")  # the shared real sample's sequences
SEGMENTER_NOTE = ("2D soft labels: a real pretrained Cityscapes DeepLab (`segmenter` source, "
                  "the shipped Cityscapes class map), the same for every labeller. The row "
                  "`2D input` is that model's own label at each point its frame's cameras see "
                  "(the projection baseline in the `own_view` domain).")

# The real-data benchmark: the seven shared SemanticKITTI sequences (10 frames each, one chunk),
# a real 2D model for every labeller, SplatLabel over three training seeds, and the hard-label
# ablation on every sequence (soft logits of a real model carry more than their argmax).
KITTI_REAL = Suite(
    name="kitti-real",
    scenes=tuple(SceneSpec(f"kitti-{s}", shared=f"semantickitti-mini/sequences/{s}")
                 for s in REAL_SEQUENCES),
    splatlabel=SplatLabelSettings(preset="small", seeds=(0, 1, 2), keep_probabilities=True),
    semantics=SemanticsSpec(source="segmenter", model=CITYSCAPES_MODEL),
    ablation_scenes=len(REAL_SEQUENCES),
    note=("The seven real SemanticKITTI sequences of the shared sample (00, 01, 03, 04, 06, 07, "
          "09; frames 0-9 each; no voxel labels, so no occupancy scores). " + SEGMENTER_NOTE),
    targets="real",
)

SUITES: dict[str, Suite] = {s.name: s for s in (SMOKE, STANDARD, KITTI_MINI, KITTI_REAL)}

# The paper's ablation table. Flags follow TrainConfig.ablation / the extract geometry filter.
ABLATIONS: tuple[AblationVariant, ...] = (
    AblationVariant("hard labels", ("--ablation", "hard_labels")),
    AblationVariant("−virtual depth", ("--ablation", "no_virtual_depth")),
    AblationVariant("−gated mask", ("--ablation", "no_gated_mask")),
    AblationVariant("−coupled lifespan", ("--ablation", "no_coupled_lifespan")),
    AblationVariant("−geometry filter", ("--no-geometry-filter",), retrains=False),
    # not in the paper: its confidence is the entropy alone
    AblationVariant("−view check", ("--no-view-check",), retrains=False),
    # not in the paper: points no camera saw take the nearest informed Gaussians' class
    AblationVariant("−completion", ("--no-completion",), retrains=False),
    # not in the paper: no vehicle too low to be one rejected, no trunk found in the vegetation
    AblationVariant("−shape checks", ("--no-shape-checks",), retrains=False),
)


# What "the method works" means on scenes with exact ground truth, on suite means.
TARGETS = SyntheticTargets(augrc_ratio_max=0.8, miou_gain_min=6.0, trail_fraction_max=0.05)

# What "SplatLabel wins on real data" means, on means over the sequences: clearly better than
# voting everywhere and inside the cameras, and better than itself without Gaussians.
REAL_TARGETS = RealTargets(augrc_ratio_max=0.85, miou_gain_min=3.0, camera_augrc_ratio_max=0.9,
                           camera_miou_gain_min=3.0, hybrid_augrc_margin=1.0,
                           hybrid_camera_miou_margin=1.0)

# An ablation degrades a metric when its change for the worse exceeds 2 seed stds of the full run
# (a paired change is the difference of two trainings, std ~1.4 seed stds: seed noise alone passes
# about once in 13) and is at least 0.1 points (a std over 2-3 seeds can come out near zero).
DEGRADE_RULE = DegradeRule(seed_k=2.0, floor=0.1)
