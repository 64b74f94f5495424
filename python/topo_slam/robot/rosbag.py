"""ROS 1 and ROS 2 bags -> ``Recording``, with the pure-Python ``rosbags`` library (no ROS).

Read from one bag (a ROS 1 ``.bag`` file, or a ROS 2 bag folder / ``.db3`` / ``.mcap``):

- ``sensor_msgs/LaserScan`` on ``scan_topic`` (default: the bag's only one): the ranges,
  beams at ``angle_min + i * angle_increment``; a reading outside ``[range_min,
  range_max)`` or not finite is no return.
- ``nav_msgs/Odometry`` on ``odom_topic`` (default: the only one): the raw odometry, the
  pose of its ``child_frame_id`` (the base) in its ``header.frame_id`` (the odometry frame).
- ``tf`` (``tf2_msgs/TFMessage`` on ``/tf`` and ``/tf_static``): the correction, the
  transform ``map_frame -> odometry frame`` that a SLAM or localisation node publishes
  (the latest one at or before each scan), and, if the bag has it, the static transform
  from the base to the laser's frame. The corrected laser pose of a scan is ``map -> odom
  (+) odometry (+) base -> laser``. A bag without ``map_frame`` in its tf gets the raw
  odometry as its corrected poses (``Recording.source["corrected"]`` says so).

All times are the messages' header stamps. Bad or missing content raises ``ValueError``
naming the bag and the topic.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from topo_slam.robot.recording import Recording, compose

__all__ = ["read_bag"]

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"


def _anyreader():
    try:
        from rosbags.highlevel import AnyReader
    except ImportError as exc:
        raise ImportError(
            'reading ROS bags needs the rosbags library: pip install "topo_slam[robot]"'
        ) from exc
    return AnyReader


def _stamp(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _frame(name: str) -> str:
    return name.lstrip("/")


def _topic(connections, msgtype: str, wanted: str | None, where: str, what: str):
    topics = sorted({c.topic for c in connections if c.msgtype == msgtype})
    if wanted is not None:
        if wanted not in topics:
            raise ValueError(f"{where}: no {what} ({msgtype}) on {wanted!r}; it has {topics}")
        return wanted
    if len(topics) != 1:
        found = "none" if not topics else ", ".join(topics)
        raise ValueError(f"{where}: needs exactly one {what} topic ({msgtype}), found {found}")
    return topics[0]


def read_bag(
    path,
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    map_frame: str = "map",
    max_range: float | None = None,
) -> Recording:
    """Read a ROS 1 or ROS 2 bag into a ``Recording`` (see the module docstring).
    ``max_range`` defaults to the first scan's ``range_max``."""
    reader_cls = _anyreader()
    path = Path(path)
    where = str(path)
    if not path.exists():
        raise FileNotFoundError(f"{where}: no such bag")
    try:
        reader = reader_cls([path])
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise ValueError(f"{where}: not a readable ROS bag ({exc})") from None
    try:
        scan_topic = _topic(reader.connections, SCAN_TYPE, scan_topic, where, "laser scan")
        odom_topic = _topic(reader.connections, ODOM_TYPE, odom_topic, where, "odometry")
        scans, odoms, tfs = [], [], []
        wanted = [
            c
            for c in reader.connections
            if c.topic in (scan_topic, odom_topic) or c.msgtype == TF_TYPE
        ]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == scan_topic:
                scans.append(msg)
            elif conn.topic == odom_topic:
                odoms.append(msg)
            else:
                tfs.extend(msg.transforms)
    finally:
        reader.close()
    if not scans:
        raise ValueError(f"{where}: {scan_topic} holds no scan")
    if not odoms:
        raise ValueError(f"{where}: {odom_topic} holds no odometry")

    odom_frame = _frame(odoms[0].header.frame_id)
    base_frame = _frame(odoms[0].child_frame_id)
    odom_times = np.array([_stamp(m.header) for m in odoms])
    odometry = np.array(
        [
            [m.pose.pose.position.x, m.pose.pose.position.y, _yaw(m.pose.pose.orientation)]
            for m in odoms
        ]
    )
    order = np.argsort(odom_times, kind="stable")
    odom_times, odometry = odom_times[order], odometry[order]

    first = scans[0]
    n = len(first.ranges)
    layout = (float(first.angle_min), float(first.angle_increment), n)
    for i, m in enumerate(scans):
        if (float(m.angle_min), float(m.angle_increment), len(m.ranges)) != layout:
            raise ValueError(
                f"{where}: {scan_topic} message {i}: beam layout (angle_min, angle_increment,"
                f" count) differs from the first message's {layout}"
            )
    scan_times = np.array([_stamp(m.header) for m in scans])
    order = np.argsort(scan_times, kind="stable")
    scans = [scans[i] for i in order]
    scan_times = scan_times[order]
    ranges = np.array([np.asarray(m.ranges, dtype=np.float64) for m in scans])
    lows = np.array([m.range_min for m in scans], dtype=np.float64)[:, None]
    with np.errstate(invalid="ignore"):
        ranges[ranges < lows] = np.nan
    scan_odom = np.clip(np.searchsorted(odom_times, scan_times, side="right") - 1, 0, None)

    laser_frame = _frame(first.header.frame_id)
    offset = np.zeros(3)
    corrections = []
    for t in tfs:
        parent, child = _frame(t.header.frame_id), _frame(t.child_frame_id)
        pose = [t.transform.translation.x, t.transform.translation.y, _yaw(t.transform.rotation)]
        if (parent, child) == (base_frame, laser_frame):
            offset = np.array(pose)
        elif (parent, child) == (map_frame, odom_frame):
            corrections.append((_stamp(t.header), pose))
    poses = compose(odometry[scan_odom], offset)
    if corrections:
        corrections.sort(key=lambda c: c[0])
        c_times = np.array([c[0] for c in corrections])
        c_poses = np.array([c[1] for c in corrections])
        k = np.clip(np.searchsorted(c_times, scan_times, side="right") - 1, 0, None)
        poses = compose(c_poses[k], poses)
        corrected = f"tf {map_frame} -> {odom_frame}"
    else:
        corrected = f"odometry (no tf {map_frame} -> {odom_frame} in the bag)"
    return Recording(
        odom_times=odom_times,
        odometry=odometry,
        scan_times=scan_times,
        poses=poses,
        scan_odom=scan_odom,
        ranges=ranges,
        angles=layout[0] + layout[1] * np.arange(n),
        max_range=float(first.range_max) if max_range is None else max_range,
        source={
            "format": "rosbag",
            "path": where,
            "scan_topic": scan_topic,
            "odom_topic": odom_topic,
            "frames": {
                "map": map_frame,
                "odom": odom_frame,
                "base": base_frame,
                "laser": laser_frame,
            },
            "corrected": corrected,
            "scans": len(scans),
            "odometry_readings": len(odometry),
        },
    )
