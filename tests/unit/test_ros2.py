"""The ROS 2 contract (rmw_zenoh 0.2.5's names and bytes), every ROS message conversion, the robot presets
and the bridge's plain class with a port made of lists (no transport)."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from schemas import ros2 as R
from services.core import ros2_messages as M
from services.runtime.rmw_zenoh import PresetError, load_preset
from services.runtime.testing import Harness
from services.ros2_bridge.runtime import PRESETS_DIR, get_preset
from services.ros2_bridge.service import Ros2Bridge

# rmw_zenoh's docs/design.md: the demo talker's String publisher and its topic key
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_type_hash_and_key_follow_rmw_zenoh_design_examples():
    assert R.type_hash("std_msgs/msg/String") == STRING_HASH
    assert R.topic_key(0, "/chatter", "std_msgs/msg/String") == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert R.topic_key(0, "/robot1/chatter", "std_msgs/msg/String").startswith("0/robot1/chatter/")
    tok = R.entity_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "talker", "/chatter",
                         "std_msgs/msg/String", R.Qos(depth=7))
    assert tok == ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                   f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
    assert R.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert R.SENSOR_DATA.keyexpr() == "2::,5:,:,:,,"
    assert R.Qos().keyexpr() == "::,:,:,:,,"  # every field at rmw_zenoh's default is empty


def test_parse_token_round_trip_and_refusals():
    tok = R.entity_token(0, "abc", 0, 3, "MS", "qnav_bridge", "/robot1/odom", "nav_msgs/msg/Odometry", R.RELIABLE,
                         namespace="/robot1")
    e = R.parse_token(tok)
    assert (e.kind, e.node, e.namespace, e.topic, e.ros_type) == ("MS", "qnav_bridge", "/robot1", "/robot1/odom",
                                                                  "nav_msgs/msg/Odometry")
    assert R.parse_token(R.node_token(0, "abc", 0, "n")).kind == "NN"
    for bad in ("qnav/r1/alive/base", "@ros2_lv/x/abc/0/0/NN/%/%/n", "@ros2_lv/0/abc/0/1/MP/%/%/n/%t/bad/h/q"):
        assert R.parse_token(bad) is None


def test_attachment_layout_is_rmw_zenohs():
    gid = R.gid("@ros2_lv/0/abc/0/1/MP/%/%/n/%t/std_msgs::msg::dds_::String_/h/::,:,:,:,,")
    assert len(gid) == 16 and gid != R.gid("another token")
    att = R.attachment(7, 1_700_000_000_123_456_789, gid)
    # design.md: int64 LE sequence number, int64 LE ns timestamp, one length byte (16), the GID
    assert struct.unpack("<qq", att[:16]) == (7, 1_700_000_000_123_456_789) and att[16] == 16 and att[17:] == gid
    assert R.parse_attachment(att) == (7, 1_700_000_000_123_456_789, gid)
    assert R.parse_attachment(att[:-1]) is None and R.parse_attachment(None) is None


def rt(msg, ros_type):
    return M.decode(M.encode(msg, ros_type), ros_type)


def test_odometry_and_velocity_conversions():
    m = rt(M.odometry_msg(12_345_000_000, "odom", "base_link", (1.5, -2.0, 3.0), (0.3, 0.0, -0.2), (0.01, 0.02, 0.03)),
           "nav_msgs/msg/Odometry")
    stamp, pose = M.pose_from_odometry(m)
    assert stamp == 12_345_000_000 and pose == pytest.approx((1.5, -2.0, 3.0), abs=1e-12)
    assert M.twist_sd_from_odometry(m) == pytest.approx((0.01, 0.02, 0.03))
    assert M.twist_sd_from_odometry(rt(M.odometry_msg(0, "o", "b", (0, 0, 0), (0, 0, 0)), "nav_msgs/msg/Odometry")) \
        is None
    p0, motion = (2.0, 1.0, 3.1), (0.05, -0.01, 0.2)  # crosses +-pi
    assert M.relative_motion(p0, M.compose(p0, motion)) == pytest.approx(motion, abs=1e-12)
    for t in ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"):
        assert M.velocity_from_msg(rt(M.velocity_msg(t, 5, "base_link", 0.25, -0.5), t)) == (0.25, -0.5)


def test_image_conversions():
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    assert (M.mono8_from_image(rt(M.image_msg(1, "cam", gray), "sensor_msgs/msg/Image")) == gray).all()
    rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    I = M.T("sensor_msgs/msg/Image")
    for enc, arr in (("rgb8", rgb), ("bgr8", rgb[..., ::-1])):
        msg = I(header=M.header(0, "c"), height=4, width=5, encoding=enc, is_bigendian=0, step=16,
                data=np.concatenate([np.concatenate([row.reshape(-1), [0]]) for row in arr]).astype(np.uint8))
        want = np.rint(0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]).astype(np.uint8)
        assert (M.mono8_from_image(msg) == want).all()  # with a padded step
    bad = I(header=M.header(0, "c"), height=4, width=5, encoding="32FC1", is_bigendian=0, step=20,
            data=np.zeros(80, np.uint8))
    with pytest.raises(ValueError, match="encoding"):
        M.mono8_from_image(bad)
    short = I(header=M.header(0, "c"), height=40, width=50, encoding="mono8", is_bigendian=0, step=50,
              data=np.zeros(10, np.uint8))
    with pytest.raises(ValueError, match="bytes"):
        M.mono8_from_image(short)
    smooth = np.tile(np.arange(64, dtype=np.uint8) * 3, (48, 1))
    back = M.mono8_from_compressed(rt(M.compressed_image_msg(1, "cam", smooth), "sensor_msgs/msg/CompressedImage"),
                                   10 ** 6)
    assert back.shape == smooth.shape and np.abs(back.astype(int) - smooth).max() <= 8
    with pytest.raises(ValueError):
        M.mono8_from_compressed(M.T("sensor_msgs/msg/CompressedImage")(header=M.header(0, "c"), format="jpeg",
                                                                       data=np.zeros(10, np.uint8)), 10 ** 6)
    ci = rt(M.camera_info_msg(0, "cam", 640, 480, 772.5, 770.0, 320.5, 240.5), "sensor_msgs/msg/CameraInfo")
    assert M.intrinsics_from_camera_info(ci) == (640, 480, 772.5, 770.0, 320.5, 240.5)
    assert M.hfov(640, M.focal(640, math.radians(45))) == pytest.approx(math.radians(45))


def test_head_and_bumper_conversions():
    for t in ("trajectory_msgs/msg/JointTrajectory", "std_msgs/msg/Float64MultiArray"):
        assert M.pan_tilt_from_command(rt(M.head_command_msg(t, 0, ("pan", "tilt"), 0.5, -0.25), t),
                                       ("pan", "tilt")) == (0.5, -0.25)
    js = rt(M.joint_state_msg(0, ["wheel", "pan", "tilt"], [9.0, 0.1, float("nan")]), "sensor_msgs/msg/JointState")
    assert M.joints_from_state(js, ("pan", "tilt")) == {"pan": 0.1}
    hv = rt(M.hazard_vector_msg(0, "base_link", ["bump_front_left", "bump_right"]),
            "irobot_create_msgs/msg/HazardDetectionVector")
    assert M.bump_frames_from_hazards(hv) == ["bump_front_left", "bump_right"]
    assert R.type_hash("irobot_create_msgs/msg/HazardDetectionVector").startswith("RIHS01_")


def test_shipped_presets_are_valid_and_bad_ones_are_refused(tmp_path):
    names = sorted(p.stem for p in PRESETS_DIR.glob("*.yaml"))
    assert {"turtlebot4", "generic_pan_tilt"} <= set(names)
    for n in names:
        p = get_preset(n)
        assert all(t for t in p.topics().values())
    assert get_preset("turtlebot4").head is None
    bad = tmp_path / "bad.yaml"
    for text, want in (("name: x\n", "bumpers"),
                       ("name: x\nbumpers: {type: std_msgs/msg/Bool, zones: {}}\n", "zone"),
                       ("name: x\ncmd_vel: {max_v: -1}\nbumpers: {type: std_msgs/msg/Bool, zones: "
                        "{b: {side: front, x: 0.2, y: 0}}}\n", "cmd_vel.max_v"),
                       ("name: x\nnamespace: 'a b'\nbumpers: {type: std_msgs/msg/Bool, zones: "
                        "{b: {side: front, x: 0.2, y: 0}}}\n", "namespace"),
                       ("a: &x [1]\nb: *x\n", "alias"), ("- 1\n", "mapping")):
        bad.write_text(text)
        with pytest.raises(PresetError, match=want):
            load_preset(str(bad))
    with pytest.raises(PresetError, match="shipped"):
        get_preset("no_such_robot")


class ListPort:
    """The bridge's ROS side as lists: what it sends, and what a test hands it."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, object]] = []
        self.inbox: list[tuple[str, object]] = []
        self.clock_ns = -1
        self.got: dict[str, int] = {}
        self.needs: list[dict[str, int]] = []

    def send(self, role, msg):
        self.sent.append((role, msg))

    def take(self):
        out, self.inbox = self.inbox, []
        return out

    def wait_step(self, ns, need, timeout):
        self.needs.append(need)
        return (["/clock"] if self.clock_ns < ns else []) + [r for r, n in need.items() if self.got.get(r, 0) < n]


