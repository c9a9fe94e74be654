"""Two buses with one API: in-process and Zenoh.

A bus moves ``(key, payload, attachment)`` triples of bytes.  Subscribers
are callbacks; the hosting event loop decides where they run (the Zenoh
callbacks only enqueue).  Both buses encode and validate the same way, so
the same service code, fed the same bytes, behaves the same on both.
"""
from __future__ import annotations

import json
import logging
import os
import threading
from dataclasses import dataclass
from typing import Callable, Protocol

from schemas.keys import MAX_SAMPLE_BYTES, keyexpr_matches
from services.runtime.errors import NoAnswer, QnavError

log = logging.getLogger("qnav.bus")

Callback = Callable[[str, bytes, "bytes | None"], None]


class Bus(Protocol):
    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None: ...
    def subscribe(self, keyexpr: str, callback: Callback) -> None: ...
    def declare_alive(self, key: str) -> None: ...
    def close(self) -> None: ...


class LocalQuery:
    """A query on the local bus: the same interface as :class:`ZenohQuery`."""

    def __init__(self, payload: bytes | None) -> None:
        self.payload = payload
        self.replies: list[bytes] = []

    def reply(self, data: bytes) -> None:
        self.replies.append(data)

    def done(self) -> None:
        pass


class ZenohQuery:
    def __init__(self, query) -> None:
        self._q = query
        p = query.payload
        self.payload = p.to_bytes() if p is not None else None

    def reply(self, data: bytes) -> None:
        self._q.reply(self._q.key_expr, data)

    def done(self) -> None:
        self._q.drop()


class Encoded(bytes):
    """The JSON bytes of a message published in this process, carrying the
    validated message itself as ``msg``.

    A message is validated once, where it enters the system: a node that
    publishes one builds (and so validates) it, and in-process its
    subscribers take ``msg`` instead of parsing and validating the same bytes
    again.  Bytes that come from anywhere else (Zenoh, a test, a recording)
    are plain ``bytes`` and are parsed and validated as always.  Equal to the
    bytes and usable as bytes everywhere (taps, recordings)."""

    msg: object = None

    @classmethod
    def of(cls, data: bytes, msg) -> "Encoded":
        e = cls(data)
        e.msg = msg
        return e


class LocalBus:
    """In-process bus: a publish appends the sample to each matching
    subscriber's delivery, in subscription order, synchronously.  Used for
    fast deterministic experiments and unit tests.  Publishers in this
    process may send :class:`Encoded` bytes (``carries_messages``)."""

    carries_messages = True

    def __init__(self) -> None:
        self._subs: list[tuple[str, Callback]] = []
        self._match_cache: dict[str, list[Callback]] = {}
        self.alive: set[str] = set()
        self._queryables: dict[str, Callable] = {}
        self.published = 0

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.published += 1
        cbs = self._match_cache.get(key)
        if cbs is None:
            cbs = [cb for expr, cb in self._subs if keyexpr_matches(expr, key)]
            self._match_cache[key] = cbs
        for cb in cbs:
            cb(key, payload, attachment)

    def subscribe(self, keyexpr: str, callback: Callback) -> None:
        self._subs.append((keyexpr, callback))
        self._match_cache.clear()

    def declare_alive(self, key: str) -> None:
        self.alive.add(key)

    def declare_queryable(self, key: str, callback: Callable[[LocalQuery], None]) -> None:
        self._queryables[key] = callback

    def query(self, key: str, payload: bytes | None = None, timeout: float = 2.0) -> list[bytes]:
        """Ask a queryable; on the local bus it must be answered synchronously."""
        q = LocalQuery(payload)
        cb = self._queryables.get(key)
        if cb is not None:
            cb(q)
        return q.replies

    def close(self) -> None:
        self._subs.clear()
        self._match_cache.clear()
        self.alive.clear()


# A frozen process (SIGSTOP, a hung robot computer) is noticed only when its
# lease runs out; zenoh's default is 10 s.  1 s (keep-alives every 250 ms)
# drops a frozen service's liveliness token in about a second and still
# takes four lost keep-alives in a row to cut a lossy wireless link.
DEFAULT_LEASE_MS = int(os.environ.get("QNAV_ZENOH_LEASE_MS", "1000"))

