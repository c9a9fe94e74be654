"""``qnav up``'s live table: one row a process, from the supervisor (pid,
restarts, its state when it is down) and from the services' own status
messages (state, rates, rejects), with each process's private and shared
memory.  Drawn with rich's Live on a terminal."""
from __future__ import annotations

import threading
import time

from schemas import keys
from schemas.messages import ServiceStatus
from services.launch import registry
from services.launch.supervisor import Supervisor, memory

STALE_S = 3.0  # a status older than this (three periods) shows as "silent"
ALIASES = {"sim": ("base",), "bridge": ("base",)}  # children that report under another name


class Board:
    def __init__(self, bus, sup: Supervisor, robot: str = "r1") -> None:
        self.sup = sup
        self._lock = threading.Lock()
        self._status: dict[str, tuple[float, ServiceStatus]] = {}
        self._rates: dict[str, tuple[float, float]] = {}
        self._prev: dict[str, tuple[float, int, int]] = {}
        if bus is not None:
            bus.subscribe(f"{keys.ROOT}/{robot}/*/status", self.on_status)

    def on_status(self, key: str, payload: bytes, attachment=None) -> None:
        try:
            st = ServiceStatus.model_validate_json(payload)
        except ValueError:
            return
        now = time.monotonic()
        with self._lock:
            prev = self._prev.get(st.service)
            if prev is not None and prev[0] < now and st.pid == self._status[st.service][1].pid:
                dt = now - prev[0]
                self._rates[st.service] = ((st.msgs_in - prev[1]) / dt, (st.msgs_out - prev[2]) / dt)
            self._prev[st.service] = (now, st.msgs_in, st.msgs_out)
            self._status[st.service] = (now, st)

    def rows(self) -> list[dict]:
        """One dict a child: name, pid, state, restarts, uptime_s, in_hz, out_hz, rejects, uss_mb, shared_mb."""
        now = time.monotonic()
        out = []
        with self._lock:
            status, rates = dict(self._status), dict(self._rates)
        for name, c in self.sup.children.items():
            pid = c.proc.pid if c.proc is not None else None
            row = dict(name=name, pid=pid, restarts=c.restarts, state=c.state, uptime_s=now - c.started_at,
                       in_hz=None, out_hz=None, rejects=None, uss_mb=None, shared_mb=None)
            got = next((status[n] for n in (name, *ALIASES.get(name, ())) if n in status and status[n][1].pid == pid),
                       None)
            if c.state == "running" and "~" in name:  # the old process of a swap, stopping after the new one serves
                row["state"] = "draining"
            elif c.state == "running":
                if got is None:  # a service reports its status once it is up; the router and the like never do
                    row["state"] = "starting" if name in registry.SERVICES else "running"
                else:
                    row["state"] = got[1].state if now - got[0] < STALE_S else "silent"
                    row["rejects"] = got[1].rejects
                    if name in rates:
                        row["in_hz"], row["out_hz"] = rates[name]
                m = memory(pid) if pid else None
                if m:
                    row["uss_mb"], row["shared_mb"] = m["uss"], m["shared"]
            elif c.state == "exited":
                row["state"] = f"exited {c.last_rc}"
            out.append(row)
        return out

    def table(self):
        from rich.table import Table

        from rich import box

        t = Table(title="qnav up", title_justify="left", expand=False, box=box.SIMPLE_HEAD, pad_edge=False)
        for col, just in (("process", "left"), ("pid", "right"), ("state", "left"), ("restarts", "right"),
                          ("up s", "right"), ("in/s", "right"), ("out/s", "right"), ("rejects", "right"),
                          ("USS MB", "right"), ("shared MB", "right")):
            t.add_column(col, justify=just, no_wrap=True)
        style = {"running": "green", "starting": "yellow", "backoff": "yellow", "draining": "yellow", "silent": "red",
                 "failed": "bold red"}

        def num(v, fmt):
            return "" if v is None else format(v, fmt)

        for r in self.rows():
            st = r["state"]
            t.add_row(r["name"], num(r["pid"], "d"), f"[{style.get(st, 'white')}]{st}[/]", num(r["restarts"], "d"),
                      num(r["uptime_s"], ".0f"), num(r["in_hz"], ".1f"), num(r["out_hz"], ".1f"),
                      num(r["rejects"], "d"), num(r["uss_mb"], ".1f"), num(r["shared_mb"], ".1f"))
        return t

    def live(self):
        from rich.console import Console
        from rich.live import Live

        board = self

        class _Renderable:
            def __rich__(self):
                return board.table()

        return Live(_Renderable(), console=Console(stderr=True), refresh_per_second=1, transient=False,
                    redirect_stdout=False, redirect_stderr=False)
