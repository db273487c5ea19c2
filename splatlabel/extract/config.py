"""Configuration of label extraction: typed, nested dataclasses and named presets.

Every threshold extraction uses lives here (none is buried in the code as a literal).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from splatlabel.baselines.voting import VotingConfig
from splatlabel.classes import CATEGORIES6, SEMANTICKITTI19
from splatlabel.data.grid import SSC_GRID, VoxelGrid
from splatlabel.errors import ConfigError
from splatlabel.extract.completion import CompletionConfig
from splatlabel.extract.fusion import ViewFusionConfig
from splatlabel.extract.shapes import ShapeConfig
from splatlabel.geometry.free_space import FreeSpaceConfig
from splatlabel.utils.configtree import config_path, require

# Where an ExtractConfig sits in a job's tree (`pipeline.job_tree.JobConfig.extract`): its checks
# run when it is built, and their errors name the fields' paths from there.
EXTRACT_PATH = "extract"
POINT_BACKENDS = ("scipy", "open3d")  # KD-tree implementations of the point labels
OCCUPANCY_GEOMETRIES = ("lidar", "gaussians")  # what decides an occupied voxel
STITCH_MODES = ("central", "blend")  # how a frame shared by two chunks is labelled


@dataclass(frozen=True)
class GeometryFilterConfig:
    """Voxel-based geometry filter against the chunk's accumulated LiDAR (paper Sec. III-E)."""

    voxel_size: float = 0.4
    """Metres, edge of the support voxels built from the accumulated LiDAR."""
    min_points: int = 2
    """LiDAR points a voxel needs to count as supported (rejects stray returns)."""
    dilation: int = 1
    """Neighbouring voxels (Chebyshev radius) that also lend their support."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an empty voxel, support or dilation."""
        require(self.voxel_size > 0, where, "voxel_size", "must be > 0 m", self.voxel_size)
        require(self.min_points >= 1, where, "min_points", "must be >= 1", self.min_points)
        require(self.dilation >= 0, where, "dilation", "must be >= 0", self.dilation)


@dataclass(frozen=True)
class PointLabelConfig:
    """k-NN voting of alive Gaussians onto LiDAR points, weighted by density or inverse distance."""

    k: int = 8
    """Gaussians that vote for each point."""
    radius: float = 2.0
    """Metres; voters farther are ignored (a wide radius lets sparse points find voters)."""
    opacity_weighted: bool = True
    """Votes are also weighted by the voter's opacity at t."""
    low_band: float = 0.1
    """Points with no voter in `radius` get a confidence in [0, low_band)."""
    fallback_k: int = 8
    """Gaussians that vote for a point with no voter in `radius`."""
    fallback_vertical_weight: float = 5.0
    """The fallback's distance counts height offsets this many times: unseen surfaces continue
    sideways (road under road), not up into cars."""
    fallback_min_opacity: float = 0.3
    """Fallback voters: static Gaussians at least this opaque."""
    distance_epsilon: float = 0.01
    """Metres added to distances so that a coincident voter is finite."""
    density_min_scale: float = 0.2
    """Metres; above 0 a voter weighs its Gaussian's density at the point (each axis's σ floored
    here: LiDAR noise and surfels thinner than it), not 1 / (d + ε); 0: inverse distance."""
    backend: str = "scipy"
    """KD-tree: scipy (cKDTree) or open3d (core NearestNeighborSearch)."""
    workers: int = 2
    """Threads the KD-tree query may use."""
    crop_margin: float = 1.0
    """Metres beyond the scan's bounding box still indexed."""
    keep_probs: bool = False
    """Also return / write the voted per-point distribution [N, K]."""
    informed_share: bool = True
    """Confidence x the informed Gaussians' share of the inverse-distance weight among all
    usable ones: a point whose nearest Gaussians no camera saw gets a low confidence."""
    consensus: bool = True
    """Confidence x the vote weight of the voters whose own class wins."""
    static_mask_threshold: float = 0.5
    """Motion mask below this: static, the KD-tree is kept across frames."""
    static_tolerance: float = 1e-3
    """Metres a static centre may move before its KD-tree is rebuilt."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on voting settings that label nothing."""
        require(self.k >= 1, where, "k", "must be >= 1", self.k)
        require(self.radius > 0, where, "radius", "must be > 0 m", self.radius)
        require(self.fallback_k >= 1, where, "fallback_k", "must be >= 1", self.fallback_k)
        require(self.fallback_vertical_weight >= 1, where, "fallback_vertical_weight",
                "must be >= 1", self.fallback_vertical_weight)
        require(0.0 < self.low_band < 1.0, where, "low_band", "must lie in (0, 1)",
                self.low_band)
        require(self.density_min_scale >= 0, where, "density_min_scale", "must be >= 0 m",
                self.density_min_scale)
        require(self.backend in POINT_BACKENDS, where, "backend",
                f"must be one of {POINT_BACKENDS}", self.backend)


