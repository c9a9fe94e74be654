"""ROS 2 bags: ``qnav record --ros2 FILE.mcap`` and ``qnav replay`` of one.

A ROS 2 bag as ``ros2 bag record -s mcap`` writes it (rosbag2's MCAP
storage, Jazzy), the layout ``ros2 bag``, rosbags and Foxglove read (rosbags and
mcap-ros2-support read it in tests/unit/test_ros2bag.py):

- MCAP profile ``ros2``; one channel per topic and type, its topic the
  fully qualified ROS name (``/odom``), message encoding ``cdr``, and a
  schema per type: name ``nav_msgs/msg/Odometry``, encoding ``ros2msg``, the
  concatenated message definition (rosbags' Jazzy typestore, with
  irobot_create_msgs from :mod:`schemas.ros2`);
- each message's payload is the CDR sample as it came over rmw_zenoh,
  untouched; ``log_time`` is the receive time and ``publish_time`` the
  source timestamp of rmw_zenoh's attachment (rosbag2's recv and send
  timestamps), the receive time when there is none;
- channel metadata ``topic_type_hash`` (the RIHS01 hash of the data key) and
  ``ros_domain`` (the ROS domain the key came from).

What is recorded: every rmw_zenoh data key (``<domain>/<topic>/<DDS
type>/<type hash>``, rmw_zenoh_cpp 0.2.5) on the connected ROS 2 router,
or those of one domain (``--domain``), or a robot preset's topics on its domain
(``--preset``).  A sample of a type whose definition
qnav does not hold, or of another version of it (another type hash), cannot
be given a true schema: it is left out, counted and named in the summary.

``qnav replay FILE.mcap`` of a ROS 2 bag plays it onto a ROS 2 router as
``ros2 bag play`` does: a node ``qnav_replay`` that declares a publisher per
topic (rmw_zenoh's liveliness tokens) and publishes each message with its
attachment at the recorded pace (``--preset``: only the preset's sensors,
``--topics``: by name).  With ``qnav bridge`` on that router, qnav
takes the robot's odometry, bumpers and camera through the bridge's
conversions, as it would from the robot itself.
"""
from __future__ import annotations

import queue
import re
import sys
import time
from collections import Counter

from schemas import ros2 as R

from .live import stop_event, until_stopped

DEFAULT_ROS_CONNECT = "tcp/127.0.0.1:7447"
_DDS = re.compile(r"[A-Za-z0-9_]+::(msg|srv|action)::dds_::[A-Za-z0-9_]+_")


def parse_data_key(key: str) -> tuple[int, str, str, str] | None:
    """``0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_…`` -> ``(0, "/odom", "nav_msgs/msg/Odometry", "RIHS01_…")``;
    None for anything else (a liveliness token, a qnav key, a service's key)."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit() or not parts[-1].startswith("RIHS01_") or not _DDS.fullmatch(parts[-2]):
        return None
    if parts[-2].split("::")[1] != "msg":
        return None  # services and actions: not what a bag records
    return int(parts[0]), "/" + "/".join(parts[1:-2]), R.ros_type_name(parts[-2]), parts[-1]


def msgdef(ros_type: str) -> str | None:
    """The ``ros2msg`` schema text of a type (rosbag2's: the type's fields, then each nested type's after a
    line of ``=`` and ``MSG: pkg/Name``); None for a type qnav's typestore does not hold."""
    ts = R.typestore()
    if ros_type not in ts.fielddefs:
        return None
    return ts.generate_msgdef(ros_type, ros_version=2)[0]


