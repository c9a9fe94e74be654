"""Hot-swapping a service of a local run (``qnav up``; ``qnav swap SERVICE``).

The supervisor answers ``qnav/<robot>/supervisor/query/swap``: it starts a
new process for the service with the same command, waits until that process
reports its lifecycle state ``active`` (subscribed, started, alive: see
:mod:`services.runtime.node`), answers, and only then drains the old one
(SIGTERM: it goes ``draining`` then ``stopped``) - the robot never loses
the service for longer than the handover, and the old process's bids
simply go stale if it had any.  A motion owner drained this way sends no
stop: it has seen its successor active, whose commands a stop would cut.  Under ``qnav up`` the new process is the supervisor's warm spare
(services/launch/spare.py), already past its interpreter's start and the
runtime's imports.

A swap is an operator action: under the routers' access control only a
certificate in the operator role may ask the swap query
(services/runtime/security.py), and the supervisor refuses a request whose
sender is not in that role.  Every request, done or refused, is logged
with who asked.
"""
from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time

from pydantic import ValidationError

from schemas import keys
from schemas.messages import SwapReply, SwapRequest
from services.runtime import security

log = logging.getLogger("qnav.swap")

NOT_SWAPPABLE = ("router", "sim")


class SwapHandler:
    """Runs in the supervising process: queries arrive on zenoh threads and
    are carried out on the supervisor's loop by :meth:`poll`."""

    def __init__(self, bus, sup, robot: str = "r1", ready_timeout: float = 20.0) -> None:
        self.bus, self.sup, self.robot, self.ready_timeout = bus, sup, robot, ready_timeout
        self._q: queue.Queue = queue.Queue()
        self._pids: dict[str, int] = {}
        self._lock = threading.Lock()
        bus.subscribe(f"{keys.ROOT}/{robot}/*/status", self._on_status)
        bus.declare_queryable(keys.query_key(robot, "supervisor", "swap"), self._q.put)
        self.swaps = 0

    def _on_status(self, key: str, payload: bytes, attachment) -> None:
        try:
            st = json.loads(payload)
            # the pid that is active under the name (a sender older than the lifecycle field: any status)
            if st.get("lifecycle", "active") == "active":
                with self._lock:
                    self._pids[st["service"]] = int(st["pid"])
        except (ValueError, KeyError, TypeError, AttributeError):
            pass

    def poll(self) -> None:
        while True:
            try:
                query = self._q.get_nowait()
            except queue.Empty:
                return
            try:
                self._answer(query)
            finally:
                query.done()

    def _answer(self, query) -> None:
        def reply(**fields) -> None:
            query.reply(SwapReply(stamp=time.time(), sender="supervisor", **fields).model_dump_json().encode())

        try:
            req = SwapRequest.model_validate_json(query.payload or b"")
        except ValidationError as e:
            log.warning("dropped swap request: %s", e.errors()[0].get("type"))
            return
        name = req.service
        try:
            operator = security.is_operator(req.sender)
        except security.SecurityError as e:
            operator, why = False, str(e)
        else:
            why = f"{req.sender!r} is not in the operator role ({', '.join(security.operators())}; $QNAV_OPERATORS)"
        if not operator:
            log.warning("operator action refused: swap of %s asked by %s: %s", name, req.sender, why)
            reply(service=name, ok=False, error=f"swap refused: {why}")
            return
        log.warning("operator action: swap of %s asked by %s", name, req.sender)
        old = self.sup.children.get(name)
        if name in NOT_SWAPPABLE or old is None or old.proc is None:
            reply(service=name, ok=False, error=f"no swappable service {name!r} in this run")
            return
        old_pid = old.proc.pid
        parked = f"{name}~{old_pid}"
        self.sup.children[parked] = self.sup.children.pop(name)
        restart = getattr(old, "restart", None)
        old.restart = None  # the old process is on its way out: never restarted
        new = self.sup.start(name, old.cmd, **({"restart": restart} if restart is not None else {}))
        end = time.monotonic() + self.ready_timeout
        while time.monotonic() < end:
            with self._lock:
                if self._pids.get(name) == new.proc.pid:
                    break
            if new.proc.poll() is not None:
                break
            time.sleep(0.01)
        with self._lock:
            ready = self._pids.get(name) == new.proc.pid
        if not ready:  # keep the old one running
            self.sup.stop(name)
            self.sup.children[name] = self.sup.children.pop(parked)
            old.restart = restart
            reply(service=name, ok=False, old_pid=old_pid, error="the new process did not report active in time")
            return
        self.swaps += 1
        log.warning("operator action: swapped %s for %s: pid %d -> %d (active); draining the old one", name,
                    req.sender, old_pid, new.proc.pid)
        # the new process serves: answer now, then drain the old one (SIGTERM: its node closes, its bids go stale)
        reply(service=name, ok=True, old_pid=old_pid, new_pid=new.proc.pid)
        self.sup.stop(parked)


def request_swap(bus, service: str, robot: str = "r1", timeout: float = 30.0,
                 sender: str | None = None) -> SwapReply | None:
    """Ask the supervisor to swap ``service``, as ``sender`` (the certificate's
    identity: ``operator`` unless $QNAV_TLS_NAME says otherwise)."""
    sender = sender or os.environ.get("QNAV_TLS_NAME") or "operator"
    req = SwapRequest(stamp=time.time(), sender=sender, service=service)
    for data in bus.query(keys.query_key(robot, "supervisor", "swap"), req.model_dump_json().encode(), timeout=timeout):
        return SwapReply.model_validate_json(data)
    return None
