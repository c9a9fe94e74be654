"""``qnav up``'s live table: one row a process, from the supervisor (pid,
restarts, its state when it is down) and from the services' own status
messages (their lifecycle state - starting, active, draining, stopped -
rates, rejects), with each process's private and shared memory.  Statuses
are kept by service and pid, so the two processes of a swap each show
their own.  Drawn with rich's Live on a terminal."""
from __future__ import annotations

import threading
import time

from schemas import keys
from schemas.messages import ServiceStatus
from services.launch import registry
from services.launch.supervisor import Supervisor, memory

STALE_S = 3.0  # a status older than this (three periods) shows as "silent"
MAX_PROCESSES = 1024  # statuses kept (service, pid); past it they are all forgotten and come back within a period
ALIASES = {"sim": ("base",), "bridge": ("base",)}  # children that report under another name


class Board:
    def __init__(self, bus, sup: Supervisor, robot: str = "r1") -> None:
        self.sup = sup
        self._lock = threading.Lock()
        # keyed by (service, pid): the old and the new process of a swap report under one name
        self._status: dict[tuple[str, int], tuple[float, ServiceStatus]] = {}
        self._rates: dict[tuple[str, int], tuple[float, float]] = {}
        self._prev: dict[tuple[str, int], tuple[float, int, int]] = {}
        if bus is not None:
            bus.subscribe(f"{keys.ROOT}/{robot}/*/status", self.on_status)

    def on_status(self, key: str, payload: bytes, attachment=None) -> None:
        try:
            st = ServiceStatus.model_validate_json(payload)
        except ValueError:
            return
        now = time.monotonic()
        k = (st.service, st.pid)
        with self._lock:
            if k not in self._status and len(self._status) >= MAX_PROCESSES:
                for d in (self._status, self._prev, self._rates):  # bounded: pids come and go
                    d.clear()
            prev = self._prev.get(k)
            if prev is not None and prev[0] < now:
                dt = now - prev[0]
                self._rates[k] = ((st.msgs_in - prev[1]) / dt, (st.msgs_out - prev[2]) / dt)
            self._prev[k] = (now, st.msgs_in, st.msgs_out)
            self._status[k] = (now, st)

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
            base = name.split("~", 1)[0]  # NAME~PID: the old process of a swap
            got = next((status[(n, pid)] for n in (base, *ALIASES.get(base, ())) if (n, pid) in status), None)
            if c.state == "running":
                st = None if got is None else got[1]
                if st is None:  # no status from this pid yet; the router and the like never send one
                    row["state"] = "draining" if "~" in name else "starting" if base in registry.SERVICES else "running"
                elif st.lifecycle is None:  # a sender older than the lifecycle field
                    row["state"] = "draining" if "~" in name else st.state
                else:
                    row["state"] = st.lifecycle
                if st is not None:
                    if now - got[0] >= STALE_S and st.lifecycle not in ("draining", "stopped"):
                        row["state"] = "silent"
                    row["rejects"] = st.rejects
                    rate = rates.get((st.service, pid))
                    if rate is not None:
                        row["in_hz"], row["out_hz"] = rate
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
        style = {"running": "green", "active": "green", "stopped": "yellow", "starting": "yellow", "backoff": "yellow", "draining": "yellow", "silent": "red",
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