class Ros2BagWriter:
    """Writes rmw_zenoh samples ``(recv_ns, key, payload, attachment)`` as a ROS 2 bag (MCAP)."""

    def __init__(self, path: str, topics: set[str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self.topics = topics  # fully qualified names to record; None: every topic

        self._f = open(path, "wb")
        self.w = Writer(self._f, compression=CompressionType.ZSTD)
        self.w.start(profile="ros2", library="qnav record --ros2")
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[int, str, str], int] = {}
        self.count = 0
        self.bytes = 0
        self.left_out: Counter[str] = Counter()  # "type (why)" -> samples not recorded

    def add(self, recv_ns: int, key: str, payload: bytes, attachment: bytes | None) -> bool:
        parsed = parse_data_key(key)
        if parsed is None:
            return False
        domain, topic, ros_type, thash = parsed
        if self.topics is not None and topic not in self.topics:
            return False
        ck = (domain, topic, ros_type)
        cid = self._channels.get(ck)
        if cid is None:
            text = msgdef(ros_type)
            if text is None:
                self.left_out[f"{ros_type} (no definition in qnav)"] += 1
                return False
            if thash != R.type_hash(ros_type):
                self.left_out[f"{ros_type} (type hash {thash[:15]}…, qnav's {R.type_hash(ros_type)[:15]}…)"] += 1
                return False
            sid = self._schemas.get(ros_type)
            if sid is None:
                sid = self._schemas[ros_type] = self.w.register_schema(name=ros_type, encoding="ros2msg",
                                                                      data=text.encode())
            cid = self._channels[ck] = self.w.register_channel(
                topic=topic, message_encoding="cdr", schema_id=sid,
                metadata={"topic_type_hash": thash, "ros_domain": str(domain), "offered_qos_profiles": ""})
        att = R.parse_attachment(attachment)
        pub_ns = att[1] if att is not None and att[1] > 0 else recv_ns
        self.w.add_message(cid, log_time=recv_ns, data=payload, publish_time=pub_ns,
                           sequence=att[0] & 0xFFFFFFFF if att is not None else 0)
        self.count += 1
        self.bytes += len(payload)
        return True

    def close(self) -> None:
        try:
            self.w.finish()
        finally:
            self._f.close()


SENSOR_ROLES = ("odom", "camera", "camera_info", "joint_states", "bumpers")


def preset_topics(name_or_path: str, sensors_only: bool = False) -> tuple[int, set[str]]:
    """A robot preset's ROS domain and fully qualified topics (only the robot's sensors: its odometry,
    camera, camera info, joint states and bumpers); raises PresetError with a one-line reason."""
    from services.ros2_bridge.runtime import get_preset

    p = get_preset(name_or_path)
    roles = p.topics()
    keep = {r: t for r, t in roles.items() if not sensors_only or r in SENSOR_ROLES or r.startswith("bumper:")}
    return p.domain_id, {p.fq(t) for t in keep.values()}


def _selection(a, sensors_only: bool, cmd: str) -> tuple[int | None, set[str] | None] | None:
    """The domain and topics ``--preset``, ``--domain`` and ``--topics`` select; None after a one-line error."""
    from services.runtime.rmw_zenoh import PresetError

    domain, topics = a.domain, None
    if getattr(a, "topics", None):
        topics = {t if t.startswith("/") else "/" + t for t in a.topics.split(",") if t}
    if a.preset:
        try:
            pdom, ptopics = preset_topics(a.preset, sensors_only)
        except PresetError as e:
            print(f"qnav {cmd}: {e}", file=sys.stderr)
            return None
        if domain is not None and domain != pdom:
            print(f"qnav {cmd}: --domain {domain} is not the preset's ROS domain ({pdom})", file=sys.stderr)
            return None
        domain, topics = pdom, (topics & ptopics if topics else ptopics)
    return domain, topics


def _ros_session(a):
    import zenoh

    from services.runtime.bus import zenoh_config

    zenoh.init_log_from_env_or("error")
    from services.runtime.rmw_zenoh import MAX_ROS_MESSAGE_BYTES

    conf = zenoh_config(a.ros_mode, list(a.ros_connect or [DEFAULT_ROS_CONNECT]), None, None)
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_ROS_MESSAGE_BYTES))
    return zenoh.open(conf)


