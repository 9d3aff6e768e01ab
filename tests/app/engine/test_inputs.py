"""The engine's inbound pipes, over real OS pipes: an ingest client's stream reaches the engine's feed
in order with nothing dropped but waiting frames, and the end of the control pipe (the service gone)
stops the engine."""

from __future__ import annotations

import json
import struct
import threading
import time
from multiprocessing import Pipe

import numpy as np

from app.engine.feed import END, LiveFeed
from app.engine.inputs import ControlReader, PipeIngest
from app.engine.protocol import Drive, ExternalPose, Request, ResendMap, Stop, WatchMap
from app.sessions.ingest import IngestChannel, RawFrame
from slam.types import PoseStamped, RgbdFrame, WheelTicks

W, H = 16, 12
CAMERA = json.dumps({"type": "camera", "width": W, "height": H, "fx": 20.0, "fy": 20.0, "cx": 8.0, "cy": 6.0, "depth_scale": 1000.0})


def frame_msg(stamp_ns: int) -> bytes:
    depth = np.full((H, W), 1500, "<u2").tobytes()
    colour = np.zeros((H, W, 3), np.uint8).tobytes()
    header = json.dumps({"stamp_ns": stamp_ns, "depth": {"encoding": "raw16", "width": W, "height": H, "size": len(depth)},
                         "colour": {"encoding": "raw", "width": W, "height": H, "size": len(colour)}}).encode()
    return b"FMF1" + struct.pack("<I", len(header)) + header + depth + colour


def test_an_ingest_stream_crosses_the_pipe_in_order_and_only_waiting_frames_are_dropped() -> None:
    r, w = Pipe(duplex=False)
    channel = IngestChannel(forward=w.send)  # the service's side: what passes the checks goes down the pipe
    stop = threading.Event()
    ingest = PipeIngest(r, stop)
    channel.accept_text(json.dumps({"type": "ticks", "stamp_ns": 1, "left": 0, "right": 0}))  # before the camera: kept
    channel.accept_text(CAMERA)
    assert ingest.wait_ready(5.0) and ingest.intrinsics is not None and ingest.intrinsics.width == W
    for k in range(10):
        channel.accept_binary(frame_msg(100 + k))
        channel.accept_text(json.dumps({"type": "ticks", "stamp_ns": 101 + k, "left": k, "right": k}))
    channel.close()  # the client said end
    feed = LiveFeed(ingest.events(), max_frames=2, frame_types=(RgbdFrame, RawFrame))
    time.sleep(0.5)  # the reader has taken everything: 8 of the 10 frames are dropped while nobody maps
    items = []
    while (item := feed.next(5.0)) is not END:
        assert item is not None
        items.append(item)
    ticks = [i for i in items if isinstance(i, WheelTicks)]
    frames = [i for i in items if isinstance(i, RawFrame)]
    assert [t.stamp_ns for t in ticks] == [1, *range(101, 111)]  # every tick, in order
    assert len(frames) == 2 and feed.dropped_frames == 8  # one queue, one counter
    assert [f.stamp_ns for f in frames] == [108, 109]  # the newest frames wait; the oldest were dropped
    decoded = ingest.decode(frames[0])  # decoded in the engine, when the loop takes it
    assert decoded.depth.shape == (H, W) and float(decoded.depth[0, 0]) == 1500


def test_commands_reach_the_engine_and_the_end_of_the_pipe_stops_it() -> None:
    r, w = Pipe(duplex=False)
    driven: list[tuple[float, float]] = []
    control = ControlReader(r, lambda v, wz: driven.append((v, wz)), exit_grace_s=None)
    pose = PoseStamped(5, np.eye(4), np.eye(6) * 1e-3, "map", "camera")
    w.send(Drive(0.2, 0.1))
    w.send(ExternalPose(pose))
    w.send(Request(7, "mesh"))
    deadline = time.monotonic() + 5
    while not driven and time.monotonic() < deadline:
        time.sleep(0.01)
    poses, requests = control.take()
    while (not poses or not requests) and time.monotonic() < deadline:
        time.sleep(0.01)
        more = control.take()
        poses, requests = poses + more[0], requests + more[1]
    assert driven == [(0.2, 0.1)] and poses[0].pose.stamp_ns == 5 and requests[0].id == 7
    assert not control.stop.is_set()
    w.send(Stop())
    assert control.stop.wait(5) and not control.parent_gone.is_set()
    w.close()  # the service is gone
    assert control.parent_gone.wait(5)


def test_the_live_views_watch_state_and_a_request_for_the_whole_map_reach_the_engine() -> None:
    r, w = Pipe(duplex=False)
    control = ControlReader(r, lambda v, wz: None, exit_grace_s=None, map_watched=False)
    assert not control.map_watched and not control.resend_map.is_set()
    w.send(WatchMap(True))
    deadline = time.monotonic() + 5
    while not control.map_watched and time.monotonic() < deadline:
        time.sleep(0.01)
    # watching alone asks for nothing: the loop starts a new tracker, whose first update is the whole map
    assert control.map_watched and not control.resend_map.is_set()
    w.send(WatchMap(False))
    while control.map_watched and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not control.map_watched and not control.resend_map.is_set()
    w.send(ResendMap())  # the view was started again
    assert _wait(control.resend_map.is_set, deadline)
    w.close()
    assert control.parent_gone.wait(5)


def _wait(cond, deadline: float) -> bool:
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return bool(cond())
