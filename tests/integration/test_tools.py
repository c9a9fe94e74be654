"""qnav ls, tap, hz, record, replay and rerun against a real router (and a real service); decoding
and rendering without a bus: tests/unit/test_tools_render.py."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Odometry
from services.runtime.bus import ZenohBus
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from tests.support.paths import ROOT
from tests.support.samples import BAD_BID
from tests.support.samples import cmd as _cmd
from tests.support.samples import frame as _frame
from tests.support.samples import fuzzy as _fuzzy
from tests.support.wait import wait_until
from tests.support.zenoh import wait_matched


@pytest.fixture(scope="module")
def router():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        yield ep
    finally:
        sup.stop_all()


def _run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run(qnav_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _popen(*args: str, text: bool = True) -> subprocess.Popen:
    return subprocess.Popen(qnav_cmd(*args), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=text,
                            start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


# ----------------------------------------------------------------------- ls
@pytest.mark.timeout(60)
def test_ls_shows_a_live_service_with_its_status(router):
    sup = Supervisor()
    bus = None
    try:
        sup.start("coordinator", qnav_cmd("service", "coordinator", "--robot", "lsbot", "--connect", router))
        bus = ZenohBus(connect=[router])
        alive = threading.Event()
        bus.watch_alive(keys.alive_key("lsbot", "coordinator"), lambda k, up: alive.set() if up else alive.clear())
        assert alive.wait(20), "the coordinator never came up"
        bus.publish("qnav/lsbot/pilot/bid", BAD_BID)  # dropped and counted as a reject
        end = time.monotonic() + 15
        row = {}
        while time.monotonic() < end:
            r = _run("ls", "--connect", router, "--robot", "lsbot", "--json", "--wait", "3")
            assert r.returncode == 0, r.stderr
            row = json.loads(r.stdout).get("lsbot", {}).get("coordinator", {})
            if row.get("rejects") == 1:
                break
            time.sleep(0.3)
        assert row["alive"] is True and row["state"] == "running" and row["lifecycle"] == "active"
        assert row["clock"] == "realtime"
        assert row["rejects"] == 1 and row["rejects_by_reason"] == {"missing": 1}
        assert row["msgs_out"] > 0 and row["uptime_s"] > 0 and row["pid"] > 0 and "bids" in row
        text = _run("ls", "--connect", router, "--robot", "lsbot", "--wait", "3")
        assert text.returncode == 0
        assert "robot lsbot: 1 alive" in text.stdout
        line = next(ln for ln in text.stdout.splitlines() if "coordinator" in ln)
        assert "yes" in line and "active" in line and "{'missing': 1}" in line
        # a robot with nothing alive
        none = _run("ls", "--connect", router, "--robot", "nobody", "--wait", "0.5")
        assert none.returncode == 1 and "no live services" in none.stderr
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


# ---------------------------------------------------------------------- tap
@pytest.mark.timeout(60)
def test_tap_decodes_messages_and_shows_a_malformed_one_as_rejected(router):
    bus = ZenohBus(connect=[router])
    as_json = _popen("tap", "qnav/tapbot/**", "--connect", router, "--json", "--count", "9")
    as_text = _popen("tap", "qnav/tapbot/**", "--connect", router, "--count", "9")
    no_frames = _popen("tap", "qnav/tapbot/**", "--connect", router, "--json", "--count", "4", "--no-frames")
    procs = (as_json, as_text, no_frames)
    try:
        seq = 0
        end = time.monotonic() + 30
        while time.monotonic() < end and any(p.poll() is None for p in procs):
            for k, p, a in (_cmd("tapbot", seq), ("qnav/tapbot/pilot/bid", BAD_BID, None), _frame("tapbot", seq)):
                bus.publish(k, p, a)
            seq += 1
            time.sleep(0.1)
        outs = [p.communicate(timeout=10) for p in procs]
        assert all(p.returncode == 0 for p in procs), outs
    finally:
        bus.close()
        for p in procs:
            _kill(p)
    rows = [json.loads(ln) for ln in outs[0][0].splitlines()]
    assert len(rows) == 9
    cmd = next(r for r in rows if r["key"] == "qnav/tapbot/pilot/cmd_vel")
    assert cmd["ok"] and cmd["model"] == "MotionCommand" and cmd["msg"]["v"] == 0.25 and cmd["sender"] == "pilot"
    bad = next(r for r in rows if r["key"] == "qnav/tapbot/pilot/bid")
    assert bad["ok"] is False and bad["reason"] == "missing" and "at " in bad["detail"]
    frame = next(r for r in rows if r["key"] == "qnav/tapbot/base/frame")
    assert frame["ok"] and frame["payload_bytes"] == 48 and frame["msg"]["width"] == 8
    assert "pixels" not in json.dumps(frame)
    text = outs[1][0].splitlines()
    assert len(text) == 9
    assert any("qnav/tapbot/pilot/cmd_vel pilot #" in ln and "v=0.25 w=-0.5" in ln for ln in text)
    assert any("REJECTED qnav/tapbot/pilot/bid from pilot: missing" in ln for ln in text)
    assert any("qnav/tapbot/base/frame base" in ln and "width=8 height=6" in ln and "<48 bytes>" in ln for ln in text)
    nf = [json.loads(ln) for ln in outs[2][0].splitlines()]
    assert len(nf) == 4 and not any(r["key"].endswith("/frame") for r in nf)


# ----------------------------------------------------------------------- hz
@pytest.mark.timeout(60)
def test_hz_reports_the_rate_published(router):
    bus = ZenohBus(connect=[router])
    proc = _popen("hz", "qnav/hzbot/**", "--connect", router, "--json", "--window", "2", "--duration", "4")
    try:
        seq = 0
        t0 = time.monotonic()
        end = t0 + 30
        while time.monotonic() < end and proc.poll() is None:
            bus.publish(*_cmd("hzbot", seq)[:2])
            if seq % 4 == 0:
                bus.publish(*_frame("hzbot", seq))
            seq += 1
            time.sleep(max(0.0, t0 + seq * 0.05 - time.monotonic()))  # 20 Hz, frames at 5 Hz
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
    finally:
        bus.close()
        _kill(proc)
    reports = [json.loads(ln) for ln in out.splitlines()]
    assert len(reports) >= 3
    last = reports[-1]["keys"]
    cmd, frame = last["qnav/hzbot/pilot/cmd_vel"], last["qnav/hzbot/base/frame"]
    assert 14 <= cmd["hz"] <= 26, cmd
    assert 3 <= frame["hz"] <= 7, frame
    size = len(_cmd("hzbot", 0)[1])
    assert 0.5 * 20 * size <= cmd["bytes_per_s"] <= 1.5 * 20 * size, cmd
    assert frame["bytes_per_s"] > 5 * 48 * 0.5


# ---------------------------------------------------------- record, replay
@pytest.mark.timeout(90)
def test_record_then_replay_round_trips_every_message(router, tmp_path):
    from mcap.reader import make_reader

    from services.tools.recorder import raw_image_data

    path = str(tmp_path / "run.mcap")
    sent: list[tuple[str, bytes, bytes | None]] = []
    for i in range(30):
        if i % 3 == 0:
            sent.append(_frame("recbot", i))
        elif i == 7:
            sent.append(("qnav/recbot/pilot/bid", BAD_BID, None))  # malformed: recorded as it was
        elif i == 11:
            sent.append(("qnav/recbot/someone/unknown_topic", b"\x00\x01 not ours", None))
        else:
            sent.append(_cmd("recbot", i))
    gap = 0.05
    bus = ZenohBus(connect=[router])
    # a second session sees what the router forwards: every 4-chunk key of recbot (not the recorder's
    # probe key below), and later what the replay publishes
    got: list[tuple[float, str, bytes, bytes | None]] = []
    watch = ZenohBus(connect=[router])
    watch.subscribe("qnav/recbot/*/*", lambda k, p, a: got.append((time.monotonic(), k, p, a)))
    rec = replay = None
    try:
        wait_matched(bus, "qnav/recbot/pilot/cmd_vel")  # only the watch subscribes so far
        rec = _popen("record", path, "qnav/recbot/**", "--connect", router)
        assert "qnav record:" in rec.stderr.readline()
        wait_matched(bus, "qnav/recbot/probe/only/the/recorder")  # the recorder's subscription reached the router
        for k, p, a in sent:
            bus.publish(k, p, a)
            time.sleep(gap)
        wait_until(lambda: len(got) >= len(sent), 10, "the router forwarding every message")
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=15)
        assert rec.returncode == 0, err
        assert "30 messages" in err

        # the file is plain MCAP: schemas, channels and messages for any reader
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert summary.statistics.message_count == 30 + 10  # ten frames have a pixel part
            schemas = {s.name: s for s in summary.schemas.values()}
            assert {"qnav.MotionCommand", "qnav.CameraFrameHeader", "qnav.Bid"} <= set(schemas)
            assert all(s.encoding == "jsonschema" for n, s in schemas.items() if n.startswith("qnav."))
            assert schemas["foxglove.RawImage"].encoding == "protobuf"  # the camera, for Foxglove
            assert json.loads(schemas["qnav.MotionCommand"].data)["title"] == "MotionCommand"
            chans = {c.topic: c for c in summary.channels.values()}
            assert chans["qnav/recbot/pilot/cmd_vel"].message_encoding == "json"
            assert chans["qnav/recbot/base/frame"].message_encoding == "json"
            assert chans["qnav/recbot/base/frame#payload"].message_encoding == "protobuf"
            assert chans["qnav/recbot/base/frame#payload"].metadata == {"qnav_key": "qnav/recbot/base/frame",
                                                                        "qnav_part": "payload",
                                                                        "qnav_wrapped": "foxglove.RawImage"}
            msgs = list(reader.iter_messages())
            cmds = [m for s, c, m in msgs if c.topic == "qnav/recbot/pilot/cmd_vel"]
            assert len(cmds) == 18 and json.loads(cmds[0].data)["v"] == 0.25
            assert cmds[0].publish_time == int(json.loads(cmds[0].data)["stamp"] * 1e9)
            pix = [raw_image_data(m.data) for s, c, m in msgs if c.topic.endswith("#payload")]
            assert pix == [p for k, p, a in sent if a is not None]
            times = [m.log_time for s, c, m in reader.iter_messages(log_time_order=False)]
            assert times == sorted(times)
            assert abs((times[-1] - times[0]) / 1e9 - 29 * gap) < 1.0

        # back onto the bus, at twice the speed (the watch's subscription is known to the router)
        got.clear()
        replay = _popen("replay", path, "--connect", router, "--speed", "2")
        _, err = replay.communicate(timeout=30)
        assert replay.returncode == 0, err
        end = time.monotonic() + 5
        while time.monotonic() < end and len(got) < len(sent):
            time.sleep(0.05)
        assert [(k, p, a) for _, k, p, a in got] == sent
        span = got[-1][0] - got[0][0]
        assert 0.3 * 29 * gap / 2 < span < 29 * gap / 2 + 1.0, span

        # a key expression replays only part of the file, as fast as it can
        got.clear()
        only = _run("replay", path, "qnav/recbot/base/*", "--connect", router, "--speed", "0")
        assert only.returncode == 0, only.stderr
        end = time.monotonic() + 5
        while time.monotonic() < end and len(got) < 10:
            time.sleep(0.05)
        time.sleep(0.2)
        assert [(k, p, a) for _, k, p, a in got] == [s for s in sent if s[0].endswith("/base/frame")]
    finally:
        bus.close()
        watch.close()
        if rec is not None:
            _kill(rec)
        if replay is not None:
            _kill(replay)


@pytest.mark.timeout(30)
def test_the_tools_say_so_in_one_line_when_no_router_answers(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "never.mcap"
    for args in (("ls",), ("tap",), ("hz",), ("record", str(path))):
        r = _run(*args, "--connect", ep)
        assert r.returncode == 3 and "cannot open a Zenoh session" in r.stderr and "Traceback" not in r.stderr, r
    assert not path.exists()


# -------------------------------------------------------------------- rerun
@pytest.mark.timeout(90)
def test_the_rerun_bridge_writes_map_camera_and_bids_to_an_rrd_file(router, tmp_path):
    import sys

    from schemas.messages import Bid, Decision, LandmarkSighting, MapSnapshot, Sightings, TargetStatus
    from services.tools.rerun_bridge import analytics_off_env

    rrd = str(tmp_path / "live.rrd")
    proc = _popen("rerun", "qnav/rrbot/**", "--connect", router, "--save", rrd, "--duration", "6")
    bus = ZenohBus(connect=[router])
    try:
        while not (line := proc.stderr.readline()).startswith("qnav rerun: qnav/rrbot/**"):
            assert line, "the bridge ended before it subscribed"
        wait_matched(bus, "qnav/rrbot/base/odom")  # the bridge's subscription reached the router

        def seen(code: int, d: float, h: float, source: str = "vision") -> LandmarkSighting:
            return LandmarkSighting(code=code, distance=_fuzzy(d, 0.3), heading=_fuzzy(h, 0.05), source=source)

        for i in range(5):
            t = 1.0 + i * 0.1
            msgs = [
                ("base/odom", Odometry(stamp=t, sender="base", seq=i, dx=_fuzzy(0.05, 0.01), dy=_fuzzy(0.0, 0.0),
                                       dyaw=_fuzzy(0.02, 0.01), dt=0.1)),
                ("vision/sightings", Sightings(stamp=t, sender="vision", seq=i, pan=0.0, tilt=0.0,
                                               sightings=(seen(3, 2.0, 0.1),))),
                ("map_manager/locations", Sightings(stamp=t, sender="map_manager", seq=i, sightings=(
                    seen(1, 2.0, 0.5, "map"), seen(2, 3.0, -0.4, "map"), seen(3, 2.0, 0.1, "map")))),
                ("map_manager/snapshot", MapSnapshot(stamp=t, sender="map_manager", seq=i, regions=((1, 2, 3),),
                                                     blocked=((1, 2),))),
                ("pilot/bid", Bid(stamp=t, sender="pilot", seq=i, bidder="pilot", resource="motion",
                                  action={"kind": "move", "direction": 0.2}, value=0.4 + 0.1 * i)),
                ("risk_manager/nav_bid", Bid(stamp=t, sender="risk_manager", seq=i, bidder="risk_manager",
                                             resource="camera", action={"kind": "look", "pan": 0.5}, value=0.7)),
                ("coordinator/decision", Decision(stamp=t, sender="coordinator", seq=i, resource="motion",
                                                  winner="pilot", value=0.4 + 0.1 * i)),
                ("target_tracker/tracking", TargetStatus(stamp=t, sender="target_tracker", seq=i, imprecision=0.3)),
            ]
            k, px, hdr = _frame("rrbot", i)
            bus.publish(k, px, hdr)
            for path, m in msgs:
                bus.publish(f"qnav/rrbot/{path}", m.model_dump_json().encode())
            bus.publish("qnav/rrbot/pilot/bid", BAD_BID)  # ignored, never fatal
            time.sleep(0.1)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "logged 45 messages" in err
    finally:
        bus.close()
        _kill(proc)
    env = {**os.environ, **analytics_off_env(str(tmp_path / "rerun-config"))}
    rerun_cli = os.path.join(os.path.dirname(sys.executable), "rerun")
    out = subprocess.run([rerun_cli, "rrd", "print", rrd], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    for entity in ("/camera/image", "/camera/detections", "/ego/vision/regions", "/ego/map/cores",
                   "/ego/map/triangles", "/ego/map/blocked", "/odom/path", "/odom/robot", "/bids/robot/motion/pilot",
                   "/bids/nav/camera/risk_manager", "/decisions/robot/motion", "/target/imprecision"):
        assert f" - {entity} - " in out.stdout, entity
    assert "/camera/image - data columns: [EncodedImage:blob EncodedImage:media_type]" in out.stdout  # JPEG frames
    # the curated layout travels in the file: a blueprint store with the bridge's views
    assert "Blueprint," in out.stdout and "ViewBlueprint:space_origin" in out.stdout
    assert out.stdout.count("ContainerBlueprint:container_kind") >= 4  # the columns and their tabs
