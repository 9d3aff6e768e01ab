"""One session's part of the live 3D view: what a frame and a map delta become in a viser scene.

``SessionScene`` applies updates synchronously, on the calling thread (``web.viewer`` calls it
from its own viewer thread, inside ``server.atomic()``). It is the part tested without a browser:
every apply returns an ``UpdateStats`` (nodes written, points and bytes handed to viser).

Scene tree of session ``<id>``::

  /sessions/<id>                       a frame; hidden when another session is picked
    map/<cx>_<cy>_<cz>                 point cloud of one chunk of chunk_blocks^3 voxel blocks
    camera                             frustum at T_world_camera, the colour thumbnail as its image
    trajectory/fused/<piece>           line segments, PIECE_SEGMENTS each; only the last piece is resent
    trajectory/visual/<piece>          tracking's poses (broken where tracking gave none)
    trajectory/wheel/<piece>           wheel dead reckoning
    trajectory/lost                    red points where tracking was lost
    trajectory/degenerate              orange points where it was degenerate
    uncertainty                        ellipsoid: n_sigma x the position covariance's axes
    loop_closures                      yellow line segments between the two ends of each closure

Map chunks: a scene node per voxel block would be thousands of draw calls in the browser; a
node holds the points of up to chunk_blocks^3 blocks (4^3 blocks of 16 voxels of 1 cm: 64 cm
cubes). A delta re-sends the chunks its blocks fall in, rebuilt from the points of every block
kept here, so a chunk is always whole. Points travel as float16 offsets from the chunk's lowest
corner (sub-millimetre steps inside a 64 cm chunk; float16 world coordinates would be centimetres
off at 40 m).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import viser
import viser.transforms as vtf

from slam.map_delta import MapDelta
from slam.pipeline import FrameOutcome
from slam.types import CameraIntrinsics

TrackingState = Literal["ok", "degenerate", "lost", "first"]
SOURCES = ("fused", "visual", "wheel")
LAYERS = ("map", "camera", "fused", "visual", "wheel", "marks", "uncertainty", "loop_closures")

COLOURS: dict[str, tuple[int, int, int]] = {
    "fused": (30, 170, 70),  # green: the poses the map was integrated with
    "visual": (40, 110, 235),  # blue: tracking alone
    "wheel": (150, 70, 210),  # purple: wheel dead reckoning
    "lost": (225, 30, 30),
    "degenerate": (250, 150, 20),
    "uncertainty": (90, 200, 255),
    "loop_closures": (240, 210, 20),
    "camera": (30, 30, 30),
}


@dataclass(frozen=True)
class FrameView:
    """What the view shows of one frame (all poses T_world_camera, 4x4 float64, metres)."""

    index: int
    stamp_ns: int
    T_world_camera: npt.NDArray[np.float64]  # the pose the frame was integrated with (fused)
    T_visual: npt.NDArray[np.float64] | None = None  # tracking's pose, None where it gave none
    T_wheel: npt.NDArray[np.float64] | None = None  # wheel dead reckoning (camera frame), None without wheels
    tracking_state: TrackingState = "ok"
    position_covariance: npt.NDArray[np.float64] | None = None  # (3, 3) m^2, world frame
    colour_thumbnail: npt.NDArray[np.uint8] | None = None  # (h, w, 3) RGB, small (see make_thumbnail)
    intrinsics: CameraIntrinsics | None = None  # the frustum's shape; None: a 45-degree 4:3 frustum

    @classmethod
    def from_outcome(
        cls,
        outcome: FrameOutcome,
        colour: npt.NDArray[np.uint8] | None = None,
        intrinsics: CameraIntrinsics | None = None,
        T_wheel: npt.NDArray[np.float64] | None = None,
        position_covariance: npt.NDArray[np.float64] | None = None,
    ) -> "FrameView":
        """The view of a ``MappingPipeline.process`` result; ``colour`` (H, W, 3) becomes the thumbnail."""
        lost = outcome.tracking.status == "lost"
        return cls(
            outcome.index, outcome.stamp_ns, outcome.T_world_camera,
            None if lost else outcome.tracking.T_world_camera, T_wheel, outcome.tracking.status,
            position_covariance, None if colour is None else make_thumbnail(colour), intrinsics,
        )


def make_thumbnail(colour: npt.NDArray[np.uint8], max_width: int = 160) -> npt.NDArray[np.uint8]:
    """A (h, w, 3) uint8 copy of ``colour`` at most ``max_width`` wide (block-averaged)."""
    c = np.asarray(colour)
    f = int(np.ceil(c.shape[1] / max_width))
    if f <= 1:
        return np.ascontiguousarray(c, dtype=np.uint8)
    h, w = (c.shape[0] // f) * f, (c.shape[1] // f) * f
    small = c[:h, :w].reshape(h // f, f, w // f, f, 3).mean(axis=(1, 3))
    return np.ascontiguousarray(small.round().astype(np.uint8))


def position_covariance_world(T_world_camera: npt.NDArray[np.float64], covariance6: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(3, 3) world-frame position covariance from a 6x6 pose covariance in the pose's own
    (right-multiplied) tangent space, ordered (tx, ty, tz, rx, ry, rz) as in ``slam.types``."""
    R = np.asarray(T_world_camera, dtype=np.float64)[:3, :3]
    S = np.asarray(covariance6, dtype=np.float64)[:3, :3]
    return R @ S @ R.T


