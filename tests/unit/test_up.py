"""qnav up's endpoint is the tools' default, and a taken port is one line before anything starts."""
from __future__ import annotations

import socket

import pytest

from services.launch import up
from services.runtime.bus import DEFAULT_CONNECT, BusOptions
from services.runtime.errors import QnavError
from tests.support.paths import CLASS1


def test_qnav_up_listens_where_every_tool_connects_by_default():
    assert up.DEFAULT_ENDPOINT == DEFAULT_CONNECT == "tcp/127.0.0.1:7447" and up.DEFAULT_PORT == 7447
    assert BusOptions().endpoints() == [DEFAULT_CONNECT]  # ls, tap, hz, param, swap, teleop, rerun, record


def test_a_taken_port_is_refused_before_anything_starts():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(QnavError, match=f"tcp/127.0.0.1:{port} is already in use"):
            up.up(CLASS1, port=port, say=lambda line: pytest.fail(f"started: {line}"))
