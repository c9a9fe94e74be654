"""The routers' access control (services/runtime/security.py) covers every
topic and names each command's owner (the routers enforcing it:
tests/integration/test_security.py)."""
from __future__ import annotations

import pytest

from schemas import keys
from services.runtime import security


def test_access_control_covers_every_topic_and_names_the_commands():
    """Every topic of the contract can be published by some known identity,
    and a command by its owner only (the full shape: tests/unit/test_identity_acl.py)."""
    acl = security.access_control(trust=["robot-router"])
    assert acl["default_permission"] == "deny"
    puts = {cn: set(security.publish_keyexprs(cn, cn in security.DEFAULT_OPERATORS)) for cn in security.KNOWN}
    cmds = security.command_keyexprs()
    for path, t in keys.TOPICS.items():  # a topic any service may publish: under the publisher's own name
        assert any(keys.keyexpr_matches(e, keys.key("r1", cn if t.service == "*" else t.service, t.name))
                   for cn, ps in puts.items() for e in ps), path
    for expr, owner in cmds.items():
        assert [cn for cn, ps in puts.items() if expr in ps] == [owner], expr
    assert cmds["qnav/*/coordinator/decision"] == "coordinator"
    for owner in set(cmds.values()):
        assert {"id": owner, "cert_common_names": [owner]} in acl["subjects"]
    with pytest.raises(ValueError, match="trusted identity"):
        security.access_control(trust=["bad name"])
