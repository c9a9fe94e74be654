"""``qnav param``: get or set a parameter of a running service over the bus."""
from __future__ import annotations

import os
import queue
import threading
import time

from schemas import keys
from schemas.messages import ParamReply, ParamRequest
from services.runtime.errors import NoAnswer, QnavError


def param_request(bus, robot: str, service: str, op: str, name: str, value: str | None = None,
                  timeout: float = 5.0, sender: str | None = None) -> ParamReply:
    """Send a :class:`ParamRequest` until the service answers (resent every second);
    :class:`NoAnswer` when no such service is alive or it does not answer in ``timeout``.

    The request goes out as ``sender``: the certificate's identity (``qnav
    param`` presents ``operator`` unless --tls-name or $QNAV_TLS_NAME says
    otherwise), on ``qnav/<robot>/<sender>/param``, the only key the routers'
    access control lets that certificate use; a set needs the operator role
    (services/runtime/security.py).  Its replies are told apart from other
    requests of the same identity by a sequence number of this process."""
    sender = sender or os.environ.get("QNAV_TLS_NAME") or "operator"
    try:
        keys.check_chunk(service, "service name")
        keys.check_chunk(robot, "robot name")
        keys.check_chunk(sender, "sender")
    except ValueError as e:
        raise QnavError(f"qnav param: {e}") from None
    me = sender
    replies: queue.Queue = queue.Queue()
    alive = threading.Event()
    bus.subscribe(keys.key(robot, service, "param_reply"), lambda k, p, at: replies.put(p))
    bus.watch_alive(keys.alive_key(robot, service), lambda k, up: alive.set() if up else alive.clear())
    deadline = time.monotonic() + timeout
    if not alive.wait(max(0.0, deadline - time.monotonic())):
        raise NoAnswer(f"qnav param: no service {service!r} is alive on robot {robot!r} (waited {timeout:g} s)")
    first = seq = (os.getpid() % 100_000) * 1000 + int(time.time() * 10) % 1000  # this process's requests
    while time.monotonic() < deadline:
        req = ParamRequest(stamp=time.time(), sender=me, seq=seq, op=op, service=service, name=name, value=value)
        bus.publish(keys.key(robot, me, "param"), req.model_dump_json().encode())
        resend = min(deadline, time.monotonic() + 1.0)
        while time.monotonic() < resend:
            try:
                raw = replies.get(timeout=max(0.01, resend - time.monotonic()))
            except queue.Empty:
                continue
            try:
                rep = ParamReply.model_validate_json(raw)
            except ValueError:
                continue
            if rep.requester == me and rep.name == name and first <= rep.request_seq <= seq:
                return rep
        seq += 1
    raise NoAnswer(f"qnav param: {service!r} on robot {robot!r} did not answer within {timeout:g} s")
