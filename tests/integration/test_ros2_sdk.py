"""The ROS 2 bridge checked by a ROS 2 client that is not ours: zenoh-ros2-sdk (PyPI, 0.1.8), a pure-Python
rmw_zenoh client its authors test against ROS 2 Jazzy.  Its message definitions are given here, as .msg files
in the directory its registry reads first (it would clone the ROS interface repositories otherwise, and there
is no network at test time); it computes the type hashes from them itself.  They go through the registry, not
the publishers' ``msg_definition=``: the SDK registers an inline definition alone, without the types nested in
it, so that a Twist (two Vector3) does not deserialize (KeyError 'geometry_msgs/msg/Vector3', 0.1.8)."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from schemas import keys
from schemas import label as L
from schemas.messages import Odometry, Sightings
from services.launch.supervisor import Supervisor, qnav_cmd
from services.runtime.bus import ZenohBus
from sim.camera import Camera, Landmark
from tests.support.wait import wait_until
from tests.support.zenoh import Alive

sdk = pytest.importorskip("zenoh_ros2_sdk")

# the ROS 2 Jazzy definitions (common_interfaces, rcl_interfaces), comments left out
MSGS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/msg/Bool": "bool data\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation\n",
    "geometry_msgs/msg/PoseWithCovariance": "Pose pose\nfloat64[36] covariance\n",
    "geometry_msgs/msg/Twist": "Vector3  linear\nVector3  angular\n",
    "geometry_msgs/msg/TwistWithCovariance": "Twist twist\nfloat64[36] covariance\n",
    "nav_msgs/msg/Odometry": "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
                             "geometry_msgs/TwistWithCovariance twist\n",
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
                             "uint8 is_bigendian\nuint32 step\nuint8[] data\n",
}


@pytest.fixture
def sdk_registry(tmp_path):
    """The SDK's global message registry, reading the definitions above."""
    from zenoh_ros2_sdk.message_registry import get_registry

    d = tmp_path / "msgs"
    for name, text in MSGS.items():
        f = d / f"{name}.msg"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    reg = get_registry(str(d))
    old = reg.messages_dir
    reg.messages_dir = d
    yield reg
    reg.messages_dir = old


def stamp(T, ns: int):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id="odom")


def test_zenoh_ros2_sdk_lists_decodes_and_drives_the_bridge(tmp_path, sdk_registry):
    from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, ZenohSession, get_topic_names_and_types

    sup = Supervisor(log_dir=str(tmp_path))
    bus = zs = None
    pubs = []
    try:
        qnav_ep = sup.start_router(name="router")
        ros_ep = sup.start_router(name="ros2_router")
        host, port = ros_ep.removeprefix("tcp/").rsplit(":", 1)
        bus = ZenohBus(connect=[qnav_ep])
        alive = Alive(bus)
        lock = threading.Lock()
        odoms: list[Odometry] = []
        sightings: list[Sightings] = []
        bus.subscribe(keys.key("r1", "base", "odom"),
                      lambda k, p, a: odoms.append(Odometry.model_validate_json(p)))
        bus.subscribe(keys.key("r1", "vision", "sightings"),
                      lambda k, p, a: sightings.append(Sightings.model_validate_json(p)))
        sup.start("vision", qnav_cmd("service", "vision", "--connect", qnav_ep))
        sup.start("bridge", qnav_cmd("bridge", "--preset", "generic_pan_tilt", "--connect", qnav_ep,
                                     "--ros-connect", ros_ep))
        alive.wait_up("vision", timeout=60)

        zs = ZenohSession.get_instance(host, int(port))
        twists = []
        # its subscriber of the bridge's cmd_vel: the dead-man's zero Twists, decoded by the SDK
        pubs.append(ROS2Subscriber("/cmd_vel", "geometry_msgs/msg/Twist", lambda m: twists.append(m),
                                   node_name="sdk_robot",
                                   router_ip=host, router_port=int(port)))

        # `zenoh-ros2 topic list -t`: the bridge's topics with their ROS types
        want = {"/cmd_vel": ["geometry_msgs/msg/Twist"],
                "/head_controller/joint_trajectory": ["trajectory_msgs/msg/JointTrajectory"],
                "/odom": ["nav_msgs/msg/Odometry"], "/camera/image_raw": ["sensor_msgs/msg/Image"],
                "/camera/camera_info": ["sensor_msgs/msg/CameraInfo"],
                "/joint_states": ["sensor_msgs/msg/JointState"], "/bumper/front_left": ["std_msgs/msg/Bool"]}

        def listed():
            return dict(get_topic_names_and_types(router_ip=host, router_port=int(port), timeout=1.0))
        wait_until(lambda: all(listed().get(t) == v for t, v in want.items()), 60, "the bridge's topics in the "
                   "SDK's topic list")
        wait_until(lambda: len(twists) >= 5, 30, "the bridge's cmd_vel through the SDK's subscriber")
        assert all((t.linear.x, t.linear.y, t.angular.z) == (0.0, 0.0, 0.0) for t in twists)

        # its publishers: odometry, and a bgr8 image of a landmark 2 m ahead
        odom_pub = ROS2Publisher("/odom", "nav_msgs/msg/Odometry",
                                 node_name="sdk_robot", router_ip=host, router_port=int(port))
        img_pub = ROS2Publisher("/camera/image_raw", "sensor_msgs/msg/Image",
                                node_name="sdk_robot",
                                router_ip=host, router_port=int(port))
        pubs += [odom_pub, img_pub]
        T = zs.store.types
        # the SDK computed the type hashes from the definitions above: they are rmw_zenoh's (the bridge's keys)
        from schemas import ros2 as R
        assert odom_pub.type_hash == R.type_hash("nav_msgs/msg/Odometry")
        assert img_pub.type_hash == R.type_hash("sensor_msgs/msg/Image")

        def odom(i: int, x: float, yaw: float):
            q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
            odom_pub.publish(
                header=stamp(T, i * 50_000_000), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0),
                                                     orientation=q), covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                                                       angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)))

        gray = Camera().render(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, 0.0, [Landmark(5, 2.0, 0.0)], [],
                               np.random.default_rng(0))
        bgr = np.repeat(gray[:, :, None], 3, axis=2)
        h, w = gray.shape

        def sent_enough() -> bool:
            with lock:
                if len(odoms) >= 2 and any(s.sightings for s in sightings):
                    return True
            send.i += 1
            odom(send.i, 0.05 * send.i, 0.02 * send.i)
            img_pub.publish(header=stamp(T, send.i * 50_000_000), height=h, width=w, encoding="bgr8",
                            is_bigendian=0, step=3 * w, data=bgr.reshape(-1))
            return False
        send = threading.local()
        send.i = 0
        wait_until(sent_enough, 60, "qnav odometry and Vision's sightings from the SDK's odometry and image")
        last = odoms[-1]
        core = lambda f: (f.lo[-1] + f.hi[-1]) / 2  # noqa: E731 - the fuzzy number's core
        assert core(last.dyaw) == pytest.approx(0.02, abs=1e-9)   # the believed heading turns with the robot's
        assert math.hypot(core(last.dx), core(last.dy)) == pytest.approx(0.05, abs=1e-9)
        seen = [s for f in sightings for s in f.sightings]
        assert {s.code for s in seen} == {5}
        d = core(seen[-1].distance)
        assert d == pytest.approx(2.0, rel=0.1)
    finally:
        for p in pubs:
            p.close()
        if zs is not None:
            zs.close()
        if bus is not None:
            bus.close()
        sup.stop_all()
