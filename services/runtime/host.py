"""The event loop of one process hosting one or more nodes.

Bus callbacks only enqueue; this loop hands each sample to its node on one
thread, so service code never needs a lock.  The same loop drives an
in-process run (a local bus, every node and the conductor in one process,
drained until the conductor stops) and a process of a distributed run.
SIGINT and SIGTERM end the loop, and every exit path closes the bus, which
closes the Zenoh session (an open session with a callback subscriber keeps
a Python process from exiting).
"""
from __future__ import annotations

import logging
import queue
import signal
import threading
import time
from collections import deque

from schemas import keys

from .lockstep import Conductor
from .node import Node

log = logging.getLogger("qnav.host")

_CALL = object()  # marks a queued call (a query's answer) among the samples


class Host:
    def __init__(self, bus, nodes: list[Node], conductor: Conductor | None = None, *, local: bool = False) -> None:
        self.bus = bus
        self.nodes = nodes
        self.conductor = conductor
        self.local = local
        self._dq: deque = deque()
        self._q: queue.SimpleQueue = queue.SimpleQueue()   # unbounded; put never blocks a zenoh thread
        self._stop = threading.Event()
        self._lost: set[str] = set()  # lockstep participants whose liveliness dropped
        enqueue = self._dq.append if local else self._q.put
        for n in nodes:
            n._enqueue = lambda node, k, p, a: enqueue((node, k, p, a))
            n._enqueue_call = lambda fn: enqueue((_CALL, fn, None, None))
        if conductor is not None:
            conductor._enqueue = lambda c, k, p, a: enqueue((c, k, p, a))

    def request_stop(self) -> None:
        self._stop.set()

    def _dispatch(self, item) -> None:
        target, k, p, a = item
        if target is _CALL:  # a call queued for this thread (a query): always answered or released
            k()
        elif target is self.conductor:
            target.handle(k, p, a)
        else:
            target.handle(k, p, a)
            target.after_sample()

    def _install_signals(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stop.set())

    def _all_finished(self) -> bool:
        return all(n.finished for n in self.nodes) and (self.conductor is None or self.conductor.finished)

    def run(self, timeout: float | None = None, wait_participants_s: float = 60.0) -> bool:
        """Run to the end of the run (lockstep) or until stopped; True if it ended normally."""
        deadline = None if timeout is None else time.monotonic() + timeout
        try:
            for n in self.nodes:
                n.open()
            if self.conductor is not None:
                self.conductor.open()
            if self.local:
                return self._run_local(deadline)
            self._install_signals()
            if self.conductor is not None:
                if not self._wait_alive(self.conductor.participants, wait_participants_s):
                    return False
                self.conductor.begin()
            return self._run_threaded(deadline)
        finally:
            self.close()

    def _run_local(self, deadline) -> bool:
        if self.conductor is not None:
            self.conductor.begin()
        dq = self._dq
        n = 0
        while dq:
            self._dispatch(dq.popleft())
            n += 1
            if deadline is not None and n % 1000 == 0 and time.monotonic() > deadline:
                log.error("in-process run timed out")
                return False
        if not self._all_finished():
            stuck = {nd.name: nd.missing(nd.next_tick) for nd in self.nodes if nd.next_tick in nd._ticks}
            log.error("in-process run stalled at tick %s: %s", self.conductor.t if self.conductor else None, stuck)
            return False
        return True

    def _run_threaded(self, deadline) -> bool:
        while not self._stop.is_set():
            if self.nodes and self._all_finished():
                return True
            if self.conductor is not None and not self.conductor.ending and self._lost:
                # a lockstep run cannot go on without a participant: fail, do not hang
                log.error("lockstep participants left the run: %s", sorted(self._lost))
                return False
            now = time.time()
            wait = 0.1
            for n in self.nodes:
                wait = min(wait, max(0.0, n.poll(now) - time.time()))
            try:
                item = self._q.get(timeout=wait)
            except queue.Empty:
                item = None
            if item is not None:
                self._dispatch(item)
                # drain what is already there before polling timers again
                for _ in range(1000):
                    try:
                        self._dispatch(self._q.get_nowait())
                    except queue.Empty:
                        break
            if deadline is not None and time.monotonic() > deadline:
                log.error("run timed out")
                return False
        return False

    def _wait_alive(self, names: list[str], timeout: float) -> bool:
        want = {keys.alive_key(self.conductor.robot, n) for n in names}
        seen: set[str] = set()
        lock = threading.Lock()

        def on_alive(k: str, alive: bool) -> None:
            with lock:
                (seen.add if alive else seen.discard)(k)
                if k in want and not alive and not self.conductor.ending:
                    self._lost.add(k.rsplit("/", 1)[-1])

        self.bus.watch_alive(f"{keys.ROOT}/{self.conductor.robot}/alive/*", on_alive)
        end = time.monotonic() + timeout
        while time.monotonic() < end and not self._stop.is_set():
            with lock:
                if want <= seen:
                    return True
            time.sleep(0.01)
        log.error("participants not alive after %.0f s: %s", timeout, sorted(want - seen))
        return False

    def close(self) -> None:
        for n in self.nodes:
            n.close()
        try:
            self.bus.close()
        except Exception:
            log.exception("closing the bus failed")
