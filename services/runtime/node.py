"""A node: one service bound to a bus and a clock.

The node owns everything transport-related for its service: it subscribes
to the service's inputs, decodes and validates every payload against the
topic's model (a malformed or out-of-range message is dropped with one log
line naming key, sender and reason, and counted), fills message headers,
counts traffic, publishes the service's status and declares its liveliness.

Clocks:

``lockstep``
    At tick t the node waits until it holds every message stamped t-1 that
    the tick's manifest lists for its inputs, hands them to the service
    sorted by (key, seq) - so arrival order never matters - calls
    ``on_tick`` if due, publishes with stamp t*dt, then reports done.
``realtime``
    Messages are handed over as they arrive; ``on_tick`` runs on the wall
    clock at the service's period.

Parameters: every node answers the :class:`ParamRequest` messages addressed
to it (``qnav/<robot>/<anyone>/param`` with ``service`` its name) on
``qnav/<robot>/<name>/param_reply``, on either clock, as soon as they arrive
(outside the lockstep manifests; see :mod:`services.runtime.params`).  After a good
set it calls the service's ``on_params_changed(ctx, name)``.

Declarations: a node refuses to start a service whose ``inputs`` or
``outputs`` do not fit :data:`schemas.keys.TOPICS`, and refuses to publish a
topic the service did not declare (see :func:`check_declarations`).

Bounds (issue 14): nothing a sender does grows a node without limit.

* A sample larger than its topic's ``max_bytes`` (or a header larger than
  ``keys.MAX_HEADER_BYTES``) is dropped before it is parsed (``too_large``).
* Between the bus's threads and the loop, the host holds at most
  ``queue_per_key`` samples a key (real time; the oldest is dropped,
  ``queue_full``), and a sender (a key's service chunk) gets at most
  ``rate_per_sender_hz`` samples a second after a burst of ``rate_burst``
  (``rate_limited``); see :class:`services.runtime.host.SampleQueue`.
* In lockstep nothing valid may be dropped, so the bounds are ones valid
  traffic cannot reach: a participant publishes at most
  ``messages.MAX_PER_TICK`` messages a key a tick (a service that tries more
  gets an error), a node holds messages stamped only for the tick it waits
  for and the next one (``late``, ``early``), at most ``MAX_PER_TICK`` of
  them a key (``too_many``), and only the tick it waits for and the next
  (``unexpected_tick``); the host's queue holds :data:`LOCKSTEP_QUEUE_PER_KEY`
  samples a key, more than two ticks of any key can carry.
* Every drop is counted in the status (``rejects``, ``rejects_by_reason``),
  exactly; the log gets the first reject of a key in full and then one
  summary line per key per ``reject_log_period_s`` (:class:`RejectLog`).

Lifecycle (issue 15), as a ROS 2 managed node's: every status carries the
node's state (``ServiceStatus.lifecycle``).  ``starting``: subscribed and
declared, the service not yet started; ``active``: started, liveliness
declared, serving; ``draining``: deactivating (SIGTERM, SIGINT, the end of
the run) - a service that owns motion (an output carrying
:class:`~schemas.messages.MotionCommand`, the Pilot's ``cmd_vel``) first
publishes a stop, as Nav2's deactivate does, unless another process of
the same name is already active (the new process of a ``qnav swap``,
whose commands the stop would cut); ``stopped``: the service has stopped,
its last status, and its liveliness goes with the bus.  On the real-time
clock each transition is published as it happens (so a supervisor waits
for ``active``, not for a first status); in lockstep the conductor is the
lifecycle manager and the node's statuses, on its ticks, say ``active``
(nothing is published outside the ticks, so no run's traffic changes).
"""
from __future__ import annotations

import logging
import math
import os
import re
import threading
import time
from collections import Counter, defaultdict
from typing import Any, Callable

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas import keys
from schemas.messages import (MAX_PER_TICK, MAX_REASONS, MotionCommand, Msg, ParamReply, ParamRequest, ServiceStatus,
                              Tick, TickDone)
