"""``qnav router``: an embedded Zenoh router (no zenohd binary needed), with
mutual TLS and access control when asked (see services/runtime/security.py)."""
from __future__ import annotations

import json
import signal
import sys
import threading

from services.runtime.bus import zenoh_config
from services.runtime.errors import QnavError


# the one line a plain (no TLS) router or `qnav up` says on stderr
UNAUTHENTICATED = ("{what}: UNAUTHENTICATED: no TLS, no access control: anyone who reaches {where} can publish as any "
                   "service or operator (steer the robot, set parameters); deploy/README.md secures it")


def router_config(*, listen: list[str] | None, connect: list[str] | None = None, config_file: str | None = None,
                  tls_dir: str | None = None, identity: str | None = None, acl: bool = False,
                  trust: list[str] | None = None):
    """The router's zenoh configuration; a bad setting raises :class:`QnavError`."""
    try:
        conf = zenoh_config("router", connect=connect, listen=listen, config_file=config_file, tls_dir=tls_dir,
                            identity=identity, acl=acl, trust=trust)
    except ValueError as e:
        raise QnavError(f"qnav router: {e}") from None
    tls_on = json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    if json.loads(conf.get_json("access_control/enabled")) is True and not tls_on:
        raise QnavError("qnav router: access control needs mutual TLS (--tls-dir, $QNAV_TLS_DIR or the config "
                        "file's transport.link.tls): it knows who publishes by their certificate")
    return conf


def printable_config(conf) -> dict:
    return {k: json.loads(conf.get_json(k)) for k in
            ("mode", "listen", "connect", "scouting", "transport", "access_control")}


def run_router(conf) -> None:
    """Serve until SIGINT or SIGTERM; the session is closed on every path."""
    import zenoh

    zenoh.init_log_from_env_or("error")
    listen = json.loads(conf.get_json("listen/endpoints"))
    listen = listen if isinstance(listen, list) else listen.get("router", [])
    tls_on = json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    if not tls_on:
        print(UNAUTHENTICATED.format(what="qnav router", where=", ".join(map(str, listen)) or "its endpoints"),
              file=sys.stderr, flush=True)
    else:
        if json.loads(conf.get_json("access_control/enabled")) is not True:
            print("qnav router: warning: mutual TLS without access control (--acl): every holder of a certificate of "
                  "the CA can publish as any service or operator", file=sys.stderr, flush=True)
        plain = [e for e in listen if not str(e).startswith("tls/")]
        if plain:
            print(f"qnav router: warning: mutual TLS is set up but {', '.join(plain)} accepts unauthenticated, "
                  "unencrypted links", file=sys.stderr, flush=True)
    try:
        session = zenoh.open(conf)
    except Exception as e:
        raise QnavError(f"qnav router: cannot start on {', '.join(map(str, listen)) or 'no endpoint'}: "
                        f"{str(e).split(' at ')[0]}") from None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        acl_on = json.loads(conf.get_json("access_control/enabled")) is True
        print(f"qnav router listening on {', '.join(map(str, listen))}"
              f"{' (mutual TLS)' if tls_on else ''}{' (access control)' if acl_on else ''}", file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
