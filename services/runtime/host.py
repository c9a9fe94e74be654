"""The event loop of one process hosting one or more nodes.

Bus callbacks only enqueue; this loop hands each sample to its node on one
thread, so service code never needs a lock.  The same loop drives an
in-process run (a local bus, every node and the conductor in one process,
drained until the conductor stops) and a process of a distributed run.
SIGINT and SIGTERM end the loop, and every exit path closes the bus, which
closes the Zenoh session (an open session with a callback subscriber keeps
a Python process from exiting).

Between the bus's threads and the loop sits a :class:`SampleQueue`: one
bounded queue per node and key, served in turn, so that a flood on one key
neither grows the process nor starves the other keys (see its doc and
:mod:`services.runtime.node` for the bounds).  In-process (``local``) every
sample comes from a node of this process, so the loop's queue is a plain
deque there.
"""
from __future__ import annotations

import logging
import queue
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass

from schemas import keys

from .lockstep import Conductor
from .node import LOCKSTEP_QUEUE_KEYS, LOCKSTEP_QUEUE_PER_KEY, Node

log = logging.getLogger("qnav.host")

_CALL = object()  # marks a queued call (a query's answer) among the samples


@dataclass(frozen=True)
class Limits:
    """What one target (a node, the conductor) may have waiting in a :class:`SampleQueue`."""

    per_key: int
    bytes_per_key: float = float("inf")
    keys: int = LOCKSTEP_QUEUE_KEYS
    total_bytes: float = float("inf")
    rate_hz: float | None = None   # per sender; None: no rate limit
    burst: int = 0

    @classmethod
    def for_node(cls, node: Node) -> "Limits":
        """A real-time node's from its options; a lockstep node's (and the conductor's)
        cannot drop valid traffic: see node.LOCKSTEP_QUEUE_PER_KEY."""
        o = node.options
        if node.clock != "realtime":
            return cls(per_key=LOCKSTEP_QUEUE_PER_KEY)
        return cls(per_key=o.queue_per_key, bytes_per_key=o.queue_bytes_per_key, keys=o.queue_keys,
                   total_bytes=o.queue_bytes, rate_hz=o.rate_per_sender_hz, burst=o.rate_burst)


LOCKSTEP = Limits(per_key=LOCKSTEP_QUEUE_PER_KEY)
_MAX_SENDERS = 4096  # rate buckets kept per target; past it they all start again full


class SampleQueue:
    """The samples between the bus's threads (``put``) and the loop (``get``).

    Each (target, key) has its own FIFO, bounded by its target's
    :class:`Limits`: past ``per_key`` samples or ``bytes_per_key`` bytes the
    oldest is dropped, so the newest is kept; a sample of a key beyond
    ``keys`` keys with samples waiting is dropped; past ``total_bytes`` over
    all of a target's keys, the oldest sample of its longest queue is
    dropped.  With ``rate_hz``, each sender (a key's service chunk) has a
    token bucket of ``burst`` samples refilled at ``rate_hz``; a sample with
    no token left is dropped before it is queued.  The loop takes one sample
    of each key in turn (round robin), so a flooded key gets one turn in
    many and the others keep flowing.  Every drop is reported to
    ``on_drop(target, key, item, reason)`` after the lock is released; a
    dropped query is released (``cancel``)."""

    def __init__(self, on_drop=None) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._queues: dict[tuple[int, str], deque] = {}   # (target id, key) -> deque of (item, nbytes)
        self._bytes: dict[tuple[int, str], int] = {}
        self._ring: deque[tuple[int, str]] = deque()      # the keys with samples, in turn
        self._limits: dict[int, Limits] = {}
        self._keys: dict[int, int] = {}                   # target id -> keys with samples
        self._total: dict[int, int] = {}                  # target id -> bytes waiting
        self._buckets: dict[tuple[int, str], list] = {}   # (target id, sender) -> [tokens, last time]
        self._on_drop = on_drop or (lambda target, key, item, reason: None)
        self.dropped = 0

    def set_limits(self, target, limits: Limits) -> None:
        self._limits[id(target)] = limits

    def __len__(self) -> int:
        with self._cond:
            return sum(len(q) for q in self._queues.values())

    def depth(self, target, key: str) -> int:
        with self._cond:
            q = self._queues.get((id(target), key))
            return len(q) if q else 0

    def _token(self, tid: int, lim: Limits, sender: str, now: float) -> bool:
        b = self._buckets.get((tid, sender))
        if b is None:
            if len(self._buckets) >= _MAX_SENDERS:
                self._buckets.clear()
            b = self._buckets[(tid, sender)] = [float(lim.burst), now]
        tokens = min(float(lim.burst), b[0] + (now - b[1]) * lim.rate_hz)
        b[1] = now
        if tokens < 1.0:
            b[0] = tokens
            return False
        b[0] = tokens - 1.0
        return True

    def put(self, target, key: str, item, nbytes: int = 0, sender: str | None = None) -> None:
        tid = id(target)
        lim = self._limits.get(tid, LOCKSTEP)
        drops = []
        with self._cond:
            if lim.rate_hz is not None and not self._token(tid, lim, sender or key, time.monotonic()):
                drops.append((key, item, "rate_limited"))
            else:
                qk = (tid, key)
                q = self._queues.get(qk)
                if q is None and self._keys.get(tid, 0) >= lim.keys:
                    drops.append((key, item, "queue_full"))
                else:
                    if q is None:
                        q = self._queues[qk] = deque()
                        self._bytes[qk] = 0
                        self._keys[tid] = self._keys.get(tid, 0) + 1
                        self._ring.append(qk)
                    q.append((item, nbytes))
                    self._bytes[qk] += nbytes
                    self._total[tid] = self._total.get(tid, 0) + nbytes
                    while len(q) > 1 and (len(q) > lim.per_key or self._bytes[qk] > lim.bytes_per_key):
                        drops.append((key, self._pop(qk, q), "queue_full"))
                    while self._total[tid] > lim.total_bytes:
                        longest = max((k for k in self._queues if k[0] == tid), key=lambda k: self._bytes[k])
                        if len(self._queues[longest]) <= 1 and longest == qk:
                            break
                        drops.append((longest[1], self._pop(longest, self._queues[longest]), "queue_full"))
                    self._cond.notify()
            self.dropped += len(drops)
        for k, it, reason in drops:
            self._on_drop(target, k, it, reason)

    def _pop(self, qk: tuple[int, str], q: deque):
        """The oldest sample of ``q`` (the lock is held); an emptied queue leaves the ring."""
        item, nbytes = q.popleft()
        self._bytes[qk] -= nbytes
        self._total[qk[0]] -= nbytes
        if not q:
            del self._queues[qk], self._bytes[qk]
            self._keys[qk[0]] -= 1
            try:
                self._ring.remove(qk)
            except ValueError:
                pass
        return item

    def get(self, timeout: float | None = None):
        """The next sample, one key after another; raises ``queue.Empty`` after ``timeout``."""
        with self._cond:
            if not self._ring and not self._cond.wait_for(lambda: self._ring, timeout):
                raise queue.Empty
            qk = self._ring.popleft()
            q = self._queues[qk]
            item, nbytes = q.popleft()
            self._bytes[qk] -= nbytes
            self._total[qk[0]] -= nbytes
            if q:
                self._ring.append(qk)
            else:
                del self._queues[qk], self._bytes[qk]
                self._keys[qk[0]] -= 1
            return item

    def get_nowait(self):
        return self.get(timeout=0)


