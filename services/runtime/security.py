"""The secured link: TLS with mutual authentication and access control.

Every process (router, service, robot driver, tool) holds a certificate
signed by one CA (``deploy/make-certs.sh``); its common name (CN) is its
identity.  A TLS directory holds ``ca.pem`` and ``NAME/cert.pem``,
``NAME/key.pem`` per identity.  :func:`tls_config` is the
``transport/link/tls`` block for one identity: a router checks every
client's certificate against the CA (``enable_mtls``) and a client checks
the router's (its subject alternative names must hold the host it connects
to), so a process without a certificate of that CA cannot connect.

:func:`access_control` is a router's ``access_control`` block, made from the
wire contract (:data:`schemas.keys.TOPICS`), deny by default:

* anyone who connected (so holds a certificate of the CA) may declare
  subscribers, queryables and liveliness tokens under ``qnav/**``, query,
  reply, and publish on every topic of the contract *except the commands*;
* a command (:data:`COMMANDS`: the Coordinator's motion and camera decisions,
  and the executives' velocity and camera-head commands to the robot base)
  is accepted from its one owner's certificate only, plus the routers named
  as trusted (``trust``): the off-board router trusts the robot's router,
  whose decisions the off-board agents listen to, but the robot's router
  trusts nobody, so nothing from off-board commands the robot;
* a command is delivered (egress) to anyone who subscribes.

Access control is checked by zenoh per link, on the router: a message is
judged by the certificate CN of the link it arrived on (ingress) or leaves
by (egress).  Measured in tests/test_security.py on eclipse-zenoh 1.10.
"""
from __future__ import annotations

from services.runtime.errors import QnavError

import os

from schemas import keys

# command topic -> the one identity (certificate CN) that may publish it
COMMANDS: dict[str, str] = {
    "coordinator/decision": "coordinator",  # engages the motion and camera services: the robot-level command
    "pilot/cmd_vel": "pilot",               # velocity command to the robot base
    "vision/camera_cmd": "vision",          # pan and tilt command to the camera head
}

# identities the routers expect; deploy/make-certs.sh makes these by default
ROUTER_IDENTITIES = ("robot-router", "offboard-router")

_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


class SecurityError(QnavError, ValueError):
    """A TLS or access-control setting that cannot work; the message names it."""


def _topic_keyexpr(t: keys.Topic) -> str:
    return f"{keys.ROOT}/*/{t.service}/{t.name}"


def command_keyexprs() -> dict[str, str]:
    """Each command's key expression (every robot) and its owner."""
    out = {}
    for path, owner in COMMANDS.items():
        if path not in keys.TOPICS:
            raise SecurityError(f"command {path!r} is not a topic of schemas/keys.py")
        out[_topic_keyexpr(keys.TOPICS[path])] = owner
    return out


