"""The live 3D view: one viser server, one scene subtree per mapping session, fed without blocking.

Wiring (a service's session worker, the thread that owns the Open3D objects)::

    viewer = LiveViewer("0.0.0.0", 8080)            # once per process; NullViewer() when headless
    view = viewer.session(session_id, title)        # per session -> SessionView
    tracker = MapChangeTracker(pipeline.map)        # slam.map_delta, on the worker thread
    for each frame:
        outcome = pipeline.process(frame)
        view.update_frame(FrameView(...))           # every frame; returns at once
        about once a second:
            view.update_map(tracker.delta())        # None (nothing changed) is ignored
    view.update_loop_closure(p_i, p_j)              # when a loop closure is announced
    view.finish()                                   # the session ended (its scene stays)
    view.remove()                                   # the session was deleted
    viewer.close()                                  # at shutdown

``update_frame``, ``update_map``, ``update_loop_closure``, ``finish`` and ``remove`` only append
to the session's queue under a lock held for a few list operations; the viewer's own thread
applies the queue to the scene inside ``server.atomic()``, throttled: the map at most every
``map_interval_s`` (1 s; every delta queued meanwhile is applied, later blocks winning), the
camera, uncertainty and trajectories at most every ``frame_interval_s`` (0.1 s; the newest frame
places the camera, every queued frame extends the trajectories). A slow browser or a slow
scene build never holds the mapping worker.

Read-only for viewers: no transform controls or clickable nodes; the only inputs are the
GUI's view controls (the view: the whole map, following the camera, or free; "Fit"; layers,
point size, session picker), which are shared by every browser connected to the server. A
browser that connects gets the whole current scene (viser keeps the latest message of every
node for newcomers), framed as the view says. By default the view frames the whole map, again
as it outgrows the frame; the panel follows the session's state to its end, and an ended
session's queued updates are applied at once, so its final map is what stays on screen.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import viser

from slam.map_delta import MapDelta
from web.scene import COLOURS, LAYERS, FrameView, SessionScene, UpdateStats, make_thumbnail, position_covariance_world

__all__ = [
    "FrameView", "LiveViewer", "NullSessionView", "NullViewer", "SessionView", "UpdateStats",
    "make_thumbnail", "position_covariance_world",
]

_LAYER_LABELS = {
    "map": "Map", "camera": "Camera", "fused": "Fused trajectory", "visual": "Visual trajectory",
    "wheel": "Wheel trajectory", "marks": "Lost / degenerate marks", "uncertainty": "Uncertainty",
    "loop_closures": "Loop closures",
}


def _swatch(name: str, label: str) -> str:
    r, g, b = COLOURS[name]
    return (f'<span style="display:inline-block;width:0.9em;height:0.9em;background:rgb({r},{g},{b});'
            f'margin-right:0.4em;vertical-align:middle"></span>{label}')


LEGEND_HTML = "<div style='font-size:0.85em;line-height:1.6'>" + "<br>".join([
    _swatch("fused", "fused (integrated) trajectory"),
    _swatch("visual", "visual tracking"),
    _swatch("wheel", "wheel odometry"),
    _swatch("lost", "tracking lost"),
    _swatch("degenerate", "tracking degenerate"),
    _swatch("uncertainty", "position uncertainty (3 sigma)"),
    _swatch("loop_closures", "loop closure"),
]) + "</div>"


VIEWS = ("whole map", "follow camera", "free")


def fit_view(
    lo: npt.ArrayLike, hi: npt.ArrayLike, fov_rad: float, aspect: float, elevation_deg: float = 50.0, margin: float = 1.15,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(eye, target): a camera (vertical field of view ``fov_rad``, width / height ``aspect``) that sees
    the whole box from ``lo`` to ``hi`` (world, z up), looking down at ``elevation_deg`` across its
    longer horizontal side, so that side spans the screen's width."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    target = 0.5 * (lo + hi)
    ext = np.maximum(hi - lo, 0.05)
    long_axis, short_axis = (0, 1) if ext[0] >= ext[1] else (1, 0)
    e = np.radians(elevation_deg)
    fov_v = max(float(fov_rad), 0.1)
    fov_h = 2.0 * np.arctan(np.tan(fov_v / 2.0) * max(float(aspect), 0.1))
    apparent_height = ext[short_axis] * np.sin(e) + ext[2] * np.cos(e)
    distance = margin * max(0.5 * ext[long_axis] / np.tan(fov_h / 2.0), 0.5 * apparent_height / np.tan(fov_v / 2.0))
    distance += 0.5 * ext[short_axis]  # from the box's near side, not its centre
    away = np.zeros(3)
    away[short_axis] = -np.cos(e)
    away[2] = np.sin(e)
    return target + distance * away, target


def viewer_url(host: str, port: int) -> str:
    """Where a browser on this machine opens a view served on ``host:port``."""
    return f"http://{'localhost' if host in ('0.0.0.0', '::', '') else host}:{port}/"


@dataclass
class _Pending:
    frames: list[FrameView] = field(default_factory=list)
    deltas: list[MapDelta] = field(default_factory=list)
    loops: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = field(default_factory=list)

    def empty(self) -> bool:
        return not (self.frames or self.deltas or self.loops)


class SessionView:
    """A session's handle on the live view; every method returns without waiting for the scene."""

    MAX_PENDING_FRAMES = 10000  # beyond it the oldest queued frames drop out of the trajectory

    def __init__(self, viewer: "LiveViewer", session_id: str, title: str) -> None:
        self.viewer = viewer
        self.session_id = session_id
        self.title = title
        self.scene: SessionScene | None = None  # built by the viewer thread
        self.remove_requested = False
        self.created = time.monotonic()
        self.running = True
        self.ended_shown = False  # the viewer thread has applied what was queued before the end
        self.removed = False
        self.stats: collections.deque[UpdateStats] = collections.deque(maxlen=2000)  # applied updates, oldest first
        self.frames_queued = 0
        self.deltas_queued = 0
        self._lock = threading.Lock()
        self._pending = _Pending()
        self._last_map_apply = -np.inf
        self._last_frame_apply = -np.inf

    # -- the worker-facing calls: enqueue only -----------------------------------------------
    def update_frame(self, frame: FrameView) -> None:
        with self._lock:
            frames = self._pending.frames
            if frames and frames[-1].colour_thumbnail is not None:
                frames[-1] = dataclasses.replace(frames[-1], colour_thumbnail=None)  # only the newest is shown
            frames.append(frame)
            if len(self._pending.frames) > self.MAX_PENDING_FRAMES:
                del self._pending.frames[0]
            self.frames_queued += 1
        self.viewer._wake.set()

    def update_map(self, delta: MapDelta | None) -> None:
        if delta is None:
            return
        with self._lock:
            if delta.full:  # a snapshot supersedes every delta queued before it
                self._pending.deltas.clear()
            self._pending.deltas.append(delta)
            self.deltas_queued += 1
        self.viewer._wake.set()

    def update_loop_closure(self, i_pos: npt.ArrayLike, j_pos: npt.ArrayLike) -> None:
        """A loop closure between frames at world positions i_pos and j_pos (3,), metres."""
        with self._lock:
            self._pending.loops.append((np.asarray(i_pos, np.float64).reshape(3), np.asarray(j_pos, np.float64).reshape(3)))
        self.viewer._wake.set()

    def finish(self) -> None:
        """The session stopped: its scene stays; the picker prefers running sessions."""
        self.running = False
        self.viewer._wake.set()

    def remove(self) -> None:
        """The session was deleted: its nodes leave the scene (done by the viewer thread)."""
        self.remove_requested = True
        self.viewer._wake.set()

    # -- the viewer thread's side --------------------------------------------------------------
    @property
    def pending(self) -> bool:
        """Something queued that the viewer thread has not applied yet."""
        if self.scene is None or self.remove_requested:
            return not self.removed
        with self._lock:
            return not self._pending.empty()

    def _take_due(self, now: float, map_interval_s: float, frame_interval_s: float) -> _Pending:
        """What is due now: every queued update once the session has ended, else throttled."""
        if not self.running:
            map_interval_s = frame_interval_s = 0.0
        out = _Pending()
        with self._lock:
            p = self._pending
            if p.frames and now - self._last_frame_apply >= frame_interval_s:
                out.frames, p.frames = p.frames, []
                self._last_frame_apply = now
            if p.deltas and now - self._last_map_apply >= map_interval_s:
                out.deltas, p.deltas = p.deltas, []
                self._last_map_apply = now
            if p.loops:
                out.loops, p.loops = p.loops, []
        return out

    def _apply(self, work: _Pending) -> list[UpdateStats]:
        done = []
        if work.deltas:
            done.append(self.scene.apply_map(work.deltas))
        if work.frames:
            done.append(self.scene.apply_frames(work.frames))
        if work.loops:
            done.append(self.scene.apply_loop_closures(work.loops))
        self.stats.extend(done)
        return done


