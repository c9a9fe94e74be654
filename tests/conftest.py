"""Test configuration.

* Each test is marked by the folder it lives in: ``unit`` (tests/unit: pure
  and in-process, seconds), ``integration`` (tests/integration: processes,
  Zenoh sessions and routers, the CLI, whole trials) or ``system``
  (tests/system: Docker, systemd, network namespaces, long real-time runs
  with faults), so ``uv run pytest -m unit`` runs the fast ones.
* Hypothesis runs derandomized, so CI is repeatable (set
  HYPOTHESIS_PROFILE=explore to search with fresh random examples).
* A session started with SIGINT ignored (in the background) takes Python's
  default handler back, so the processes it starts see Ctrl-C as from a
  terminal.
* The session starts by compiling qnav's own modules to bytecode: the
  suite starts hundreds of Python processes (every service of a Zenoh
  trial is one), and where ``PYTHONDONTWRITEBYTECODE`` is set (as on the CI
  machine) each would compile every module again.  The installed packages
  are compiled by ``uv sync`` (``compile-bytecode`` in pyproject.toml).
"""
import os
import pathlib

import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

TESTS = pathlib.Path(__file__).resolve().parent
LEVELS = ("unit", "integration", "system")


def pytest_sessionstart(session):
    import compileall
    import signal

    # Started in the background (``cmd &``, nohup), this process inherits SIGINT ignored, and so would
    # every qnav process the tests start: Python then installs no KeyboardInterrupt, and the tests
    # of Ctrl-C (qnav up, qnav experiment) see it ignored.  Tests run as from a terminal.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)

    for pkg in ("schemas", "services", "sim", "tests"):
        compileall.compile_dir(str(TESTS.parent / pkg), quiet=1)


def pytest_collection_modifyitems(config, items):
    for item in items:
        try:
            level = pathlib.Path(str(item.path)).resolve().relative_to(TESTS).parts[0]
        except ValueError:
            continue
        if level in LEVELS:
            item.add_marker(getattr(pytest.mark, level))
