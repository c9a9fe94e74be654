"""The ROS 2 bridge as a process, checked by a ROS 2 client that is not ours: raw Zenoh and rosbags' CDR,
with rmw_zenoh's key, token and attachment layouts written out here from its design document (none of
schemas/ros2.py is used to read what the bridge says); and one whole trial through the ROS 2 boundary."""
from __future__ import annotations

import json
import subprocess
import struct
import time

import numpy as np
import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from tests.support.paths import CLASS1, ROOT
from tests.support.wait import wait_until

TS = get_typestore(Stores.ROS2_JAZZY)
TWIST_HASH = TS.hash_rihs01("geometry_msgs/msg/Twist")


def session(ep: str):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def ros_key(topic: str, typ: str) -> str:
    pkg, kind, name = typ.split("/")
    return f"0/{topic}/{pkg}::{kind}::dds_::{name}_/{TS.hash_rihs01(typ)}"


def attachment(seq: int) -> bytes:
    return struct.pack("<qqB", seq, time.time_ns(), 16) + bytes(range(16))


def test_a_foreign_ros2_client_sees_and_drives_the_bridge(tmp_path):
    sup = Supervisor(log_dir=str(tmp_path))
    ros = qnav = None
    try:
        qnav_ep = sup.start_router(name="router")
        ros_ep = sup.start_router(name="ros2_router")
        ros, qnav = session(ros_ep), session(qnav_ep)
        twists, tokens, frames, odoms = [], set(), [], []
        ros.declare_subscriber(f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}",
                               lambda s: twists.append((TS.deserialize_cdr(s.payload.to_bytes(),
                                                                           "geometry_msgs/msg/Twist"),
                                                        s.attachment.to_bytes())))
        ros.liveliness().declare_subscriber("@ros2_lv/0/**", lambda s: tokens.add(str(s.key_expr)), history=True)
        qnav.declare_subscriber("qnav/r1/base/frame", lambda s: frames.append(s.payload.to_bytes()))
        qnav.declare_subscriber("qnav/r1/base/odom", lambda s: odoms.append(json.loads(s.payload.to_bytes())))
        # a robot's cmd_vel subscriber, announced as rmw_zenoh does, so the bridge finds the robot
        ros.liveliness().declare_token("@ros2_lv/0/0123456789abcdef0123456789abcdef/0/0/NN/%/%/robot")
        ros.liveliness().declare_token(
            f"@ros2_lv/0/0123456789abcdef0123456789abcdef/0/1/MS/%/%/robot/%cmd_vel/"
            f"geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}/::,10:,:,:,,")
        sup.start("bridge", qnav_cmd("bridge", "--preset", "generic_pan_tilt", "--connect", qnav_ep, "--ros-connect",
                                     ros_ep))
        # `ros2 node list` / `ros2 topic list -t`: the node and its topics with their ROS types
        def graph():
            nodes, topics = set(), set()
            for k in tokens:
                p = k.split("/")
                if p[5] == "NN":
                    nodes.add(p[8])
                elif p[5] in ("MP", "MS"):
                    topics.add((p[9].replace("%", "/"), p[10], p[5]))
            return nodes, topics
        wait_until(lambda: "qnav_bridge" in graph()[0], 30, "the bridge's node token")
        want = {("/cmd_vel", "geometry_msgs::msg::dds_::Twist_", "MP"),
                ("/head_controller/joint_trajectory", "trajectory_msgs::msg::dds_::JointTrajectory_", "MP"),
                ("/odom", "nav_msgs::msg::dds_::Odometry_", "MS"),
                ("/camera/image_raw", "sensor_msgs::msg::dds_::Image_", "MS"),
                ("/joint_states", "sensor_msgs::msg::dds_::JointState_", "MS"),
                ("/bumper/front_left", "std_msgs::msg::dds_::Bool_", "MS")}
        wait_until(lambda: want <= graph()[1], 30, "the bridge's topic tokens")
        # its cmd_vel: the dead-man's zero Twists, 20 a second, each with rmw_zenoh's attachment
        wait_until(lambda: len(twists) >= 5, 30, "the bridge's cmd_vel")
        msg, att = twists[-1]
        assert (msg.linear.x, msg.angular.z) == (0.0, 0.0)
        seqs = [struct.unpack_from("<q", a)[0] for _, a in twists]
        assert len(att) == 33 and att[16] == 16 and seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        # odometry and an image from the foreign robot reach qnav as fuzzy odometry and a frame
        odom_pub = ros.declare_publisher(ros_key("odom", "nav_msgs/msg/Odometry"))
        img_pub = ros.declare_publisher(ros_key("camera/image_raw", "sensor_msgs/msg/Image"))
        T = TS.types
        for i, x in enumerate((0.0, 0.1, 0.2)):
            odom = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=i, nanosec=0),
                                                frame_id="odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
                                                     orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0,
                                                                                                   w=1.0)),
                    covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)))
            odom_pub.put(bytes(TS.serialize_cdr(odom, "nav_msgs/msg/Odometry")), attachment=attachment(i + 1))
        img = T["sensor_msgs/msg/Image"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=3, nanosec=0), frame_id="cam"),
            height=480, width=640, encoding="bgr8", is_bigendian=0, step=1920,
            data=np.full(480 * 1920, 200, np.uint8))
        img_pub.put(bytes(TS.serialize_cdr(img, "sensor_msgs/msg/Image")), attachment=attachment(1))
        wait_until(lambda: len(odoms) >= 2, 30, "qnav odometry from the robot's")
        dx = odoms[-1]["dx"]
        assert (dx["lo"][-1] + dx["hi"][-1]) / 2 == pytest.approx(0.1)
        wait_until(lambda: frames, 30, "a qnav frame from the robot's image")
        assert len(frames[-1]) == 640 * 480 and set(frames[-1]) == {200}
        # a robot publishing a topic the bridge reads with another version of its type: the bridge says so
        ros.liveliness().declare_token(
            "@ros2_lv/0/0123456789abcdef0123456789abcdef/0/2/MP/%/%/robot/%odom/"
            f"nav_msgs::msg::dds_::Odometry_/RIHS01_{'0' * 64}/::,10:,:,:,,")
        log = tmp_path / "bridge.log"
        wait_until(lambda: "another version of the message definition" in log.read_text(), 30,
                   "the bridge's warning of a type hash it does not share")
    finally:
        for s in (ros, qnav):
            if s is not None:
                s.close()
        sup.stop_all()


