"""A ROS 2 node over Zenoh, the way rmw_zenoh makes one, with no ROS installed.

:class:`RosNode` is one Zenoh session (rmw_zenoh's "context") holding one
ROS 2 node: it declares the node's liveliness token, a token for each
publisher and subscription (so ``ros2 node list`` and ``ros2 topic list -t``
on the robot see them), puts CDR samples on the topics' key expressions with
the attachment rmw_zenoh puts on each (sequence number, source timestamp,
GID), and decodes the samples it receives.  Every name and byte layout is
:mod:`schemas.ros2`'s (rmw_zenoh_cpp 0.2.5); the messages themselves are
built and read by :mod:`services.core.ros2_messages`.

Bad input: a sample that does not decode as its type is dropped and
counted (``rejects``), and logged once per topic per second; a callback
that raises is counted too and never reaches the Zenoh thread.  The session
is closed on every path (:meth:`RosNode.close`, safe twice).

The session's settings are the bus's (:func:`services.runtime.bus.zenoh_config`:
multicast scouting off, explicit endpoints, TLS when configured) in peer
mode by default, as rmw_zenoh's sessions are, except that a message may be
up to :data:`MAX_ROS_MESSAGE_BYTES` (a camera's colour frames are larger
than any qnav sample).
"""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable

from schemas import ros2 as R
from services.core import ros2_messages as M
from services.runtime import files
from services.runtime.bus import zenoh_config
from services.runtime.errors import QnavError

log = logging.getLogger("qnav.rmw_zenoh")

MAX_ROS_MESSAGE_BYTES = 16 << 20


class PresetError(QnavError, ValueError):
    """A robot preset file that cannot be used (exit status 2)."""


def load_preset(path: str) -> R.RobotPreset:
    """A robot preset file (YAML, read like every parameters file: services/runtime/files.py),
    validated by :class:`schemas.ros2.RobotPreset`; a :class:`PresetError` names the file, the line
    or the field and the reason."""
    import yaml
    from pydantic import ValidationError

    try:
        data = files.load_yaml(files.read_text(path))
    except files.FileProblem as e:
        raise PresetError(f"{path}{f':{e.line}' if e.line else ''}: cannot read the robot preset: {e.reason}") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        raise PresetError(f"{path}{f':{mark.line + 1}' if mark else ''}: not valid YAML: {e.problem or e.context}") \
            from None
    except yaml.YAMLError as e:
        raise PresetError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise PresetError(f"{path}: a robot preset is a mapping (name, bumpers, cmd_vel, ...)")
    try:
        return R.RobotPreset(**data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err.get("loc", ())) or "<root>"
        raise PresetError(f"{path}: {loc}: {err.get('msg', 'invalid')}") from None


class RosPublisher:
    def __init__(self, node: "RosNode", topic: str, ros_type: str, qos: R.Qos, eid: int) -> None:
        import zenoh

        self.topic, self.ros_type = topic, ros_type
        self.key = R.topic_key(node.domain, topic, ros_type)
        self.token_key = R.entity_token(node.domain, node.zid, node.nid, eid, "MP", node.name, topic, ros_type, qos,
                                        node.namespace)
        self.gid = R.gid(self.token_key)
        self.seq = 0
        self.sent = 0
        self._lock = threading.Lock()
        # rmw_zenoh: reliable publishers block on congestion with KEEP_ALL, else drop; best effort drops
        self._pub = node.session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.DROP if qos.reliability == 2 or qos.history == 1
            else zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.BEST_EFFORT if qos.reliability == 2 else zenoh.Reliability.RELIABLE)
        self._token = node.session.liveliness().declare_token(self.token_key)

    def publish(self, msg) -> None:
        data = M.encode(msg, self.ros_type)
        with self._lock:
            self.seq += 1  # rmw_zenoh's sequence numbers start at 1
            att = R.attachment(self.seq, time.time_ns(), self.gid)
            self._pub.put(data, attachment=att)
            self.sent += 1

    def close(self) -> None:
        for obj in (self._token, self._pub):
            try:
                obj.undeclare()
            except Exception:
                pass


class RosNode:
    """One ROS 2 node on its own Zenoh session (see the module doc)."""

    def __init__(self, name: str, *, domain: int = 0, namespace: str = "", connect: list[str] | tuple[str, ...] = (),
                 mode: str = "peer", config_file: str | None = None, listen: list[str] | tuple[str, ...] = ()) -> None:
        import zenoh

        zenoh.init_log_from_env_or("error")
        self.name, self.domain, self.namespace = name, int(domain), namespace
        conf = zenoh_config(mode, list(connect) or None, list(listen) or None, config_file)
        conf.insert_json5("transport/link/rx/max_message_size", str(MAX_ROS_MESSAGE_BYTES))
        self.session = zenoh.open(conf)
        self.zid = str(self.session.info.zid())
        self.nid = 0
        self._next_eid = 1
        self._closed = False
        self._lock = threading.Lock()
        self._entities: list = []
        self._subs: list = []
        self.received: Counter[str] = Counter()
        self.rejects: Counter[str] = Counter()
        self._rej_logged: dict[str, float] = {}
        self.node_token_key = R.node_token(self.domain, self.zid, self.nid, name, namespace)
        self._tokens = [self.session.liveliness().declare_token(self.node_token_key)]

    def _eid(self) -> int:
        with self._lock:
            e = self._next_eid
            self._next_eid += 1
            return e

    def publisher(self, topic: str, ros_type: str, qos: R.Qos = R.RELIABLE) -> RosPublisher:
        """A publisher on ``topic`` (a fully qualified name)."""
        pub = RosPublisher(self, topic, ros_type, qos, self._eid())
        self._entities.append(pub)
        return pub

    def subscribe(self, topic: str, ros_type: str, callback: Callable[[object, tuple | None], None],
                  qos: R.Qos = R.RELIABLE) -> str:
        """Call ``callback(msg, (seq, source ns, gid) or None)`` on a Zenoh thread for each sample of
        ``topic``; a sample that does not decode is dropped and counted.  Returns the data key."""
        key = R.topic_key(self.domain, topic, ros_type)
        token = R.entity_token(self.domain, self.zid, self.nid, self._eid(), "MS", self.name, topic, ros_type, qos,
                               self.namespace)

        def _cb(sample) -> None:
            try:
                att = sample.attachment
                info = R.parse_attachment(att.to_bytes() if att is not None else None)
                msg = M.decode(sample.payload.to_bytes(), ros_type)
            except Exception as e:  # a malformed sample: dropped, counted, logged once a second per topic
                self._reject(topic, f"does not decode as {ros_type}: {type(e).__name__}: {str(e)[:120]}")
                return
            self.received[topic] += 1
            try:
                callback(msg, info)
            except Exception as e:
                self._reject(topic, f"handler failed: {type(e).__name__}: {str(e)[:120]}")

        self._subs.append(self.session.declare_subscriber(key, _cb))
        self._tokens.append(self.session.liveliness().declare_token(token))
        return key

    def _reject(self, topic: str, why: str) -> None:
        self.rejects[topic] += 1
        now = time.monotonic()
        if now - self._rej_logged.get(topic, -1e9) >= 1.0:
            self._rej_logged[topic] = now
            log.warning("%s: dropped a ROS 2 sample on %s (%d so far): %s", self.name, topic, self.rejects[topic], why)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for obj in self._subs + self._tokens:
            try:
                obj.undeclare()
            except Exception:
                pass
        for e in self._entities:
            e.close()
        try:
            self.session.close()
        except Exception:
            log.exception("closing the ROS 2 session failed")
