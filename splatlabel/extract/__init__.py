"""Label extraction from fitted Gaussians: geometry filter, point labels with confidence,
semantic occupancy at any voxel size, chunk stitching and the evaluator's output files."""

from splatlabel.extract.carry import (
    CarriedLidar,
    FreeSpace,
    carried_lidar,
    free_space,
    lidar_at,
    transient_counts,
)
from splatlabel.extract.config import (
    DEFAULT,
    GAUSSIAN_OCCUPANCY,
    NO_GEOMETRY_FILTER,
    PRESETS,
    CarryConfig,
    ExtractConfig,
    FreeSpaceConfig,
    GeometryFilterConfig,
    OccupancyConfig,
    PointLabelConfig,
    StitchConfig,
    ViewCheckConfig,
    preset,
    with_voxel_size,
)
from splatlabel.extract.frames import FrameJob, FrameSummary, extract_frames, frame_jobs
from splatlabel.extract.fusion import ViewFusionConfig
from splatlabel.extract.geometry_filter import (
    LidarSupport,
    accumulate_lidar,
    build_support,
    filter_state,
    support_from_scans,
)
from splatlabel.extract.knn import StaticTreeCache
from splatlabel.extract.occupancy import occupancy_grid
from splatlabel.extract.points import PointLabels, label_points, label_scan, normalised_certainty
from splatlabel.extract.stitch import (
    ChunkPart,
    StitchedStates,
    chunk_states,
    frame_weights,
    merge_states,
)
from splatlabel.extract.views import ViewPosterior, view_labels, view_posteriors
from splatlabel.extract.writers import read_voxels, write_points, write_voxels

__all__ = [
    "CarriedLidar", "FreeSpace", "carried_lidar", "free_space", "lidar_at", "FreeSpaceConfig",
    "transient_counts",
    "CarryConfig", "GAUSSIAN_OCCUPANCY",
    "DEFAULT", "NO_GEOMETRY_FILTER", "PRESETS", "ExtractConfig", "GeometryFilterConfig",
    "OccupancyConfig", "PointLabelConfig", "StitchConfig", "preset", "with_voxel_size",
    "FrameJob", "FrameSummary", "extract_frames", "frame_jobs", "LidarSupport",
    "accumulate_lidar", "build_support", "filter_state", "support_from_scans", "occupancy_grid",
    "label_points", "normalised_certainty", "ChunkPart", "StitchedStates", "chunk_states",
    "frame_weights", "merge_states", "read_voxels", "write_points", "write_voxels",
    "StaticTreeCache", "ViewCheckConfig", "view_labels", "ViewFusionConfig", "PointLabels",
    "label_scan", "ViewPosterior", "view_posteriors",
]
