"""Engine configuration sections (plain pydantic models; the app composes them into settings).

Every field has the default that ``fusemap map`` uses; the config actually used is
written next to every result as ``config.yaml``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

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
    depth_max_m: float = Field(3.0, gt=0)
    integrate_every: int = Field(1, ge=1)
    raycast_depth_min_m: float = Field(0.1, gt=0)
    raycast_weight_threshold: float = Field(-1.0, description="-1: Open3D's default (min(frames, 3))")
    mesh_weight_threshold: float = Field(3.0, ge=0)


class EngineConfig(_Section):
    device: str = Field("CPU:0", description="Open3D device, CPU:0 or CUDA:0")
    camera: CameraConfig = CameraConfig()
    tracking: TrackingConfig = TrackingConfig()
    mapping: MappingConfig = MappingConfig()
