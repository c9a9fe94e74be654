"""Faults on the robot/off-board link, as in the paper's Fig. 20 split.

Two network namespaces joined by a veth pair stand for the robot computer
and the off-board computer.  The robot's namespace runs its router (the
shipped deploy/robot/router.json5: mutual TLS, access control), the
simulated base and the on-board services (Coordinator, Pilot, Vision,
Visual Memory); the off-board namespace runs its router
(deploy/offboard/router.json5) and the navigation agents (Communicator, Map
Manager, Target Tracker, Risk Manager, Rescuer).  Everything runs in real
time as separate processes, as deployed.

* With 100 ms one-way delay and 10 % loss (tests/support/faultproxy.py between the
  routers: tc netem is missing here) a class-3 trial still reaches the target.
* When the link is cut for 3 s (``ip link set ... down``) the robot stops
  (the Navigation system's bids lapse, the Pilot stops commanding and the
  base's 0.3 s watchdog stops it), and it moves again once the link is back;
  no process on either side dies, and every service is seen alive again
  across the link.

The stop depends on the Pilot: it steers its obstacle avoidance by the
Navigation system's last direction, and when that lapses it may fall back to
an override's motion decision, never to its own avoidance bid (before that
fix it could keep driving itself with no Navigation at all, seen once in five
runs: the robot circled an obstacle for the whole cut).  This test fails if
the robot keeps moving through the cut.

Needs root and ``ip netns``; skipped otherwise.  Run alone with
``uv run pytest tests/system/test_link_faults.py -m link_faults -s`` (``-s`` prints
the measured figures).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time

import pytest

from services.launch.supervisor import Supervisor, qnav_cmd
from tests.support.paths import ROOT

SCENARIO = os.path.join(ROOT, "sim", "scenarios", "class3_landmarks.yaml")
PROXY = os.path.join(ROOT, "tests", "support", "faultproxy.py")
ROBOT_CONF = os.path.join(ROOT, "deploy", "robot", "router.json5")
OFFBOARD_CONF = os.path.join(ROOT, "deploy", "offboard", "router.json5")
ONBOARD = ("coordinator", "pilot", "vision", "visual_memory")
OFFBOARD = ("communicator", "map_manager", "target_tracker", "risk_manager", "rescuer")
ROBOT_IP, OFFBOARD_IP = "10.77.0.1", "10.77.0.2"
PORT = 7447
LOCAL = f"tls/127.0.0.1:{PORT}"
WATCHDOG_S = 0.3   # sim/driver.py DriverParams.watchdog_s
BID_TTL_S = 0.5    # the navigation agents' bid_ttl


def _skip_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns)"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    if shutil.which("openssl") is None:
        return "deploy/make-certs.sh needs openssl"
    probe = f"qnavprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"ip netns is unavailable: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


_SKIP = _skip_reason()
pytestmark = [pytest.mark.link_faults, pytest.mark.skipif(_SKIP is not None, reason=str(_SKIP))]


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


class Split:
    """The two namespaces, their routers and services; ``close`` removes everything."""

    def __init__(self, tmp: str, proxy_args: list[str] | None = None) -> None:
        tag = str(os.getpid())[-6:]
        self.robot_ns, self.off_ns = f"qnav-robot-{tag}", f"qnav-off-{tag}"
        self.robot_if, self.off_if = f"qr{tag}", f"qo{tag}"
        self.tmp = tmp
        self.tls = os.path.join(tmp, "tls")
        self.logs = os.path.join(tmp, "logs")
        self.proxy_args = proxy_args
        self.sup = Supervisor(log_dir=self.logs, env={"QNAV_TLS_DIR": self.tls, "QNAV_LOG": "WARNING",
                                                      "PYTHONUNBUFFERED": "1"})
        self.started = time.monotonic()

    # ---------------------------------------------------------------- setup
    def open(self) -> "Split":
        subprocess.run(["bash", os.path.join(ROOT, "deploy", "make-certs.sh"), self.tls, "--san", f"IP:{ROBOT_IP}"],
                       check=True, capture_output=True, timeout=60)
        _ip("netns", "add", self.robot_ns)
        _ip("netns", "add", self.off_ns)
        _ip("link", "add", self.robot_if, "type", "veth", "peer", "name", self.off_if)
        _ip("link", "set", self.robot_if, "netns", self.robot_ns)
        _ip("link", "set", self.off_if, "netns", self.off_ns)
        for ns, dev, addr in ((self.robot_ns, self.robot_if, ROBOT_IP), (self.off_ns, self.off_if, OFFBOARD_IP)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        return self

    def close(self) -> dict:
        try:
            return self.sup.stop_all(grace=8.0)
        finally:
            for ns in (self.robot_ns, self.off_ns):
                subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    def start(self, ns: str, name: str, args: list[str], identity: str | None = None, python: bool = False):
        env = ["env", f"QNAV_TLS_NAME={identity}"] if identity else []
        cmd = [sys.executable, *args] if python else qnav_cmd(*args)
        return self.sup.start(name, ["ip", "netns", "exec", ns, *env, *cmd])

    def wait_listening(self, ns: str, host: str, port: int, name: str, timeout: float = 30.0) -> None:
        code = ("import socket,sys,time\nend=time.monotonic()+%r\nwhile time.monotonic()<end:\n"
                " try:\n  socket.create_connection((%r,%d),timeout=0.3).close(); sys.exit(0)\n"
                " except OSError: time.sleep(0.05)\nsys.exit(1)\n") % (timeout, host, port)
        r = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code], timeout=timeout + 10)
        if r.returncode != 0:
            raise AssertionError(f"{name} did not listen on {host}:{port} in {ns}: {self.log_tail(name)}")
        self.assert_running(name)

    def assert_running(self, *names: str) -> None:
        dead = {n: rc for n, rc in self.sup.poll().items() if not names or n in names}
        assert not dead, f"exited: {dead}; " + "; ".join(f"{n}: {self.log_tail(n)}" for n in dead)

    def log_tail(self, name: str, n: int = 1500) -> str:
        path = os.path.join(self.logs, f"{name}.log")
        if not os.path.exists(path):
            return "(no log)"
        with open(path, errors="replace") as f:
            return f.read()[-n:]

    def start_system(self, start: int = 0, seed: int = 0) -> None:
        """Routers, the link, every service; returns once all are seen alive from the robot."""
        self.start(self.robot_ns, "robot-router", ["router", "--zenoh-config", ROBOT_CONF, "--tls-dir", self.tls,
                                                   "--tls-name", "robot-router"])
        self.wait_listening(self.robot_ns, "127.0.0.1", PORT, "robot-router")
        robot_ep = f"tls/{ROBOT_IP}:{PORT}"
        if self.proxy_args is not None:
            self.start(self.off_ns, "faultproxy", [PROXY, "--listen", "127.0.0.1:17447", "--upstream",
                                                   f"{ROBOT_IP}:{PORT}", "--stats",
                                                   os.path.join(self.tmp, "proxy.json"), *self.proxy_args],
                       python=True)
            stats = os.path.join(self.tmp, "proxy.json")  # written once it listens (a probe would count as a connection)
            end = time.monotonic() + 20
            while not os.path.exists(stats) and time.monotonic() < end:
                self.assert_running("faultproxy")
                time.sleep(0.05)
            assert os.path.exists(stats), f"the proxy did not start: {self.log_tail('faultproxy')}"
            robot_ep = "tls/127.0.0.1:17447"  # the robot router's certificate names 127.0.0.1 too
        self.start(self.off_ns, "offboard-router", ["router", "--zenoh-config", OFFBOARD_CONF, "--tls-dir", self.tls,
                                                    "--tls-name", "offboard-router", "--connect", robot_ep])
        self.wait_listening(self.off_ns, "127.0.0.1", PORT, "offboard-router")
        for ns, names in ((self.robot_ns, ONBOARD), (self.off_ns, OFFBOARD)):
            for s in names:
                self.start(ns, s, ["service", s, "--connect", LOCAL, "--clock", "realtime", "--seed", str(seed),
                                   "--scenario", SCENARIO])
        self.wait_all_alive(timeout=60)
        self.sim_args = ["sim", SCENARIO, "--start", str(start), "--seed", str(seed), "--connect", LOCAL,
                         "--clock", "realtime", "--max-time", "100", "--record", os.path.join(self.tmp, "trial.json")]

    def alive_from_robot(self) -> set[str]:
        """The services whose liveliness tokens the robot's router knows (``qnav ls``)."""
        r = subprocess.run(["ip", "netns", "exec", self.robot_ns, "env", "QNAV_TLS_NAME=operator",
                            *qnav_cmd("ls", "--json", "--wait", "2", "--connect", LOCAL)],
                           capture_output=True, text=True, timeout=30, cwd=ROOT,
                           env={**os.environ, "QNAV_TLS_DIR": self.tls})
        if r.returncode != 0:
            return set()
        table = json.loads(r.stdout or "{}")
        return {s for s, row in table.get("r1", {}).items() if row.get("alive")}

    def wait_all_alive(self, timeout: float) -> float:
        t0 = time.monotonic()
        want = set(ONBOARD) | set(OFFBOARD)
        seen: set[str] = set()
        while time.monotonic() - t0 < timeout:
            self.assert_running()
            seen = self.alive_from_robot()
            if want <= seen:
                return time.monotonic() - t0
            time.sleep(0.5)
        raise AssertionError(f"not alive across the link after {timeout} s: {sorted(want - seen)}")

    def start_sim(self):
        return self.start(self.robot_ns, "sim", self.sim_args, identity="base")

    def tap(self, name: str, keyexpr: str):
        return self.start(self.robot_ns, name, ["tap", keyexpr, "--json", "--connect", LOCAL], identity="operator")

    def wait_tapping(self, name: str, timeout: float = 30.0) -> None:
        """Until the tap ``name`` has subscribed (it says so on stderr, in its log)."""
        end = time.monotonic() + timeout
        while "qnav tap: " not in self.log_tail(name, 100_000):
            self.assert_running(name)
            if time.monotonic() > end:
                raise AssertionError(f"{name} did not subscribe within {timeout} s: {self.log_tail(name)}")
            time.sleep(0.05)

    def tapped(self, name: str) -> list[dict]:
        out = []
        path = os.path.join(self.logs, f"{name}.log")
        if os.path.exists(path):
            with open(path, errors="replace") as f:
                for line in f:
                    if line.startswith("{"):
                        try:
                            out.append(json.loads(line))
                        except json.JSONDecodeError:
                            pass  # the last line may be half written
        return out

    def wait_sim(self, timeout: float) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            rcs = self.sup.poll()
            if "sim" in rcs:
                break
            others = {n: rc for n, rc in rcs.items() if n != "sim"}
            assert not others, f"exited during the run: {others}; " + "; ".join(
                f"{n}: {self.log_tail(n)}" for n in others)
            time.sleep(0.2)
        else:
            raise AssertionError(f"the trial did not end within {timeout} s: {self.log_tail('sim')}")
        path = os.path.join(self.tmp, "trial.json")
        assert os.path.exists(path), f"no trial record: {self.log_tail('sim')}"
        with open(path) as f:
            return json.load(f)


