"""The live view in its own process: a real child (``python -m web.viewer_process``) serving viser on a
loopback port, fed real map deltas down its pipe, killed and started again, and gone with its parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from viewer_probe import ViewerProbe
from viewer_runs import free_port
from web.scene import FrameView
from web.viewer_process import RemoteSessionView, ViewerProcess, ViewerUnavailable, coalesce

ROOT = Path(__file__).resolve().parents[2]


def _gone(pid: int, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # our own child: reap it
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            pass
        time.sleep(0.05)
    return False


@pytest.fixture
def viewer():
    restarted: list[list[str]] = []
    v = ViewerProcess("127.0.0.1", free_port(), on_restart=restarted.append)
    v.restarted = restarted  # type: ignore[attr-defined]
    assert v.wait_ready(60), "the live view's process did not start"
    yield v
    v.close()


def test_a_session_mapped_in_the_child_reaches_a_browser_client(desk, viewer):
    assert viewer.pid != os.getpid() and viewer.alive
    view = viewer.session("s1", "desk")
    assert isinstance(view, RemoteSessionView) and viewer.session("s1") is view
    for fv, d in zip(desk.views, desk.deltas):
        view.update_frame(fv)
        view.update_map(d)
    view.update_loop_closure(desk.views[0].T_world_camera[:3, 3], desk.views[-1].T_world_camera[:3, 3])
    seen = viewer.describe(30.0)
    assert seen["errors"] == []
    assert seen["s1"]["frames"] == len(desk.views) and seen["s1"]["shown"] and seen["s1"]["running"]
    assert seen["s1"]["map_points"] == len(desk.snapshot.points)  # the whole surface, as in the service's process
    probe = ViewerProbe(viewer.url)
    try:
        assert probe.wait_for(lambda p: p.messages("ReplayDoneMessage"), 10.0)
        clouds = probe.messages("PointCloudMessage", "/sessions/s1/map/")
        assert sum(m.points for m in clouds) == seen["s1"]["map_points"]
        assert probe.messages("CameraFrustumMessage", "/sessions/s1/camera")
        assert probe.messages("LineSegmentsMessage", "/sessions/s1/loop_closures")
    finally:
        probe.close()
    view.finish()
    assert viewer.describe()["s1"]["running"] is False
    view.remove()
    assert "s1" not in viewer.describe()


def test_a_killed_view_is_started_again_and_asks_running_sessions_for_their_maps(desk, viewer):
    running, ended = viewer.session("run", "running one"), viewer.session("end", "ended one")
    running.update_frame(desk.views[0])
    ended.update_map(desk.deltas[-1])
    ended.finish()
    assert viewer.describe()["end"]["map_points"] > 0
    first = viewer.pid
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while viewer.restarts == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert viewer.restarts == 1 and viewer.pid != first and _gone(first, 5)
    assert viewer.restarted == [["run"]]  # only a running session can send its map again
    assert viewer.wait_ready(60)
    seen = viewer.describe(30.0)
    assert {"run", "end"} <= set(seen) and seen["run"]["running"] and not seen["end"]["running"]
    running.update_map(desk.snapshot)  # what the engine sends when asked: its whole map
    assert viewer.describe(30.0)["run"]["map_points"] == len(desk.snapshot.points)


def test_a_view_that_keeps_crashing_is_given_up_without_failing_its_callers(desk):
    v = ViewerProcess("127.0.0.1", free_port())
    v.MAX_RESTARTS = 1
    try:
        assert v.wait_ready(60)
        view = v.session("s", "s")
        for _ in range(2):
            pid = v.pid
            os.kill(pid, signal.SIGKILL)
            assert _gone(pid, 10)
            end = time.monotonic() + 10
            while v.pid == pid and not v._given_up and time.monotonic() < end:
                time.sleep(0.05)
        assert v._given_up and v.restarts == 1
        view.update_frame(desk.views[0])  # still returns at once, dropped
        view.update_map(desk.deltas[0])
        with pytest.raises(ViewerUnavailable, match="did not answer"):
            v.describe(0.5)
    finally:
        v.close()


def test_the_view_ends_with_the_process_that_started_it():
    port = free_port()
    code = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from web.viewer_process import ViewerProcess
        v = ViewerProcess("127.0.0.1", {port})
        assert v.wait_ready(60)
        print(v.pid, flush=True)
        time.sleep(600)
    """)
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        parent.kill()  # no close(): the child sees its pipe end
        parent.wait(10)
        assert _gone(child, 15), "the live view outlived the service that started it"
    finally:
        if parent.poll() is None:
            parent.kill()


def test_close_ends_the_child(viewer):
    pid = viewer.pid
    viewer.close()
    assert _gone(pid, 10) and not viewer.alive
    viewer.session("late", "late").update_frame(None)  # type: ignore[arg-type]  # after close: ignored


def test_only_the_newest_queued_frame_of_a_session_keeps_its_thumbnail(desk):
    thumb = np.zeros((4, 4, 3), np.uint8)

    def fv(i: int) -> FrameView:
        return FrameView(index=i, stamp_ns=i, T_world_camera=np.eye(4), T_visual=np.eye(4), T_wheel=None,
                         tracking_state="ok", position_covariance=None, colour_thumbnail=thumb,
                         intrinsics=desk.views[0].intrinsics)

    batch = [("frame", "a", fv(0)), ("frame", "b", fv(1)), ("map", "a", desk.deltas[0]), ("frame", "a", fv(2))]
    out = coalesce(batch)
    assert [(op, sid) for op, sid, _ in out] == [(op, sid) for op, sid, _ in batch]
    assert out[0][2].colour_thumbnail is None and out[0][2].index == 0
    assert out[1][2].colour_thumbnail is thumb and out[3][2].colour_thumbnail is thumb
    assert batch[0][2].colour_thumbnail is thumb  # the queued frames themselves are not changed


def test_the_remote_view_has_the_calls_a_session_makes():
    from web.viewer import NullSessionView, SessionView

    def public(cls) -> set[str]:
        return {n for n in dir(cls) if not n.startswith("_") and callable(getattr(cls, n))}

    assert public(RemoteSessionView) == public(NullSessionView) == public(SessionView) - {"pending"}