# Every session (routers above all) refuses a message larger than the largest
# sample of any topic (schemas.keys.MAX_SAMPLE_BYTES, a full-size camera frame
# with its header), plus room for zenoh's own framing: zenoh drops a message
# whose fragments add up to more than transport/link/rx/max_message_size
# (default 1 GiB) and keeps the link.  Zenoh's shared memory is turned off: a
# sample in shared memory reaches the router as a reference, not as bytes, so
# the router could not refuse it (measured: a 2 MB sample passed a 1 MiB limit).
MAX_MESSAGE_BYTES = MAX_SAMPLE_BYTES + 64 * 1024
_ZENOH_DEFAULT_MAX_MESSAGE = 1 << 30


def zenoh_config(mode: str = "client", connect: list[str] | None = None, listen: list[str] | None = None,
                 config_file: str | None = None, lease_ms: int | None = None, tls_dir: str | None = None,
                 identity: str | None = None, acl: bool = False, trust: list[str] | None = None):
    """A Zenoh config: a JSON5 file (``config_file``, else ``$QNAV_ZENOH_CONFIG``)
    as the base, then multicast scouting off, the mode and explicit endpoints,
    a short lease (:data:`DEFAULT_LEASE_MS`, unless the file or ``lease_ms``
    sets one), messages of at most :data:`MAX_MESSAGE_BYTES` (unless the file
    sets fewer) and no shared memory.  ``tls_dir`` (else ``$QNAV_TLS_DIR``) adds mutual TLS as
    ``identity`` (else ``$QNAV_TLS_NAME``); ``acl`` adds the access control of
    :func:`services.runtime.security.access_control` (routers).  Bad settings raise
    ValueError naming the setting."""
    import zenoh

    from services.runtime import security

    config_file = config_file or os.environ.get("QNAV_ZENOH_CONFIG") or None
    if config_file:
        if not os.path.isfile(config_file):
            raise ValueError(f"zenoh config {config_file}: no such file")
        try:
            conf = zenoh.Config.from_file(config_file)
        except Exception as e:
            raise ValueError(f"zenoh config {config_file}: {_zenoh_error(e)}") from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if lease_ms is None and json.loads(conf.get_json("transport/link/tx/lease")) == _ZENOH_DEFAULT_LEASE_MS:
        lease_ms = DEFAULT_LEASE_MS  # a file that leaves zenoh's default gets ours
    if lease_ms:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    if json.loads(conf.get_json("transport/link/rx/max_message_size")) > MAX_MESSAGE_BYTES:
        conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))  # a file's lower one stays
    conf.insert_json5("transport/shared_memory/enabled", "false")
    tls_dir = tls_dir or os.environ.get("QNAV_TLS_DIR") or None
    if tls_dir and _has_tls_endpoint(conf):  # plain tcp/ endpoints need no certificate
        identity = identity or os.environ.get("QNAV_TLS_NAME") or None
        if not identity:
            raise ValueError(f"TLS directory {tls_dir} given but no identity: set QNAV_TLS_NAME "
                             "(or --tls-name) to the name of a certificate in it")
        # key by key: the file's other TLS settings (close_link_on_expiration, ...) stay
        for k, v in security.tls_config(tls_dir, identity, listen=mode != "client").items():
            conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    if acl:
        conf.insert_json5("access_control", json.dumps(security.access_control(trust or ())))
    elif trust:
        raise ValueError("trusted identities are given but access control is off")
    return conf


_ZENOH_DEFAULT_LEASE_MS = 10000


def _has_tls_endpoint(conf) -> bool:
    eps = []
    for k in ("connect/endpoints", "listen/endpoints"):
        v = json.loads(conf.get_json(k))
        eps += v if isinstance(v, list) else [e for lst in (v or {}).values() for e in (lst or [])]
    return any(str(e).startswith("tls/") for e in eps)


def _zenoh_error(e: Exception) -> str:
    """A zenoh error without its Rust source location."""
    return str(e).split(" at /")[0].strip()