@pytest.mark.timeout(300)
@pytest.mark.parametrize("scenario", ["class1_single", "class3_landmarks"])
def test_a_trial_through_ros2_in_lockstep_is_the_in_process_trial(tmp_path, scenario):
    from services.launch.ros2sim import run_ros2_trial
    from services.launch.trial import run_trial

    path = f"sim/scenarios/{scenario}.yaml"
    if scenario == "class1_single":  # qnav run --ros2, the command line's way to it
        run = subprocess.run(qnav_cmd("run", path, "--ros2", "--max-time", "90", "--json", "--out", str(tmp_path)),
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr[-2000:]
        rec = json.loads(run.stdout.strip().splitlines()[-1])
        tmp_path = tmp_path / "logs"
    else:
        rec = run_ros2_trial(path, clock="lockstep", max_time=90, log_dir=str(tmp_path), timeout=300)
    assert rec["mode"] == "ros2-lockstep" and rec["reached"], rec
    assert rec["ros2"]["ros_rejects"] == {} and rec["ros2"]["frames"] > 0
    inproc = run_trial(path, 0, 0, max_time=90)
    assert (rec["trajectory_sha256"], rec["sim_time_s"]) == (inproc["trajectory_sha256"], inproc["sim_time_s"])
    assert "from the robot within" not in (tmp_path / "bridge.log").read_text()  # no step went without its sensors


@pytest.mark.timeout(300)
def test_qnav_up_ros2_the_simulator_as_a_ros2_robot_in_real_time():
    """qnav up --ros2: the ROS 2 graph on its own router (qnav's port + 1), where a ROS 2 tool finds the
    simulated robot's node and the bridge's; the robot reaches the target in real time."""
    port = free_port()
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--ros2", "--once", "--port", str(port), "--max-time", "90"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    ros = None
    try:
        wait_port(port + 1, timeout=60)
        ros = session(f"tcp/127.0.0.1:{port + 1}")
        nodes: set[str] = set()

        def on_token(sample) -> None:  # `ros2 node list`: the NN tokens' node names
            p = str(sample.key_expr).split("/")
            if p[5] == "NN":
                nodes.add(p[8])

        ros.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)
        wait_until(lambda: {"qnav_bridge", "qnav_sim_robot"} <= nodes, 60, "the robot's and the bridge's nodes")
        out, err = proc.communicate(timeout=240)
        assert proc.returncode == 0 and "class1_single start 0: reached the target" in out, err[-2000:]
    finally:
        if ros is not None:
            ros.close()
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
