"""Configuration of label extraction: typed, nested dataclasses and named presets.

Every threshold extraction uses lives here (none is buried in the code as a literal).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from splatlabel.baselines.voting import VotingConfig
from splatlabel.data.grid import SSC_GRID, VoxelGrid
from splatlabel.errors import ConfigError
from splatlabel.extract.completion import CompletionConfig
from splatlabel.extract.fusion import ViewFusionConfig
from splatlabel.geometry.free_space import FreeSpaceConfig


@dataclass(frozen=True)
class GeometryFilterConfig:
    """Voxel-based geometry filter against the chunk's accumulated LiDAR (paper Sec. III-E)."""

    voxel_size: float = 0.4  # metres, edge of the support voxels built from accumulated LiDAR
    min_points: int = 2  # LiDAR points a voxel needs to count as supported (rejects stray returns)
    dilation: int = 1  # neighbouring voxels (Chebyshev radius) that also lend their support


@dataclass(frozen=True)
class PointLabelConfig:
    """Inverse-distance k-NN voting of alive Gaussians onto LiDAR points."""

    k: int = 8  # Gaussians that vote for each point
    radius: float = 2.0  # metres; voters farther are ignored (a wide radius lets sparse points
    # find voters)
    opacity_weighted: bool = True  # votes also weighted by the voter's opacity at t
    low_band: float = 0.1  # points with no voter in `radius` get confidence in [0, low_band)
    fallback_k: int = 8  # Gaussians that vote for a point with no voter in `radius`
    fallback_vertical_weight: float = 5.0  # the fallback's distance counts height offsets this
    # many times: unseen surfaces continue sideways (road under road), not up into cars
    fallback_min_opacity: float = 0.3  # fallback voters: static Gaussians at least this opaque
    distance_epsilon: float = 0.01  # metres added to distances so a coincident voter is finite
    backend: str = "scipy"  # KD-tree: "scipy" (cKDTree) or "open3d" (core NearestNeighborSearch)
    workers: int = 2  # threads the KD-tree query may use
    crop_margin: float = 1.0  # metres beyond the scan's bounding box still indexed
    keep_probs: bool = False  # also return / write the voted per-point distribution [N, K]
    informed_share: bool = True  # confidence x the informed Gaussians' share of the vote weight
    # among all usable ones: a point whose nearest Gaussians no camera saw gets low confidence
    consensus: bool = True  # confidence x the vote weight of voters whose own class wins
    static_mask_threshold: float = 0.5  # motion mask below this: static, tree kept across frames
    static_tolerance: float = 1e-3  # metres a static centre may move before its tree is rebuilt


@dataclass(frozen=True)
class CarryConfig:
    """The chunk's LiDAR returns kept at another frame's time (`splatlabel.extract.carry`)."""

    still_tolerance: float = 0.1  # metres an owning Gaussian may move and its returns still count
    carry_moving: bool = False  # returns of moved owners travel with them (False: dropped)
    stride: int = 1  # every stride-th return of each sweep is kept (memory of long chunks)
    carve_free_space: bool = True  # False = every return the model keeps still occupies its voxel
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)  # carving by the
    # sweeps' rays: what a moving actor left where the sensors saw through later is no trail


OCCUPANCY_GEOMETRIES = ("lidar", "gaussians")


