"""Engine configuration sections (plain pydantic models; the app composes them into settings).

Every field has the default that ``fusemap map`` uses; the config actually used is
written next to every result as ``config.yaml``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, get_type_hints

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator

from slam.fusion import FusionConfig

TrackingMethod = Literal["point-to-plane", "intensity", "hybrid"]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraConfig(_Section):
    """Pre-processing of every frame before tracking and integration."""

    undistort: bool = Field(True, description="remove lens distortion (OpenCV) when the intrinsics carry it")
    depth_min_m: float = Field(0.1, gt=0, description="readings nearer than this are dropped")
    depth_max_m: float = Field(3.0, gt=0, description="readings farther than this are dropped")
    edge_ratio: float = Field(
        0.0, ge=0, description="drop depth where the local (5x5) depth range exceeds this fraction of the depth: flying pixels at edges (0 = off)"
    )
    edge_window_px: int = Field(5, ge=3)
    bilateral: bool = Field(False, description="edge-preserving bilateral filter on depth")
    bilateral_sigma_px: float = Field(3.0, gt=0)
    bilateral_sigma_m: float = Field(0.03, gt=0)


class TrackingConfig(_Section):
    """Frame-to-model dense tracking against the ray-cast TSDF model."""

    method: TrackingMethod = "point-to-plane"
    scale: float = Field(0.5, gt=0, le=1.0, description="tracking resolution (0.5 = half); integration stays full")
    depth_max_m: float = Field(3.0, gt=0)
    depth_diff_m: float = Field(0.03, gt=0, description="correspondence outlier distance (metres)")
    depth_huber_m: float = Field(
        0.03, gt=0, description="Huber delta of depth residuals; at or above depth_diff_m the kept residuals are plain least squares"
    )
    intensity_huber: float = Field(0.1, gt=0)
    iterations: tuple[int, ...] = Field((6, 3, 1), description="Gauss-Newton iterations per pyramid level, fine to coarse")
    min_fitness: float = Field(0.15, ge=0, le=1, description="below this inlier fraction a frame is lost")
    max_translation_m: float = Field(0.30, gt=0, description="per-frame jump from the prior beyond which a frame is lost")
    max_rotation_deg: float = Field(30.0, gt=0)
    degeneracy_threshold: float = Field(
        0.003, ge=0, description="smallest normalised eigenvalue of the information matrix below which a direction is unconstrained"
    )
    information_stride: int = Field(
        8, ge=1,
        description="spacing, in full-resolution pixels, of the depth residuals the information matrix treats as independent "
        "(about a structured-light sensor's correlation window); the same at every tracking scale",
    )
    depth_sigma_m: float = Field(0.01, gt=0, description="residual std used to scale the information matrix")
    features: bool = Field(True, description="combine dense tracking with ORB + PnP against the previous frame, by information")
    feature_matcher: Literal["orb", "flow"] = Field(
        "orb", description="orb: ORB descriptors matched across frames; flow: corners tracked by pyramidal Lucas-Kanade"
    )
    feature_count: int = Field(1000, ge=10, description="keypoints per frame (ORB features, or corners for flow), full resolution")
    feature_ransac_px: float = Field(2.0, gt=0, description="PnP RANSAC inlier reprojection error (pixels, full resolution)")
    feature_min_inliers: int = Field(20, ge=6, description="fewer PnP inliers than this and the feature term is skipped")
    feature_weight: float = Field(1.0, gt=0, description="scale of the feature term's information against the dense term's")
    feature_history: int = Field(
        2, ge=1, le=8,
        description="the ORB feature term matches the frame against the last this many integrated frames at their poses, "
        "one PnP over all (1 = the previous frame only; the flow matcher always uses the previous frame)",
    )
    colour_offset: bool = Field(
        True, description="place each colour image at its own capture time relative to its depth image (Kinect v1: up to "
        "20 ms apart) in the feature term: keypoints lifted along their colour rays into the depth frame, the colour "
        "pose moved to the depth time by the motion from the reference to the frame (once the stamps prove to be capture "
        "times)"
    )
    motion_prior_weight: float = Field(
        50.0, ge=0,
        description="weight of the motion prior's translation where the dense and feature poses are combined, against "
        "their informations, which come out about 50x too confident (the squared Mahalanobis length of their "
        "disagreement has a median of 300-1300 where 6 degrees of freedom give 5.3); it holds the direction both leave "
        "free, along which their combination otherwise slides (0 = the guess plays no part)",
    )
    motion_prior_sigma_m: float = Field(
        0.01, gt=0, description="error of the constant-velocity guess's translation per 1/30 s, growing with the square "
        "of the interval (an unmodelled acceleration); its rotation is left to the measurements"
    )
    feature_keyframes: int = Field(
        0, ge=0, le=8,
        description="also match the ORB feature term against this many earlier frames kept at their poses, one per "
        "region of view (a local map), nearest to the guess: a camera coming back to a view is tied to it (0 = off)",
    )
    feature_keyframe_angle_deg: float = Field(10.0, gt=0, description="a kept feature keyframe per this much change of view direction")
    feature_keyframe_distance_m: float = Field(0.1, gt=0, description="... or this much camera travel")

    @field_validator("iterations")
    @classmethod
    def _levels(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if not v or any(i < 0 for i in v):
            raise ValueError("iterations needs one non-negative count per pyramid level, e.g. [6, 3, 1]")
        return v


class MappingConfig(_Section):
    """TSDF voxel-block grid."""

    voxel_size_m: float = Field(0.01, gt=0)
    block_resolution: int = Field(16, ge=4)
    block_count: int = Field(10000, ge=100, description="initial voxel-block capacity; the grid grows beyond it")
    max_blocks: int = Field(
        200000, ge=100, description="memory budget in voxel blocks (16^3 voxels, ~49 KB each); beyond it mapping stops with an error"
    )
    trunc_voxels: float = Field(5.0, gt=0, description="truncation distance in voxels")
    free_space_blocks: bool = Field(
        True,
        description="also integrate the block of free space in front of each surface, so that ray casting "
        "never places a surface by interpolating across a jump over unallocated space (centimetres of bias)",
    )
    refine_raycast: bool = Field(
        True,
        description="move each ray-cast hit onto the zero of the trilinear TSDF (Open3D stops between two "
        "nearest-lower-voxel reads: up to a voxel off along the ray)",
    )
    nearest_pixel: bool = Field(
        True, description="integrate each voxel with its nearest pixel (Open3D reads int(u): half a pixel off)"
    )
    raycast_nearest_voxel: bool = Field(
        True,
        description="without refine_raycast, ray cast from half a voxel further along each axis so that its reads are "
        "the nearest voxel (Open3D reads the voxel below: half a voxel of bias per axis)",
    )
    depth_max_m: float = Field(3.0, gt=0)
    integrate_every: int = Field(1, ge=1)
    raycast_depth_min_m: float = Field(0.1, gt=0)
    raycast_weight_threshold: float = Field(-1.0, description="-1: Open3D's default (min(frames, 3))")
    mesh_weight_threshold: float = Field(3.0, ge=0)


class LoopClosureConfig(_Section):
    """Global consistency: keyframes, place recognition, a pose graph and submaps that follow it."""

    enabled: bool = Field(True, description="detect loops, optimise the pose graph and move submaps with it")
    backend: Literal["open3d", "gtsam"] = Field("open3d", description="pose-graph optimiser (see docs/GLOBAL.md)")
    keyframe_distance_m: float = Field(0.25, gt=0, description="a new keyframe after this much camera travel")
    keyframe_angle_deg: float = Field(12.0, gt=0, description="... or this much rotation")
    keyframe_frames: int = Field(20, ge=1, description="... or this many frames")
    keyframe_overlap: float = Field(0.6, ge=0, le=1, description="... or when less than this share of the last keyframe's points is in view")
    reuse_keyframes: bool = Field(
        True, description="a frame due a keyframe that is within the keyframe distance and angle of another keyframe of "
        "the active submap, overlapping its view, attaches to that one instead of adding one (keyframes stay bounded while "
        "a robot goes round one room)",
    )
    submap_keyframes: int = Field(10, ge=2, description="keyframes per submap (one voxel-block grid each), at least")
    submap_distance_m: float = Field(
        3.0, ge=0, description="a new submap once the camera is this far (straight line) from where the active one began"
    )
    submap_block_count: int = Field(2000, ge=100, description="initial voxel-block capacity of each submap (it grows beyond it)")
    seed_frames: int = Field(6, ge=1, description="recent frames integrated into a new submap so tracking has a model at once")
    min_separation_frames: int = Field(150, ge=1, description="loop candidates are at least this many frames older")
    search_radius_m: float = Field(2.5, gt=0, description="candidates within this distance of the keyframe's current estimate")
    search_radius_per_m: float = Field(0.05, ge=0, description="... plus this much per metre travelled since the candidate (drift)")
    max_view_angle_deg: float = Field(60.0, gt=0, le=180, description="candidates looking within this angle")
    candidates: int = Field(3, ge=1, description="candidates verified per keyframe, best appearance first")
    min_inliers: int = Field(30, ge=6, description="3D-3D feature RANSAC inliers a candidate needs")
    ransac_m: float = Field(0.04, gt=0, description="3D-3D RANSAC inlier distance")
    icp_distance_m: float = Field(0.05, gt=0, description="dense ICP refinement's correspondence distance")
    min_icp_fitness: float = Field(0.4, ge=0, le=1, description="share of points ICP must match")
    max_icp_rmse_m: float = Field(0.02, gt=0)
    max_correction_m: float = Field(1.0, gt=0, description="a loop implying more drift than this (plus 10 % of travel) is refused")
    max_residual_m: float = Field(0.05, gt=0, description="after optimisation, a loop edge further off than this is rejected")
    max_residual_deg: float = Field(2.0, gt=0)
    max_odometry_mahalanobis: float = Field(
        22.46, gt=0, description="with wheels (the fusion filter's covariance), a loop whose correction is further than this "
        "squared Mahalanobis length from the odometry's drift between its keyframes is refused (22.46: chi-square, 6 "
        "degrees of freedom, 99.9 %)",
    )
    confirm_keyframes: int = Field(3, ge=1, description="a loop match waits this many keyframes for a second, consistent one")
    confirm_m: float = Field(0.1, gt=0, description="two matches confirm each other when their corrections differ less than this")
    confirm_deg: float = Field(2.0, gt=0)
    relocalize: bool = Field(True, description="when tracking is lost and no odometry bridges it, match keyframes and resume in the map")
    # An appliance maps for hours: by default the submaps furthest away go to disk beyond 2 GB of
    # voxel memory (a ten-minute live lab session grew to 22 GB without a budget, a submap per 3 m).
    memory_budget_mb: float = Field(
        2048.0, ge=0, description="voxel memory kept in RAM (0 = unbounded); the submaps furthest away go to disk beyond it"
    )


class GridConfig(_Section):
    """The 2D occupancy grid for navigation (``slam.occupancy``), heights above the floor.

    Defaults are for a small wheeled robot (a base about 0.5 m tall whose wheels climb nothing
    higher than a few centimetres): what lies between 8 cm and 1 m above the floor is an obstacle.
    """

    enabled: bool = Field(True, description="write occupancy/map.pgm + map.yaml with the map")
    resolution_m: float = Field(0.05, gt=0, le=1.0, description="cell size (nav2's 'resolution')")
    min_obstacle_height_m: float = Field(0.08, ge=0, description="surface lower than this above the floor is floor (drivable)")
    max_obstacle_height_m: float = Field(1.0, gt=0, description="surface higher than this (a ceiling, a shelf above the robot) is no obstacle")
    floor_tolerance_m: float = Field(0.04, gt=0, description="surface within this of the floor plane counts as floor seen (free)")
    min_weight: float = Field(3.0, ge=0, description="a surface voxel counts once it was seen this many times (as the mesh)")
    occupied_voxels: int = Field(3, ge=1, description="surface voxels in a cell's column that make it occupied")
    margin_cells: int = Field(2, ge=0, description="unknown border around what was seen")


class LocalizationConfig(_Section):
    """Starting from a saved map (``slam.localization``): ``map`` is a ``fusemap map`` output folder."""

    map: str | None = Field(None, description="folder of a saved map (map.npz, map_submaps/, keyframes.npz); None: a new map")
    mode: Literal["localize", "extend"] = Field(
        "localize", description="localize: poses in the saved map's frame, the saved map untouched; extend: also a new map version holding both"
    )
    search_frames: int = Field(60, ge=1, description="frames tried one after another for a first fix; after that every retry_every-th")
    retry_every: int = Field(10, ge=1)
    candidates: int = Field(4, ge=1, description="saved keyframes verified per frame, most similar first")
    min_similarity: float = Field(0.2, ge=-1, le=1, description="appearance similarity a candidate keyframe needs")
    confirm_matches: int = Field(2, ge=1, description="verified matches that must agree before the fix is taken")
    confirm_m: float = Field(0.10, gt=0)
    confirm_deg: float = Field(3.0, gt=0)
    min_refine_fitness: float = Field(0.5, ge=0, le=1, description="share of the frames' points the saved surface must hold after ICP")
    hint_radius_m: float = Field(1.5, gt=0, description="with a pose hint, candidates within this (or 3 sigma) of it")


class EngineConfig(_Section):
    device: str = Field("CPU:0", description="Open3D device, CPU:0 or CUDA:0")
    camera: CameraConfig = CameraConfig()
    tracking: TrackingConfig = TrackingConfig()
    mapping: MappingConfig = MappingConfig()
    loop_closure: LoopClosureConfig = LoopClosureConfig()



class _FusionBase(_Section):
    def overrides(self) -> dict[str, Any]:
        """The ``FusionConfig`` fields this section sets (``slam.modes.make_prior``'s ``fusion_settings``)."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


def _fusion_section() -> type[_FusionBase]:
    """The fusion filter's settings as a typed section: every ``slam.fusion.FusionConfig`` field with
    its type and default (one list of names, kept in ``FusionConfig``), except
    ``wheel_noise_per_sqrt_m``, None by default: the rig's calibration then gives it."""
    hints = get_type_hints(FusionConfig)
    fields: dict[str, Any] = {f.name: (hints[f.name], f.default) for f in dataclasses.fields(FusionConfig)}
    fields["wheel_noise_per_sqrt_m"] = (float | None, Field(None, gt=0, description="default: the rig's calibration"))
    return create_model("FusionSection", __base__=_FusionBase, __module__=__name__, **fields)


FusionSection = _fusion_section()
