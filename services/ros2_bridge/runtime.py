"""The ROS 2 bridge as a process (``qnav bridge``): the bridge's plain class
bound to qnav's bus by a :class:`~services.runtime.node.Node` and to the
robot's ROS 2 graph by a :class:`RosPort` (a ROS 2 node over Zenoh).

The two sides are two Zenoh sessions: qnav's bus (``--connect``, with its
TLS and access control) and the robot's rmw_zenoh router (``--ros-connect``,
``tcp/127.0.0.1:7447`` where ``ros2 run rmw_zenoh_cpp rmw_zenohd`` listens).
"""
from __future__ import annotations

import logging
import os
import threading
import time
from collections import Counter, deque
from pathlib import Path

from schemas import ros2 as R
from services.core import ros2_messages as M
from services.core.robot import STEP_S
from services.runtime.bus import BusOptions
from services.runtime.errors import QnavError
from services.runtime.host import Host
from services.runtime.node import Node
from services.runtime.rmw_zenoh import PresetError, RosNode, load_preset

from .service import Ros2Bridge

log = logging.getLogger("qnav.ros2_bridge")

PRESETS_DIR = Path(__file__).resolve().parents[2] / "deploy" / "ros2"
DEFAULT_ROS_CONNECT = "tcp/127.0.0.1:7447"
# samples of one role kept for the next step; past it the oldest goes (a camera faster than the loop)
INBOX = {"camera": 2, "camera_info": 2, "odom": 64, "clock": 4}
INBOX_OTHER = 32


def preset_path(name_or_path: str) -> str:
    """A preset file: a path, or the name of a shipped one (``turtlebot4``, ``generic_pan_tilt``)."""
    if os.path.sep in name_or_path or name_or_path.endswith((".yaml", ".yml")) or os.path.exists(name_or_path):
        return name_or_path
    p = PRESETS_DIR / f"{name_or_path}.yaml"
    if not p.exists():
        known = ", ".join(sorted(q.stem for q in PRESETS_DIR.glob("*.yaml")))
        raise PresetError(f"robot preset {name_or_path!r}: no such file or shipped preset (shipped: {known})")
    return str(p)


def get_preset(name_or_path: str) -> R.RobotPreset:
    return load_preset(preset_path(name_or_path))


class GraphCheck:
    """What the robot's graph says against what the bridge expects: a publisher of a topic the bridge
    subscribes to (or a subscriber of one it publishes) with another type, or the same type with another
    type hash - message definitions of another version, e.g. an ``irobot_create_msgs`` other than the one
    :mod:`schemas.ros2` defines inline - never meets the bridge's key, so none of its samples would
    arrive and nothing would say why.  :meth:`check` takes a liveliness token's key and returns the
    warning, once per topic, type and hash."""

    def __init__(self, own_zid: str, subs: dict[str, str], pubs: dict[str, str]) -> None:
        self.own = own_zid
        self.want = {"MP": subs, "MS": pubs}  # a token kind -> {fully qualified topic: our ROS type}
        self.seen: set[tuple[str, str, str]] = set()
        self.mismatches = 0

    def check(self, key: str) -> str | None:
        e = R.parse_token(key)
        if e is None or e.zid == self.own or e.kind not in self.want:
            return None
        ours = self.want[e.kind].get(e.topic)
        if ours is None or (e.ros_type == ours and e.type_hash == R.type_hash(ours)):
            return None
        k = (e.topic, e.ros_type, e.type_hash)
        if k in self.seen:
            return None
        self.seen.add(k)
        self.mismatches += 1
        what = "publishes" if e.kind == "MP" else "subscribes to"
        if e.ros_type != ours:
            return (f"the robot's node {e.namespace}/{e.node} {what} {e.topic} as {e.ros_type}, the bridge as {ours} "
                    f"(set its type in the preset): they will not meet")
        return (f"the robot's node {e.namespace}/{e.node} {what} {e.topic} as {ours} with type hash {e.type_hash}, "
                f"the bridge with {R.type_hash(ours)}: another version of the message definition, they will not meet")


