"""qnav foxglove against a real router, read by an independent Foxglove
WebSocket client (the websockets library speaking the protocol, google.protobuf
decoding the camera from the schema the server advertises)."""
from __future__ import annotations

import base64
import json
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


@pytest.mark.timeout(90)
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
                                         "--duration", "40"), cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        while "ws://" not in (line := proc.stderr.readline()):
            assert line, "the bridge ended before it served"
        bus = ZenohBus(connect=[ep])

        def publish() -> None:
            i = 0
            while not stop.is_set():
                for k, p, a in (_frame("fxbot", i, w=16, h=12), _cmd("fxbot", i)):
                    bus.publish(k, p, a)
                bus.publish("qnav/fxbot/pilot/bid", BAD_BID)  # invalid: never served
                i += 1
                stop.wait(0.1)

        threading.Thread(target=publish, daemon=True).start()
        chans: dict[str, dict] = {}
        got: dict[str, list[bytes]] = {}
        with connect(f"ws://127.0.0.1:{ws_port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                     open_timeout=10) as ws:
            subs: dict[int, str] = {}
            end = time.monotonic() + 30
            while time.monotonic() < end and not (len(got.get("qnav/fxbot/base/frame", [])) >= 3
                                                   and len(got.get("qnav/fxbot/pilot/cmd_vel", [])) >= 3):
                msg = ws.recv(timeout=10)
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m.get("op") == "advertise":
                        new = []
                        for c in m["channels"]:
                            chans[c["topic"]] = c
                            subs[len(subs) + 1] = c["topic"]
                            new.append({"id": len(subs), "channelId": c["id"]})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif msg[0] == 1:  # message data: op, subscription id, timestamp, payload
                    sub_id, _ts = struct.unpack_from("<IQ", msg, 1)
                    got.setdefault(subs[sub_id], []).append(msg[13:])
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