def cmd_record(a) -> int:
    """``qnav record --ros2 FILE.mcap``: rmw_zenoh's data keys on the ROS 2 router to a ROS 2 bag."""
    sel = _selection(a, False, "record")
    if sel is None:
        return 2
    domain, topics = sel
    where = ", ".join(a.ros_connect or [DEFAULT_ROS_CONNECT])
    try:
        ses = _ros_session(a)
    except Exception as e:
        print(f"qnav record: cannot open the ROS 2 session ({where}): {str(e).split(' at ')[0]}", file=sys.stderr)
        return 2
    try:
        bag = Ros2BagWriter(a.file, topics)
    except OSError as e:
        ses.close()
        print(f"qnav record: {a.file}: {e.strerror}", file=sys.stderr)
        return 2
    stop = stop_event()
    q: queue.Queue = queue.Queue(maxsize=10_000)  # bounded: a writer behind drops, and says so
    dropped = [0]

    def on_sample(s) -> None:
        att = s.attachment
        try:
            q.put_nowait((time.time_ns(), str(s.key_expr), s.payload.to_bytes(),
                          att.to_bytes() if att is not None else None))
        except queue.Full:
            dropped[0] += 1

    what = (f"{len(topics)} topics of the preset" if topics is not None else "ROS 2 topics") + \
        (f" (domain {domain})" if domain is not None else " (every domain)")
    try:
        ses.declare_subscriber(f"{domain}/**" if domain is not None else "**", on_sample)
        print(f"qnav record: {what} on {where} to {a.file}; Ctrl-C stops", file=sys.stderr, flush=True)
        for item in until_stopped(q, stop, a.duration):
            bag.add(*item)
    finally:
        ses.close()
        while True:
            try:
                bag.add(*q.get_nowait())
            except queue.Empty:
                break
        bag.close()
    print(f"qnav record: {bag.count} ROS 2 messages, {bag.bytes} bytes, {len(bag._channels)} topics in {a.file}",
          file=sys.stderr, flush=True)
    for what, n in sorted(bag.left_out.items()):
        print(f"qnav record: left out {n} samples of {what}", file=sys.stderr)
    if dropped[0]:
        print(f"qnav record: {dropped[0]} samples dropped (the writer fell behind)", file=sys.stderr)
    return 0


def is_ros2_bag(path: str) -> bool:
    """An MCAP file whose schemas are ``ros2msg`` (a ROS 2 bag), not qnav's own recording."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:
        return False
    return summary is not None and any(s.encoding == "ros2msg" for s in summary.schemas.values())


def recorded_domain(path: str) -> int:
    """The ROS domain a bag was recorded on (its first channel's ``ros_domain``); 0 for a bag without one."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for c in summary.channels.values() if summary is not None else ():
        d = c.metadata.get("ros_domain", "")
        if d.isdigit():
            return int(d)
    return 0


def read_bag(path: str, topics: set[str] | None = None):
    """``(log_time_ns, topic, ros_type, cdr)`` of a ROS 2 bag's messages in log-time order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
                continue
            if topics and channel.topic not in topics:
                continue
            yield message.log_time, channel.topic, schema.name, message.data


def cmd_replay(a) -> int:
    """``qnav replay BAG.mcap``: a ROS 2 bag onto a ROS 2 router, as ``ros2 bag play`` does."""
    from services.core import ros2_messages as M
    from services.runtime.rmw_zenoh import RosNode

    sel = _selection(a, True, "replay")  # a preset: its robot's sensors, on its domain
    if sel is None:
        return 2
    domain, topics = sel
    where = ", ".join(a.ros_connect or [DEFAULT_ROS_CONNECT])
    domain = domain if domain is not None else recorded_domain(a.file)
    try:
        node = RosNode("qnav_replay", domain=domain,
                       connect=a.ros_connect or (DEFAULT_ROS_CONNECT,), mode=a.ros_mode)
    except Exception as e:
        print(f"qnav replay: cannot open the ROS 2 session ({where}): {str(e).split(' at ')[0]}", file=sys.stderr)
        return 2
    stop = stop_event()
    pubs: dict[tuple[str, str], object] = {}
    n, skipped = 0, Counter()
    t0 = time.monotonic()
    try:
        if a.settle > 0:
            stop.wait(a.settle)
        t0_log = None
        for log_ns, topic, ros_type, data in read_bag(a.file, topics):
            if stop.is_set():
                break
            if t0_log is None:
                t0_log, t0 = log_ns, time.monotonic()
            pub = pubs.get((topic, ros_type))
            if pub is None:
                if msgdef(ros_type) is None:
                    skipped[ros_type] += 1
                    continue
                pub = pubs[(topic, ros_type)] = node.publisher(topic, ros_type)
                if a.settle > 0:
                    stop.wait(min(a.settle, 0.2))  # the new publisher's token reaches the subscribers first
            try:
                msg = M.decode(data, ros_type)
            except Exception:
                skipped[f"{ros_type} (does not decode)"] += 1
                continue
            if a.speed > 0:
                wait = t0 + (log_ns - t0_log) / 1e9 / a.speed - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
            pub.publish(msg)
            n += 1
        if not a.quiet:
            print(f"qnav replay: {n} ROS 2 messages on {len(pubs)} topics from {a.file} in "
                  f"{time.monotonic() - t0:.2f} s", file=sys.stderr)
            for what, k in sorted(skipped.items()):
                print(f"qnav replay: left out {k} messages of {what}", file=sys.stderr)
        return 0
    finally:
        node.close()