@dataclass(frozen=True)
class CarryConfig:
    """The chunk's LiDAR returns kept at another frame's time (`splatlabel.extract.carry`)."""

    still_tolerance: float = 0.1
    """Metres an owning Gaussian may move and its returns still count."""
    carry_moving: bool = False
    """Returns of moved owners travel with them (false: dropped)."""
    stride: int = 1
    """Every stride-th return of each sweep is kept (memory of long chunks)."""
    carve_free_space: bool = True
    """False = every return the model keeps still occupies its voxel."""
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    """Carving by the sweeps' rays: what a moving actor left where the sensors saw through later
    is no trail."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a negative tolerance, an empty stride or rays that bin nothing."""
        require(self.still_tolerance >= 0, where, "still_tolerance", "must be >= 0 m",
                self.still_tolerance)
        require(self.stride >= 1, where, "stride", "must be >= 1", self.stride)
        free, at = self.free_space, config_path(where, "free_space")
        require(free.margin >= 0, at, "margin", "must be >= 0 m", free.margin)
        require(free.window >= 1 and free.window % 2 == 1, at, "window", "must be odd and >= 1",
                free.window)
        for name in ("transient_sweeps", "sweep_window"):
            require(getattr(free, name) >= 1, at, name, "must be >= 1", getattr(free, name))
        for name in ("azimuth_res_deg", "elevation_res_deg"):
            require(getattr(free, name) > 0, at, name, "must be > 0", getattr(free, name))


@dataclass(frozen=True)
class OccupancyConfig:
    """Semantic occupancy: which voxels are occupied, and their class from the Gaussians."""

    geometry: str = "lidar"
    """Lidar: the voxels holding the chunk's returns kept at the frame's time (needs the chunk's
    CarriedLidar, else falls back); gaussians: the voxel centres inside Gaussians."""
    grid: VoxelGrid = SSC_GRID
    """Grid in the frame's LiDAR coordinates (default: the SSC grid, 256 x 256 x 32)."""
    mahalanobis: float = 2.0
    """A centre within this Mahalanobis distance of a Gaussian is inside it."""
    min_opacity: float = 0.05
    """Gaussians fainter than this (base x existence) occupy nothing."""
    min_reach_voxels: float = 0.5
    """Voxels any Gaussian reaches at `mahalanobis` (fills surfels)."""
    max_pairs: int = 4_000_000
    """(Gaussian, voxel) pairs tested per batch (bounds the peak memory)."""
    field_k: int = 8
    """Nearest Gaussians summed in the semantic field at a corner vertex."""
    workers: int = 2
    """Threads the KD-tree query of the semantic field may use."""
    azimuth_res_deg: float = 0.2
    """Range-image bin width used to decide which voxels were observed."""
    elevation_res_deg: float = 0.4
    """Range-image bin height (about a 64-beam sensor's spacing)."""
    fill_bins: int = 3
    """Max-filter window (bins) closing the gaps between beams in the range image."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an unknown geometry or a Gaussian that reaches nothing."""
        require(self.mahalanobis > 0, where, "mahalanobis", "must be > 0", self.mahalanobis)
        require(self.min_reach_voxels > 0, where, "min_reach_voxels", "must be > 0",
                self.min_reach_voxels)
        require(self.geometry in OCCUPANCY_GEOMETRIES, where, "geometry",
                f"must be one of {OCCUPANCY_GEOMETRIES}", self.geometry)


