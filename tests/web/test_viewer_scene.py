"""The live view without a browser: a real viser server, a real wire client (viewer_probe.py), real map deltas."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from viewer_probe import ViewerProbe
from viewer_runs import free_port, integrate_at
from web.viewer import LAYERS, LiveViewer, NullSessionView, NullViewer, SessionView


@pytest.fixture
def viewer():
    v = LiveViewer("127.0.0.1", free_port(), map_interval_s=0.0, frame_interval_s=0.0)
    yield v
    v.close()


def _feed(view: SessionView, viewer: LiveViewer, run) -> None:
    for fv, d in zip(run.views, run.deltas):
        view.update_frame(fv)
        view.update_map(d)
        assert viewer.flush(30.0)


def test_scene_nodes_and_points_sent_per_update(desk, viewer):
    probe = ViewerProbe(viewer.url)
    try:
        view = viewer.session("s1", "desk")
        _feed(view, viewer, desk)
        root = "/sessions/s1"
        names = set(view.scene.handles)
        for n in (f"{root}/camera", f"{root}/uncertainty", f"{root}/trajectory/fused/0000",
                  f"{root}/trajectory/visual/0000", f"{root}/trajectory/wheel/0000"):
            assert n in names
        chunks = view.scene.map_node_names()
        assert chunks and all(c.startswith(f"{root}/map/") for c in chunks)
        # the scene holds exactly the map's surface as a full extraction has it
        assert view.scene.map_points() == len(desk.snapshot.points)
        lo, hi = view.scene.map_bounds()  # kept per chunk, not read from every block
        surface = np.asarray(desk.snapshot.points, dtype=np.float64)
        assert np.allclose(lo, surface.min(axis=0), atol=1e-4) and np.allclose(hi, surface.max(axis=0), atol=1e-4)
        maps = [s for s in view.stats if s.kind == "map"]
        assert [s.seq for s in maps] == [d.seq for d in desk.deltas]
        assert maps[0].points == 0  # one frame: below the weight threshold, nothing to draw yet
        assert maps[-1].points == view.scene.map_points()  # desk: every chunk is touched again
        frames = [s for s in view.stats if s.kind == "frame"]
        assert sum(s.frames for s in frames) == len(desk.views)
        # what a client holds: the latest point cloud of every chunk, with the points the scene has for it
        # (viser drops an update a client has not been sent yet when a newer one of the node replaces it)
        def latest(p: ViewerProbe) -> dict[str, int]:
            return {m.name: m.points for m in p.messages("PointCloudMessage", f"{root}/map/")}

        held = {n: len(view.scene.handles[n].points) for n in chunks}
        assert probe.wait_for(lambda p: latest(p) == held, 10.0), (latest(probe), held)
        assert sum(m.points for m in probe.messages("PointCloudMessage", f"{root}/map/")) <= sum(s.points for s in maps)
        segs = probe.messages("LineSegmentsMessage", f"{root}/trajectory/fused/")
        assert segs[-1].points == 2 * (len(desk.views) - 1)  # a segment between consecutive frames
        assert probe.messages("CameraFrustumMessage", f"{root}/camera")
        assert probe.messages("IcosphereMessage", f"{root}/uncertainty")
    finally:
        probe.close()
    assert not viewer.errors


def test_a_new_block_resends_its_chunks_only(desk, viewer):
    view = viewer.session("s2", "desk")
    _feed(view, viewer, desk)
    before = set(view.scene.map_node_names())
    probe = ViewerProbe(viewer.url)
    try:
        assert probe.wait_for(lambda p: p.messages("ReplayDoneMessage"), 10.0)
        seen = len(probe.messages())
        T = desk.outcomes[-1].T_world_camera.copy()
        T[:3, 3] += np.array([0.0, 0.0, 6.0])  # far from the desk: new blocks only
        for _ in range(4):  # four frames: over the weight threshold (3)
            integrate_at(desk, desk.frames[-1], T)
        d = desk.tracker.delta()
        view.update_map(d)
        assert viewer.flush(30.0)
        last = view.stats[-1]
        assert last.kind == "map" and last.points == len(d.points) > 0
        after = set(view.scene.map_node_names())
        assert before < after and last.nodes == len(after - before)
        def new_clouds(p: ViewerProbe) -> list:
            return [m for m in p.messages()[seen:] if m.type == "PointCloudMessage"]

        assert probe.wait_for(lambda p: len(new_clouds(p)) >= last.nodes, 20.0)
        sent = {m.name for m in new_clouds(probe)}
        assert sent == after - before  # no old chunk went over the wire again
        assert sum(m.points for m in probe.messages()[seen:] if m.type == "PointCloudMessage") == len(d.points)
        assert last.points < view.scene.map_points()
    finally:
        probe.close()


def test_a_client_that_connects_late_gets_the_whole_scene(desk, viewer):
    view = viewer.session("s3", "desk")
    _feed(view, viewer, desk)
    view.update_loop_closure(desk.views[0].T_world_camera[:3, 3], desk.views[-1].T_world_camera[:3, 3])
    assert viewer.flush(10.0)
    probe = ViewerProbe(viewer.url)
    try:
        assert probe.wait_for(lambda p: p.messages("ReplayDoneMessage"), 10.0)
        clouds = {m.name: m.points for m in probe.messages("PointCloudMessage", "/sessions/s3/map/")}
        assert set(clouds) == set(view.scene.map_node_names())
        assert sum(clouds.values()) == view.scene.map_points()
        assert probe.messages("CameraFrustumMessage", "/sessions/s3/camera")
        loops = probe.messages("LineSegmentsMessage", "/sessions/s3/loop_closures")
        assert loops and loops[-1].points == 2
    finally:
        probe.close()


def test_worker_calls_return_while_the_viewer_thread_is_stuck(desk):
    viewer = LiveViewer("127.0.0.1", free_port(), map_interval_s=0.5, frame_interval_s=0.1)
    try:
        done = threading.Event()
        views = {}

        def worker() -> None:  # the mapping worker's calls: 50 rounds of every frame and every delta
            views["slow"] = view = viewer.session("slow", "desk")
            viewer.session("gone", "deleted at once").remove()
            for _ in range(50):
                for fv, d in zip(desk.views, desk.deltas):
                    view.update_frame(fv)
                    view.update_map(d)
            done.set()

        with viewer.scene_lock:  # the viewer thread cannot build anything while this is held
            t = threading.Thread(target=worker)
            t.start()
            t.join(timeout=60.0)
            assert done.is_set(), "session/update_frame/update_map/remove waited for the viewer thread"
            view = views["slow"]
            assert len(view.stats) == 0 and view.scene is None
        assert viewer.flush(60.0)
        assert [v.session_id for v in viewer.sessions()] == ["slow"]
        # throttled: far fewer applies than calls, the newest frame on screen, every block drawn
        maps = [s for s in view.stats if s.kind == "map"]
        assert 1 <= len(maps) < 50 * len(desk.deltas)
        assert view.scene.last_frame is desk.views[-1]
        assert view.scene.map_points() == len(desk.snapshot.points)
        assert sum(s.frames for s in view.stats if s.kind == "frame") == 50 * len(desk.views)
        assert view.frames_queued == 50 * len(desk.views)
    finally:
        viewer.close()


def test_layers_point_size_and_the_session_picker(desk, viewer):
    a = viewer.session("a", "first")
    _feed(a, viewer, desk)
    assert viewer.shown == "a" and not viewer.gui_picker.visible
    b = viewer.session("b", "second")
    assert viewer.flush(10.0)
    assert viewer.shown == "b" and viewer.gui_picker.visible  # the newest running session
    assert not a.scene.handles["/sessions/a"].visible and b.scene.handles["/sessions/b"].visible
    viewer.gui_picker.value = "first (a)"  # what a click in the picker does
    assert viewer.shown == "a" and a.scene.handles["/sessions/a"].visible
    viewer.gui_layers["map"].value = False
    assert not a.scene.handles["/sessions/a/map"].visible and not b.scene.visible["map"]
    viewer.gui_layers["uncertainty"].value = False
    assert not a.scene.handles["/sessions/a/uncertainty"].visible
    viewer.gui_point_size.value = 0.03
    assert all(a.scene.handles[n].point_size == pytest.approx(0.03) for n in a.scene.map_node_names())
    a.finish()
    b.remove()
    assert viewer.flush(10.0)
    assert "b" not in [v.session_id for v in viewer.sessions()] and viewer.shown == "a"
    assert set(LAYERS) == set(viewer.gui_layers)


def test_uncertainty_ellipsoid_has_the_covariance_axes(desk, viewer):
    view = viewer.session("cov", "desk")
    fv = desk.views[2]
    view.update_frame(fv)
    assert viewer.flush(10.0)
    h = view.scene.handles["/sessions/cov/uncertainty"]
    radii = np.sort(np.asarray(h.scale, dtype=float))
    expected = np.sort(3.0 * np.sqrt(np.linalg.eigvalsh(fv.position_covariance)))
    assert np.allclose(radii, expected, rtol=1e-6)
    assert np.allclose(h.position, fv.T_world_camera[:3, 3])


def test_null_viewer_has_the_same_methods():
    def public(cls) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_") and callable(getattr(cls, n))}

    assert {"update_frame", "update_map", "update_loop_closure", "finish", "remove"} <= public(NullSessionView)
    assert public(NullSessionView) >= public(SessionView) - {"pending"}
    assert {"session", "sessions", "flush", "close"} <= public(NullViewer)
    nv = NullViewer("127.0.0.1", 8080).session("x", "y")
    nv.update_frame(None)  # type: ignore[arg-type]
    nv.update_map(None)


def test_frame_view_from_a_pipeline_outcome(desk):
    from web.scene import FrameView

    o, f = desk.outcomes[-1], desk.frames[-1]
    fv = FrameView.from_outcome(o, f.colour, f.intrinsics)
    assert fv.index == o.index and fv.stamp_ns == o.stamp_ns and fv.tracking_state == o.tracking.status
    assert np.array_equal(fv.T_world_camera, o.T_world_camera)
    assert fv.colour_thumbnail.shape == (120, 160, 3) and fv.colour_thumbnail.dtype == np.uint8
    assert fv.T_visual is not None and fv.position_covariance is None