class ZenohBus:
    """The Zenoh bus.  Publishers are declared once per key, reliable and
    with blocking congestion control (a lockstep run must not drop a
    message).  ``close`` undeclares everything and closes the session; it is
    safe to call twice and is called on every exit path by the host."""

    def __init__(self, connect: list[str] | None = None, mode: str = "client", listen: list[str] | None = None,
                 config_file: str | None = None, lease_ms: int | None = None, tls_dir: str | None = None,
                 identity: str | None = None) -> None:
        import zenoh

        zenoh.init_log_from_env_or("error")
        self._zenoh = zenoh
        self.session = zenoh.open(zenoh_config(mode, connect, listen, config_file, lease_ms, tls_dir, identity))
        self._pubs: dict[str, object] = {}
        self._subs: list[object] = []
        self._tokens: list[object] = []
        self._lock = threading.Lock()
        self._closed = False

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            with self._lock:
                pub = self._pubs.get(key)
                if pub is None:
                    pub = self.session.declare_publisher(
                        key, congestion_control=self._zenoh.CongestionControl.BLOCK,
                        reliability=self._zenoh.Reliability.RELIABLE)
                    self._pubs[key] = pub
        if attachment is None:
            pub.put(payload)
        else:
            pub.put(payload, attachment=attachment)

    def subscribe(self, keyexpr: str, callback: Callback) -> None:
        def _cb(sample) -> None:
            try:
                att = sample.attachment
                callback(str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att is not None else None)
            except Exception:  # a callback must never kill the zenoh thread
                log.exception("subscriber callback failed for %s", sample.key_expr)

        self._subs.append(self.session.declare_subscriber(keyexpr, _cb))

    def declare_alive(self, key: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(key))

    def declare_queryable(self, key: str, callback: Callable[[ZenohQuery], None]) -> None:
        """``callback`` gets each query (on a zenoh thread); it must reply and call ``done``."""
        def _cb(query) -> None:
            try:
                callback(ZenohQuery(query))
            except Exception:
                log.exception("queryable %s failed", key)

        self._subs.append(self.session.declare_queryable(key, _cb))

    def query(self, key: str, payload: bytes | None = None, timeout: float = 2.0) -> list[bytes]:
        """Ask every queryable on ``key``; the payloads of the good replies."""
        out = []
        kw = {"timeout": timeout}
        if payload is not None:
            kw["payload"] = payload
        for rep in self.session.get(key, **kw):
            if rep.ok is not None:
                out.append(rep.ok.payload.to_bytes())
        return out

    def watch_alive(self, keyexpr: str, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(key, alive)`` for every liveliness change (history included)."""
        def _cb(sample) -> None:
            callback(str(sample.key_expr), sample.kind == self._zenoh.SampleKind.PUT)

        self._subs.append(self.session.liveliness().declare_subscriber(keyexpr, _cb, history=True))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for obj in self._tokens + self._subs + list(self._pubs.values()):
            try:
                obj.undeclare()
            except Exception:
                pass
        self._tokens.clear()
        self._subs.clear()
        self._pubs.clear()
        try:
            self.session.close()
        except Exception:
            log.exception("closing the zenoh session failed")


DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


class BusError(QnavError):
    """No Zenoh session could be opened because of a bad setting (exit status 2)."""


class NoRouter(BusError, NoAnswer):
    """No Zenoh session could be opened: no router answers (exit status 3)."""

    exit_code = 3


@dataclass(frozen=True)
class BusOptions:
    """How a command reaches the bus: the one place every command's
    ``--connect``, ``--zenoh-mode``, ``--zenoh-config``, ``--tls-dir`` and
    ``--tls-name`` end up.  With no endpoint and no configuration file a
    client connects to :data:`DEFAULT_CONNECT` (where ``qnav router`` listens
    by default)."""

    connect: tuple[str, ...] = ()
    mode: str = "client"
    config_file: str | None = None
    tls_dir: str | None = None
    identity: str | None = None  # the certificate to present (else $QNAV_TLS_NAME)

    def endpoints(self) -> list[str]:
        if self.connect:
            return list(self.connect)
        if self.config_file or os.environ.get("QNAV_ZENOH_CONFIG"):
            return []  # the file says where to connect
        return [DEFAULT_CONNECT]

    def open(self, what: str = "qnav") -> "ZenohBus":
        """A Zenoh session, or a :class:`BusError` naming ``what`` and the reason (no traceback)."""
        eps = self.endpoints()
        try:
            return ZenohBus(connect=eps or None, mode=self.mode, config_file=self.config_file,
                            tls_dir=self.tls_dir, identity=self.identity)
        except ValueError as e:  # a bad setting (config file, TLS directory or identity)
            raise BusError(f"{what}: {e}") from None
        except Exception as e:
            raise NoRouter(f"{what}: cannot open a Zenoh session ({', '.join(eps) or 'from the config file'}): "
                           f"{str(e).split(' at ')[0]}") from None
