"""Which topics of a log hold the camera, its calibration, odometry, poses, IMU and transforms:
found by message type (and, between colour and depth, by name), or chosen by the caller."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from drivers import DriverError
from drivers.logs import messages as m
from drivers.logs.reader import ChannelInfo


@dataclass(frozen=True)
class TopicChoice:
    colour: str
    depth: str
    camera_info: str | None = None
    poses: tuple[str, ...] = ()  # external poses (Odometry, PoseStamped, PoseWithCovarianceStamped)
    imu: str | None = None
    tf: tuple[str, ...] = ()
    wheel: str | None = None
    ground_truth: str | None = None
    outputs: tuple[str, ...] = field(default=())  # poses a recorder computed (kept for comparison)


def _is_depth_name(topic: str) -> bool:
    t = topic.lower()
    return "depth" in t or "/disparity" in t


def _colour_rank(topic: str) -> tuple[int, str]:
    t = topic.lower()
    score = 0
    if any(k in t for k in ("/ir", "infra", "/ir/", "thermal")):
        score += 10
    if not any(k in t for k in ("color", "colour", "rgb", "image")):
        score += 2
    if "rect" in t:
        score -= 1
    return (score, topic)


def _depth_rank(topic: str) -> tuple[int, str]:
    t = topic.lower()
    score = 0
    if not any(k in t for k in ("aligned", "registered", "to_color", "to_rgb")):
        score += 1
    return (score, topic)


def describe(channels: list[ChannelInfo], limit: int = 12) -> str:
    items = [f"{c.topic} ({c.msgtype or c.encoding}, {c.count})" for c in channels]
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more if items else "no topics"


def choose_topics(
    path: Path,
    channels: list[ChannelInfo],
    colour: str | None = None,
    depth: str | None = None,
    camera_info: str | None = None,
    poses: tuple[str, ...] | None = None,
    imu: str | None = None,
) -> TopicChoice:
    """The topics a log source reads; ``DriverError`` listing what the log has when it has no
    colour + depth pair, or when a chosen topic is absent."""
    usable = [c for c in channels if c.count > 0 and not c.problem]
    by_topic = {c.topic: c for c in channels}
    for name, t in (("colour", colour), ("depth", depth), ("camera info", camera_info), ("IMU", imu)):
        if t is not None and t not in by_topic:
            raise DriverError(f"{path}: the {name} topic {t} is not in the log; it has {describe(channels)}")
    images = [c.topic for c in usable if c.msgtype in m.IMAGE]
    depth_topics = sorted([t for t in images if _is_depth_name(t)], key=_depth_rank)
    colour_topics = sorted([t for t in images if not _is_depth_name(t)], key=_colour_rank)
    colour = colour or (colour_topics[0] if colour_topics else None)
    depth = depth or (depth_topics[0] if depth_topics else None)
    if colour is None or depth is None:
        undecodable = [c for c in channels if c.problem]
        why = f"; cannot decode {describe(undecodable)}" if undecodable else ""
        raise DriverError(
            f"{path}: no RGB-D topics found (fusemap needs a colour and a depth image topic, sensor_msgs/Image or "
            f"CompressedImage); it has {describe(channels)}{why}. Choose topics with --colour-topic and --depth-topic"
        )
    infos = [c.topic for c in usable if c.msgtype in m.CAMERA_INFO]
    if camera_info is None and infos:
        ns = colour.rsplit("/", 1)[0]
        same = [t for t in infos if t.rsplit("/", 1)[0] == ns or t.startswith(ns + "/")]
        camera_info = (same or sorted(infos, key=lambda t: ("depth" in t.lower(), t)))[0]
    traj = [c.topic for c in usable if c.msgtype in m.TRAJECTORY]
    outputs = tuple(t for t in traj if t.startswith("/fusemap/"))
    gt = next((t for t in traj if "groundtruth" in t.lower() or "ground_truth" in t.lower()), None)
    if poses is None:
        poses = tuple(t for t in traj if t not in outputs and t != gt)
    imus = [c.topic for c in usable if c.msgtype in m.IMU]
    return TopicChoice(
        colour, depth, camera_info, tuple(poses), imu or (imus[0] if imus else None),
        tuple(c.topic for c in usable if c.msgtype in m.TF),
        next((c.topic for c in usable if c.msgtype in m.WHEEL), None), gt, outputs,
    )
