"""``qnav foxglove``: live traffic to the Foxglove app over its WebSocket
protocol (foxglove-sdk's server, the viz extra).

A bus client like ``qnav tap``: it validates every message and serves the
valid ones, one Foxglove channel per key, the key as the topic:

- a camera frame's pixels as Foxglove's image (``<key>``, schema
  ``foxglove.RawImage``, protobuf: the Image panel shows the camera), its
  header on ``<key>/header`` (JSON);
- every other message as JSON with its model's JSON Schema (schema
  ``qnav.<Model>``, as in ``qnav record``'s MCAP files), so the Plot panel
  draws bids (``.value``), decisions and the target's imprecision over time,
  and the Raw Messages panel shows sightings, the map and statuses.

Open Foxglove, "Open connection", Foxglove WebSocket, ``ws://HOST:PORT``
(default ``ws://127.0.0.1:8765``).  The egocentric map is drawn only by
``qnav rerun``.
"""
from __future__ import annotations

import json
import queue
import sys
import time

from .live import decode_sample, stop_event, until_stopped
from .recorder import RAW_IMAGE, RAW_IMAGE_FDS, raw_image


class FoxgloveBridge:
    """Turns validated qnav messages into Foxglove channel logs (``fg``: the foxglove module)."""

    def __init__(self, fg) -> None:
        self.fg = fg
        self.channels: dict[str, object] = {}
        self.logged = 0
        self.rejected = 0

    def _channel(self, topic: str, schema_name: str, encoding: str, schema_encoding: str, data: bytes):
        ch = self.channels.get(topic)
        if ch is None:
            schema = self.fg.Schema(name=schema_name, encoding=schema_encoding, data=data)
            ch = self.channels[topic] = self.fg.Channel(topic, schema=schema, message_encoding=encoding)
        return ch

    def handle(self, key: str, payload: bytes, attachment: bytes | None, recv_ns: int | None = None) -> None:
        d = decode_sample(key, payload, attachment)
        if not d.ok:
            self.rejected += 1
            return
        t = recv_ns or time.time_ns()
        model = d.topic.model
        header = attachment if d.topic.binary else payload
        if d.topic.binary:
            msg = d.msg
            if len(payload) != msg.width * msg.height:
                self.rejected += 1
                return
            self._channel(key, RAW_IMAGE, "protobuf", "protobuf", RAW_IMAGE_FDS).log(
                raw_image(msg.stamp, msg.width, msg.height, payload), log_time=t)
            key = key + "/header"
        self._channel(key, f"qnav.{model.__name__}", "json", "jsonschema",
                      json.dumps(model.model_json_schema()).encode()).log(header, log_time=t)
        self.logged += 1


def cmd_foxglove(a) -> int:
    import importlib.util
    import warnings

    if importlib.util.find_spec("foxglove") is None:
        print("qnav foxglove: needs foxglove-sdk, the viz extra: pip install 'qnav[viz]' (uv run installs it for "
              "development)", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove

    bus = a.bus.open(f"qnav {a.cmd}")  # first: no server when no router answers
    try:
        server = foxglove.start_server(name="qnav", host=a.host, port=a.port)
    except Exception as e:
        bus.close()
        print(f"qnav foxglove: cannot serve on {a.host}:{a.port}: {e}", file=sys.stderr)
        return 2
    bridge = FoxgloveBridge(foxglove)
    stop = stop_event()
    q: queue.Queue = queue.Queue(maxsize=10_000)

    def put(k, p, at) -> None:
        try:
            q.put_nowait((time.time_ns(), k, p, at))
        except queue.Full:  # a slow viewer never grows this process
            bridge.rejected += 1

    try:
        bus.subscribe(a.keyexpr, put)
        print(f"qnav foxglove: {a.keyexpr} on ws://{a.host}:{server.port} (Foxglove: Open connection, "
              f"Foxglove WebSocket)", file=sys.stderr, flush=True)
        for t, k, p, at in until_stopped(q, stop, a.duration):
            try:
                bridge.handle(k, p, at, t)
            except Exception as e:  # one odd message never stops the bridge
                print(f"qnav foxglove: {k}: {e}", file=sys.stderr)
    finally:
        bus.close()
        server.stop()
    print(f"qnav foxglove: served {bridge.logged} messages on {len(bridge.channels)} channels "
          f"({bridge.rejected} invalid or dropped)", file=sys.stderr, flush=True)
    return 0