@dataclass(frozen=True)
class StitchConfig:
    """How frames shared by two consecutive chunks are labelled."""

    mode: str = "blend"
    """Central: from the chunk where the frame is most central; blend: merged."""
    static_mask_threshold: float = 0.5
    """Motion mask below this = static (merged across chunks)."""
    merge_radius: float = 0.15
    """Metres; static Gaussians of two chunks closer than this are one."""
    align_iterations: int = 2
    """Rounds of translation alignment of the static overlap."""
    align_max_offset: float = 0.5
    """Metres; matches farther than this are not used to align."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on an unknown mode."""
        require(self.mode in STITCH_MODES, where, "mode", f"must be one of {STITCH_MODES}",
                self.mode)


@dataclass(frozen=True)
class ViewCheckConfig:
    """Confidence cross-checked with the chunk's 2D soft labels (`splatlabel.extract.views`)."""

    enabled: bool = True
    """False = the confidence from the Gaussians alone (the paper's entropy)."""
    disagree_factor: float = 0.3
    """Certainty x this where the camera views' multi-frame vote names another class than the
    Gaussians' label, or no camera saw the point."""
    voting: VotingConfig = field(default_factory=VotingConfig)
    """How the views vote per voxel."""

    def validate(self, where: str) -> None:
        """Raise ConfigError on a factor outside (0, 1]."""
        require(0.0 < self.disagree_factor <= 1.0, where, "disagree_factor",
                "must lie in (0, 1]", self.disagree_factor)


@dataclass(frozen=True)
class ExtractConfig:
    """Everything extraction needs; presets below. Checked when built (`validate`)."""

    existence_threshold: float = 0.5
    """A Gaussian is alive at t if its existence exceeds this."""
    min_semantic_certainty: float = 0.01
    """Gaussians this close to uniform semantics (no camera saw them) neither vote for points nor
    colour voxels while any informative Gaussian exists."""
    geometry_filter: bool = True
    """False = the `no_geometry_filter` ablation."""
    filter: GeometryFilterConfig = field(default_factory=GeometryFilterConfig)
    """The geometry filter's settings."""
    points: PointLabelConfig = field(default_factory=PointLabelConfig)
    """The point labels' settings."""
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    """The occupancy's settings."""
    carry: CarryConfig = field(default_factory=CarryConfig)
    """LiDAR kept across the chunk's frames."""
    stitch: StitchConfig = field(default_factory=StitchConfig)
    """The chunk overlap's settings."""
    view_check: ViewCheckConfig = field(default_factory=ViewCheckConfig)
    """The 2D cross-check."""
    fusion: ViewFusionConfig = field(default_factory=ViewFusionConfig)
    """The views' posterior fused with the Gaussians' vote where a view saw the point
    (`splatlabel.extract.fusion`)."""
    completion: CompletionConfig = field(default_factory=CompletionConfig)
    """Geometry labels of the points no camera view saw (`splatlabel.extract.completion`)."""
    shapes: ShapeConfig = field(default_factory=ShapeConfig)
    """Classes the chunk's geometry settles, vehicles too low and trunks
    (`splatlabel.extract.shapes`)."""
    write_parquet: bool = True
    """Also write Parquet tables beside the SemanticKITTI files."""

    def __post_init__(self) -> None:
        self.validate(EXTRACT_PATH)

    def validate(self, where: str) -> None:
        """Raise ConfigError for settings that cannot work, naming the field's path."""
        require(0.0 <= self.min_semantic_certainty < 1.0, where, "min_semantic_certainty",
                "must lie in [0, 1)", self.min_semantic_certainty)
        require(0.0 <= self.existence_threshold < 1.0, where, "existence_threshold",
                "must lie in [0, 1)", self.existence_threshold)
        for name in ("points", "view_check", "occupancy", "carry", "filter", "stitch"):
            getattr(self, name).validate(config_path(where, name))
        validate_completion(self.completion, config_path(where, "completion"))
        validate_fusion(self.fusion, config_path(where, "fusion"))
        validate_shapes(self.shapes, config_path(where, "shapes"))