class RosPort:
    """The bridge's ROS 2 side: publishers for its commands, subscriptions for the robot's topics, and an
    inbox the bridge empties at each step (bounded per role: :data:`INBOX`).  Each subscription's samples
    come on a thread of their own (zenoh-python's callbacks), so the inbox keeps them in the order they
    came and counts them by role: a lockstep step waits for its count of each (:meth:`wait_step`)."""

    def __init__(self, node: RosNode, preset: R.RobotPreset, *, lockstep: bool = False) -> None:
        self.node, self.preset = node, preset
        fq = preset.fq
        # lockstep must lose nothing: KEEP_ALL publishers block instead of dropping (rmw_zenoh's mapping)
        cmd_qos = R.Qos(history=2) if lockstep else R.RELIABLE
        self.pubs = {"cmd_vel": node.publisher(fq(preset.cmd_vel.topic), preset.cmd_vel.type, cmd_qos)}
        if preset.head is not None:
            self.pubs["head_cmd"] = node.publisher(fq(preset.head.command_topic), preset.head.command_type, cmd_qos)
        self._lock = threading.Condition()
        self._inbox: dict[str, deque] = {}
        self._arrival = 0
        self.dropped = 0
        self.got: Counter[str] = Counter()
        self.clock_ns = -1
        sensor = R.SENSOR_DATA if preset.sensor_qos_best_effort and not lockstep else R.RELIABLE
        subs = [("odom", preset.odom.topic, "nav_msgs/msg/Odometry", R.RELIABLE),
                ("camera", preset.camera.topic, preset.camera.type, sensor)]
        if preset.camera.info_topic:
            subs.append(("camera_info", preset.camera.info_topic, "sensor_msgs/msg/CameraInfo", R.RELIABLE))
        if preset.head is not None:
            subs.append(("joint_states", preset.head.joint_states, "sensor_msgs/msg/JointState", R.RELIABLE))
        if preset.bumpers.topic:
            subs.append(("bumpers", preset.bumpers.topic, preset.bumpers.type, R.RELIABLE))
        else:
            subs += [(f"bumper:{t}", t, preset.bumpers.type, R.RELIABLE) for t in preset.bumpers.zones]
        if lockstep:
            subs.append(("clock", preset.clock_topic, "rosgraph_msgs/msg/Clock", R.RELIABLE))
        for role, topic, typ, qos in subs:
            node.subscribe(fq(topic), typ, lambda msg, info, role=role: self._put(role, msg), qos)
        pubs = {fq(preset.cmd_vel.topic): preset.cmd_vel.type}
        if preset.head is not None:
            pubs[fq(preset.head.command_topic)] = preset.head.command_type
        self.graph = GraphCheck(node.zid, {fq(t): typ for _, t, typ, _ in subs}, pubs)
        # kept for the session's life; its closing undeclares it
        self._graph_sub = node.session.liveliness().declare_subscriber(f"{R.ADMIN_SPACE}/{node.domain}/**",
                                                                       self._on_token, history=True)

    def _on_token(self, sample) -> None:
        import zenoh

        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            why = self.graph.check(str(sample.key_expr))
        except Exception:  # a token we cannot read is no reason to stop
            return
        if why:
            log.warning("qnav bridge: %s", why)

    def _put(self, role: str, msg) -> None:
        with self._lock:
            if role == "clock":
                self.clock_ns = max(self.clock_ns, M.clock_from_msg(msg))
                self._lock.notify_all()
                return
            self.got[role] += 1
            self._lock.notify_all()
            q = self._inbox.get(role)
            if q is None:
                q = self._inbox[role] = deque()
            q.append((self._arrival, role, msg))
            self._arrival += 1
            if len(q) > INBOX.get(role, INBOX_OTHER):
                q.popleft()
                self.dropped += 1

    def send(self, role: str, msg) -> None:
        self.pubs[role].publish(msg)

    def take(self) -> list[tuple[str, object]]:
        with self._lock:
            items = sorted((m for q in self._inbox.values() for m in q), key=lambda m: m[0])
            self._inbox.clear()
        return [(role, msg) for _, role, msg in items]

    def wait_step(self, ns: int, need: dict[str, int], timeout: float) -> list[str]:
        """Wait until the robot's clock reads ``ns`` and ``need[role]`` samples of each role have come;
        what is still missing after ``timeout`` seconds (nothing: the step is whole)."""
        def missing() -> list[str]:
            return (["/clock"] if self.clock_ns < ns else []) + [r for r, n in need.items() if self.got[r] < n]

        with self._lock:
            self._lock.wait_for(lambda: not missing(), timeout)
            return missing()

    def wait_robot(self, timeout: float) -> bool:
        """Wait until another node subscribes to our velocity command topic (its liveliness token)."""
        want = self.preset.fq(self.preset.cmd_vel.topic)
        seen = threading.Event()

        def on_token(sample) -> None:
            e = R.parse_token(str(sample.key_expr))
            if e is not None and e.kind == "MS" and e.topic == want and e.zid != self.node.zid:
                seen.set()

        sub = self.node.session.liveliness().declare_subscriber(f"{R.ADMIN_SPACE}/{self.node.domain}/**", on_token,
                                                                history=True)
        try:
            return seen.wait(timeout)
        finally:
            sub.undeclare()


