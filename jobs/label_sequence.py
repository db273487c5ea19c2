"""Label a recorded sequence with SplatLabel on Ray: 3D point labels, confidences, occupancy.

    python jobs/label_sequence.py --sequence DATA/sequences/00 --out runs/store \
        --semantics segmenter --segmenter-model MODEL.tflite      # the 2D source is required
    python jobs/label_sequence.py --demo --out runs/demo            # synthetic, tiny, embedded Ray
    ray job submit --working-dir . -- python jobs/label_sequence.py --sequence ... --out s3://...
        --semantics segmenter --segmenter-model s3://.../MODEL.tflite
    python jobs/label_sequence.py status --out runs/store           # what is done / failed

Re-running the same command resumes: committed units are skipped, failed ones are retried.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout or working dir

from pipeline.config import (  # noqa: E402
    OCCUPANCY_GEOMETRIES,
    OUTPUT_KINDS,
    SEMANTIC_SOURCES,
    TRAIN_ABLATIONS,
    TRAIN_PRESETS,
    VERIFY_MODES,
    CheckpointConfig,
    ChunkingConfig,
    ClusterConfig,
    ExtractConfig,
    JobConfig,
    LockConfig,
    SemanticsConfig,
    TrainingConfig,
    VerifyConfig,
)
from pipeline.summary import print_summary  # noqa: E402
from splatlabel.errors import SplatLabelError  # noqa: E402
from splatlabel.semantics.noise import NOISE_PRESETS  # noqa: E402

DEMO_FRAMES = 30  # frames of the --demo sequence: 3 chunks of about 1 s at 10 Hz
DEMO_CHUNK_S = 1.0  # chunk length of the demo
DEMO_OVERLAP = 2  # overlap frames of the demo
DEMO_PRESET = "urban"  # synthetic scene preset of the demo


def parse_chunks(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in text.split(",") if p.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--only-chunks wants e.g. 0,3,4, got {text!r}") from exc


def parse_outputs(text: str) -> tuple[str, ...]:
    kinds = tuple(p.strip() for p in text.split(",") if p.strip())
    if not kinds or set(kinds) - set(OUTPUT_KINDS):
        raise argparse.ArgumentTypeError(f"--outputs wants a subset of {OUTPUT_KINDS}")
    return kinds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="label_sequence.py", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    io = p.add_argument_group("input and output")
    io.add_argument("--sequence", help="sequence directory or URI (.../sequences/<seq>), "
                    "SemanticKITTI layout")
    io.add_argument("--out", required=True, help="store URI: local path or s3://bucket/prefix; "
                    "labels land in STORE/sequences/<seq>/")
    io.add_argument("--demo", action="store_true", help=f"generate a {DEMO_FRAMES}-frame synthetic "
                    "sequence (under STORE/demo-input/) and label it with the tiny preset")
    ch = p.add_argument_group("chunks")
    ch.add_argument("--chunk-length", type=float, help="chunk length in seconds (default 20)")
    ch.add_argument("--chunk-overlap", type=int, help="frames shared by neighbouring chunks "
                    "(default 10)")
    se = p.add_argument_group("2D semantics")
    se.add_argument("--semantics", choices=SEMANTIC_SOURCES,
                    help="source of the 2D soft labels, required: segmenter (a .tflite "
                    "segmentation model), sam3, parquet (precomputed), or oracle (ground truth + "
                    "noise, for benchmarks; the --demo default)")
    se.add_argument("--segmenter-model", help="the .tflite segmentation model (segmenter)")
    se.add_argument("--segmenter-classes", help="its class map, YAML/JSON (segmenter; default: "
                    "the shipped Cityscapes map)")
    se.add_argument("--sam3-checkpoint", help="local directory with SAM 3 weights (sam3)")
    se.add_argument("--oracle-noise", default=SemanticsConfig.oracle_noise,
                    choices=tuple(NOISE_PRESETS), help="noise preset of the oracle source")
    se.add_argument("--parquet-store", help="precomputed logits store (parquet)")
    se.add_argument("--semantics-seed", type=int, default=SemanticsConfig.seed,
                    help="seed of the oracle noise")
    tr = p.add_argument_group("training")
    tr.add_argument("--preset", choices=TRAIN_PRESETS, help="training preset (default: default; "
                    "tiny with --demo)")
    tr.add_argument("--seed", type=int, default=0, help="training seed")
    tr.add_argument("--iterations", type=int, help="override the preset's optimisation steps")
    tr.add_argument("--no-resume", action="store_true", help="retrain a retried chunk from "
                    "scratch instead of resuming its latest checkpoint")
    tr.add_argument("--checkpoint-every", type=int, help="training steps between checkpoints "
                    "(default: the preset's)")
    tr.add_argument("--checkpoint-upload-s", type=float, default=CheckpointConfig.upload_every_s,
                    help="copy a checkpoint into the store when this many seconds have passed "
                    "since the last copy began (the first always; 0 = every checkpoint), so a "
                    "chunk retried on another node resumes from it")
    tr.add_argument("--no-checkpoint-upload", action="store_true", help="keep training "
                    "checkpoints on the training node only")
    tr.add_argument("--ablation", action="append", default=[], choices=TRAIN_ABLATIONS,
                    help="switch on one of the paper's training ablations (repeatable)")
    ex = p.add_argument_group("outputs")
    ex.add_argument("--outputs", type=parse_outputs, default=OUTPUT_KINDS,
                    help="comma list of points,occupancy (default both)")
    ex.add_argument("--voxel-size", type=float, default=0.2, help="occupancy voxel size, metres")
    ex.add_argument("--frames-per-batch", type=int, default=8, help="frames per extract task")
    ex.add_argument("--keep-probabilities", action="store_true",
                    help="also write per-point class probabilities (Parquet)")
    ex.add_argument("--no-geometry-filter", action="store_true",
                    help="keep Gaussians without LiDAR support (the paper's ablation)")
    ex.add_argument("--no-view-check", action="store_true",
                    help="point confidence from the Gaussians alone, not cross-checked with the "
                    "chunk's 2D soft labels (the paper's entropy confidence)")
    ex.add_argument("--no-completion", action="store_true",
                    help="points no camera saw keep the Gaussians' nearest-informed label "
                    "instead of the LiDAR-geometry classifier's (splatlabel.extract.completion)")
    ex.add_argument("--occupancy-geometry", choices=OCCUPANCY_GEOMETRIES, default="lidar",
                    help="occupied voxels: the chunk's LiDAR returns the 4D model keeps at the "
                    "frame's time (lidar, default) or voxel centres inside Gaussians (gaussians)")
    ex.add_argument("--no-evaluate", action="store_true", help="skip evaluation against GT")
    run = p.add_argument_group("running")
    run.add_argument("--force", action="store_true", help="recompute every stage")
    run.add_argument("--only-chunks", type=parse_chunks, help="comma list of chunk indices to run")
    run.add_argument("--address", help="Ray address (default: the one `ray job submit` gives, "
                     "else an embedded local Ray; never the address file a dead `ray start` "
                     "left behind)")
    run.add_argument("--connect-timeout", type=float, default=ClusterConfig.connect_timeout_s,
                     help="seconds the Ray address has to answer before the job exits naming "
                     "it")
    run.add_argument("--num-cpus", type=int, help="CPUs of the embedded Ray")
    run.add_argument("--train-gpus", type=float, help="GPUs per training task (default 1 when "
                     "the cluster has GPUs at start; set 1 on autoscaling clusters)")
    run.add_argument("--train-cpus", type=int, help="CPUs (threads) per training task "
                     "(default: the largest node's CPUs shared among the chunks to train)")
    run.add_argument("--max-retries", type=int, default=3, help="retries after a lost worker")
    run.add_argument("--inline", action="store_true", help="run every stage in this process, "
                     "without Ray (debugging, overhead baseline)")
    run.add_argument("--verify", nargs="?", const="sha256", default=VerifyConfig.mode,
                     choices=VERIFY_MODES, help="check committed files against their manifests "
                     "before skipping them: size, sha256 (the default of a bare --verify), or "
                     "auto (sha256 on a local store up to "
                     f"{VerifyConfig.hash_limit_bytes >> 30} GiB, else sizes; the default)")
    run.add_argument("--wait-for-driver", action="store_true", help="when another driver runs "
                     "this sequence of the store, wait for it to end and then resume (default: "
                     "refuse, naming it)")
    run.add_argument("--skip-bad-frames", action="store_true", help="leave unreadable or "
                     "inconsistent frames out (listed in the summary, status and evaluation) "
                     "instead of failing the chunks that hold them")
    return p


def job_config(args: argparse.Namespace, sequence: str) -> JobConfig:
    demo = args.demo
    chunking = ChunkingConfig(
        length_s=args.chunk_length or (DEMO_CHUNK_S if demo else ChunkingConfig.length_s),
        overlap_frames=(args.chunk_overlap if args.chunk_overlap is not None else
                        DEMO_OVERLAP if demo else ChunkingConfig.overlap_frames))
    return JobConfig(
        sequence=sequence, store=args.out, chunking=chunking,
        semantics=SemanticsConfig(
            source=args.semantics or ("oracle" if demo else None),
            segmenter_model=args.segmenter_model, segmenter_classes=args.segmenter_classes,
            sam3_checkpoint=args.sam3_checkpoint, oracle_noise=args.oracle_noise,
            parquet_store=args.parquet_store, seed=args.semantics_seed),
        training=TrainingConfig(preset=args.preset or ("tiny" if demo else "default"),
                                seed=args.seed, iterations=args.iterations,
                                resume=not args.no_resume,
                                ablations=tuple(sorted(set(args.ablation)))),
        checkpoints=CheckpointConfig(every_steps=args.checkpoint_every,
                                     upload_every_s=args.checkpoint_upload_s,
                                     upload=not args.no_checkpoint_upload),
        extract=ExtractConfig(outputs=args.outputs, voxel_size=args.voxel_size,
                              frames_per_batch=args.frames_per_batch,
                              keep_probabilities=args.keep_probabilities,
                              geometry_filter=not args.no_geometry_filter,
                              view_check=not args.no_view_check,
                              completion=not args.no_completion,
                              occupancy_geometry=args.occupancy_geometry),
        cluster=ClusterConfig(address=args.address, num_cpus=args.num_cpus,
                              train_gpus=args.train_gpus, train_cpus=args.train_cpus,
                              max_retries=args.max_retries,
                              connect_timeout_s=args.connect_timeout),
        evaluate=not args.no_evaluate, force=args.force, only_chunks=args.only_chunks,
        skip_bad_frames=args.skip_bad_frames, verify=VerifyConfig(mode=args.verify),
        lock=LockConfig(wait=args.wait_for_driver))


def demo_sequence(store: str) -> str:
    """Generate (once) the demo's synthetic sequence beside the store, print what it holds
    (frames, points, classes, moving actors); its directory."""
    from splatlabel.data.synthetic import generate_sequence
    from splatlabel.data.synthetic.summary import summarize_sequence

    if "://" in store:
        root = Path.home() / ".cache" / "splatlabel" / "demo-input"
    else:
        root = Path(store) / "demo-input"
    seq = root / "sequences" / "00"
    if not (seq / "times.txt").is_file():
        generate_sequence(root, preset=DEMO_PRESET, seed=0, frames=DEMO_FRAMES)
    print(summarize_sequence(seq), flush=True)
    return str(seq)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["status"]:
        from pipeline.status import main as status_main

        return status_main(argv[1:])
    args = build_parser().parse_args(argv)
    if not args.demo and not args.sequence:
        build_parser().error("give --sequence DIR_OR_URI, or --demo")
    if not args.demo and not args.semantics:
        build_parser().error(f"name the 2D semantic source: --semantics "
                             f"{{{','.join(SEMANTIC_SOURCES)}}} (oracle reads the ground truth "
                             "it is scored against: benchmarks only)")
    try:
        cfg = job_config(args, demo_sequence(args.out) if args.demo else args.sequence)
        from pipeline.dag import connect_ray, run_job

        print(connect_ray(cfg) if not args.inline else "running in-process (no Ray)",
              flush=True)
        report = run_job(cfg, executor="inline" if args.inline else "ray")
    except SplatLabelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_summary(report, sys.stdout)
    return report.exit_code


if __name__ == "__main__":
    sys.exit(main())
