"""ROS 2 bags: ``qnav record --ros2`` of the simulator as a ROS 2 robot, read back by rosbags (as ros2 bag and
Foxglove read it: MCAP, ros2msg schemas, CDR), then ``qnav replay`` of it into Vision and the Map Manager
through the bridge, as a user would run them on a recording of their own robot."""
from __future__ import annotations

import json
import signal
import subprocess

import pytest
from mcap.reader import make_reader

from schemas import keys
from schemas import ros2 as R
from schemas.messages import Sightings
from services.launch.supervisor import Supervisor, qnav_cmd
from services.runtime.bus import ZenohBus
from tests.support.paths import CLASS1, ROOT
from tests.support.wait import wait_until
from tests.support.zenoh import Alive

ROBOT_TOPICS = {"/odom": "nav_msgs/msg/Odometry", "/camera/image_raw": "sensor_msgs/msg/Image",
                "/camera/camera_info": "sensor_msgs/msg/CameraInfo", "/joint_states": "sensor_msgs/msg/JointState",
                "/bumper/front_left": "std_msgs/msg/Bool"}


@pytest.mark.timeout(300)
def test_record_a_ros2_bag_and_replay_it_into_vision_and_the_map_manager(tmp_path):
    bag = str(tmp_path / "robot.mcap")
    sup = Supervisor(log_dir=str(tmp_path))
    try:  # the simulator as a ROS 2 robot on its router, standing still for 4 s, recorded as a ROS 2 bag
        qnav_ep = sup.start_router(name="router")
        ros_ep = sup.start_router(name="ros2_router")
        rec = sup.start("record", qnav_cmd("record", "--ros2", bag, "--ros-connect", ros_ep, "--domain", "0"))
        log = tmp_path / "record.log"
        wait_until(lambda: log.exists() and "Ctrl-C stops" in log.read_text(), 60, "the recorder's start")
        sim = subprocess.run(qnav_cmd("sim", CLASS1, "--ros2", "--ros-connect", ros_ep, "--connect", qnav_ep,
                                      "--max-time", "4"), cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert json.loads(sim.stdout.strip().splitlines()[-1])["sim_time_s"] >= 3.9, sim.stderr[-2000:]
        rec.proc.send_signal(signal.SIGINT)
        assert rec.proc.wait(timeout=60) == 0
    finally:
        sup.stop_all()
    assert "ROS 2 messages" in log.read_text() and "left out" not in log.read_text()

    # what a ROS 2 bag is: profile ros2, ros2msg schemas named by type, cdr messages, topics by ROS name
    with open(bag, "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
    chans = {c.topic: c for c in s.channels.values()}
    for topic, typ in ROBOT_TOPICS.items():
        c = chans[topic]
        sch = s.schemas[c.schema_id]
        assert (c.message_encoding, sch.encoding, sch.name) == ("cdr", "ros2msg", typ)
        assert c.metadata["topic_type_hash"] == R.type_hash(typ)
    assert s.statistics.channel_message_counts[chans["/odom"].id] >= 40  # 20 Hz for 4 s

    # rosbags reads it as a ROS 2 bag: its own parse of the schemas, its CDR
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "robot.mcap"]) as ar:
        by_topic = {c.topic: c for c in ar.connections}
        assert {t: by_topic[t].msgtype for t in ROBOT_TOPICS} == ROBOT_TOPICS
        xs, images = [], 0
        for conn, _t, raw in ar.messages(connections=[by_topic["/odom"], by_topic["/camera/image_raw"]]):
            m = ar.deserialize(raw, conn.msgtype)
            if conn.topic == "/odom":
                xs.append(m.pose.pose.position.x)
            else:
                assert (m.width, m.height, m.encoding) == (640, 480, "mono8") and len(m.data) == 640 * 480
                images += 1
        assert len(xs) >= 40 and images >= 4

    # replayed into Vision, Visual Memory and the Map Manager through the bridge: sightings and a map
    sup = Supervisor(log_dir=str(tmp_path / "replay"))
    bus = None
    try:
        qnav_ep = sup.start_router(name="router")
        ros_ep = sup.start_router(name="ros2_router")
        bus = ZenohBus(connect=[qnav_ep])
        alive = Alive(bus)
        seen: list[Sightings] = []
        located: list[Sightings] = []
        bus.subscribe(keys.key("r1", "vision", "sightings"),
                      lambda k, p, a: seen.append(Sightings.model_validate_json(p)))
        bus.subscribe(keys.key("r1", "map_manager", "locations"),
                      lambda k, p, a: located.append(Sightings.model_validate_json(p)))
        for svc in ("vision", "visual_memory", "map_manager"):
            sup.start(svc, qnav_cmd("service", svc, "--connect", qnav_ep))
        sup.start("bridge", qnav_cmd("bridge", "--preset", "generic_pan_tilt", "--connect", qnav_ep,
                                     "--ros-connect", ros_ep))
        for svc in ("vision", "visual_memory", "map_manager", "base"):
            alive.wait_up(svc, timeout=60)
        # the preset's sensors: odometry, camera and its info, joint states, the five bumpers
        play = subprocess.run(qnav_cmd("replay", bag, "--ros-connect", ros_ep, "--preset", "generic_pan_tilt"),
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stderr[-2000:]
        assert "ROS 2 messages on 9 topics" in play.stderr
        wait_until(lambda: any(x.sightings for x in seen), 30, "Vision's sightings of the replayed camera")
        wait_until(lambda: any(x.sightings for x in located), 30, "the Map Manager's located landmarks")
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    codes = {s.code for x in seen for s in x.sightings}
    mapped = {s.code for x in located for s in x.sightings}
    assert codes & mapped  # the map holds the landmarks Vision saw on the recording
