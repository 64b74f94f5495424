"""ROS 1 and ROS 2 bags (topo_slam.robot.rosbag) against the CARMEN reading of the same drive.

The bags are written here with the rosbags library itself, from the first scans of the
Freiburg 101 log (../shared/logs), as a ROS robot would record them: raw odometry on
/odom, the scans on /scan in the laser's frame, a static base -> laser transform, and a
SLAM node's correction map -> odom on /tf after every scan. Reading them back must give
the CARMEN reader's recording: the same raw odometry, the same corrected laser poses (so
the composition order of the transforms is right), the same beams.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from topo_slam import logs  # noqa: E402
from topo_slam.robot import carmen, pipeline, rosbag  # noqa: E402
from topo_slam.robot.recording import between, compose  # noqa: E402

# The real logs: ../shared/logs beside the repository, or $TOPO_SLAM_LOGS.
LOGS = Path(
    os.environ.get("TOPO_SLAM_LOGS") or Path(__file__).resolve().parents[2] / "shared" / "logs"
)
FR101 = LOGS / "freiburg-101-corrected.log.gz"
LASER_OFFSET = np.array([0.12, -0.03, 0.05])  # base -> laser, a made-up mount

needs_logs = pytest.mark.skipif(
    not FR101.exists(), reason=f"{LOGS} not present (set TOPO_SLAM_LOGS)"
)


def _inverse(p):
    return between(p, np.zeros(3))


def _quaternion(store, yaw):
    return store.types["geometry_msgs/msg/Quaternion"](
        x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
    )


def write_bag(rec, path: Path, version: int) -> None:
    """``rec`` as a ROS ``version`` bag, times made up (CARMEN's jitter backwards)."""
    if version == 1:
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        # Noetic's store lacks tf2_msgs; its definition is one line.
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
        serialize = store.serialize_ros1
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import Writer

        store = get_typestore(Stores.ROS2_HUMBLE)
        serialize = store.serialize_cdr
        writer = Writer(path, version=9)
    t = store.types
    odom_t = 0.05 * np.arange(len(rec.odometry)) + 1.0
    scan_t = odom_t[rec.scan_odom] + 0.01

    def header(stamp, frame):
        sec = int(stamp)
        kw = {"seq": 0} if version == 1 else {}
        time = t["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((stamp - sec) * 1e9)))
        return t["std_msgs/msg/Header"](stamp=time, frame_id=frame, **kw)

    def vec(x, y):
        return t["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.0)

    def transform(stamp, parent, child, pose):
        return t["geometry_msgs/msg/TransformStamped"](
            header=header(stamp, parent),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=vec(pose[0], pose[1]), rotation=_quaternion(store, pose[2])
            ),
        )

    events = []
    for i, (stamp, p) in enumerate(zip(odom_t, rec.odometry)):
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=0.0),
            orientation=_quaternion(store, p[2]),
        )
        msg = t["nav_msgs/msg/Odometry"](
            header=header(stamp, "odom"),
            child_frame_id="base_link",
            pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=vec(0, 0), angular=vec(0, 0)),
                covariance=np.zeros(36),
            ),
        )
        events.append((stamp, i, "/odom", msg))
    step = float(rec.angles[1] - rec.angles[0])
    for k, stamp in enumerate(scan_t):
        msg = t["sensor_msgs/msg/LaserScan"](
            header=header(stamp, "laser"),
            angle_min=float(rec.angles[0]),
            angle_max=float(rec.angles[-1]),
            angle_increment=step,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.0,
            range_max=float(rec.max_range),
            ranges=rec.ranges[k].astype(np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )
        events.append((stamp, 1, "/scan", msg))
        # The correction that makes map -> odom (+) odom (+) base -> laser the scan's pose.
        fix = compose(
            compose(rec.poses[k], _inverse(LASER_OFFSET)), _inverse(rec.odometry[rec.scan_odom[k]])
        )
        tf = t["tf2_msgs/msg/TFMessage"](transforms=[transform(stamp, "map", "odom", fix)])
        events.append((stamp, 2, "/tf", tf))
    static = t["tf2_msgs/msg/TFMessage"](
        transforms=[transform(0.5, "base_link", "laser", LASER_OFFSET)]
    )
    events.append((0.5, 0, "/tf_static", static))
    types = {
        "/odom": "nav_msgs/msg/Odometry",
        "/scan": "sensor_msgs/msg/LaserScan",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
    }
    with writer:
        conns = {
            topic: writer.add_connection(topic, ty, typestore=store) for topic, ty in types.items()
        }
        for stamp, _, topic, msg in sorted(events, key=lambda e: (e[0], e[1])):
            writer.write(conns[topic], int(round(stamp * 1e9)), serialize(msg, types[topic]))


@pytest.fixture(scope="module")
def drive():
    return carmen.read_carmen(FR101).crop(40)


@needs_logs
@pytest.mark.parametrize("version", [1, 2])
def test_bag_reads_back_as_the_carmen_log(drive, tmp_path, version):
    path = tmp_path / ("drive.bag" if version == 1 else "drive")
    write_bag(drive, path, version)
    rec = rosbag.read_bag(path)
    assert rec.source["corrected"] == "tf map -> odom"
    assert len(rec) == len(drive) == 40
    np.testing.assert_array_equal(rec.scan_odom, drive.scan_odom)
    np.testing.assert_allclose(rec.odometry[:, :2], drive.odometry[:, :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(rec.odometry[:, 2] - drive.odometry[:, 2]), 1.0, atol=1e-12)
    np.testing.assert_allclose(rec.poses[:, :2], drive.poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(rec.poses[:, 2] - drive.poses[:, 2]), 1.0, atol=1e-12)
    np.testing.assert_allclose(rec.angles, drive.angles, atol=1e-6)
    np.testing.assert_array_equal(rec.valid(), drive.valid())
    np.testing.assert_allclose(rec.ranges[rec.valid()], drive.ranges[drive.valid()], rtol=1e-6)
    np.testing.assert_allclose(rec.trajectory()[:, :2], drive.trajectory()[:, :2], atol=1e-9)


@needs_logs
def test_bag_without_map_frame_uses_the_odometry(drive, tmp_path):
    path = tmp_path / "drive.bag"
    write_bag(drive, path, 1)
    rec = rosbag.read_bag(path, map_frame="world")
    assert rec.source["corrected"].startswith("odometry")
    want = compose(drive.odometry[drive.scan_odom], LASER_OFFSET)
    np.testing.assert_allclose(rec.poses[:, :2], want[:, :2], atol=1e-9)
    # The places are then found on the odometry itself: its revisits close by construction,
    # so the tracker is not offered the (circular) odometry term.
    summary = pipeline.process_log(
        path, tmp_path / "out", progress=False, figure=False, reader={"map_frame": "world"}
    )
    meta = logs.read_log(summary["files"]["log"]).meta
    assert meta["geometry"]["odometry_calibration"]["uncorrected"] is True
    assert meta["geometry"]["odometry_uncorrected"] is True
    assert meta["geometry"]["odometry_drift"] is None
    assert "odometry_drift" not in meta["tracker"]


@needs_logs
def test_bag_topic_errors(drive, tmp_path):
    path = tmp_path / "drive.bag"
    write_bag(drive, path, 1)
    with pytest.raises(ValueError, match="no laser scan .* on '/front'"):
        rosbag.read_bag(path, scan_topic="/front")
    with pytest.raises(FileNotFoundError):
        rosbag.read_bag(tmp_path / "missing.bag")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag at all\n")
    with pytest.raises(ValueError, match="not a readable ROS bag"):
        rosbag.read_bag(junk)
