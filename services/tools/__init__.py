"""Tools that tap live traffic: ``qnav ls``, ``tap``, ``hz``, ``record``, ``replay``.

They are plain Zenoh clients of the bus, like any service, but they declare
no liveliness token and publish nothing (except ``replay``).  Every one of
them closes its session on every exit path: Ctrl-C, SIGTERM, ``--count``,
``--duration``, a closed pipe.

:func:`register` adds the subcommands to the ``qnav`` parser; the modules
behind them are imported only when a subcommand runs.
"""
from __future__ import annotations

import argparse

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=None,
                   help=f"zenoh endpoint, e.g. tcp/HOST:7447 (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    p.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file")


def open_bus(a):
    from services.runtime.bus import ZenohBus

    connect = a.connect or ([] if a.zenoh_config else [DEFAULT_CONNECT])
    try:
        return ZenohBus(connect=connect or None, mode=a.zenoh_mode, config_file=a.zenoh_config)
    except Exception as e:  # no router answers: one line, no traceback
        raise SystemExit(f"qnav {a.cmd}: cannot open a Zenoh session ({', '.join(connect) or a.zenoh_config}): "
                         f"{str(e).split(' at ')[0]}") from None


def _lazy(module: str, name: str):
    def run(a) -> int:
        import importlib

        return getattr(importlib.import_module(module), name)(a)

    return run


def register(sub) -> None:
    """Add ``ls``, ``tap``, ``hz``, ``record``, ``replay`` and ``rerun`` to the subparsers ``sub``."""
    ls = sub.add_parser("ls", help="the live services of each robot, with their latest status")
    add_zenoh_args(ls)
    ls.add_argument("--robot", help="only this robot (default: every robot)")
    ls.add_argument("--wait", type=float, default=2.0,
                    help="seconds to gather liveliness tokens and status (ends earlier once every service reported)")
    ls.add_argument("--json", action="store_true", help="one JSON object: {robot: {service: {...}}}")
    ls.set_defaults(func=_lazy("services.tools.live", "cmd_ls"))

    tap = sub.add_parser("tap", help="print live messages, decoded and validated (like ros2 topic echo)")
    tap.add_argument("keyexpr", nargs="?", default="qnav/**", help="key expression to tap (default qnav/**)")
    add_zenoh_args(tap)
    tap.add_argument("--json", action="store_true", help="one JSON object a line")
    tap.add_argument("--count", type=int, help="stop after this many messages")
    tap.add_argument("--duration", type=float, help="stop after this many seconds")
    tap.add_argument("--no-frames", action="store_true", help="leave out camera frames")
    tap.add_argument("--rejected-only", action="store_true", help="show only messages that fail validation")
    tap.set_defaults(func=_lazy("services.tools.live", "cmd_tap"))

    hz = sub.add_parser("hz", help="message rates and bandwidth per key")
    hz.add_argument("keyexpr", nargs="?", default="qnav/**")
    add_zenoh_args(hz)
    hz.add_argument("--window", type=float, default=5.0, help="seconds of history each rate is computed over")
    hz.add_argument("--every", type=float, default=1.0, help="seconds between reports")
    hz.add_argument("--duration", type=float, help="stop after this many seconds")
    hz.add_argument("--json", action="store_true", help="one JSON report a line")
    hz.set_defaults(func=_lazy("services.tools.live", "cmd_hz"))

    rec = sub.add_parser("record", help="record live messages to an MCAP file")
    rec.add_argument("file")
    rec.add_argument("keyexpr", nargs="?", default="qnav/**")
    add_zenoh_args(rec)
    rec.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    rec.add_argument("--no-frames", action="store_true", help="leave out camera frames")
    rec.set_defaults(func=_lazy("services.tools.recorder", "cmd_record"))

    rp = sub.add_parser("replay", help="publish a recorded MCAP file back onto the bus")
    rp.add_argument("file")
    rp.add_argument("keyexpr", nargs="?", default="qnav/**", help="replay only the keys that match")
    add_zenoh_args(rp)
    rp.add_argument("--speed", type=float, default=1.0, help="time scale (2: twice as fast; 0: as fast as possible)")
    rp.add_argument("--settle", type=float, default=0.5,
                    help="seconds to wait after connecting, so that subscribers are known before the first message")
    rp.add_argument("--quiet", action="store_true")
    rp.set_defaults(func=_lazy("services.tools.recorder", "cmd_replay"))

    rr = sub.add_parser("rerun", help="live traffic to the Rerun viewer or an .rrd file (map, camera, bids)")
    rr.add_argument("keyexpr", nargs="?", default="qnav/**")
    add_zenoh_args(rr)
    rr.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file")
    rr.add_argument("--serve", action="store_true", help="serve the recording over gRPC for a viewer to connect")
    rr.add_argument("--grpc-port", type=int, default=None, help="port for --serve (default rerun's 9876)")
    rr.add_argument("--spawn", action="store_true", help="start a local Rerun viewer")
    rr.add_argument("--duration", type=float, help="stop after this many seconds")
    rr.set_defaults(func=_lazy("services.tools.rerun_bridge", "cmd_rerun"))
