"""``qnav record`` and ``qnav replay``: live traffic to and from MCAP files.

The file layout (any MCAP reader can open it; see the README):

- one channel per key, its topic the Zenoh key (``qnav/r1/pilot/cmd_vel``),
  message encoding ``json``, and a schema per pydantic model (schema name
  ``qnav.<Model>``, encoding ``jsonschema``, the model's JSON Schema);
- a camera frame travels as raw pixels with its header as the attachment.
  Its header goes to the key's channel (``json``, schema
  ``qnav.CameraFrameHeader``); its pixels to a second channel, topic
  ``<key>#payload``, as Foxglove's image schema: message encoding
  ``protobuf``, schema ``foxglove.RawImage`` (the header's stamp, frame
  ``camera``, ``mono8``, the header's size), so Foxglove and any protobuf
  reader show the camera; ``qnav replay`` takes the pixels back out of it
  (files of before, with raw ``application/octet-stream`` pixels, replay too);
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

import base64
import json
import os
import queue
import struct
import sys
import time

from schemas import keys


from .live import stop_event, until_stopped

JSON = "json"
RAW = "application/octet-stream"
PROTOBUF = "protobuf"
PAYLOAD_SUFFIX = "#payload"
ATTACHMENT_SUFFIX = "#attachment"

# Foxglove's foxglove.RawImage (foxglove-sdk 0.30: foxglove.messages.RawImage.get_schema()), its
# FileDescriptorSet as MCAP's protobuf schema data; kept here so that a robot records without
# foxglove-sdk, and kept equal to the SDK's by tests/unit/test_tools_render.py
RAW_IMAGE = "foxglove.RawImage"
RAW_IMAGE_FDS = base64.b64decode(
    "Cv8BCh9nb29nbGUvcHJvdG9idWYvdGltZXN0YW1wLnByb3RvEg9nb29nbGUucHJvdG9idWYiOwoJVGltZXN0YW1wEhgKB3NlY29uZHMYASAB"
    "KANSB3NlY29uZHMSFAoFbmFub3MYAiABKAVSBW5hbm9zQoUBChNjb20uZ29vZ2xlLnByb3RvYnVmQg5UaW1lc3RhbXBQcm90b1ABWjJnb29n"
    "bGUuZ29sYW5nLm9yZy9wcm90b2J1Zi90eXBlcy9rbm93bi90aW1lc3RhbXBwYvgBAaICA0dQQqoCHkdvb2dsZS5Qcm90b2J1Zi5XZWxsS25v"
    "d25UeXBlc2IGcHJvdG8zCqACChdmb3hnbG92ZS9SYXdJbWFnZS5wcm90bxIIZm94Z2xvdmUaH2dvb2dsZS9wcm90b2J1Zi90aW1lc3RhbXAu"
    "cHJvdG8i0QEKCFJhd0ltYWdlEjgKCXRpbWVzdGFtcBgBIAEoCzIaLmdvb2dsZS5wcm90b2J1Zi5UaW1lc3RhbXBSCXRpbWVzdGFtcBIZCghm"
    "cmFtZV9pZBgHIAEoCVIHZnJhbWVJZBIUCgV3aWR0aBgCIAEoB1IFd2lkdGgSFgoGaGVpZ2h0GAMgASgHUgZoZWlnaHQSGgoIZW5jb2RpbmcY"
    "BCABKAlSCGVuY29kaW5nEhIKBHN0ZXAYBSABKAdSBHN0ZXASEgoEZGF0YRgGIAEoDFIEZGF0YWIGcHJvdG8z")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def raw_image(stamp_s: float, width: int, height: int, data: bytes, frame_id: str = "camera") -> bytes:
    """A ``foxglove.RawImage`` protobuf message of ``mono8`` pixels (field numbers of its .proto)."""
    sec = max(0, int(stamp_s))
    nsec = min(999_999_999, max(0, int(round((stamp_s - sec) * 1e9))))
    ts = (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nsec) if nsec else b"")  # proto3: 0 is left out
    fid = frame_id.encode()
    return (b"\x0a" + _varint(len(ts)) + ts + b"\x15" + struct.pack("<I", width) + b"\x1d" + struct.pack("<I", height)
            + b"\x22\x05mono8" + b"\x2d" + struct.pack("<I", width) + b"\x32" + _varint(len(data)) + data
            + b"\x3a" + _varint(len(fid)) + fid)


def raw_image_data(msg: bytes) -> bytes:
    """The ``data`` field (6) of a ``foxglove.RawImage`` message: the pixels."""
    i = 0
    while i < len(msg):
        tag, i = _read_varint(msg, i)
        field, wire = tag >> 3, tag & 7
        if wire == 0:
            _, i = _read_varint(msg, i)
        elif wire == 5:
            i += 4
        elif wire == 1:
            i += 8
        elif wire == 2:
            n, i = _read_varint(msg, i)
            if field == 6:
                return msg[i:i + n]
            i += n
        else:
            raise ValueError(f"foxglove.RawImage: wire type {wire} at byte {i}")
    raise ValueError("foxglove.RawImage without data")


def _read_varint(b: bytes, i: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        c = b[i]
        i += 1
        n |= (c & 0x7F) << shift
        shift += 7
        if not c & 0x80:
            return n, i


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

    def _image_schema(self) -> int:
        sid = self._schemas.get(RAW_IMAGE)
        if sid is None:
            sid = self._schemas[RAW_IMAGE] = self.w.register_schema(name=RAW_IMAGE, encoding=PROTOBUF,
                                                                      data=RAW_IMAGE_FDS)
        return sid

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
            meta = {"qnav_key": key, "qnav_part": part}
            if encoding == PROTOBUF:
                meta["qnav_wrapped"] = RAW_IMAGE  # the sample's bytes are the message's data field
            cid = self.w.register_channel(topic=topic, message_encoding=encoding, schema_id=schema_id,
                                          metadata=meta)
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
        header = None
        if main is not None:
            try:
                header = json.loads(main)
                stamp = header.get("stamp")
                if isinstance(stamp, (int, float)) and 0 <= stamp < 1e10:
                    pub_ns = int(stamp * 1e9)
            except (ValueError, AttributeError, UnicodeDecodeError):
                header = None
            sid = self._schema(topic.model) if topic is not None else 0
            cid = self._channel(key, key, main_part, JSON if topic is not None else RAW, sid)
            self.w.add_message(cid, log_time=recv_ns, data=main, publish_time=pub_ns, sequence=self.seq)
            self.bytes += len(main)
        if extra is not None:
            size = _frame_size(header) if topic is not None and topic.binary else None
            if size is not None and size[0] * size[1] == len(extra):  # a frame as its header says: Foxglove's image
                cid = self._channel(extra_topic, key, extra_part, PROTOBUF, self._image_schema())
                data = raw_image(pub_ns / 1e9, size[0], size[1], extra)
            else:  # anything else (a malformed frame included) as it came
                cid = self._channel(extra_topic + "#raw", key, extra_part, RAW, 0)
                data = extra
            self.w.add_message(cid, log_time=recv_ns, data=data, publish_time=pub_ns, sequence=self.seq)
            self.bytes += len(extra)
        self.count += 1

    def close(self) -> None:
        try:
            self.w.finish()
        finally:
            self._f.close()


def _frame_size(header) -> tuple[int, int] | None:
    try:
        w, h = header["width"], header["height"]
    except (TypeError, KeyError):
        return None
    ok = isinstance(w, int) and isinstance(h, int) and 0 < w <= 1 << 16 and 0 < h <= 1 << 16
    return (w, h) if ok else None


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
            data = message.data
            if channel.metadata.get("qnav_wrapped") == RAW_IMAGE:
                data = raw_image_data(data)
            if part == "attachment":
                cur[4] = data
            else:
                cur[3] = data
        if cur is not None:
            yield cur[1], cur[2], cur[3], cur[4]


def _keep(key: str, keyexpr: str) -> bool:
    return keyexpr in ("**", "qnav/**") or keys.keyexpr_matches(keyexpr, key)


def cmd_record(a) -> int:
    if getattr(a, "ros2", False):  # a ROS 2 bag of the ROS 2 graph (services/tools/ros2bag.py)
        from . import ros2bag

        return ros2bag.cmd_record(a)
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
    from . import ros2bag

    if ros2bag.is_ros2_bag(a.file):  # onto the ROS 2 router, as ros2 bag play does
        return ros2bag.cmd_replay(a)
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
