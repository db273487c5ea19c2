"""The pictures of a label-quality report: risk–coverage of a scene's main rows, and BEV and
occupancy pictures of one frame (drawn with ``splatlabel.eval.report``)."""

from __future__ import annotations

from pathlib import Path

from quality_runs import SceneResult
from quality_scoring import gt_voxel_frames


def bev_frame(seq) -> int:
    """Frame of the pictures: the ground-truth voxel frame nearest the middle, else the middle."""
    middle = len(seq) // 2
    with_voxels = [i for i in gt_voxel_frames(seq) if seq.voxels(i).label is not None]
    return min(with_voxels, key=lambda i: abs(i - middle)) if with_voxels else middle


def scene_pictures(scene: SceneResult, out: Path) -> None:
    """Draw the scene's pictures under OUT/<scene>/ and list them in `scene.figures`."""
    from splatlabel.data import open_sequence
    from splatlabel.eval.report import ReportConfig, plot_bev, plot_occupancy, plot_risk_coverage

    seq = open_sequence(scene.seq_dir)
    main = [r for r in scene.runs if r.ok and r.points and r.role == "main"]
    if not main:
        return
    cfg = ReportConfig()
    (out / scene.spec.name).mkdir(parents=True, exist_ok=True)
    name = f"{scene.spec.name}/risk_coverage.png"
    plot_risk_coverage({r.name: r.points for r in main}, cfg.points.recalls, out / name, cfg.dpi)
    scene.figures.append(name)
    frame = bev_frame(seq)
    for r in main:
        name = f"{scene.spec.name}/bev_{r.name}.png"
        plot_bev(seq, frame, r.name, r.pred_dir, out / name, cfg)
        scene.figures.append(name)
        has_voxels = (r.pred_dir / "voxels" / f"{seq.frame_ids[frame]}.label").is_file()
        if r.occupancy is not None and has_voxels and frame in gt_voxel_frames(seq):
            name = f"{scene.spec.name}/occupancy_{r.name}.png"
            plot_occupancy(seq, frame, r.name, r.pred_dir, out / name, cfg)
            scene.figures.append(name)
