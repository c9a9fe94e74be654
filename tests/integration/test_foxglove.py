"""qnav foxglove against a real router, read by an independent Foxglove
WebSocket client (the websockets library speaking the protocol, google.protobuf
decoding the camera and the egocentric map from the schemas the server advertises)."""
from __future__ import annotations

import base64
import json
import math
import os
import signal
import struct
import subprocess
import threading
import time

import pytest

from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.runtime.bus import ZenohBus
from tests.support.paths import ROOT
from tests.support.samples import BAD_BID
from tests.support.samples import cmd as _cmd
from tests.support.samples import frame as _frame
from tests.support.samples import fuzzy

CORES = {1: (2.0, 0.0), 2: (2.0, 0.5), 3: (3.0, -0.4)}  # code: (distance core, heading core)


def _map(robot: str, seq: int) -> list[tuple[str, bytes, None]]:
    """The Map Manager's located landmarks 1-3 and a snapshot: region (1, 2, 3), edge 1-2 blocked."""
    from schemas import keys
    from schemas.messages import LandmarkSighting, MapSnapshot, Sightings

    loc = Sightings(stamp=seq * 0.1, sender="map_manager", seq=seq, sightings=tuple(
        LandmarkSighting(code=c, distance=fuzzy(d, 0.3), heading=fuzzy(h, 0.1), source="map")
        for c, (d, h) in CORES.items()))
    snap = MapSnapshot(stamp=seq * 0.1, sender="map_manager", seq=seq, regions=((1, 2, 3),), blocked=((1, 2),),
                       located=(1, 2, 3))
    return [(keys.key(robot, "map_manager", "locations"), loc.model_dump_json().encode(), None),
            (keys.key(robot, "map_manager", "snapshot"), snap.model_dump_json().encode(), None)]


@pytest.mark.timeout(120)
def test_the_foxglove_bridge_serves_the_camera_and_typed_messages(tmp_path):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from websockets.sync.client import connect

    port, ws_port = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    bus = proc = None
    stop = threading.Event()
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        proc = subprocess.Popen(qnav_cmd("foxglove", "qnav/fxbot/**", "--connect", ep, "--port", str(ws_port),
                                         "--duration", "90"), cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        while "ws://" not in (line := proc.stderr.readline()):
            assert line, "the bridge ended before it served"
        bus = ZenohBus(connect=[ep])

        def publish() -> None:
            i = 0
            while not stop.is_set():
                for k, p, a in (_frame("fxbot", i, w=16, h=12), _cmd("fxbot", i), *_map("fxbot", i)):
                    bus.publish(k, p, a)
                bus.publish("qnav/fxbot/pilot/bid", BAD_BID)  # invalid: never served
                i += 1
                stop.wait(0.1)

        threading.Thread(target=publish, daemon=True).start()
        chans: dict[str, dict] = {}
        got: dict[str, list[bytes]] = {}
        said: list[str] = []  # the server's status messages, for the failure message
        want_n = {"qnav/fxbot/base/frame": 3, "qnav/fxbot/pilot/cmd_vel": 3, "ego/map": 6}

        def short() -> bool:
            return any(len(got.get(t, [])) < n for t, n in want_n.items())

        end = time.monotonic() + 60
        for _viewer in range(3):  # foxglove-sdk 0.30 can advertise a channel made while a viewer subscribes and
            # then answer "Unknown channel ID" to that viewer for good; a viewer that reconnects gets it
            with connect(f"ws://127.0.0.1:{ws_port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                         open_timeout=10) as ws:
                subs: dict[int, str] = {}
                subscribed: set[int] = set()  # channel ids: one subscription each, even if advertised twice
                unknown = False
                while time.monotonic() < end and short() and not unknown:
                    msg = ws.recv(timeout=20)
                    if isinstance(msg, str):
                        m = json.loads(msg)
                        if m.get("op") == "advertise":
                            new = []
                            for c in m["channels"]:
                                chans[c["topic"]] = c
                                if c["id"] not in subscribed:
                                    subscribed.add(c["id"])
                                    subs[len(subs) + 1] = c["topic"]
                                    new.append({"id": len(subs), "channelId": c["id"]})
                            if new:
                                ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                        elif m.get("op") == "status":
                            said.append(m.get("message", ""))
                            unknown = said[-1].startswith("Unknown channel ID")
                    elif msg[0] == 1:  # message data: op, subscription id, timestamp, payload
                        sub_id, _ts = struct.unpack_from("<IQ", msg, 1)
                        got.setdefault(subs[sub_id], []).append(msg[13:])
            if not short():
                break
        counts = {t: len(v) for t, v in got.items()}
        assert not short(), (counts, sorted(chans), said)
        assert "qnav/fxbot/pilot/bid" not in chans  # only invalid bids were sent
        cam = chans["qnav/fxbot/base/frame"]
        assert (cam["encoding"], cam["schemaName"]) == ("protobuf", "foxglove.RawImage")
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(cam["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        raw = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.RawImage"))
        img = raw.FromString(got["qnav/fxbot/base/frame"][-1])
        assert (img.width, img.height, img.encoding, img.frame_id) == (16, 12, "mono8", "camera")
        seq = round((img.timestamp.seconds + img.timestamp.nanos / 1e9) / 0.1)
        assert img.data == _frame("fxbot", seq, w=16, h=12)[1]
        # the egocentric map: Foxglove's scene update in frame ego (x forward, y left)
        ego = chans["ego/map"]
        assert (ego["encoding"], ego["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
        pool = descriptor_pool.DescriptorPool()
        for fd in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ego["schema"])).file:
            pool.Add(fd)
        scene = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))
        ents = {e.id: e for data in got["ego/map"] for e in scene.FromString(data).entities}
        assert {"map", "triangles", "blocked"} <= set(ents) and all(e.frame_id == "ego" for e in ents.values())
        want = {str(c): (d * math.cos(h), d * math.sin(h)) for c, (d, h) in CORES.items()}
        landmarks = ents["map"]
        labels = {t.text: (t.pose.position.x, t.pose.position.y) for t in landmarks.texts}
        assert sorted(labels) == sorted(want) and all(labels[c] == pytest.approx(want[c]) for c in want)
        assert len(landmarks.spheres) == 3 and len(landmarks.lines) == 3  # a core and a fuzzy region each
        for line, (d, h) in zip(landmarks.lines, CORES.values()):  # the region: the sector of the supports
            r = [math.hypot(p.x, p.y) for p in line.points]
            assert min(r) == pytest.approx(d - 0.3) and max(r) == pytest.approx(d + 0.3)
        (tri,) = ents["triangles"].lines
        assert [c for p in tri.points for c in (p.x, p.y)] == pytest.approx([*want["1"], *want["2"], *want["3"]])
        (edge,) = ents["blocked"].lines
        assert [c for p in edge.points for c in (p.x, p.y)] == pytest.approx([*want["1"], *want["2"]])
        cmd = chans["qnav/fxbot/pilot/cmd_vel"]
        assert (cmd["encoding"], cmd["schemaName"]) == ("json", "qnav.MotionCommand")
        assert json.loads(cmd["schema"])["title"] == "MotionCommand"
        assert json.loads(got["qnav/fxbot/pilot/cmd_vel"][-1])["v"] == 0.25
        assert chans["qnav/fxbot/base/frame/header"]["schemaName"] == "qnav.CameraFrameHeader"
        stop.set()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "channels" in err and "invalid or dropped" in err
    finally:
        stop.set()
        if bus is not None:
            bus.close()
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        sup.stop_all()