def run_bridge(preset: str, bus_opts: BusOptions, *, ros_connect: tuple[str, ...] = (), ros_mode: str = "client",
               clock: str = "realtime", robot: str = "r1", seed: int = 0, dt: float = STEP_S,
               wait_robot_s: float = 60.0) -> bool:
    """Run the bridge until stopped (real time) or the run's stop tick (lockstep); True if it ended normally."""
    p = get_preset(preset)
    lockstep = clock == "lockstep"
    try:
        ros = RosNode(p.node_name, domain=p.domain_id, namespace=p.namespace,
                      connect=ros_connect or (DEFAULT_ROS_CONNECT,), mode=ros_mode)
    except Exception as e:
        raise QnavError(f"qnav bridge: cannot open the ROS 2 session ({', '.join(ros_connect) or DEFAULT_ROS_CONNECT}"
                        f"): {str(e).split(' at ')[0]}") from None
    try:
        port = RosPort(ros, p, lockstep=lockstep)
        log.warning("qnav bridge: ROS 2 node /%s (domain %d, rmw_zenoh %s formats) for %s; waiting for a subscriber "
                    "of %s", p.node_name, p.domain_id, R.RMW_ZENOH_VERSION, p.name, p.fq(p.cmd_vel.topic))
        t0 = time.monotonic()
        if not port.wait_robot(wait_robot_s if lockstep else 5.0):
            if lockstep:
                raise QnavError(f"qnav bridge: no ROS 2 node subscribes to {p.fq(p.cmd_vel.topic)} after "
                                f"{wait_robot_s:.0f} s: is the robot (or qnav sim --ros2) up on "
                                f"{', '.join(ros_connect) or DEFAULT_ROS_CONNECT}?")
            log.warning("qnav bridge: no subscriber of %s yet; commands are sent anyway", p.fq(p.cmd_vel.topic))
        else:
            log.info("qnav bridge: the robot is there (%.2f s)", time.monotonic() - t0)
        svc = Ros2Bridge(p, port, lockstep=lockstep)
        bus = bus_opts.open("qnav bridge")
        node = Node(svc, bus, robot=robot, seed=seed, clock=clock, dt=dt)
        return Host(bus, [node]).run()  # closes the bus on every path; the node's stop sends a zero
    finally:
        ros.close()
