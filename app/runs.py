"""One way to build a run: the source's rig and the fusion mode choose the motion prior, the
settings build the pipeline. ``fusemap map``, a service session and ``fusemap batch`` all start
here and differ only in what they do with the frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from app.settings import FusemapSettings
from slam.modes import AUTO, MODES, make_prior, resolve_mode
from slam.motion import MotionPrior
from slam.pipeline import MappingPipeline
from slam.rig import Rig
from slam.types import CameraIntrinsics

FUSION_CHOICES = (AUTO, *MODES)


class DescribedSource(Protocol):
    """What a run needs to know of its source before the first frame."""

    intrinsics: CameraIntrinsics

    def rig(self) -> Rig: ...


@dataclass
class Run:
    """A pipeline ready for frames, and what it was built from."""

    fusion: str  # the concrete mode (``auto`` resolved)
    rig: Rig
    prior: MotionPrior
    pipeline: MappingPipeline
    settings: FusemapSettings

    def close(self) -> None:
        """The run is over and its results written: free its spilled submaps."""
        self.pipeline.close()


def resolve_fusion(fusion: str, source: DescribedSource) -> str:
    """The mode ``fusion`` stands for with this source (``auto``: fused on a rig with wheels)."""
    return resolve_mode(fusion, source.rig())


def build_run(
    source: DescribedSource,
    settings: FusemapSettings,
    fusion: str = AUTO,
    T_world_camera0: npt.NDArray[np.float64] | None = None,
) -> Run:
    """The run of ``source`` in mode ``fusion``; ``ValueError`` names the choices for an unknown mode."""
    rig = source.rig()
    mode = resolve_mode(fusion, rig)
    prior = make_prior(mode, rig, T_world_camera0, fusion_settings=settings.fusion.overrides())
    if settings.localization.map:  # in a saved map: found there, poses reported in its frame (slam.localization)
        from slam.localization import localizing_pipeline

        pipeline = localizing_pipeline(lambda cls: cls.from_config(source.intrinsics, settings.engine(), prior),
                                       settings.localization, planar=rig.has_wheels, n_features=settings.tracking.feature_count)
    else:
        pipeline = MappingPipeline.from_config(source.intrinsics, settings.engine(), prior)
    return Run(mode, rig, prior, pipeline, settings)