def _speeds(odom: list[dict]) -> list[tuple[float, float]]:
    """(receive time, speed) of each odometry message: m/s, a turn counting its 0.3 m lever."""
    out = []
    for o in odom:
        m = o.get("msg")
        if not m or not m["dt"]:
            continue
        c = lambda f: 0.5 * (f["lo"][-1] + f["hi"][-1])  # noqa: E731
        v = math.hypot(c(m["dx"]), c(m["dy"])) / m["dt"]
        w = abs(c(m["dyaw"])) / m["dt"]
        out.append((o["recv"], v + 0.3 * w))
    return out


MOVING = 0.03  # m/s: odometry's noise floor when standing is about 0.003


@pytest.mark.timeout(170)
def test_class3_reaches_the_target_over_a_slow_lossy_link(tmp_path):
    split = Split(str(tmp_path), proxy_args=["--delay", "0.1", "--loss", "0.1", "--seed", "7"])
    try:
        split.open()
        t0 = time.monotonic()
        split.start_system(start=0)
        t_ready = time.monotonic() - t0
        split.start_sim()
        t1 = time.monotonic()
        rec = split.wait_sim(timeout=120)
        run_s = time.monotonic() - t1
        split.assert_running(*ONBOARD, *OFFBOARD, "robot-router", "offboard-router", "faultproxy")
        with open(os.path.join(str(tmp_path), "proxy.json")) as f:
            px = json.load(f)
        print(f"\n[link 100 ms + 10 % loss] {rec['scenario']} start {rec['start']}: reached={rec['reached']} "
              f"failure={rec['failure']} sim {rec['sim_time_s']:.1f} s, wall {run_s:.1f} s (set-up {t_ready:.1f} s); "
              f"proxy: {px}")
        assert rec["reached"], f"{rec['failure']}: {split.log_tail('sim')}"
        # the faults were really there
        assert px["segments"] > 500
        assert 0.05 < px["loss_rate"] < 0.16, px
    finally:
        split.close()


