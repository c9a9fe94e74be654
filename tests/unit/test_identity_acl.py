"""The shape of the routers' access control (services/runtime/security.py):
every key belongs to the certificate its service chunk names, operator
actions to the operator role, and a trusted router speaks only for its
side (the routers enforcing it: tests/integration/test_identity.py)."""
from __future__ import annotations

import pytest

from schemas import keys
from services.runtime import security


def _grants(acl: dict) -> dict[str, dict[str, set[str]]]:
    """cert CN -> message -> the key expressions its policies allow (ingress)."""
    rules = {r["id"]: r for r in acl["rules"]}
    cns = {s["id"]: s.get("cert_common_names", ["*"]) for s in acl["subjects"]}
    out: dict[str, dict[str, set[str]]] = {}
    for pol in acl["policies"]:
        for subj in pol["subjects"]:
            for cn in cns[subj]:
                for rid in pol["rules"]:
                    r = rules[rid]
                    if "ingress" in r["flows"] and r["permission"] == "allow":
                        for m in r["messages"]:
                            out.setdefault(cn, {}).setdefault(m, set()).update(r["key_exprs"])
    return out


def _may_put(grants, cn: str, key: str) -> bool:
    return any(keys.keyexpr_matches(e, key) for e in grants.get(cn, {}).get("put", ()))


def test_every_key_is_its_certificates_and_deny_is_the_default():
    acl = security.access_control()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert all(r["permission"] == "allow" for r in acl["rules"])  # no priorities to get wrong
    g = _grants(acl)
    assert "put" not in g["*"] and "liveliness_token" not in g["*"]  # anyone: listen and ask only
    for cn in security.KNOWN:
        for other in security.KNOWN:
            for t in keys.TOPICS.values():
                if t.service not in (other, "*"):
                    continue
                key = keys.key("r1", other, t.name)
                allowed = _may_put(g, cn, key)
                if allowed:
                    assert other in security.SPEAKS_AS.get(cn, (cn,)), f"{cn} may put {key}"
        assert not _may_put(g, cn, "qnav/r1/fuzzer/bid") and not _may_put(g, cn, f"qnav/r1/{cn}/fuzzer")
    # the commands: their owners only
    for expr, owner in security.command_keyexprs().items():
        key = expr.replace("*", "r1")
        assert [cn for cn in security.KNOWN if _may_put(g, cn, key)] == [owner]
    # bids: each bidder as itself
    assert _may_put(g, "pilot", "qnav/r1/pilot/bid") and not _may_put(g, "pilot", "qnav/r1/teleop/bid")
    assert [cn for cn in security.KNOWN if _may_put(g, cn, "qnav/r1/teleop/bid")] == ["teleop"]
    # liveliness tokens and queryables: one's own
    assert g["map_manager"]["liveliness_token"] == {"qnav/*/alive/map_manager"}
    assert g["map_manager"]["declare_queryable"] == {"qnav/*/map_manager/query/map_request",
                                                      "qnav/*/map_manager/query/snapshot"}
    assert g["supervisor"]["declare_queryable"] == {"qnav/*/supervisor/query/swap"}
    assert "declare_queryable" not in g["rescuer"]


def test_operator_actions_need_the_operator_role(monkeypatch):
    g = _grants(security.access_control())
    swap = "qnav/r1/supervisor/query/swap"
    for cn in security.KNOWN:
        operator = cn in security.DEFAULT_OPERATORS
        assert _may_put(g, cn, keys.key("r1", cn, "param")) == operator, cn
        assert any(keys.keyexpr_matches(e, swap) for e in g[cn].get("query", ())) == operator, cn
    assert not any(keys.keyexpr_matches(e, swap) for e in g["*"]["query"])
    assert any(keys.keyexpr_matches(e, "qnav/r1/map_manager/query/snapshot") for e in g["*"]["query"])
    # a configured role: alice is an operator, teleop no longer
    monkeypatch.setenv("QNAV_OPERATORS", "operator, alice")
    assert security.operators() == ("operator", "alice")
    g = _grants(security.access_control())
    assert _may_put(g, "alice", "qnav/r1/alice/param") and not _may_put(g, "teleop", "qnav/r1/teleop/bid")
    monkeypatch.setenv("QNAV_OPERATORS", "bad name")
    with pytest.raises(security.SecurityError, match="QNAV_OPERATORS"):
        security.operators()


def test_a_trusted_router_speaks_only_for_its_side():
    robot = security.router_config("robot")["access_control"]
    off = security.router_config("offboard")["access_control"]
    gr, go = _grants(robot), _grants(off)
    # the robot's router: the off-board router forwards the agents' and the operators' keys, never a command
    assert _may_put(gr, "offboard-router", "qnav/r1/communicator/bid")
    assert _may_put(gr, "offboard-router", "qnav/r1/teleop/bid")
    assert _may_put(gr, "offboard-router", "qnav/r1/operator/param")
    for expr in security.command_keyexprs():
        assert not _may_put(gr, "offboard-router", expr.replace("*", "r1"))
    assert not _may_put(gr, "offboard-router", "qnav/r1/coordinator/status")
    # on-board identities connect to the robot's router, the agents to the off-board one
    assert _may_put(gr, "coordinator", "qnav/r1/coordinator/decision") and "rescuer" not in gr
    assert _may_put(go, "rescuer", "qnav/r1/rescuer/target") and "coordinator" not in go
    assert _may_put(go, "robot-router", "qnav/r1/coordinator/decision")
    assert not _may_put(go, "robot-router", "qnav/r1/rescuer/nav_bid")
    # the spellings of --trust
    acl = security.access_control(trust=["gw=rescuer,pilot"])
    g = _grants(acl)
    assert _may_put(g, "gw", "qnav/r1/rescuer/target") and _may_put(g, "gw", "qnav/r1/pilot/cmd_vel")
    assert _may_put(g, "gw", "qnav/r1/operator/param")  # the operators cross every trusted router
    assert not _may_put(g, "gw", "qnav/r1/coordinator/decision")
    for bad, words in (("bad name", "trusted identity"), ("gw", "not a router"), ("gw=", "name the identities"),
                       ("pilot", "not a router")):
        with pytest.raises(ValueError, match=words):
            security.access_control(trust=[bad])
    with pytest.raises(ValueError, match="given twice"):
        security.access_control(trust=["robot-router", "robot-router"])