def access_control(trust: list[str] | tuple[str, ...] = ()) -> dict:
    """A router's ``access_control`` block (see the module's doc); ``trust``:
    identities (peer routers) whose forwarded commands are accepted."""
    for n in trust:
        keys.check_chunk(n, "trusted identity")
    cmds = command_keyexprs()
    bus_puts = sorted(_topic_keyexpr(t) for p, t in keys.TOPICS.items() if p not in COMMANDS)
    root = f"{keys.ROOT}/**"
    rules = [
        {"id": "declare", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber", "liveliness_query",
                      "query", "reply", "liveliness_token"],
         "key_exprs": [root]},
        {"id": "publish", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["put", "delete"],
         "key_exprs": bus_puts},
        {"id": "deliver-commands", "permission": "allow", "flows": ["egress"], "messages": ["put"],
         "key_exprs": sorted(cmds)},
    ]
    subjects = [{"id": "anyone"}]
    policies = [{"rules": ["declare", "publish", "deliver-commands"], "subjects": ["anyone"]}]
    for owner in sorted(set(cmds.values())):
        mine = sorted(k for k, o in cmds.items() if o == owner)
        rules.append({"id": f"command-{owner}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": mine})
        subjects.append({"id": owner, "cert_common_names": [owner]})
        policies.append({"rules": [f"command-{owner}"], "subjects": [owner]})
    if trust:
        rules.append({"id": "command-trusted", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": sorted(cmds)})
        subjects.append({"id": "trusted", "cert_common_names": sorted(trust)})
        policies.append({"rules": ["command-trusted"], "subjects": ["trusted"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def tls_files(tls_dir: str, identity: str) -> dict[str, str]:
    """The CA certificate and ``identity``'s certificate and key in ``tls_dir``; a clear
    error naming the first one missing."""
    keys.check_chunk(identity, "TLS identity")
    files = {"ca": os.path.join(tls_dir, "ca.pem"),
             "cert": os.path.join(tls_dir, identity, "cert.pem"),
             "key": os.path.join(tls_dir, identity, "key.pem")}
    if not os.path.isdir(tls_dir):
        raise SecurityError(f"TLS directory {tls_dir}: not a directory (make one with deploy/make-certs.sh)")
    for what, path in files.items():
        if not os.path.isfile(path):
            hint = (f"; make it with deploy/make-certs.sh {tls_dir} {identity}" if what != "ca"
                    else "; make the CA with deploy/make-certs.sh")
            raise SecurityError(f"TLS identity {identity!r}: {path} is missing{hint}")
        try:
            with open(path, "rb") as f:
                head = f.read(64)
        except OSError as e:
            raise SecurityError(f"TLS identity {identity!r}: cannot read {path}: {e.strerror}") from None
        if b"-----BEGIN" not in head:
            raise SecurityError(f"TLS identity {identity!r}: {path} is not a PEM file")
    return {k: os.path.abspath(v) for k, v in files.items()}


def tls_config(tls_dir: str, identity: str, listen: bool = False) -> dict:
    """The ``transport/link/tls`` block for ``identity``: mutual TLS, its
    certificate for the links it opens and (``listen``) accepts."""
    f = tls_files(tls_dir, identity)
    conf = {"root_ca_certificate": f["ca"], "enable_mtls": True,
            "connect_private_key": f["key"], "connect_certificate": f["cert"]}
    if listen:
        conf.update(listen_private_key=f["key"], listen_certificate=f["cert"])
    return conf


# ----------------------------------------------------------------- deploy/
DEPLOY_TLS_DIR = "/etc/qnav/tls"
ROUTER_PORT = 7447
ROUTER_LEASE_MS = 3000


def router_config(side: str, tls_dir: str = DEPLOY_TLS_DIR, robot_host: str = "robot.local") -> dict:
    """The Zenoh configuration of a deployed router (deploy/robot/router.json5,
    deploy/offboard/router.json5).  ``side``: ``robot`` (listens for its
    services and the off-board router; trusts nobody's commands) or
    ``offboard`` (listens for the navigation agents, connects to the robot,
    trusts the robot's router)."""
    if side not in ("robot", "offboard"):
        raise SecurityError(f"router side {side!r}: must be 'robot' or 'offboard'")
    me = f"{side}-router"
    key, cert = f"{tls_dir}/{me}/key.pem", f"{tls_dir}/{me}/cert.pem"
    conf: dict = {
        "mode": "router",
        "listen": {"endpoints": [f"tls/0.0.0.0:{ROUTER_PORT}"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {
            "protocols": ["tls"],
            "tx": {"lease": ROUTER_LEASE_MS},
            "tls": {"root_ca_certificate": f"{tls_dir}/ca.pem", "enable_mtls": True,
                    "listen_private_key": key, "listen_certificate": cert,
                    "connect_private_key": key, "connect_certificate": cert,
                    "close_link_on_expiration": True},
        }},
        "access_control": access_control(trust=["robot-router"] if side == "offboard" else ()),
    }
    if side == "offboard":
        # a wireless link comes and goes: try again every second, for ever
        conf["connect"] = {"endpoints": [f"tls/{robot_host}:{ROUTER_PORT}"],
                           "retry": {"period_init_ms": 500, "period_max_ms": 1000, "period_increase_factor": 2}}
    return conf


_HEADER = """// qnav {side} router: mutual TLS and access control (services/security.py).
// Generated by `uv run python -m services.runtime.security write-configs deploy`; tests/test_deploy.py
// checks this file is what that command writes (edit services/security.py, not this file), and that
// zenoh accepts it.  Run it with `qnav router --zenoh-config {path}`.
// Certificates: deploy/make-certs.sh (their paths below are where deploy/README.md installs them).
"""


def write_configs(deploy_dir: str) -> list[str]:
    """Write deploy/robot/router.json5 and deploy/offboard/router.json5; their paths."""
    import json

    out = []
    for side in ("robot", "offboard"):
        path = os.path.join(deploy_dir, side, "router.json5")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, "w") as f:
            f.write(_HEADER.format(side=side, path="/etc/qnav/router.json5"))
            f.write(json.dumps(router_config(side), indent=2) + "\n")
        out.append(path)
    return out


def read_config(path: str) -> dict:
    """A config file written by :func:`write_configs` (JSON after its // header)."""
    import json

    with open(path) as f:
        body = "".join(line for line in f if not line.lstrip().startswith("//"))
    return json.loads(body)


if __name__ == "__main__":
    import sys

    if len(sys.argv) != 3 or sys.argv[1] != "write-configs":
        sys.exit("usage: python -m services.runtime.security write-configs DEPLOY_DIR")
    for p in write_configs(sys.argv[2]):
        print(f"wrote {p}")
