"""``qnav record`` and ``qnav replay``: live traffic to and from MCAP files.

The file layout (any MCAP reader can open it; see the README):

- one channel per key, its topic the Zenoh key (``qnav/r1/pilot/cmd_vel``),
  message encoding ``json``, and a schema per pydantic model (schema name
  ``qnav.<Model>``, encoding ``jsonschema``, the model's JSON Schema);
- a camera frame travels as raw pixels with its header as the attachment.
  Its header goes to the key's channel (``json``, schema
  ``qnav.CameraFrameHeader``); its pixels to a second channel, topic
  ``<key>#payload``, message encoding ``application/octet-stream``, no schema
  (the bytes are ``height*width`` mono8, row-major, as the header says);
- an attachment on a message of any other topic goes to ``<key>#attachment``,
  likewise raw; a key that is no qnav topic gets a channel without a schema;
- each bus sample is one MCAP sequence number: its parts share ``sequence``
  and ``log_time`` and are written one after the other;
- ``log_time`` is the receive time (ns since the Unix epoch) and
  ``publish_time`` the header's ``stamp`` when it parses (the run's clock:
  simulated seconds in lockstep), else the receive time;
- channel metadata says what each channel is: ``qnav_key`` and ``qnav_part``
  (``payload`` or ``attachment``: which part of the bus sample it holds).

Every message is recorded as received, a malformed one included, so that a
replay reproduces what the bus carried.
"""
from __future__ import annotations

import json
import os
import queue
import sys
import time

from schemas import keys


from .live import stop_event, until_stopped

JSON = "json"
RAW = "application/octet-stream"
PAYLOAD_SUFFIX = "#payload"
ATTACHMENT_SUFFIX = "#attachment"


class McapLog:
    """Writes bus samples ``(recv_ns, key, payload, attachment)`` to an MCAP file."""

    def __init__(self, path: str, meta: dict[str, str] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        self._f = open(path, "wb")
        self.w = Writer(self._f, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="qnav record")
        if meta:
            self.w.add_metadata("qnav", meta)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.seq = 0
        self.count = 0
        self.bytes = 0

    def _schema(self, model) -> int:
        name = f"qnav.{model.__name__}"
        sid = self._schemas.get(name)
        if sid is None:
            sid = self.w.register_schema(name=name, encoding="jsonschema",
                                         data=json.dumps(model.model_json_schema()).encode())
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, key: str, part: str, encoding: str, schema_id: int) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            cid = self.w.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id,
                                          metadata={"qnav_key": key, "qnav_part": part})
            self._channels[topic] = cid
        return cid

    def add(self, recv_ns: int, key: str, payload: bytes, attachment: bytes | None) -> None:
        topic = keys.topic_for_key(key)
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        if topic is not None and topic.binary:
            main, main_part = attachment, "attachment"
            extra, extra_topic, extra_part = payload, key + PAYLOAD_SUFFIX, "payload"
        else:
            main, main_part = payload, "payload"
            extra, extra_topic, extra_part = attachment, key + ATTACHMENT_SUFFIX, "attachment"
        pub_ns = recv_ns
        if main is not None:
            try:
                stamp = json.loads(main).get("stamp")
                if isinstance(stamp, (int, float)) and 0 <= stamp < 1e10:
                    pub_ns = int(stamp * 1e9)
            except (ValueError, AttributeError, UnicodeDecodeError):
                pass
            sid = self._schema(topic.model) if topic is not None else 0
            cid = self._channel(key, key, main_part, JSON if topic is not None else RAW, sid)
            self.w.add_message(cid, log_time=recv_ns, data=main, publish_time=pub_ns, sequence=self.seq)
            self.bytes += len(main)
        if extra is not None:
            cid = self._channel(extra_topic, key, extra_part, RAW, 0)
            self.w.add_message(cid, log_time=recv_ns, data=extra, publish_time=pub_ns, sequence=self.seq)
            self.bytes += len(extra)
        self.count += 1

    def close(self) -> None:
        try:
            self.w.finish()
        finally:
            self._f.close()


def read_samples(path: str, keyexpr: str = "qnav/**"):
    """The recorded bus samples in recorded order: ``(log_time_ns, key, payload, attachment)``."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        cur = None  # [seq, log_time, key, payload, attachment]
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            key = channel.metadata.get("qnav_key") or channel.topic
            part = channel.metadata.get("qnav_part", "payload")
            if cur is not None and (cur[0] != message.sequence or cur[2] != key):
                yield cur[1], cur[2], cur[3], cur[4]
                cur = None
            if cur is None:
                cur = [message.sequence, message.log_time, key, None, None]
            if part == "attachment":
                cur[4] = message.data
            else:
                cur[3] = message.data
        if cur is not None:
            yield cur[1], cur[2], cur[3], cur[4]


def _keep(key: str, keyexpr: str) -> bool:
    return keyexpr in ("**", "qnav/**") or keys.keyexpr_matches(keyexpr, key)


def cmd_record(a) -> int:
    stop = stop_event()
    q: queue.Queue = queue.Queue()
    bus = a.bus.open(f"qnav {a.cmd}")  # first: no empty file when no router answers
    try:
        log = McapLog(a.file, meta={"keyexpr": a.keyexpr, "started_unix": f"{time.time():.6f}",
                                    "connect": ",".join(a.bus.endpoints()), "host": os.uname().nodename})
    except OSError as e:
        bus.close()
        print(f"qnav record: {a.file}: {e.strerror}", file=sys.stderr)
        return 2
    try:
        bus.subscribe(a.keyexpr, lambda k, p, at: q.put((time.time_ns(), k, p, at)))
        print(f"qnav record: {a.keyexpr} to {a.file}; Ctrl-C stops", file=sys.stderr, flush=True)
        for item in until_stopped(q, stop, a.duration):
            _write(log, item, a.no_frames)
    finally:
        bus.close()
        while True:  # what arrived before the session closed
            try:
                _write(log, q.get_nowait(), a.no_frames)
            except queue.Empty:
                break
        log.close()
    print(f"qnav record: {log.count} messages, {log.bytes} bytes, {len(log._channels)} channels in {a.file}",
          file=sys.stderr, flush=True)
    return 0


def _write(log: McapLog, item, no_frames: bool) -> None:
    recv_ns, k, p, at = item
    if no_frames:
        t = keys.topic_for_key(k)
        if t is not None and t.binary:
            return
    log.add(recv_ns, k, p, at)


def cmd_replay(a) -> int:
    if a.speed < 0:
        print("qnav replay: --speed must be >= 0", file=sys.stderr)
        return 2
    if not os.path.exists(a.file):
        print(f"qnav replay: {a.file}: no such file", file=sys.stderr)
        return 2
    stop = stop_event()
    bus = a.bus.open(f"qnav {a.cmd}")
    n = 0
    try:
        if a.settle > 0:
            stop.wait(a.settle)
        t0_log = None
        t0 = time.monotonic()
        for log_ns, key, payload, attachment in read_samples(a.file):
            if stop.is_set():
                break
            if not _keep(key, a.keyexpr):
                continue
            if t0_log is None:
                t0_log, t0 = log_ns, time.monotonic()
            if a.speed > 0:
                due = t0 + (log_ns - t0_log) / 1e9 / a.speed
                wait = due - time.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
            bus.publish(key, payload if payload is not None else b"", attachment)
            n += 1
        if not a.quiet:
            print(f"qnav replay: {n} messages from {a.file} in {time.monotonic() - t0:.2f} s", file=sys.stderr)
        return 0
    finally:
        bus.close()