@dataclass(frozen=True)
class OccupancyConfig:
    """Semantic occupancy: which voxels are occupied, and their class from the Gaussians."""

    geometry: str = "lidar"  # "lidar": voxels holding the chunk's returns kept at the frame's
    # time (needs the chunk's CarriedLidar, else falls back); "gaussians": centres inside Gaussians
    grid: VoxelGrid = SSC_GRID  # grid in the frame's LiDAR coordinates (default SSC 256x256x32)
    mahalanobis: float = 2.0  # a centre within this Mahalanobis distance of a Gaussian is inside
    min_opacity: float = 0.05  # Gaussians fainter than this (base x existence) occupy nothing
    min_reach_voxels: float = 0.5  # voxels any Gaussian reaches at `mahalanobis` (fills surfels)
    max_pairs: int = 4_000_000  # (Gaussian, voxel) pairs tested per batch (bounds peak memory)
    field_k: int = 8  # nearest Gaussians summed in the semantic field at a corner vertex
    workers: int = 2  # threads the KD-tree query of the semantic field may use
    azimuth_res_deg: float = 0.2  # range-image bin width used to decide which voxels were observed
    elevation_res_deg: float = 0.4  # range-image bin height (about a 64-beam sensor's spacing)
    fill_bins: int = 3  # max-filter window (bins) closing gaps between beams in the range image


@dataclass(frozen=True)
class StitchConfig:
    """How frames shared by two consecutive chunks are labelled."""

    mode: str = "blend"  # "central": the chunk where the frame is most central; "blend": merge
    static_mask_threshold: float = 0.5  # motion mask below this = static (merged across chunks)
    merge_radius: float = 0.15  # metres; static Gaussians of two chunks closer than this are one
    align_iterations: int = 2  # rounds of translation alignment of the static overlap
    align_max_offset: float = 0.5  # metres; matches farther than this are not used to align


@dataclass(frozen=True)
class ViewCheckConfig:
    """Confidence cross-checked with the chunk's 2D soft labels (`splatlabel.extract.views`)."""

    enabled: bool = True  # False = confidence from the Gaussians alone (the paper's entropy)
    disagree_factor: float = 0.3  # certainty x this where the camera views' multi-frame vote
    # names another class than the Gaussians' label, or no camera saw the point
    voting: VotingConfig = field(default_factory=VotingConfig)  # how the views vote per voxel


@dataclass(frozen=True)
class ExtractConfig:
    """Everything extraction needs; presets below."""

    existence_threshold: float = 0.5  # a Gaussian is alive at t if its existence exceeds this
    min_semantic_certainty: float = 0.01  # Gaussians this close to uniform semantics (no camera
    # saw them) neither vote for points nor colour voxels while any informative Gaussian exists
    geometry_filter: bool = True  # False = the `no_geometry_filter` ablation
    filter: GeometryFilterConfig = field(default_factory=GeometryFilterConfig)  # filter settings
    points: PointLabelConfig = field(default_factory=PointLabelConfig)  # point-label settings
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)  # occupancy settings
    carry: CarryConfig = field(default_factory=CarryConfig)  # LiDAR kept across the chunk's frames
    stitch: StitchConfig = field(default_factory=StitchConfig)  # chunk-overlap settings
    view_check: ViewCheckConfig = field(default_factory=ViewCheckConfig)  # 2D cross-check
    fusion: ViewFusionConfig = field(default_factory=ViewFusionConfig)  # the views' posterior
    # fused with the Gaussians' vote where a view saw the point (`splatlabel.extract.fusion`)
    completion: CompletionConfig = field(default_factory=CompletionConfig)  # geometry labels
    # of the points no camera view saw (`splatlabel.extract.completion`)
    write_parquet: bool = True  # also write Parquet tables beside the SemanticKITTI files

    def __post_init__(self) -> None:
        validate(self)


