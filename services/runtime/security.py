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
wire contract (:mod:`schemas.keys`), deny by default and allow rules only
(so no rule's order or priority matters).  A message's sender is the
certificate's identity: every key is ``qnav/<robot>/<service>/<topic>``, and
a client may put only on keys whose service chunk is its certificate's
common name (CN), and only the contract's topics there:

* every identity (:data:`KNOWN`; the base driver also speaks as the
  referee and the lockstep clock, :data:`SPEAKS_AS`) may put
  ``qnav/*/<cn>/<topic>`` for the topics of :data:`schemas.keys.TOPICS` its
  chunk carries (``<cn>/<topic>`` and ``*/<topic>``), declare a liveliness
  token ``qnav/*/alive/<cn>``, and declare queryables and reply for the
  queries it answers (``qnav/*/<cn>/query/<name>``, :data:`schemas.keys.QUERIES`);
  so a command (:data:`COMMANDS`: the Coordinator's decisions, the Pilot's
  velocity and Vision's camera-head commands) comes from its owner only, and
  a bid's ``bidder``, which the arbiters check against its key, is the
  certificate that sent it;
* operator actions need the operator role (:func:`operators`: ``operator``
  and ``teleop`` unless ``$QNAV_OPERATORS`` names others): parameter
  requests (``qnav/*/<cn>/param``), the teleoperation bidder's chunk
  (``qnav/*/teleop/**``) and the supervisor's swap query; the services that
  carry them out log who asked (the request's sender, which is its key's);
* anyone connected (so holding a certificate of the CA) may subscribe,
  declare liveliness subscribers, query the other queries (the Map
  Manager's) and receive (egress) everything under ``qnav/**``;
* a certificate of the CA that is none of these may only listen.

Two routers (the robot's and the off-board one, deploy/README.md): zenoh
judges a message by the certificate CN of the link it arrives on, so a
message forwarded by the other router carries that router's CN.  ``trust``
names each peer router and the identities it speaks for
(``offboard-router`` for the navigation agents, ``robot-router`` for the
on-board ones, :data:`ROUTER_SIDES`, and both for the operators), and each
router enforces the rule above on its own clients: a navigation agent's
certificate cannot publish on another service's key from either side, and
nothing published off board under an on-board identity reaches the robot.

Measured in tests/integration/test_security.py and tests/integration/test_identity.py on
eclipse-zenoh 1.10: zenoh allows a message when an allow rule's key
expression *includes* its key expression, so a put or query on a wildcard
key (``qnav/r1/*/bid``) is refused too.
"""
from __future__ import annotations

from services.runtime.errors import QnavError

import os

from schemas import keys

# command topic -> the one identity (certificate CN) that may publish it: the
# identity rule gives each key to its service's certificate only; these are the
# keys whose forgery would move the robot (tests check each is its owner's alone)
COMMANDS: dict[str, str] = {
    "coordinator/decision": "coordinator",  # engages the motion and camera services: the robot-level command
    "pilot/cmd_vel": "pilot",               # velocity command to the robot base
    "vision/camera_cmd": "vision",          # pan and tilt command to the camera head
}

# identities the routers expect; deploy/make-certs.sh makes these by default
ROUTER_IDENTITIES = ("robot-router", "offboard-router")
ONBOARD = ("base", "coordinator", "pilot", "vision", "visual_memory")
OFFBOARD = ("communicator", "map_manager", "target_tracker", "risk_manager", "rescuer")
SUPERVISOR = "supervisor"  # the process supervisor of `qnav up`: answers the swap query
DEFAULT_OPERATORS = ("operator", "teleop")
# identities that publish: every service, the base driver, the supervisor, the operators' tools
KNOWN = (*ONBOARD, *OFFBOARD, SUPERVISOR, *DEFAULT_OPERATORS)
# the key chunks an identity speaks as (default: its own name); the simulator is the base driver
SPEAKS_AS: dict[str, tuple[str, ...]] = {"base": ("base", "referee", "clock")}
# a peer router and the identities whose messages it forwards (and the operators, on both sides)
ROUTER_SIDES: dict[str, tuple[str, ...]] = {"robot-router": (*ONBOARD, SUPERVISOR), "offboard-router": OFFBOARD}
# what only the operator role may do: publish these topics, speak as these chunks, ask these queries
OPERATOR_TOPICS = ("param",)
OPERATOR_CHUNKS = ("teleop",)
OPERATOR_QUERIES = ("supervisor/swap",)

_ANY_FLOW = ["ingress", "egress"]
_LISTEN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                 "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


class SecurityError(QnavError, ValueError):
    """A TLS or access-control setting that cannot work; the message names it."""


def operators(environ: dict[str, str] | None = None) -> tuple[str, ...]:
    """The identities in the operator role: ``$QNAV_OPERATORS`` (comma-separated
    certificate names), else :data:`DEFAULT_OPERATORS`."""
    env = os.environ if environ is None else environ
    raw = env.get("QNAV_OPERATORS")
    if raw is None or not raw.strip():
        return DEFAULT_OPERATORS
    names = tuple(dict.fromkeys(n.strip() for n in raw.split(",") if n.strip()))
    for n in names:
        try:
            keys.check_chunk(n, "QNAV_OPERATORS: operator identity")
        except ValueError as e:
            raise SecurityError(str(e)) from None
    return names


def is_operator(identity: str, environ: dict[str, str] | None = None) -> bool:
    return identity in operators(environ)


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


def publish_keyexprs(identity: str, operator: bool) -> list[str]:
    """The keys ``identity`` may put on: its chunks' topics of the contract
    (operator-only topics and chunks only with ``operator``)."""
    out = []
    for chunk in SPEAKS_AS.get(identity, (identity,)):
        if chunk in OPERATOR_CHUNKS and not operator:
            continue
        for t in keys.TOPICS.values():
            if t.service in (chunk, "*") and (operator or t.name not in OPERATOR_TOPICS):
                out.append(f"{keys.ROOT}/*/{chunk}/{t.name}")
    return sorted(set(out))


def answer_keyexprs(identity: str) -> list[str]:
    """The query keys ``identity`` may answer (declare a queryable and reply on)."""
    chunks = SPEAKS_AS.get(identity, (identity,))
    return sorted(f"{keys.ROOT}/*/{q.service}/query/{q.name}" for q in keys.QUERIES.values() if q.service in chunks)


def _parse_trust(spec: str, ops: tuple[str, ...]) -> tuple[str, tuple[str, ...]]:
    """``NAME`` (a router of :data:`ROUTER_SIDES`: its side's identities) or
    ``NAME=ID,ID...``; the operators are forwarded by every trusted router."""
    name, sep, ids = spec.partition("=")
    keys.check_chunk(name, "trusted identity")
    if sep:
        speaks = tuple(i.strip() for i in ids.split(",") if i.strip())
        if not speaks:
            raise SecurityError(f"trusted identity {spec!r}: name the identities it forwards after '='")
        for i in speaks:
            keys.check_chunk(i, f"trusted identity {name}: forwarded identity")
    elif name in ROUTER_SIDES:
        speaks = ROUTER_SIDES[name]
    else:
        raise SecurityError(f"trusted identity {name!r}: not a router of {', '.join(ROUTER_SIDES)}; "
                            f"say which identities it forwards: {name}=ID,ID...")
    return name, tuple(dict.fromkeys((*speaks, *ops)))


def access_control(trust: list[str] | tuple[str, ...] = (), local: list[str] | tuple[str, ...] | None = None,
                   operators_: list[str] | tuple[str, ...] | None = None) -> dict:
    """A router's ``access_control`` block (see the module's doc).  ``local``:
    the identities that may connect to this router and publish (default
    :data:`KNOWN` and the operators); ``trust``: peer routers, ``NAME`` or
    ``NAME=ID,ID...``, whose forwarded messages of those identities are
    accepted; ``operators_``: the operator role (default :func:`operators`)."""
    ops = tuple(operators_) if operators_ is not None else operators()
    for n in ops:
        keys.check_chunk(n, "operator identity")
    mine = tuple(dict.fromkeys(local if local is not None else (*KNOWN, *ops)))
    for n in mine:
        keys.check_chunk(n, "identity")
    root = f"{keys.ROOT}/**"
    open_queries = sorted(f"{keys.ROOT}/*/{p.split('/')[0]}/query/{p.split('/')[1]}"
                          for p in keys.QUERIES if p not in OPERATOR_QUERIES)
    op_queries = sorted(f"{keys.ROOT}/*/{p.split('/')[0]}/query/{p.split('/')[1]}" for p in OPERATOR_QUERIES)
    rules = [
        {"id": "listen", "permission": "allow", "flows": _ANY_FLOW, "messages": _LISTEN, "key_exprs": [root]},
        {"id": "ask", "permission": "allow", "flows": ["ingress"], "messages": ["query"], "key_exprs": open_queries},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _ALL_MESSAGES, "key_exprs": [root]},
        {"id": "operate", "permission": "allow", "flows": ["ingress"], "messages": ["query"], "key_exprs": op_queries},
    ]
    subjects = [{"id": "anyone"}]
    policies = [{"rules": ["listen", "ask", "deliver"], "subjects": ["anyone"]}]

    def grant(subject: str, cns: list[str], speaks: tuple[str, ...]) -> None:
        ids = []
        for ident in speaks:
            op = ident in ops
            pub = publish_keyexprs(ident, op)
            if pub:
                ids.append(f"publish-{subject}-{ident}")
                rules.append({"id": ids[-1], "permission": "allow", "flows": ["ingress"],
                              "messages": ["put", "delete"], "key_exprs": pub})
            ans = answer_keyexprs(ident)
            if ans:
                ids.append(f"answer-{subject}-{ident}")
                rules.append({"id": ids[-1], "permission": "allow", "flows": ["ingress"],
                              "messages": ["declare_queryable", "reply"], "key_exprs": ans})
            ids.append(f"alive-{subject}-{ident}")
            rules.append({"id": ids[-1], "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
                          "key_exprs": sorted(keys.alive_key("*", c) for c in SPEAKS_AS.get(ident, (ident,)))})
            if op:
                ids.append("operate")
        subjects.append({"id": subject, "cert_common_names": cns})
        policies.append({"rules": sorted(set(ids)), "subjects": [subject]})

    for ident in mine:
        grant(ident, [ident], (ident,))
    seen = set(mine)
    for spec in trust:
        name, speaks = _parse_trust(spec, ops)
        if name in seen:
            raise SecurityError(f"trusted identity {name!r} is given twice, or is also a local identity")
        seen.add(name)
        grant(f"via-{name}", [name], speaks)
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
    on-board services and the operators, and the off-board router for the
    navigation agents: nothing from off board speaks as an on-board identity) or
    ``offboard`` (listens for the navigation agents and the operators,
    connects to the robot, trusts the robot's router for the on-board
    identities)."""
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
        # each router knows its side's identities and the operators, and trusts the other router for the other side's
        "access_control": access_control(
            trust=["robot-router"] if side == "offboard" else ["offboard-router"],
            local=[*(ROUTER_SIDES["offboard-router" if side == "offboard" else "robot-router"]), *operators()]),
    }
    if side == "offboard":
        # a wireless link comes and goes: try again every second, for ever
        conf["connect"] = {"endpoints": [f"tls/{robot_host}:{ROUTER_PORT}"],
                           "retry": {"period_init_ms": 500, "period_max_ms": 1000, "period_increase_factor": 2}}
    return conf


_HEADER = """// qnav {side} router: mutual TLS and access control (services/runtime/security.py).
// Generated by `uv run python -m services.runtime.security write-configs deploy`; tests/unit/test_deploy.py
// checks this file is what that command writes (edit services/runtime/security.py, not this file), and that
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