@pytest.mark.timeout(170)
def test_cut_link_stops_the_robot_and_it_resumes_when_the_link_returns(tmp_path):
    split = Split(str(tmp_path))
    try:
        split.open()
        split.start_system(start=0)
        split.tap("tap-odom", "qnav/r1/base/odom")
        split.tap("tap-decision", "qnav/r1/coordinator/decision")
        split.wait_tapping("tap-odom")
        split.wait_tapping("tap-decision")
        split.start_sim()
        # cut once the robot has been driving under the Navigation system for a second
        end = time.monotonic() + 60
        while time.monotonic() < end:
            sp = _speeds(split.tapped("tap-odom"))
            recent = [v for t, v in sp if t > time.time() - 1.0]
            nav = [d for d in split.tapped("tap-decision")
                   if d.get("msg", {}).get("resource") == "motion" and d["msg"].get("winner") == "communicator"]
            if len(recent) >= 10 and min(recent) > MOVING and nav:
                break
            split.assert_running()
            time.sleep(0.1)
        else:
            raise AssertionError("the robot never drove under the Navigation system")
        _ip("-n", split.robot_ns, "link", "set", split.robot_if, "down")
        t_cut = time.time()
        time.sleep(3.0)
        _ip("-n", split.robot_ns, "link", "set", split.robot_if, "up")
        t_up = time.time()
        # the robot moves again
        end = time.monotonic() + 30
        t_resume = None
        while time.monotonic() < end and t_resume is None:
            split.assert_running()
            t_resume = next((t for t, v in _speeds(split.tapped("tap-odom")) if t > t_up and v > MOVING), None)
            time.sleep(0.1)
        realive = split.wait_all_alive(timeout=20)
        rec = split.wait_sim(timeout=100)
        split.assert_running(*ONBOARD, *OFFBOARD, "robot-router", "offboard-router")

        sp = _speeds(split.tapped("tap-odom"))
        during = [(t, v) for t, v in sp if t_cut <= t <= t_up]
        t_stop = next((t for t, v in during if all(v2 <= MOVING for t2, v2 in during if t2 >= t)), None)
        motion = [(d["recv"], d["msg"].get("winner")) for d in split.tapped("tap-decision")
                  if d.get("msg", {}).get("resource") == "motion"]
        last_nav = max((t for t, w in motion if w == "communicator" and t <= t_up), default=None)
        # the last motion decision with a winner: after it the Pilot stops commanding the base
        last_cmd = max((t for t, w in motion if w is not None and t <= (t_stop or t_up)), default=None)
        winners_in_cut: dict[str, int] = {}
        for t, w in motion:
            if last_nav is not None and last_nav < t <= t_up and w is not None:
                winners_in_cut[w] = winners_in_cut.get(w, 0) + 1
        figures = {"t_cut": t_cut, "t_up": t_up, "t_stop": t_stop, "t_resume": t_resume, "last_nav": last_nav,
                   "last_cmd": last_cmd, "winners_after_navigation_lapsed": winners_in_cut,
                   "stop_after_cut_s": t_stop - t_cut if t_stop else None,
                   "stop_after_last_command_s": t_stop - last_cmd if t_stop and last_cmd else None,
                   "resume_after_link_s": t_resume - t_up if t_resume else None, "realive_s": realive,
                   "reached": rec["reached"], "sim_time_s": rec["sim_time_s"]}
        with open(os.path.join(str(tmp_path), "figures.json"), "w") as f:
            json.dump(figures, f, indent=2)
        print(f"\n[link cut 3 s] {json.dumps(figures)}")
        assert last_nav is not None and last_nav - t_cut <= BID_TTL_S + 0.15, "the Navigation system's bids outlived their TTL"
        assert t_stop is not None, (
            f"the robot did not stop while the link was cut: after the Navigation system's last bid lapsed the motion "
            f"decisions went to {winners_in_cut} (the Pilot driving on its own avoidance bids?)")
        # the Navigation system's last bid lapses (TTL 0.5 s from its stamp), a Pilot avoidance bid it
        # steered may outlive it by its own TTL, then the Pilot stops commanding and the base's watchdog stops it
        assert t_stop - t_cut <= 2 * BID_TTL_S + 0.2 + WATCHDOG_S + 0.3, t_stop - t_cut
        # after the last command: up to a Pilot tick (0.1 s), the watchdog, the base slowing down and an odometry period
        assert t_stop - last_cmd <= WATCHDOG_S + 0.45, (t_stop, last_cmd)
        assert t_resume is not None, "the robot did not move again after the link returned"
        assert t_resume - t_up < 10.0
        assert rec["reached"], rec["failure"]
    finally:
        split.close()
