"""One service, or teleoperation, as its own process on a Zenoh bus
(``qnav service``, ``qnav teleop``): build the service from its parameter
layers, bind it to a node and run the host's loop until the run ends or the
process is stopped."""
from __future__ import annotations

import json
import logging
import os
import sys
import threading
import time
from typing import Callable, TextIO

from services.core.robot import STEP_S
from services.launch import registry
from services.launch.config import start_params
from services.runtime.bus import BusOptions
from services.runtime.errors import QnavError
from services.runtime.host import Host
from services.runtime.node import Node
from services.runtime.params import build

log = logging.getLogger("qnav.service")


def run_service(name: str, bus_opts: BusOptions, *, robot: str = "r1", instance: str | None = None,
                seed: int = 0, clock: str = "realtime", dt: float = STEP_S, scenario_path: str | None = None,
                params_path: str | None = None, params_json: str | None = None,
                flags: list[str] | None = None) -> bool:
    """Run service ``name`` until its run ends (lockstep) or it is stopped; True if it ended normally."""
    cls = registry.load(name)
    given = start_params(name, cls.Params, scenario_path=scenario_path, params_path=params_path,
                         params_json=params_json, flags=flags)
    svc = build(cls, name, given)
    bus = bus_opts.open(f"qnav service {name}")
    try:
        node = Node(svc, bus, robot=robot, seed=seed, clock=clock, dt=dt, instance=instance)
    except ValueError as e:
        bus.close()
        raise QnavError(f"qnav service {name}: {e}") from None
    t0 = time.monotonic()
    log.info("%s starting: pid %d, robot %s, %s clock, bus %s; parameters set: %s", node.name, os.getpid(), robot,
             clock, ", ".join(bus_opts.endpoints()) or "from the zenoh config", json.dumps(given, sort_keys=True))
    ok = False
    try:
        ok = Host(bus, [node]).run()  # closes the bus on every path
        return ok
    finally:
        log.info("%s stopped after %.1f s (%s): %d messages in, %d out, %d rejected %s", node.name,
                 time.monotonic() - t0, "run ended" if ok else "stopped", node.msgs_in, node.msgs_out, node.rejects,
                 json.dumps(dict(node.rejects_by_reason), sort_keys=True))


def run_teleop(bus_opts: BusOptions, *, robot: str = "r1", instance: str | None = None,
               params_path: str | None = None, flags: list[str] | None = None, lines: TextIO = sys.stdin,
               say: Callable[[str], None] | None = None) -> None:
    """Teleoperation: one command a line from ``lines`` (see services/teleop); ``say`` echoes them."""
    from services.teleop import HELP, Teleop

    svc = build(Teleop, "teleop", start_params("teleop", Teleop.Params, params_path=params_path, flags=flags))
    bus = bus_opts.open("qnav teleop")
    node = Node(svc, bus, robot=robot, clock="realtime", instance=instance)
    host = Host(bus, [node])
    svc.on_quit = host.request_stop

    def read_lines() -> None:
        if say:
            say(f"qnav teleop on robot {robot}: {HELP}")
        for line in lines:
            try:
                cmd = svc.submit(line)
            except ValueError as e:
                print(f"teleop: {e}", file=sys.stderr, flush=True)
                continue
            if cmd is not None and say:
                say(f"teleop: {cmd[0]}{f' {cmd[1]:g} deg' if cmd[0] == 'move' else ''}")
            if cmd is not None and cmd[0] == "quit":
                return
        svc.submit("quit")  # end of input: release and end

    threading.Thread(target=read_lines, name="teleop-stdin", daemon=True).start()
    host.run()