def validate(config: ExtractConfig) -> None:
    """Raise ConfigError for settings that cannot work."""
    if not 0.0 <= config.min_semantic_certainty < 1.0:
        raise ConfigError(
            f"min_semantic_certainty must lie in [0, 1), got {config.min_semantic_certainty}")
    if not 0.0 <= config.existence_threshold < 1.0:
        raise ConfigError(
            f"existence_threshold must lie in [0, 1), got {config.existence_threshold}")
    if config.points.k < 1 or config.points.radius <= 0:
        raise ConfigError(f"points.k must be >= 1 and points.radius > 0, got {config.points}")
    if config.points.fallback_k < 1 or config.points.fallback_vertical_weight < 1:
        raise ConfigError(
            "points.fallback_k and points.fallback_vertical_weight must be >= 1, got "
            f"{config.points.fallback_k}, {config.points.fallback_vertical_weight}")
    if not 0.0 < config.view_check.disagree_factor <= 1.0:
        raise ConfigError("view_check.disagree_factor must lie in (0, 1], got "
                          f"{config.view_check.disagree_factor}")
    if not 0.0 < config.points.low_band < 1.0:
        raise ConfigError(f"points.low_band must lie in (0, 1), got {config.points.low_band}")
    if config.points.backend not in ("scipy", "open3d"):
        raise ConfigError(
            f"points.backend must be 'scipy' or 'open3d', got {config.points.backend!r}")
    if config.occupancy.mahalanobis <= 0 or config.occupancy.min_reach_voxels <= 0:
        raise ConfigError("occupancy.mahalanobis and occupancy.min_reach_voxels must be > 0")
    if config.occupancy.geometry not in OCCUPANCY_GEOMETRIES:
        raise ConfigError(f"occupancy.geometry must be one of {OCCUPANCY_GEOMETRIES}, "
                          f"got {config.occupancy.geometry!r}")
    if config.carry.still_tolerance < 0 or config.carry.stride < 1:
        raise ConfigError(f"invalid carry settings {config.carry}")
    free = config.carry.free_space
    if (not free.margin >= 0 or free.window < 1 or free.window % 2 == 0
            or min(free.transient_sweeps, free.sweep_window) < 1
            or min(free.azimuth_res_deg, free.elevation_res_deg) <= 0):
        raise ConfigError(f"invalid carry.free_space settings {free} (window must be odd)")
    if config.filter.voxel_size <= 0 or config.filter.min_points < 1 or config.filter.dilation < 0:
        raise ConfigError(f"invalid geometry filter settings {config.filter}")
    done = config.completion
    if done.voxel_size <= 0 or done.ground_cell <= 0 or not done.radii or min(done.radii) <= 0 \
            or done.neighbours < 3 or done.steps < 1 or not 0 <= done.ground_percentile <= 100 \
            or not 0 < done.confidence_scale <= 1:
        raise ConfigError(f"invalid completion settings {done}")
    fusion = config.fusion
    if not 0.0 <= fusion.gaussian_weight <= 1.0 or fusion.top_k < 1 \
            or not 0.0 < fusion.min_probability < 1.0:
        raise ConfigError(f"fusion.gaussian_weight must lie in [0, 1], fusion.top_k be >= 1 and "
                          f"fusion.min_probability lie in (0, 1), got {fusion}")
    if config.stitch.mode not in ("central", "blend"):
        raise ConfigError(f"stitch.mode must be 'central' or 'blend', got {config.stitch.mode!r}")


def with_voxel_size(config: ExtractConfig, voxel_size: float) -> ExtractConfig:
    """The same config with the occupancy grid's extent kept and its voxel size changed."""
    grid = config.occupancy.grid.with_voxel_size(voxel_size)
    return replace(config, occupancy=replace(config.occupancy, grid=grid))


# Named presets.
DEFAULT = ExtractConfig()
NO_GEOMETRY_FILTER = replace(DEFAULT, geometry_filter=False)  # the paper's "- Geometry Filtering"
GAUSSIAN_OCCUPANCY = replace(DEFAULT, occupancy=OccupancyConfig(geometry="gaussians"))
CENTRAL_STITCH = replace(DEFAULT, stitch=StitchConfig(mode="central"))
PRESETS: dict[str, ExtractConfig] = {
    "default": DEFAULT,
    "no_geometry_filter": NO_GEOMETRY_FILTER,
    "central_stitch": CENTRAL_STITCH,
    "gaussian_occupancy": GAUSSIAN_OCCUPANCY,
}


def preset(name: str) -> ExtractConfig:
    """The preset called `name`; ConfigError lists the known ones otherwise."""
    if name not in PRESETS:
        raise ConfigError(f"unknown extraction preset {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name]
