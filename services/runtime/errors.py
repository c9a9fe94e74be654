"""Errors a user can act on.

Library code never exits the process: it raises a :class:`QnavError` (or a
subclass) whose message is one line naming what was wrong, and the command
line (``services/cli.py``) prints that line and exits with ``exit_code``.
"""
from __future__ import annotations


class QnavError(Exception):
    """An error in what a user gave (a file, a flag, a name): one line, exit status 2."""

    exit_code = 2


class NoAnswer(QnavError):
    """Nothing on the bus answered (no router, no such service alive): exit status 3."""

    exit_code = 3


class Refused(QnavError):
    """A running service or supervisor refused the request: exit status 1."""

    exit_code = 1