def _sender(key: str) -> str:
    """The sender a key names (its service chunk), for the rate limit."""
    parts = key.split("/", 3)
    return parts[2] if len(parts) >= 3 else key


def _size(p, a) -> int:
    return (len(p) if p is not None else 0) + (len(a) if a is not None else 0)


class Host:
    def __init__(self, bus, nodes: list[Node], conductor: Conductor | None = None, *, local: bool = False) -> None:
        self.bus = bus
        self.nodes = nodes
        self.conductor = conductor
        self.local = local
        self._dq: deque = deque()
        self._q = SampleQueue(on_drop=self._dropped)   # bounded; put never blocks a zenoh thread
        self._stop = threading.Event()
        self._lost: set[str] = set()  # lockstep participants whose liveliness dropped
        if local:
            enqueue = self._dq.append
            for n in nodes:
                n._enqueue = lambda node, k, p, a: enqueue((node, k, p, a))
                n._enqueue_call = lambda fn, cancel=None, key=None: enqueue((_CALL, fn, None, None))
            if conductor is not None:
                conductor._enqueue = lambda c, k, p, a: enqueue((c, k, p, a))
            return
        put = self._q.put
        for n in nodes:
            self._q.set_limits(n, Limits.for_node(n))

            def sample(node, k, p, a, put=put):
                if not node.too_large(k, p, a):
                    put(node, k, (node, k, p, a), _size(p, a), _sender(k))

            n._enqueue = sample
            # a query's answer, queued under its key; dropped when the queue is full, and then released
            n._enqueue_call = lambda fn, cancel=None, key="query", n=n: put(n, key, (_CALL, fn, cancel, n), 0,
                                                                             f"query:{key}")
        if conductor is not None:
            self._q.set_limits(conductor, LOCKSTEP)
            conductor._enqueue = lambda c, k, p, a: put(c, k, (c, k, p, a), _size(p, a), _sender(k))

    def _dropped(self, target, key: str, item, reason: str) -> None:
        """A sample the queue dropped: counted in its node's status (and logged, summed up)."""
        if item[0] is _CALL:
            cancel, node = item[2], item[3]
            if cancel is not None:
                try:
                    cancel()
                except Exception:
                    pass
            node.reject(key, "?", reason, "query")
        elif isinstance(target, Node):
            target.reject(key, _sender(key), reason)
        else:
            log.warning("conductor: dropped message key=%s reason=%s", key, reason)

    def request_stop(self) -> None:
        self._stop.set()

    def _dispatch(self, item) -> None:
        target, k, p, a = item
        try:
            if target is _CALL:  # a call queued for this thread (a query): always answered or released
                k()
            elif target is self.conductor:
                target.handle(k, p, a)
            else:
                target.handle(k, p, a)
                target.after_sample()
        except Exception as e:  # one sample must never end the loop: count it where it belongs
            if isinstance(target, Node):
                target.reject(k, _sender(k), "handler_error", f"{type(e).__name__}: {e}")
                log.debug("%s: handling %s failed", target.name, k, exc_info=True)
            else:
                log.exception("handling a sample failed")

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
