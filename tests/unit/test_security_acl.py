"""The routers' access control (services/runtime/security.py) covers every
topic and names each command's owner (the routers enforcing it:
tests/integration/test_security.py)."""
from __future__ import annotations

import pytest

from schemas import keys
from services.runtime import security


def test_access_control_covers_every_topic_and_names_the_commands():
    acl = security.access_control(trust=["robot-router"])
    rules = {r["id"]: r for r in acl["rules"]}
    published = set(rules["publish"]["key_exprs"])
    cmds = security.command_keyexprs()
    assert acl["default_permission"] == "deny"
    assert not published & set(cmds)
    assert len(published) + len(cmds) == len(keys.TOPICS)
    assert cmds["qnav/*/coordinator/decision"] == "coordinator"
    for owner in set(cmds.values()):
        assert {"id": owner, "cert_common_names": [owner]} in acl["subjects"]
    with pytest.raises(ValueError, match="trusted identity"):
        security.access_control(trust=["bad name"])