def validate_completion(done: CompletionConfig, where: str) -> None:
    """Raise ConfigError on completion settings that fit nothing."""
    for name in ("voxel_size", "ground_cell"):
        require(getattr(done, name) > 0, where, name, "must be > 0 m", getattr(done, name))
    require(bool(done.radii) and min(done.radii) > 0, where, "radii",
            "must be a non-empty list of radii > 0 m", done.radii)
    require(done.neighbours >= 3, where, "neighbours", "must be >= 3", done.neighbours)
    require(done.steps >= 1, where, "steps", "must be >= 1", done.steps)
    require(0 <= done.ground_percentile <= 100, where, "ground_percentile",
            "must lie in [0, 100]", done.ground_percentile)
    require(0 < done.confidence_scale <= 1, where, "confidence_scale", "must lie in (0, 1]",
            done.confidence_scale)
    for name in ("moving_share_max", "moving_min_vote"):
        require(0 <= getattr(done, name) <= 1, where, name, "must lie in [0, 1]",
                getattr(done, name))


def validate_fusion(fusion: ViewFusionConfig, where: str) -> None:
    """Raise ConfigError on a fusion weight, class count or clip outside its range."""
    require(0.0 <= fusion.gaussian_weight <= 1.0, where, "gaussian_weight", "must lie in [0, 1]",
            fusion.gaussian_weight)
    require(fusion.top_k >= 1, where, "top_k", "must be >= 1", fusion.top_k)
    require(0.0 < fusion.min_probability < 1.0, where, "min_probability", "must lie in (0, 1)",
            fusion.min_probability)


def validate_shapes(shapes: ShapeConfig, where: str) -> None:
    """Raise ConfigError on unknown classes or categories, or radii and shares out of range."""
    for name in ("vehicle_classes", "column_class", "column_target"):
        value = getattr(shapes, name)
        named = (value,) if isinstance(value, str) else value
        require(set(named) <= set(SEMANTICKITTI19), where, name,
                "must name SemanticKITTI classes", value)
    require(set(shapes.object_categories) <= set(CATEGORIES6), where, "object_categories",
            f"must be among {CATEGORIES6}", shapes.object_categories)
    require(set(shapes.object_categories) < set(CATEGORIES6), where, "object_categories",
            "must leave a category a rejected vehicle can become", shapes.object_categories)
    for name in ("vehicle_link_m", "column_inner_m", "column_band_m"):
        require(getattr(shapes, name) > 0, where, name, "must be > 0 m", getattr(shapes, name))
    require(shapes.column_outer_m > shapes.column_inner_m, where, "column_outer_m",
            "must exceed column_inner_m", shapes.column_outer_m)
    require(0 <= shapes.vehicle_top_percentile <= 100, where, "vehicle_top_percentile",
            "must lie in [0, 100]", shapes.vehicle_top_percentile)
    require(0 < shapes.column_share_min <= 1, where, "column_share_min", "must lie in (0, 1]",
            shapes.column_share_min)
    require(0 < shapes.confidence_scale <= 1, where, "confidence_scale", "must lie in (0, 1]",
            shapes.confidence_scale)


def with_voxel_size(config: ExtractConfig, voxel_size: float) -> ExtractConfig:
    """The same config with the occupancy grid's extent kept and its voxel size changed (a job's
    `voxel_size`)."""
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