from services.core.robot import STEP_S
from services.runtime import params as P
from services.runtime import security

from .bus import Encoded
from .service import RUNTIME_OUTPUTS, Context, Service, check_declarations

log = logging.getLogger("qnav.node")

# Lockstep: a key carries at most MAX_PER_TICK messages a tick, and a node's
# queue never holds more than two ticks of a key: at tick t it still waits
# for the messages stamped t-1, and the others may already publish those
# stamped t, but none stamped t+1 (the conductor needs this node's done(t)
# first).  Two ticks' worth, and the ticks themselves, is the bound.
LOCKSTEP_QUEUE_PER_KEY = 2 * MAX_PER_TICK + 2
LOCKSTEP_QUEUE_KEYS = 4096
_CACHE_KEYS = 4096  # per-key caches (topic lookups) are emptied past this many keys
_REASON = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


class NodeParams(BaseModel):
    """The node's own settings (the service's are its ``Params``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    status_period_s: float = Field(default=1.0, gt=0, description="seconds between two status messages")
    min_trigger_s: float = Field(default=0.005, ge=0,
                                 description="real time: the shortest interval between two on_tick calls that "
                                             "messages trigger, so two services feeding each other never storm")
    stall_report_s: float = Field(default=10.0, gt=0,
                                  description="lockstep: log what a tick still waits for after this many wall "
                                              "seconds, and again every as many")
    queue_per_key: int = Field(default=32, ge=1, le=LOCKSTEP_QUEUE_PER_KEY * 64,
                               description="real time: samples of one key waiting for the loop; past it the "
                                           "oldest is dropped (queue_full). 32 is 1.6 s of the fastest topic")
    queue_bytes_per_key: int = Field(default=8 << 20, ge=keys.MAX_SAMPLE_BYTES,
                                     description="real time: bytes of one key waiting for the loop (4 frames)")
    queue_keys: int = Field(default=1024, ge=1, description="real time: keys with samples waiting; a sample of "
                                                            "one more key is dropped (queue_full)")
    queue_bytes: int = Field(default=64 << 20, ge=keys.MAX_SAMPLE_BYTES,
                             description="real time: bytes waiting for the loop over all keys; past it the oldest "
                                         "sample of the longest queue is dropped (queue_full)")
    rate_per_sender_hz: float = Field(default=500.0, gt=0,
                                      description="real time: samples a second from one sender (a key's service "
                                                  "chunk) after its burst; more are dropped (rate_limited). The "
                                                  "busiest sender, the base, sends about 40")
    rate_burst: int = Field(default=500, ge=1, description="real time: samples a sender may send at once")
    reject_log_period_s: float = Field(default=1.0, gt=0,
                                       description="rejects of one key are logged in one line per this many "
                                                   "seconds (the first in full); counts in the status stay exact")


class RejectLog:
    """The log of dropped messages: the first drop of a key in a period is
    logged in full, the others in that period are counted and logged as one
    summary line when the period is over (at the next drop of that key,
    :meth:`flush`, or :meth:`close`).  At most ``max_keys`` keys get lines
    of their own in a period; the rest share one (``key=*``).  Thread-safe:
    the host's queue drops samples on the bus's threads."""

    def __init__(self, name: str, period_s: float = 1.0, max_keys: int = 16) -> None:
        self.name = name
        self.period_s = period_s
        self.max_keys = max_keys
        self._lock = threading.Lock()
        self._open: dict[str, list] = {}   # key -> [period end, more, Counter(reason)]
        self._next_flush = 0.0

    def note(self, key: str, sender: str, reason: str, detail: str = "") -> None:
        now = time.monotonic()
        first = None
        with self._lock:
            w = self._open.get(key)
            if w is None and len(self._open) >= self.max_keys:
                key = "*"
                w = self._open.get(key)
            if w is not None and now >= w[0]:
                self._summary(key, w)
                del self._open[key]
                w = None
            if w is None:
                self._open[key] = [now + self.period_s, 0, Counter()]
                self._next_flush = min(self._next_flush or math.inf, now + self.period_s)
                first = (key, sender, reason, detail)
            else:
                w[1] += 1
                w[2][reason] += 1
        if first is not None:
            log.warning("%s: dropped message key=%s sender=%s reason=%s %s", self.name, *first)

    def _summary(self, key: str, w: list) -> None:
        if w[1]:
            why = ", ".join(f"{r} {n}" for r, n in w[2].most_common())
            log.warning("%s: dropped %d more messages key=%s in the last %.1f s (%s)", self.name, w[1], key,
                        self.period_s, why)

    def flush(self, force: bool = False) -> None:
        """Log the summaries of the periods that are over (every one if ``force``)."""
        now = time.monotonic()
        if not force and now < self._next_flush:
            return
        with self._lock:
            nxt = math.inf
            for key, w in list(self._open.items()):
                if force or now >= w[0]:
                    self._summary(key, w)
                    del self._open[key]
                else:
                    nxt = min(nxt, w[0])
            self._next_flush = 0.0 if nxt == math.inf else nxt


class Node:
    def __init__(self, service: Service, bus, *, robot: str = "r1", seed: int = 0, clock: str = "lockstep",
                 dt: float = STEP_S, instance: str | None = None,
                 enqueue: Callable[["Node", str, bytes, bytes | None], None] | None = None,
                 options: NodeParams | None = None) -> None:
        if clock not in CLOCKS:
            raise ValueError(f"clock must be 'lockstep' or 'realtime', not {clock!r}")
        problems = check_declarations(type(service))
        if problems:
            raise ValueError("; ".join(problems))
        self.service = service
        self.bus = bus
        self.robot = keys.check_chunk(robot, "robot name")
        self.name = keys.check_chunk(instance or service.name, "service name")
        self.clock = clock
        self.options = options or NodeParams()
        self._clock = CLOCKS[clock](self)
        # the clock's per-sample steps, bound once (a sample is the hot path of every run)
        self._clock_sample = self._clock.handle_clock
        self._clock_received = self._clock.received
        # the host calls after_sample() after each sample: a lockstep node runs the ticks now complete
        self.after_sample: Callable[[], None] = self._clock.advance
        self.dt = dt
        self.ctx = Context(self.name, robot, seed, self._publish, rejecter=self.reject)
        self.prefix = f"{keys.ROOT}/{robot}/"
        self.input_exprs = [self.prefix + i for i in service.inputs]
        self._outputs = frozenset(service.outputs) | RUNTIME_OUTPUTS
        # the host's loop: samples from the bus and calls (queries) to run on its thread
        self._enqueue = enqueue or (lambda node, k, p, a: node.handle(k, p, a))
        # (the call, what releases it unanswered, its key)
        self._enqueue_call: Callable[..., None] = lambda fn, cancel=None, key=None: fn()
        self._seq: Counter[str] = Counter()
        self._published_tick: Counter[str] = Counter()
        self._wants_cache: dict[str, bool] = {}
        self._key_info: dict[str, tuple] = {}
        self._keys: dict[str, str] = {}
        # in-process, publish the validated message along with its bytes (see Encoded)
        self._carry = bool(getattr(bus, "carries_messages", False))
        # lockstep state
        self._buf: dict[int, list] = defaultdict(list)
        self._recv: dict[int, Counter[str]] = defaultdict(Counter)
        self._ticks: dict[int, Tick] = {}
        self.next_tick = 0
        self.finished = False
        self._waiting_since: float | None = None
        # counters
        self.msgs_in = 0
        self.msgs_out = 0
        self.rejects = 0
        self.rejects_by_reason: Counter[str] = Counter()
        self._reject_lock = threading.Lock()  # the host's queue drops on the bus's threads
        self._rejlog = RejectLog(self.name, self.options.reject_log_period_s)
        self._started_wall = time.monotonic()
        self._next_status = 0.0
        self._next_tick_rt = 0.0
        self._last_tick_rt = 0.0
        self._tick_every = 1 if service.period is None else max(1, round(service.period / dt))
        # lifecycle: see the module's doc
        self.lifecycle = "starting"
        self._status_key = keys.key(self.robot, self.name, "status")
        self._successor: int | None = None  # the pid of another process of this name that is active
        self._stops = tuple(out for out in service.outputs if _topic_model(service.name, out) is MotionCommand)

    # ------------------------------------------------------------ lifecycle
    def open(self) -> None:
        for expr in self.input_exprs + self._clock.extra_inputs():
            self.bus.subscribe(expr, lambda k, p, a: self._enqueue(self, k, p, a))
        self.bus.subscribe(self.prefix + "*/param", lambda k, p, a: self._enqueue(self, k, p, a))
        for qname in self.service.queries:
            q = keys.QUERIES[f"{self.service.name}/{qname}"]
            qkey = keys.query_key(self.robot, self.name, qname)
            self.bus.declare_queryable(qkey, lambda query, q=q, qkey=qkey: self._enqueue_call(
                lambda: self.answer(q, query), query.done, qkey))
        realtime = self.clock == "realtime"
        if realtime:
            self.bus.subscribe(self._status_key, self._on_peer_status)
        self.ctx.now = self._clock.start_time()
        if realtime:
            self._transition("starting")
        self.service.start(self.ctx)
        self.bus.declare_alive(keys.alive_key(self.robot, self.name))
        self.lifecycle = "active"
        if realtime:
            self._transition("active")

    def close(self) -> None:
        if not self.finished:
            self.finished = True
            realtime = self.clock == "realtime" and self.lifecycle == "active"
            if realtime:
                self._transition("draining")
                self._send_stops()
            try:
                self.service.stop(self.ctx)
            except Exception:
                log.exception("%s: stop failed", self.name)
            self.lifecycle = "stopped"
            if realtime:
                self._transition("stopped")
            self._rejlog.flush(force=True)

    def _transition(self, state: str) -> None:
        """Enter lifecycle ``state`` and say so at once (real time); a bus that fails here
        (closing under a signal) never stops the node from closing."""
        self.lifecycle = state
        self._clock.stamp()
        try:
            self.publish_status()
        except Exception as e:
            log.warning("%s: could not publish its %s status: %s", self.name, state, e)
        self._next_status = time.time() + self.options.status_period_s

    def _send_stops(self) -> None:
        """Deactivating: a motion owner publishes a stop (zero velocity) on each motion output,
        unless a successor of the same name already commands (a swap)."""
        if not self._stops:
            return
        if self._successor is not None:
            log.info("%s: deactivating with pid %d active in its place: no stop sent", self.name, self._successor)
            return
        for out in self._stops:
            try:
                self.ctx.publish(out, MotionCommand, v=0.0, w=0.0)
            except Exception as e:
                log.warning("%s: could not send its stop on %s: %s", self.name, out, e)
        log.info("%s: deactivating: stop sent on %s", self.name, ", ".join(self._stops))

    def _on_peer_status(self, key: str, payload: bytes, attachment) -> None:
        """A status of this node's own name (on a bus thread): another process active under it
        is a successor (a swap's new process); one that drains or stops no longer is."""
        try:
            st = ServiceStatus.model_validate_json(payload)
        except ValidationError:
            return
        if st.pid == os.getpid() or st.service != self.name:
            return
        if st.lifecycle == "active":
            self._successor = st.pid
        elif st.pid == self._successor:
            self._successor = None

    def answer(self, q, query) -> None:
        """Answer one query with the service's reply, validated like a message."""
        try:
            req = None
            if q.request is not None:
                try:
                    req = q.request.model_validate_json(query.payload or b"")
                except ValidationError as e:
                    err = e.errors()[0]
                    self.reject(q.key(self.robot), "?", err.get("type", "invalid"), err.get("msg", ""))
                    return
            self._clock.stamp()
            res = self.service.on_query(self.ctx, q.name, req)
            if res is not None:
                model, fields = res
                msg = model(stamp=self.ctx.now, sender=self.name, seq=0, **fields)
                query.reply(msg.model_dump_json().encode())
                self.msgs_out += 1
        except Exception:
            log.exception("%s: query %s failed", self.name, q.name)
        finally:
            query.done()

    # ------------------------------------------------------------ publishing
    def _publish(self, topic: str, model: type[Msg], payload: bytes | None, fields: dict[str, Any]) -> Msg:
        k = self._keys.get(topic)
        if k is None:
            if topic not in self._outputs:
                raise ValueError(f"{self.name}: publishes {topic!r}, which is not among its declared outputs "
                                 f"{sorted(self.service.outputs)}")
            k = self._keys[topic] = keys.key(self.robot, self.name, topic)
        seq = self._seq[k]
        self._seq[k] = seq + 1
        stamp = self.ctx.now
        msg = model(stamp=stamp, sender=self.name, seq=seq, **fields)
        data = msg.model_dump_json().encode()
        self._clock.published(k, topic)  # counts it in the tick, or refuses it (lockstep: MAX_PER_TICK)
        if self._carry:
            data = Encoded.of(data, msg)
        if payload is not None:
            self.bus.publish(k, payload, data)
        else:
            self.bus.publish(k, data)
        self.msgs_out += 1
        return msg

    # ------------------------------------------------------------ receiving
    def reject(self, key: str, sender: str, reason: str, detail: str = "") -> None:
        """Count one dropped message (thread-safe) and log it (:class:`RejectLog`)."""
        with self._reject_lock:
            self.rejects += 1
            by = self.rejects_by_reason
            if reason not in by and (len(by) >= MAX_REASONS - 1 or not _REASON.match(reason)):
                reason = "other"  # the status has room for MAX_REASONS names
            by[reason] += 1
        self._rejlog.note(key, sender, reason, detail)

    def too_large(self, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Drop (and count) a sample bigger than its topic allows; True if it was dropped.
        Called by the host on the bus's thread before a sample is queued, and by :meth:`decode`."""
        sender, topic, _ = self._info(key)
        if topic is None:
            return False  # decode refuses it (unknown_topic)
        n = len(payload)
        if n > topic.max_bytes:
            self.reject(key, sender, "too_large", f"{n} bytes, at most {topic.max_bytes}")
            return True
        if attachment is not None and len(attachment) > keys.MAX_HEADER_BYTES:
            self.reject(key, sender, "too_large", f"header of {len(attachment)} bytes, at most {keys.MAX_HEADER_BYTES}")
            return True
        return False

    def _info(self, key: str) -> tuple:
        info = self._key_info.get(key)
        if info is None:
            if len(self._key_info) >= _CACHE_KEYS:
                self._key_info = {}  # keys invented by a sender must not grow it without end
            parsed = keys.parse_key(key)
            sender = parsed[1] if parsed else "?"
            topic = keys.topic_for_key(key)
            path = None if topic is None else (f"{sender}/{topic.name}" if topic.service == "*" else topic.path)
            info = self._key_info[key] = (sender, topic, path)
        return info

    def decode(self, key: str, payload: bytes, attachment: bytes | None):
        """Validate one sample; returns ``(topic_path, sender, msg, payload)`` or None (rejected).

        A message published in this process (:class:`Encoded` bytes) was
        validated when it was built: it is taken as it is."""
        sender, topic, path = self._info(key)
        if topic is None:
            self.reject(key, sender, "unknown_topic")
            return None
        if type(payload) is not Encoded and self.too_large(key, payload, attachment):
            return None
        try:
            if topic.binary:
                if attachment is None:
                    self.reject(key, sender, "missing_header")
                    return None
                msg = attachment.msg if type(attachment) is Encoded else None
                if type(msg) is not topic.model:
                    msg = topic.model.model_validate_json(attachment)
            else:
                msg = payload.msg if type(payload) is Encoded else None
                if type(msg) is not topic.model:
                    msg = topic.model.model_validate_json(payload)
                payload = None
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(x) for x in err.get("loc", ()))
            self.reject(key, sender, err.get("type", "invalid"), f"at {loc or '<root>'}: {err.get('msg', '')}")
            return None
        if msg.sender != sender:
            self.reject(key, sender, "sender_mismatch", f"header says {msg.sender!r}")
            return None
        return path, sender, msg, payload

    def handle(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        """One sample from the bus (called on the host's loop thread)."""
        if self.finished:
            return
        if key.endswith("/param"):
            self.handle_param(key, payload, attachment)
            return
        if self._clock_sample(key, payload, attachment):
            return
        dec = self.decode(key, payload, attachment)
        if dec is None:
            return
        self.msgs_in += 1
        self._clock_received(key, *dec)

    def handle_param(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        """A run-time parameter request: answer it if it is addressed to this node."""
        dec = self.decode(key, payload, attachment)
        if dec is None or not isinstance(dec[2], ParamRequest) or dec[2].service != self.name:
            return
        req = dec[2]
        self.msgs_in += 1
        self._clock.stamp()
        # a set is an operator action: its sender (its key's chunk, which the routers' access control ties to the
        # certificate) must be in the operator role; every set, done or refused, is logged with who asked
        try:
            refused = None if req.op != "set" or security.is_operator(req.sender) else (
                f"{req.sender!r} is not in the operator role ({', '.join(security.operators())}; $QNAV_OPERATORS)")
        except security.SecurityError as e:
            refused = str(e)
        if refused:
            fields, changed = dict(request_seq=req.seq, requester=req.sender, name=req.name, ok=False,
                                   error=f"{self.name}: setting {req.name} refused: {refused}"), None
        else:
            fields, changed = P.handle_request(self.service, req)
        if changed is not None:
            log.warning("%s: operator action: parameter %s set to %r by %s", self.name, req.name, fields.get("value"),
                        req.sender)
            try:
                self.service.on_params_changed(self.ctx, changed)
            except Exception as e:
                log.exception("%s: on_params_changed(%s) failed", self.name, changed)
                fields = dict(fields, ok=False, error=f"{self.name}: {changed} was set but applying it failed: {e}")
        elif not fields["ok"]:
            log.warning("%s: parameter request from %s refused: %s", self.name, req.sender, fields["error"])
        self.ctx.publish("param_reply", ParamReply, **fields)

    def _deliver(self, topic: str, sender: str, msg: Msg, raw: bytes | None) -> bool:
        try:
            return bool(self.service.on_message(self.ctx, topic, sender, msg, raw))
        except Exception:
            log.exception("%s: on_message(%s) failed", self.name, topic)
            return False

    def _wants(self, key: str) -> bool:
        w = self._wants_cache.get(key)
        if w is None:
            w = any(keys.keyexpr_matches(e, key) for e in self.input_exprs)
            if len(self._wants_cache) >= _CACHE_KEYS:
                self._wants_cache.clear()
            self._wants_cache[key] = w
        return w

    # ------------------------------------------------------------- lockstep
    def missing(self, t: int) -> dict[str, int]:
        tick = self._ticks[t]
        got = self._recv.get(t - 1) or {}
        wants = self._wants_cache
        out = {}
        for k, n in tick.manifest.items():
            w = wants.get(k)
            if w is None:
                w = self._wants(k)
            if w:
                g = got.get(k, 0)
                if g < n:
                    out[k] = n - g
        return out

    def try_advance(self) -> bool:
        """Run every tick whose inputs are complete; True if one ran."""
        ran = False
        while not self.finished and self.next_tick in self._ticks:
            t = self.next_tick
            if self.missing(t):
                if self._waiting_since is None:
                    self._waiting_since = time.monotonic()
                elif time.monotonic() - self._waiting_since > self.options.stall_report_s:
                    log.error("%s: tick %d still waiting for %s", self.name, t, self.missing(t))
                    self._waiting_since = time.monotonic()
                return ran
            self._waiting_since = None
            self._run_tick(self._ticks.pop(t))
            ran = True
        return ran

    def _run_tick(self, tick: Tick) -> None:
        t = tick.tick
        self.ctx.tick = t
        self.ctx.now = t * self.dt
        self._published_tick = Counter()
        for k, _seq, topic, sender, msg, raw in sorted(self._buf.pop(t - 1, []), key=lambda m: (m[0], m[1])):
            self._deliver(topic, sender, msg, raw)
        self._recv.pop(t - 1, None)
        self.next_tick = t + 1
        if tick.stop:
            self.close()
            self.ctx.publish("done", TickDone, tick=t, published={})
            return
        if t % self._tick_every == 0:
            self._tick_service()
        if self.ctx.now >= self._next_status:
            self._next_status = self.ctx.now + self.options.status_period_s
            self.publish_status()
        self.ctx.publish("done", TickDone, tick=t, published=dict(self._published_tick))

    def _tick_service(self) -> None:
        try:
            self.service.on_tick(self.ctx)
        except Exception:
            log.exception("%s: on_tick failed", self.name)

    # ------------------------------------------------------------- realtime
    def poll(self, now: float) -> float:
        """Run what is due at ``now`` (wall seconds) on a real-time clock; return the
        next due time (a lockstep node has nothing due: it runs on ticks).  Either
        clock logs the reject summaries that are due."""
        self._rejlog.flush()
        return self._clock.poll(now)

    def _poll_realtime(self, now: float) -> float:
        period = self.service.period or self.dt
        if now >= self._next_tick_rt:
            self.ctx.now = time.time()
            self._tick_service()
            self._last_tick_rt = now
            self._next_tick_rt = max(self._next_tick_rt + period, now)
        if now >= self._next_status:
            self.ctx.now = time.time()
            self._next_status = now + self.options.status_period_s
            self.publish_status()
        return min(self._next_tick_rt, self._next_status)

    # --------------------------------------------------------------- status
    def status_fields(self) -> dict[str, Any]:
        extra = {k: int(v) for k, v in self.service.status_extra().items()}
        with self._reject_lock:
            rejects, by_reason = self.rejects, dict(self.rejects_by_reason)
        return dict(service=self.name, state=_STATE[self.lifecycle], lifecycle=self.lifecycle, pid=os.getpid(),
                    clock=self.clock, msgs_in=self.msgs_in, msgs_out=self.msgs_out, rejects=rejects,
                    rejects_by_reason=by_reason, bids=extra.get("bids", 0), counters=extra,
                    uptime_s=time.monotonic() - self._started_wall)

    def publish_status(self) -> None:
        self._rejlog.flush()
        self.ctx.publish("status", ServiceStatus, **self.status_fields())


# the status's older, coarser state for each lifecycle state
_STATE = {"starting": "starting", "active": "running", "draining": "stopping", "stopped": "stopping"}


def _topic_model(service: str, out: str):
    t = keys.TOPICS.get(f"{service}/{out}") or keys.TOPICS.get(f"*/{out}")
    return None if t is None else t.model


# ------------------------------------------------------------------ clocks
class _Lockstep:
    """Messages are buffered by the tick of their stamp and handed over, sorted
    by (key, seq), when the conductor's manifest says the tick is complete."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.advance = node.try_advance  # after each sample, run the ticks now complete (one call less)

    def extra_inputs(self) -> list[str]:
        return [keys.TOPICS["clock/tick"].key(self.node.robot)]

    def start_time(self) -> float:
        return 0.0

    def stamp(self) -> None:
        pass  # the time is the tick's

    def handle_clock(self, key: str, payload: bytes, attachment) -> bool:
        if not key.endswith("/clock/tick"):
            return False
        n = self.node
        dec = n.decode(key, payload, attachment)
        if dec is not None:
            tick = dec[2]
            # the conductor sends tick t once this node is done with t-1: only the tick it waits for is valid
            # (one more is allowed); no other is kept
            if not n.next_tick <= tick.tick <= n.next_tick + 1:
                n.reject(key, dec[1], "unexpected_tick", f"tick {tick.tick}, waiting for {n.next_tick}")
            else:
                n._ticks[tick.tick] = tick
        return True

    def received(self, key: str, topic: str, sender: str, msg: Msg, raw: bytes | None) -> None:
        n = self.node
        t = round(msg.stamp / n.dt)
        if t < n.next_tick - 1:
            n.reject(key, sender, "late", f"stamp tick {t} < {n.next_tick - 1}")
            return
        # valid messages are stamped next_tick - 1 or next_tick (see LOCKSTEP_QUEUE_PER_KEY); one more is allowed
        if t > n.next_tick + 1:
            n.reject(key, sender, "early", f"stamp tick {t} > {n.next_tick + 1}")
            return
        got = n._recv[t]
        if got[key] >= MAX_PER_TICK:
            n.reject(key, sender, "too_many", f"more than {MAX_PER_TICK} messages stamped tick {t}")
            return
        n._buf[t].append((key, msg.seq, topic, sender, msg, raw))
        got[key] += 1

    def published(self, key: str, topic: str) -> None:
        if topic not in ("done", "param_reply"):
            pub = self.node._published_tick
            if pub[key] >= MAX_PER_TICK:
                raise ValueError(f"{self.node.name}: more than {MAX_PER_TICK} messages on {key} in tick "
                                 f"{self.node.ctx.tick}: a lockstep participant publishes at most that many a key "
                                 "a tick (schemas.messages.MAX_PER_TICK)")
            pub[key] += 1

    def poll(self, now: float) -> float:
        return math.inf


class _Realtime:
    """Messages are handed over as they arrive; ``on_tick`` runs on the wall
    clock at the service's period, and at once after a message that changes
    what the service would do (at most every ``min_trigger_s``)."""

    def __init__(self, node: Node) -> None:
        self.node = node

    def extra_inputs(self) -> list[str]:
        return []

    def start_time(self) -> float:
        return time.time()

    def stamp(self) -> None:
        self.node.ctx.now = time.time()

    def handle_clock(self, key: str, payload: bytes, attachment) -> bool:
        return False

    def received(self, key: str, topic: str, sender: str, msg: Msg, raw: bytes | None) -> None:
        n = self.node
        n.ctx.now = time.time()
        if n._deliver(topic, sender, msg, raw):
            # react at once, but at most every min_trigger_s, so that two
            # services feeding each other can never make a storm
            now = time.time()
            gap = n.options.min_trigger_s
            if now - n._last_tick_rt >= gap:
                n._tick_service()
                n._last_tick_rt = now
                n._next_tick_rt = now + (n.service.period or n.dt)
            else:
                n._next_tick_rt = min(n._next_tick_rt, n._last_tick_rt + gap)

    def published(self, key: str, topic: str) -> None:
        pass

    def advance(self) -> None:
        pass

    def poll(self, now: float) -> float:
        return self.node._poll_realtime(now)


CLOCKS: dict[str, type] = {"lockstep": _Lockstep, "realtime": _Realtime}