class LiveViewer:
    """One viser server for every session; see the module docstring for the wiring."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        map_interval_s: float = 1.0,
        frame_interval_s: float = 0.1,
        point_size: float = 0.02,
        chunk_blocks: int = 4,
        follow: bool = False,
        verbose: bool = False,
    ) -> None:
        self.map_interval_s = map_interval_s
        self.frame_interval_s = frame_interval_s
        self.chunk_blocks = chunk_blocks
        self.server = viser.ViserServer(host=host, port=port, label="fusemap live view", verbose=verbose)
        self.host = host
        self.port = self.server.get_port()  # viser moves to the next free port if this one is taken
        self.scene_lock = threading.RLock()  # the viewer thread and the GUI callbacks build the scene in turn
        self._sessions: dict[str, SessionView] = {}
        self._sessions_lock = threading.Lock()
        self._shown: str | None = None
        self._framed: dict[str, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = {}  # bounds each session was last framed at
        self._wake = threading.Event()
        self._closed = threading.Event()
        self._busy = False
        self.errors: list[str] = []
        self._build_gui(point_size, follow)
        self.server.on_client_connect(self._on_connect)
        self._thread = threading.Thread(target=self._run, name="fusemap-viewer", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return viewer_url(self.host, self.port)

    # -- sessions ----------------------------------------------------------------------------
    def session(self, session_id: str, title: str | None = None) -> SessionView:
        """The view of a session (created on first call; the viewer thread adds its nodes and
        shows it, the newest running session being the one on screen). Returns at once."""
        with self._sessions_lock:
            view = self._sessions.get(session_id)
            if view is None:
                view = self._sessions[session_id] = SessionView(self, session_id, title or session_id)
        self._wake.set()
        return view

    def _build(self, view: SessionView) -> None:
        """Add a new session's nodes (viewer thread)."""
        with self.scene_lock, self.server.atomic():
            scene = SessionScene(self.server.scene, view.session_id, point_size=self.gui_point_size.value,
                                 chunk_blocks=self.chunk_blocks)
            for layer in LAYERS:
                scene.set_visible(layer, self.gui_layers[layer].value)
            view.scene = scene
            self._show(view.session_id)
            self._refresh_picker()

    def sessions(self) -> list[SessionView]:
        """The sessions on the view (those whose nodes exist)."""
        with self._sessions_lock:
            return [v for v in self._sessions.values() if v.scene is not None]

    @property
    def shown(self) -> str | None:
        """The id of the session on screen."""
        return self._shown

    def _remove(self, session_id: str) -> None:
        """Take a session off the view (viewer thread)."""
        with self._sessions_lock:
            view = self._sessions.pop(session_id, None)
        if view is None:
            return
        view.removed = True
        with self.scene_lock, self.server.atomic():
            if view.scene is not None:
                view.scene.remove()
            if self._shown == session_id:
                self._shown = None
                newest = self._newest()
                if newest is not None:
                    self._show(newest)
            self._refresh_picker()

    def _newest(self) -> str | None:
        views = self.sessions()
        if not views:
            return None
        running = [v for v in views if v.running] or views
        return max(running, key=lambda v: v.created).session_id

    def _show(self, session_id: str) -> None:
        self._shown = session_id
        for v in self.sessions():
            v.scene.set_shown(v.session_id == session_id)

    # -- GUI ---------------------------------------------------------------------------------
    def _build_gui(self, point_size: float, follow: bool) -> None:
        gui = self.server.gui
        gui.configure_theme(show_share_button=False, brand_color=(30, 170, 70))
        gui.set_panel_label("fusemap")
        self.server.scene.set_up_direction("+z")
        self.gui_picker = gui.add_dropdown("Session", ["(none)"], initial_value="(none)", visible=False)
        self.gui_status = gui.add_markdown("Waiting for a session.")
        self.gui_view = gui.add_dropdown("View", VIEWS, initial_value="follow camera" if follow else "whole map")
        self.gui_fit = gui.add_button("Fit", hint="frame the whole map now")
        self.gui_point_size = gui.add_slider("Point size (m)", 0.002, 0.05, 0.001, point_size)
        with gui.add_folder("Layers"):
            self.gui_layers = {layer: gui.add_checkbox(_LAYER_LABELS[layer], True) for layer in LAYERS}
        with gui.add_folder("Legend"):
            gui.add_html(LEGEND_HTML)

        @self.gui_picker.on_update
        def _(_event: object) -> None:
            sid = self._picker_ids.get(self.gui_picker.value)
            if sid is not None and sid != self._shown:
                with self.scene_lock, self.server.atomic():
                    self._show(sid)

        @self.gui_view.on_update
        def _(_event: object) -> None:
            with self.scene_lock:
                self._framed.clear()
                self._place_clients(list(self.server.get_clients().values()))

        @self.gui_fit.on_click
        def _(_event: object) -> None:
            with self.scene_lock:
                if self.gui_view.value == "follow camera":
                    self.gui_view.value = "whole map"
                self._fit_clients(list(self.server.get_clients().values()))

        @self.gui_point_size.on_update
        def _(_event: object) -> None:
            with self.scene_lock, self.server.atomic():
                for v in self.sessions():
                    v.scene.set_point_size(self.gui_point_size.value)

        for layer, box in self.gui_layers.items():
            def toggle(_event: object, layer: str = layer, box: viser.GuiCheckboxHandle = box) -> None:
                with self.scene_lock, self.server.atomic():
                    for v in self.sessions():
                        v.scene.set_visible(layer, box.value)
            box.on_update(toggle)
        self._picker_ids: dict[str, str] = {}

    def _refresh_picker(self) -> None:
        views = sorted(self.sessions(), key=lambda v: v.created)
        self._picker_ids = {f"{v.title} ({v.session_id})" if v.title != v.session_id else v.session_id: v.session_id
                            for v in views}
        labels = list(self._picker_ids) or ["(none)"]
        self.gui_picker.options = labels
        shown = next((label for label, sid in self._picker_ids.items() if sid == self._shown), labels[0])
        self.gui_picker.value = shown
        self.gui_picker.visible = len(views) > 1

    def _refresh_status(self) -> None:
        view = self._sessions.get(self._shown) if self._shown else None
        if view is None:
            self.gui_status.content = "Waiting for a session."
            return
        f = view.scene.last_frame
        map_line = f"map {view.scene.map_points():,} points in {len(view.scene.map_node_names())} chunks"
        if not view.running:
            self.gui_status.content = (
                f"**{view.title}**: the session ended  \n"
                f"{view.scene.frames_seen} frames; the final {map_line}"
            )
            return
        state = f.tracking_state if f else "-"
        self.gui_status.content = f"**{view.title}** running  \nframe {f.index if f else '-'}, tracking {state}  \n{map_line}"

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self.scene_lock:
            self._place_clients([client])

    def _shown_scene(self) -> SessionScene | None:
        view = self._sessions.get(self._shown) if self._shown else None
        return view.scene if view is not None else None

    def _place_clients(self, clients: Sequence[viser.ClientHandle]) -> None:
        """Put the clients' cameras where the view mode says (a free view is left alone)."""
        scene = self._shown_scene()
        if scene is None:
            return
        if self.gui_view.value == "follow camera" and scene.last_frame is not None:
            self._follow(clients, scene.last_frame)
        elif self.gui_view.value == "whole map":
            self._fit_clients(clients)

    def _fit_clients(self, clients: Sequence[viser.ClientHandle]) -> None:
        """Frame the shown session's whole map (and its camera) on every client's screen."""
        scene = self._shown_scene()
        bounds = scene.map_bounds() if scene is not None else None
        if scene is None or bounds is None:
            return
        lo, hi = bounds
        if scene.last_frame is not None:
            p = np.asarray(scene.last_frame.T_world_camera, dtype=np.float64)[:3, 3]
            lo, hi = np.minimum(lo, p), np.maximum(hi, p)
        self._framed[scene.session_id] = (lo, hi)
        for c in clients:
            eye, target = fit_view(lo, hi, float(c.camera.fov), float(c.camera.aspect))
            with c.atomic():
                c.camera.position = eye
                c.camera.look_at = target

    def _outgrown(self, scene: SessionScene) -> bool:
        """Whether the map has grown out of the bounds it was last framed at (by a tenth of their size)."""
        bounds = scene.map_bounds()
        if bounds is None:
            return False
        framed = self._framed.get(scene.session_id)
        if framed is None:
            return True
        margin = 0.1 * max(float(np.linalg.norm(framed[1] - framed[0])), 0.5)
        return bool(np.any(bounds[0] < framed[0] - margin) or np.any(bounds[1] > framed[1] + margin))

    def _follow(self, clients: Sequence[viser.ClientHandle], f: FrameView) -> None:
        T = np.asarray(f.T_world_camera, dtype=np.float64)
        p, forward, up = T[:3, 3], T[:3, 2], -T[:3, 1]
        eye = p - 1.6 * forward + 0.8 * up
        target = p + 1.2 * forward
        for c in clients:
            with c.atomic():
                c.camera.position = eye
                c.camera.look_at = target

    # -- the viewer thread -------------------------------------------------------------------
    def _run(self) -> None:
        while not self._closed.is_set():
            self._wake.wait(timeout=0.02)
            self._wake.clear()
            now = time.monotonic()
            self._busy = True
            try:
                with self._sessions_lock:
                    views = list(self._sessions.values())
                for view in views:
                    if view.remove_requested:
                        self._remove(view.session_id)
                    elif view.scene is None:
                        self._build(view)
                for view in self.sessions():
                    work = view._take_due(now, self.map_interval_s, self.frame_interval_s)
                    if work.empty():
                        continue
                    with self.scene_lock, self.server.atomic():
                        view._apply(work)
                        if view.session_id == self._shown:
                            clients = list(self.server.get_clients().values())
                            if work.frames and self.gui_view.value == "follow camera":
                                self._follow(clients, work.frames[-1])
                            elif work.deltas and self.gui_view.value == "whole map" and self._outgrown(view.scene):
                                self._fit_clients(clients)
                            self._refresh_status()
                for view in self.sessions():
                    if not view.running and not view.ended_shown and not view.pending:
                        view.ended_shown = True  # everything queued before the end is on screen
                        if view.session_id == self._shown:
                            with self.scene_lock, self.server.atomic():
                                self._refresh_status()
                if self._shown is not None and self._shown in self._sessions and not self._sessions[self._shown].running:
                    newest = self._newest()
                    if newest is not None and newest != self._shown and self._sessions[newest].running:
                        with self.scene_lock, self.server.atomic():
                            self._show(newest)
                            self._refresh_picker()
                            self._refresh_status()
            except Exception as e:  # a bad update must not stop the view of every session
                self.errors.append(f"{type(e).__name__}: {e}")
            finally:
                self._busy = False

    def _any_pending(self) -> bool:
        with self._sessions_lock:
            views = list(self._sessions.values())
        return any(v.pending for v in views)

    def flush(self, timeout_s: float = 10.0) -> bool:
        """Wait until every queued update has been applied; False if that took over ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self._busy and not self._any_pending():
                time.sleep(0.01)
                if not self._busy and not self._any_pending():
                    return True
            self._wake.set()
            time.sleep(0.01)
        return False

    def close(self) -> None:
        """Stop the viewer thread and the server."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._wake.set()
        self._thread.join(timeout=5.0)
        self.server.stop()


class NullSessionView:
    """SessionView's methods, doing nothing (headless runs)."""

    session_id = ""
    title = ""
    running = True

    def update_frame(self, frame: FrameView) -> None: ...
    def update_map(self, delta: MapDelta | None) -> None: ...
    def update_loop_closure(self, i_pos: npt.ArrayLike, j_pos: npt.ArrayLike) -> None: ...
    def finish(self) -> None: ...
    def remove(self) -> None: ...


class NullViewer:
    """LiveViewer's methods, doing nothing (headless runs, tests of the service without a view)."""

    url = ""
    port = 0
    shown: str | None = None

    def __init__(self, *args: object, **kwargs: object) -> None: ...

    def session(self, session_id: str, title: str | None = None) -> NullSessionView:
        v = NullSessionView()
        v.session_id, v.title = session_id, title or session_id
        return v

    def sessions(self) -> list[NullSessionView]:
        return []

    def flush(self, timeout_s: float = 10.0) -> bool:
        return True

    def close(self) -> None: ...