def bridge(preset="generic_pan_tilt", **kw):
    port = ListPort()
    h = Harness(Ros2Bridge(get_preset(preset), port, **kw))
    return h, port


def msg(model, sender, **fields):
    return model(stamp=0.0, sender=sender, seq=0, **fields)


def velocities(port):
    return [M.velocity_from_msg(m) for r, m in port.sent if r == "cmd_vel"]


def test_bridge_deadman_limits_and_stop():
    from schemas.messages import MotionCommand

    h, port = bridge("turtlebot4")
    h.deliver("pilot/cmd_vel", "pilot", msg(MotionCommand, "pilot", v=0.4, w=-2.5))
    h.tick()
    assert velocities(port)[-1] == (0.3, -1.9)  # the preset's limits
    h.advance(0.3)
    h.tick()
    assert velocities(port)[-1] == (0.3, -1.9)
    h.advance(0.05)
    h.tick()
    assert velocities(port)[-1] == (0.0, 0.0)  # no decision for 0.3 s: zero
    h.service.stop(h.ctx)
    assert velocities(port)[-1] == (0.0, 0.0)


def test_bridge_turns_ros_messages_into_qnav_ones():
    from schemas.messages import CameraCommand

    h, port = bridge()
    k = 3.5
    port.inbox = [("odom", M.odometry_msg(0, "odom", "base_link", (1.0, 1.0, 0.5), (0, 0, 0))),
                  ("joint_states", M.joint_state_msg(0, ["pan_joint", "tilt_joint"], [0.3, -0.1]))]
    h.tick()
    assert not h.messages("odom")  # the first pose is the reference
    assert h.last("camera_state").pan == 0.3
    p1 = M.compose((1.0, 1.0, 0.5), (0.02, 0.001, 0.05))
    img = np.full((480, 640), 77, np.uint8)
    port.inbox = [("camera", M.image_msg(50_000_000, "cam", img)),  # before its joints and intrinsics: sorted
                  ("camera_info", M.camera_info_msg(50_000_000, "cam", 640, 480, 800.0, 800.0, 319.5, 239.5)),
                  ("odom", M.odometry_msg(50_000_000, "odom", "base_link", p1, (0.4, 0.02, 1.0),
                                          (0.01 / k, 0.01 / k, 0.02 / k))),
                  ("joint_states", M.joint_state_msg(50_000_000, ["pan_joint", "tilt_joint"], [0.4, 0.0])),
                  ("bumper:bumper/front_left", M.bool_msg(True)), ("bumper:bumper/rear_right", M.bool_msg(False))]
    h.advance(0.05)
    h.tick()
    o = h.last("odom")
    assert o.dt == pytest.approx(0.05)
    mid = lambda f: (f.lo[-1] + f.hi[-1]) / 2  # noqa: E731
    assert (mid(o.dx), mid(o.dy), mid(o.dyaw)) == pytest.approx((0.02, 0.001, 0.05), abs=1e-9)
    assert (o.dx.hi[0] - o.dx.lo[0]) / 2 == pytest.approx(0.01 * 0.05)  # k_sigma sd x the interval
    f = h.last("frame")
    assert (f.width, f.height, f.pan) == (640, 480, 0.4) and f.hfov == pytest.approx(2 * math.atan(320 / 800))
    assert [p.payload for p in h.published if p.topic == "frame"][-1] == img.tobytes()
    b = h.messages("bumper")
    assert [(x.side, x.x, x.y) for x in b] == [("front", 0.25, 0.15)]
    h.deliver("vision/camera_cmd", "vision", msg(CameraCommand, "vision", pan=3.0, tilt=0.2))
    role, cmd = port.sent[-1]
    assert role == "head_cmd" and M.pan_tilt_from_command(cmd, ("pan_joint", "tilt_joint")) == \
        pytest.approx((math.radians(150), 0.2))


