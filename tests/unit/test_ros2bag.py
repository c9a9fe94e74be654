"""ROS 2 bags (services/tools/ros2bag.py): rmw_zenoh's data keys, and the MCAP a ROS 2 bag is, read back by
rosbags."""
from __future__ import annotations

import numpy as np
import pytest

from schemas import ros2 as R
from services.core import ros2_messages as M
from services.tools import ros2bag as B

ODOM = "nav_msgs/msg/Odometry"


def test_data_keys_are_parsed_and_anything_else_is_not():
    k = R.topic_key(3, "/robot1/odom", ODOM)
    assert B.parse_data_key(k) == (3, "/robot1/odom", ODOM, R.type_hash(ODOM))
    for bad in ("@ros2_lv/0/abc/0/0/NN/%/%/node", "qnav/r1/base/odom", "0/odom", "x/odom/nav_msgs::msg::dds_::Odometry_/"
                f"{R.type_hash(ODOM)}", f"0/add/example_interfaces::srv::dds_::AddTwoInts_Request_/{R.type_hash(ODOM)}",
                "0/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"):
        assert B.parse_data_key(bad) is None, bad


def test_a_bag_is_what_rosbags_reads_and_unknown_definitions_are_left_out(tmp_path):
    from rosbags.highlevel import AnyReader

    path = tmp_path / "b.mcap"
    w = B.Ros2BagWriter(str(path))
    gid = bytes(range(16))
    for i in range(3):
        msg = M.bool_msg(i % 2 == 1)
        assert w.add(1_000 + i, R.topic_key(0, "/bumper/left", "std_msgs/msg/Bool"), M.encode(msg, "std_msgs/msg/Bool"),
                     R.attachment(i + 1, 500 + i, gid))
    img = M.image_msg(7, "cam", np.arange(12, dtype=np.uint8).reshape(3, 4))
    assert w.add(2_000, R.topic_key(0, "/camera/image_raw", "sensor_msgs/msg/Image"),
                 M.encode(img, "sensor_msgs/msg/Image"), None)
    # a type qnav holds no definition of, another version of one, a key that is no topic: not recorded
    assert not w.add(3_000, "0/x/foo_msgs::msg::dds_::Bar_/RIHS01_" + "0" * 64, b"\0\1\0\0", None)
    assert not w.add(3_001, f"0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_{'1' * 64}", b"\0\1\0\0", None)
    assert not w.add(3_002, "qnav/r1/base/odom", b"{}", None)
    w.close()
    assert w.count == 4 and sum(w.left_out.values()) == 2
    with AnyReader([path]) as ar:
        conns = {c.topic: c.msgtype for c in ar.connections}
        assert conns == {"/bumper/left": "std_msgs/msg/Bool", "/camera/image_raw": "sensor_msgs/msg/Image"}
        got = [(c.topic, t, ar.deserialize(raw, c.msgtype)) for c, t, raw in ar.messages()]
    assert [g[2].data for g in got if g[0] == "/bumper/left"] == [False, True, False]
    assert [t for _, t, _ in got] == [1_000, 1_001, 1_002, 2_000]  # log time: the receive time
    im = got[-1][2]
    assert (im.width, im.height, im.encoding, bytes(im.data)) == (4, 3, "mono8", bytes(range(12)))
    assert B.is_ros2_bag(str(path)) and B.recorded_domain(str(path)) == 0
    # mcap-ros2-support, the MCAP project's own ros2msg parser and CDR reader (Foxglove's format), reads it too
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        dec = [(c.topic, d) for _, c, _, d in make_reader(f, decoder_factories=[DecoderFactory()])
               .iter_decoded_messages()]
    assert [d.data for t, d in dec if t == "/bumper/left"] == [False, True, False]
    assert dec[-1][1].encoding == "mono8" and bytes(dec[-1][1].data) == bytes(range(12))
    assert [m[1:3] for m in B.read_bag(str(path), {"/camera/image_raw"})] == [("/camera/image_raw",
                                                                              "sensor_msgs/msg/Image")]


def test_qnavs_own_recordings_are_not_ros2_bags(tmp_path):
    from services.tools.recorder import McapLog

    p = tmp_path / "q.mcap"
    log = McapLog(str(p))
    log.add(1, "qnav/r1/base/odom", b"{}", None)
    log.close()
    assert not B.is_ros2_bag(str(p))
    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert not B.is_ros2_bag(str(tmp_path / "junk.mcap"))


@pytest.mark.parametrize("typ", sorted(set(R.ROS_TYPES)))
def test_every_type_the_bridge_speaks_has_a_ros2msg_schema(typ):
    text = B.msgdef(typ)
    assert text and "MSG: " not in text.split("=" * 80)[0]


def test_a_presets_topics_and_the_writers_filter(tmp_path):
    dom, sensors = B.preset_topics("turtlebot4", sensors_only=True)
    assert dom == 0 and sensors == {"/odom", "/oakd/rgb/preview/image_raw", "/oakd/rgb/preview/camera_info",
                                    "/hazard_detection"}
    assert {"/cmd_vel", "/clock"} <= B.preset_topics("turtlebot4")[1]
    w = B.Ros2BagWriter(str(tmp_path / "f.mcap"), topics={"/odom"})
    bool_msg = M.encode(M.bool_msg(True), "std_msgs/msg/Bool")
    assert not w.add(1, R.topic_key(0, "/bumper", "std_msgs/msg/Bool"), bool_msg, None)
    w.close()
    assert w.count == 0 and not w.left_out  # filtered out is not left out