@dataclass
class UpdateStats:
    """What one apply handed to viser."""

    kind: str  # "map" | "frame" | "loop_closure"
    nodes: int = 0  # scene nodes added or replaced
    removed: int = 0  # scene nodes removed
    points: int = 0  # map points (or trajectory vertices) sent
    bytes: int = 0  # array payload sent (positions, colours, images)
    seconds: float = 0.0  # time spent building and queueing the messages
    seq: int = 0  # the map delta's seq (map updates)
    blocks: int = 0  # voxel blocks the update carried (map updates)
    frames: int = 0  # frames it covered (frame updates)


@dataclass
class _Track:
    """One trajectory: closed pieces stay in the scene, the open one is resent."""

    segments: list[npt.NDArray[np.float32]] = field(default_factory=list)  # (2, 3) each, open piece
    piece: int = 0
    last: npt.NDArray[np.float32] | None = None


class SessionScene:
    """Builds and updates one session's nodes under /sessions/<id> (see the module docstring)."""

    PIECE_SEGMENTS = 256

    def __init__(
        self,
        scene: viser.SceneApi,
        session_id: str,
        point_size: float = 0.02,
        chunk_blocks: int = 4,
        n_sigma: float = 3.0,
        frustum_scale: float = 0.25,
    ) -> None:
        self.scene = scene
        self.session_id = session_id
        self.root = f"/sessions/{session_id}"
        self.point_size = point_size
        self.chunk_blocks = chunk_blocks
        self.n_sigma = n_sigma
        self.frustum_scale = frustum_scale
        # every node by its scene path (visibility, removal); the kinds updated in place also by kind
        self.handles: dict[str, viser.SceneNodeHandle] = {}
        self._clouds: dict[str, viser.PointCloudHandle] = {}  # the map's chunks
        self._camera: viser.CameraFrustumHandle | None = None
        self._ellipsoid: viser.IcosphereHandle | None = None
        self._blocks: dict[tuple[int, int, int], tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]] = {}
        self._chunk_blocks: dict[tuple[int, int, int], set[tuple[int, int, int]]] = {}
        # per chunk shown: its points and their lowest and highest corner (kept with the chunk, so
        # the status line and the view's framing cost the chunks, not every block of a long session)
        self._chunk_extent: dict[tuple[int, int, int], tuple[int, npt.NDArray[np.float32], npt.NDArray[np.float32]]] = {}
        self._block_size_m = 0.0
        self._tracks = {s: _Track() for s in SOURCES}
        self._marks: dict[str, list[npt.NDArray[np.float32]]] = {"lost": [], "degenerate": []}
        self._loops: list[npt.NDArray[np.float32]] = []
        self._frustum_shape: tuple[float, float] | None = None
        self.last_frame: FrameView | None = None
        self.frames_seen = 0
        self.visible: dict[str, bool] = {layer: True for layer in LAYERS}
        self.handles[self.root] = scene.add_frame(self.root, show_axes=False)
        for group in ("map", "trajectory", "trajectory/fused", "trajectory/visual", "trajectory/wheel"):
            name = f"{self.root}/{group}"
            self.handles[name] = scene.add_frame(name, show_axes=False)

    # -- map ---------------------------------------------------------------------------------
    def map_points(self) -> int:
        """Points of the map held (and shown) now."""
        return int(sum(n for n, _, _ in self._chunk_extent.values()))

    def map_node_names(self) -> list[str]:
        return sorted(self._clouds)

    def map_bounds(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None:
        """(lowest, highest) corner of the map's points in the world, metres; None before any."""
        if not self._chunk_extent:
            return None
        lo = np.min([lo for _, lo, _ in self._chunk_extent.values()], axis=0)
        hi = np.max([hi for _, _, hi in self._chunk_extent.values()], axis=0)
        return lo.astype(np.float64), hi.astype(np.float64)

    def _chunk_of(self, key: tuple[int, int, int]) -> tuple[int, int, int]:
        c = self.chunk_blocks
        return (key[0] // c, key[1] // c, key[2] // c)

    def apply_map(self, deltas: MapDelta | Sequence[MapDelta]) -> UpdateStats:
        """Replace the blocks of one or more deltas (in order; a later one wins for a block)."""
        t0 = time.perf_counter()
        deltas = [deltas] if isinstance(deltas, MapDelta) else list(deltas)
        stats = UpdateStats("map")
        touched: set[tuple[int, int, int]] = set()
        for d in deltas:
            self._block_size_m = d.block_size_m
            if d.full:  # a snapshot: blocks it does not list are gone
                listed = {tuple(int(v) for v in k) for k in d.block_keys}
                for key in [k for k in self._blocks if k not in listed]:
                    self._drop_block(key)
                    touched.add(self._chunk_of(key))
            for key, pts, cols in d.blocks():
                self._drop_block(key)
                if len(pts):
                    self._blocks[key] = (pts, cols)
                    self._chunk_blocks.setdefault(self._chunk_of(key), set()).add(key)
                touched.add(self._chunk_of(key))
            stats.seq = d.seq
            stats.blocks += len(d.block_keys)
        for chunk in sorted(touched):
            name = f"{self.root}/map/{chunk[0]}_{chunk[1]}_{chunk[2]}"
            keys = sorted(self._chunk_blocks.get(chunk, ()))
            if not keys:
                self._chunk_extent.pop(chunk, None)
                if name in self._clouds:
                    self._clouds.pop(name).remove()
                    del self.handles[name]
                    stats.removed += 1
                continue
            P = np.concatenate([self._blocks[k][0] for k in keys])
            C = np.concatenate([self._blocks[k][1] for k in keys])
            lo = P.min(axis=0)
            self._chunk_extent[chunk] = (len(P), lo, P.max(axis=0))
            origin = np.floor(lo.astype(np.float64) * 100.0) / 100.0  # near its points, after any loop closure too
            local = (P - origin).astype(np.float16)
            self.handles[name] = self._clouds[name] = self.scene.add_point_cloud(
                name, local, C, point_size=self.point_size, point_shape="square", precision="float16",
                position=tuple(origin), visible=True,
            )
            stats.nodes += 1
            stats.points += len(P)
            stats.bytes += local.nbytes + C.nbytes
        stats.seconds = time.perf_counter() - t0
        return stats

    def _drop_block(self, key: tuple[int, int, int]) -> None:
        if self._blocks.pop(key, None) is not None:
            members = self._chunk_blocks.get(self._chunk_of(key))
            if members is not None:
                members.discard(key)

    def set_point_size(self, size: float) -> None:
        self.point_size = float(size)
        for cloud in self._clouds.values():
            cloud.point_size = self.point_size

    # -- frames ------------------------------------------------------------------------------
    def apply_frames(self, frames: Sequence[FrameView]) -> UpdateStats:
        """Extend the trajectories by ``frames`` (in order) and move the camera to the last one."""
        t0 = time.perf_counter()
        stats = UpdateStats("frame", frames=len(frames))
        if not frames:
            return stats
        grown: set[str] = set()
        marks_grown: set[str] = set()
        for f in frames:
            poses = {"fused": f.T_world_camera, "visual": f.T_visual, "wheel": f.T_wheel}
            for s, T in poses.items():
                tr = self._tracks[s]
                if T is None:
                    tr.last = None  # a gap: no segment across it
                    continue
                p = np.asarray(T, dtype=np.float32)[:3, 3].copy()
                if tr.last is not None:
                    tr.segments.append(np.stack([tr.last, p]))
                    grown.add(s)
                tr.last = p
            if f.tracking_state in self._marks:
                self._marks[f.tracking_state].append(np.asarray(f.T_world_camera, dtype=np.float32)[:3, 3].copy())
                marks_grown.add(f.tracking_state)
        self.frames_seen += len(frames)
        for s in sorted(grown):
            self._send_track(s, stats)
        for m in sorted(marks_grown):
            name = f"{self.root}/trajectory/{m}"
            pts = np.array(self._marks[m], dtype=np.float32)
            cols = np.tile(np.array(COLOURS[m], np.uint8), (len(pts), 1))
            self.handles[name] = self.scene.add_point_cloud(
                name, pts, cols, point_size=0.05, point_shape="circle", precision="float32",
                visible=self.visible["marks"],
            )
            stats.nodes += 1
            stats.points += len(pts)
            stats.bytes += pts.nbytes + cols.nbytes
        self._send_camera(frames[-1], stats)
        self._send_uncertainty(frames[-1], stats)
        self.last_frame = frames[-1]
        stats.seconds = time.perf_counter() - t0
        return stats

    def _send_track(self, source: str, stats: UpdateStats) -> None:
        tr = self._tracks[source]
        while tr.segments:
            seg = tr.segments[: self.PIECE_SEGMENTS]
            pts = np.stack(seg).astype(np.float32)  # (n, 2, 3)
            name = f"{self.root}/trajectory/{source}/{tr.piece:04d}"
            self.handles[name] = self.scene.add_line_segments(
                name, pts, COLOURS[source], thickness=3.0, thickness_units="screen", visible=True,
            )
            stats.nodes += 1
            stats.points += 2 * len(pts)
            stats.bytes += pts.nbytes
            if len(seg) < self.PIECE_SEGMENTS:
                break
            tr.segments = tr.segments[self.PIECE_SEGMENTS:]  # that piece is closed: it stays as sent
            tr.piece += 1

    def _send_camera(self, f: FrameView, stats: UpdateStats) -> None:
        name = f"{self.root}/camera"
        K = f.intrinsics
        fov, aspect = (2.0 * np.arctan2(K.height / 2.0, K.fy), K.width / K.height) if K else (np.deg2rad(45.0), 4 / 3)
        T = np.asarray(f.T_world_camera, dtype=np.float64)
        wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
        h = self._camera
        if h is None or self._frustum_shape != (fov, aspect):
            self.handles[name] = self._camera = self.scene.add_camera_frustum(
                name, fov=float(fov), aspect=float(aspect), scale=self.frustum_scale, color=COLOURS["camera"],
                thickness=2.0, thickness_units="screen", image=f.colour_thumbnail, format="jpeg", jpeg_quality=70,
                wxyz=wxyz, position=T[:3, 3], visible=self.visible["camera"],
            )
            self._frustum_shape = (fov, aspect)
            stats.nodes += 1
        else:
            h.wxyz = wxyz
            h.position = T[:3, 3]
            if f.colour_thumbnail is not None:
                h.image = f.colour_thumbnail
        if f.colour_thumbnail is not None:
            stats.bytes += int(f.colour_thumbnail.nbytes)  # before JPEG: an upper bound

    def _send_uncertainty(self, f: FrameView, stats: UpdateStats) -> None:
        name = f"{self.root}/uncertainty"
        h = self._ellipsoid
        if f.position_covariance is None:
            if h is not None:
                h.visible = False
            return
        S = np.asarray(f.position_covariance, dtype=np.float64)
        S = 0.5 * (S + S.T)
        w, V = np.linalg.eigh(S)
        if np.linalg.det(V) < 0:
            V[:, 0] = -V[:, 0]
        radii = self.n_sigma * np.sqrt(np.clip(w, 1e-12, None))
        wxyz = vtf.SO3.from_matrix(V).wxyz
        position = np.asarray(f.T_world_camera, dtype=np.float64)[:3, 3]
        if h is None:
            self.handles[name] = self._ellipsoid = self.scene.add_icosphere(
                name, radius=1.0, color=COLOURS["uncertainty"], subdivisions=2, opacity=0.35,
                scale=tuple(float(r) for r in radii), wxyz=wxyz, position=position,
                visible=self.visible["uncertainty"], cast_shadow=False, receive_shadow=False,
            )
            stats.nodes += 1
        else:
            h.scale = (float(radii[0]), float(radii[1]), float(radii[2]))
            h.wxyz = wxyz
            h.position = position
            h.visible = self.visible["uncertainty"]

    # -- loop closures -----------------------------------------------------------------------
    def apply_loop_closures(self, pairs: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]) -> UpdateStats:
        """Add a line between the positions (3,) of each closure's two frames."""
        t0 = time.perf_counter()
        stats = UpdateStats("loop_closure")
        for a, b in pairs:
            self._loops.append(np.stack([np.asarray(a, np.float32).reshape(3), np.asarray(b, np.float32).reshape(3)]))
        if self._loops:
            name = f"{self.root}/loop_closures"
            pts = np.stack(self._loops).astype(np.float32)
            self.handles[name] = self.scene.add_line_segments(
                name, pts, COLOURS["loop_closures"], thickness=4.0, thickness_units="screen",
                visible=self.visible["loop_closures"],
            )
            stats.nodes, stats.points, stats.bytes = 1, 2 * len(pts), pts.nbytes
        stats.seconds = time.perf_counter() - t0
        return stats

    # -- layers ------------------------------------------------------------------------------
    def _layer_nodes(self, layer: str) -> list[str]:
        r = self.root
        if layer == "map":
            return [f"{r}/map"]
        if layer in SOURCES:
            return [f"{r}/trajectory/{layer}"]
        if layer == "marks":
            return [f"{r}/trajectory/lost", f"{r}/trajectory/degenerate"]
        return [f"{r}/{layer}"]

    def set_visible(self, layer: str, visible: bool) -> None:
        if layer not in LAYERS:
            raise ValueError(f"unknown layer {layer!r}; layers: {', '.join(LAYERS)}")
        self.visible[layer] = bool(visible)
        for name in self._layer_nodes(layer):
            h = self.handles.get(name)
            if h is not None:
                h.visible = bool(visible)

    def set_shown(self, shown: bool) -> None:
        """Show or hide the whole session (the session picker)."""
        self.handles[self.root].visible = bool(shown)

    def remove(self) -> None:
        """Take every node of the session out of the scene."""
        self.scene.remove_by_name(self.root)
        self.handles.clear()
        self._clouds.clear()
        self._chunk_extent.clear()
        self._camera = self._ellipsoid = None