def test_bridge_drops_and_counts_bad_ros_messages():
    h, port = bridge()
    I = M.T("sensor_msgs/msg/Image")
    port.inbox = [("camera", I(header=M.header(0, "c"), height=2, width=2, encoding="yuv422", is_bigendian=0,
                               step=4, data=np.zeros(8, np.uint8))),
                  ("odom", M.odometry_msg(0, "odom", "base_link", (float("nan"), 0.0, 0.0), (0, 0, 0))),
                  ("camera", I(header=M.header(0, "c"), height=5000, width=5000, encoding="mono8", is_bigendian=0,
                               step=5000, data=np.zeros(1, np.uint8)))]
    h.tick()
    assert h.service.counts["ros_rejects"] == 3 and not h.messages("frame") and not h.messages("odom")
    assert [r.reason for r in h.rejects] == ["bad_ros_message"] * 3


def test_bridge_lockstep_waits_for_every_stream_of_the_step():
    h, port = bridge(lockstep=True)
    every = ["odom", "joint_states"] + [f"bumper:bumper/{z}" for z in
                                        ("front_left", "front_center", "front_right", "rear_left", "rear_right")]
    # the robot's step 0: its clock, one sample of each every-step stream, the first frame and its info
    port.clock_ns = 0
    port.got = {**{r: 1 for r in every}, "camera": 1, "camera_info": 1}
    img = np.full((480, 640), 9, np.uint8)
    port.inbox = [("camera", M.image_msg(0, "cam", img)),
                  ("camera_info", M.camera_info_msg(0, "cam", 640, 480, 500.0, 510.0, 320.0, 241.0)),
                  ("odom", M.odometry_msg(0, "odom", "base_link", (0.0, 0.0, 0.0), (0, 0, 0))),
                  ("joint_states", M.joint_state_msg(0, ["pan_joint", "tilt_joint"], [0.2, 0.0]))]
    h.tick()
    assert h.service.counts["step_waits_missed"] == 0
    assert [r for r, _ in port.sent] == ["head_cmd", "cmd_vel"]  # one of each a step, the head's first
    assert [p.topic for p in h.published] == ["camera_state", "frame"]  # the simulated base's order
    f = h.last("frame")
    assert (f.pan, f.fx, f.fy, f.cx, f.cy) == (0.2, 500.0, 510.0, 320.0, 241.0)  # the CameraInfo's matrix
    # the camera's schedule (10 Hz on 20 Hz steps): a frame every other step, with its info
    for k in (1, 2, 3):
        port.clock_ns = k * 50_000_000
        port.got = {**{r: k + 1 for r in every}, "camera": 1 + (k + 1) // 2, "camera_info": 1 + (k + 1) // 2}
        h.advance(0.05)
        h.tick()
    assert [n["camera"] for n in port.needs] == [1, 1, 2, 2] and [n["odom"] for n in port.needs] == [1, 2, 3, 4]
    assert set(port.needs[0]) == {*every, "camera", "camera_info"}
    assert h.service.counts["step_waits_missed"] == 0
    # a step whose clock came but not its odometry: missed, named, and the bridge goes on
    h.service.p.clock_wait_s = 0.01
    port.clock_ns = 4 * 50_000_000
    port.got = {**{r: 5 for r in every}, "odom": 4, "camera": 3, "camera_info": 3}
    h.advance(0.05)
    h.tick()
    assert h.service.counts["step_waits_missed"] == 1
    port.got["odom"] = 5
    port.clock_ns = 4 * 50_000_000  # the clock still reads the last step's
    h.advance(0.05)
    h.tick()
    assert h.service.counts["step_waits_missed"] == 2


def test_bridge_lockstep_waits_for_a_hazard_vector_every_step():
    h, port = bridge("turtlebot4", lockstep=True)
    port.clock_ns = 0
    port.got = {"odom": 1, "bumpers": 1, "camera": 1, "camera_info": 1}
    h.tick()
    assert port.needs == [{"odom": 1, "bumpers": 1, "camera": 1, "camera_info": 1}]
    assert h.service.counts["step_waits_missed"] == 0 and [r for r, _ in port.sent] == ["cmd_vel"]  # no head


def test_lockstep_refuses_a_preset_whose_camera_schedule_is_not_the_simulated_cameras():
    from services.launch.ros2sim import run_ros2_sim
    from services.launch.trial import TrialError
    from services.runtime.bus import BusOptions
    from sim.scenario import load_scenario

    with pytest.raises(TrialError, match="lockstep_rate_hz is 10 but the simulated camera takes 5 frames"):
        run_ros2_sim(load_scenario("sim/scenarios/class1_single.yaml"), 0, 0, BusOptions(), ros_connect=(),
                     clock="lockstep", params={"base": {"camera_rate_hz": 5.0}})


def test_the_bridge_names_a_robot_topic_of_another_type_or_type_hash():
    from services.ros2_bridge.runtime import GraphCheck

    def token(zid, kind, topic, typ, hash_=None):  # a robot's entity, with another type hash if given
        key = R.entity_token(0, zid, 0, 3, kind, "create3", topic, typ, R.RELIABLE)
        return key if hash_ is None else key.replace(R.type_hash(typ), hash_)

    hv = "irobot_create_msgs/msg/HazardDetectionVector"
    g = GraphCheck("aa" * 16, {"/hazard_detection": hv, "/odom": "nav_msgs/msg/Odometry"},
                   {"/cmd_vel": "geometry_msgs/msg/Twist"})
    assert g.check(token("bb" * 16, "MP", "/odom", "nav_msgs/msg/Odometry")) is None  # as expected
    assert g.check(token("aa" * 16, "MP", "/odom", "std_msgs/msg/Bool")) is None  # the bridge's own
    assert g.check(token("bb" * 16, "MS", "/odom", "std_msgs/msg/Bool")) is None  # another subscriber: no matter
    other = "RIHS01_" + "0" * 64
    why = g.check(token("bb" * 16, "MP", "/hazard_detection", hv, other))
    assert "type hash RIHS01_000" in why and "another version of the message definition" in why
    assert g.check(token("bb" * 16, "MP", "/hazard_detection", hv, other)) is None  # said once
    why = g.check(token("bb" * 16, "MS", "/cmd_vel", "geometry_msgs/msg/TwistStamped"))
    assert "subscribes to /cmd_vel as geometry_msgs/msg/TwistStamped, the bridge as geometry_msgs/msg/Twist" in why
    assert g.mismatches == 2 and g.check("@ros2_lv/not/a/token") is None


def test_the_bridge_unit_runs_a_valid_qnav_bridge_command():
    import os
    import shlex

    from services.cli import build_parser
    from tests.support.deploy import env_file, expand, unit_file
    from tests.support.paths import DEPLOY

    u = unit_file(os.path.join(DEPLOY, "systemd", "qnav-bridge.service"))
    assert u["EnvironmentFile"] == ["/etc/qnav/qnav.env"]
    defaults = dict(w.split("=", 1) for w in shlex.split(u["Environment"][0]))
    env = {**defaults, **env_file(os.path.join(DEPLOY, "robot", "qnav.env"))}  # the file overrides, as in systemd
    (cmd,) = u["ExecStart"]
    argv = expand(cmd, env)
    assert argv[0] == "/opt/qnav/.venv/bin/qnav"
    a = build_parser().parse_args(argv[1:])
    assert (a.preset, a.ros_connect, a.connect, a.robot) == ("/etc/qnav/robot.yaml", ["tcp/127.0.0.1:7447"],
                                                             [env["QNAV_CONNECT"]], env["QNAV_ROBOT"])
    assert defaults["QNAV_TLS_NAME"] == "base"  # the robot driver's identity
