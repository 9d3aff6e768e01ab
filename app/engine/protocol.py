"""What crosses the boundary between the service and a session's engine process.

Every message is a frozen dataclass of plain values and NumPy arrays, pickled over a pipe. Commands
go in on the control pipe (small, never dropped) or the data pipe (what an ingest client streams:
raw frame bytes, ticks, IMU samples, poses); events come out on the event pipe, in order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from slam.map_delta import MapDelta
from slam.types import CameraIntrinsics, PoseStamped


# -- what an engine is started with ---------------------------------------------------------------
@dataclass(frozen=True)
class EngineSpec:
    """Everything an engine needs to run one session, sent as the first message on its control pipe."""

    session: dict[str, Any]  # SessionInfo.as_dict() at start
    folder: Path  # the session's folder (the engine writes trajectories, recording, results there)
    data_dir: Path
    settings: dict[str, Any]  # FusemapSettings.model_dump(mode="json") of the service
    drive_limits: tuple[float, float]  # (m/s, rad/s)
    record_mcap: bool = True
    map_deltas: bool = False  # a live view exists: send the map's changed blocks (while a browser watches it)
    map_watched: bool = True  # a browser watches the live view now (``WatchMap`` tells of changes)
    map_update_period_s: float = 1.0
    ingest: bool = False  # frames, ticks, IMU and poses arrive on the data pipe
    max_frames_waiting: int = 2
    log_level: int = 20


# -- commands: service -> engine ------------------------------------------------------------------
@dataclass(frozen=True)
class Stop:
    """End the session as it is (its results are written)."""


@dataclass(frozen=True)
class Drive:
    linear_m_s: float
    angular_rad_s: float


@dataclass(frozen=True)
class ExternalPose:
    pose: PoseStamped


@dataclass(frozen=True)
class WatchMap:
    """Whether a browser watches the live view. While none does, the engine sends no map updates (it
    does not extract the changed blocks' surface at all); when one connects it sends the whole map."""

    watched: bool


@dataclass(frozen=True)
class ResendMap:
    """Send the whole map with the next map update (the live view started again and lost it)."""


@dataclass(frozen=True)
class Request:
    """Work that needs the pipeline, answered between two frames with a ``Reply`` of the same id."""

    id: int
    kind: str  # "mesh" | "occupancy" | "fusion"
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class IngestEnd:
    """The ingest client said ``end``: the session ends when what it sent is mapped."""


# -- events: engine -> service --------------------------------------------------------------------
@dataclass(frozen=True)
class Changed:
    """Fields of the session's ``SessionInfo`` that changed (state, fusion, figures, ...)."""

    changes: dict[str, Any]


@dataclass(frozen=True)
class FrameDone:
    """One mapped frame: its poses, the figures after it, and what the live view draws."""

    index: int
    stamp_ns: int
    T_world_camera: npt.NDArray[np.float64]  # integrated
    T_visual: npt.NDArray[np.float64]
    T_wheel: npt.NDArray[np.float64] | None
    tracking_state: str
    covariance: npt.NDArray[np.float64] | None  # (6, 6) tx ty tz rx ry rz, where the prior keeps one
    stage_seconds: dict[str, float]
    figures: dict[str, Any]  # SessionInfo fields: frames, fps, lost_frames, lost_spans, dropped_frames, ...
    queue_depth: int
    thumbnail: npt.NDArray[np.uint8] | None  # (h, w, 3) RGB, a quarter of the image; None while no browser watches the view
    intrinsics: CameraIntrinsics


@dataclass(frozen=True)
class MapChanged:
    delta: MapDelta


@dataclass(frozen=True)
class LoopClosed:
    event: dict[str, Any]  # frames, kind, residual_m, correction_m
    ends: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None  # positions of the two frames


@dataclass(frozen=True)
class Reply:
    id: int
    result: Any = None
    error: BaseException | None = None


@dataclass(frozen=True)
class Notice:
    """Something an operator should see (a tour lap ended, the camera stalled)."""

    message: str


@dataclass(frozen=True)
class Alive:
    """The engine's loop is turning (sent when nothing else was for a second)."""


@dataclass(frozen=True)
class DecodeError:
    message: str


@dataclass(frozen=True)
class Ended:
    """The engine finished: its results are written, the final state is in ``changes``."""

    changes: dict[str, Any]


EVENTS = (Changed, FrameDone, MapChanged, LoopClosed, Reply, Notice, Alive, DecodeError, Ended)
