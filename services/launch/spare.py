"""A warm spare (``python -m services.launch.spare``): a process that imports
what every qnav service imports (zenoh, pydantic, the wire contract, the
runtime's node and host) and then waits for one line on stdin,
``{"argv": [...], "log": PATH | null}``: it sends its output to the log and
runs ``qnav ARGV`` as ``python -m services.cli ARGV`` would.  The supervisor
(:class:`services.launch.supervisor.Supervisor` with ``spare=True``) hands
the spare a restart or a swap, which then skips the interpreter's start and
those imports (about 1 s of CPU, several seconds on a loaded robot computer).

It opens no Zenoh session before it has its command (a session must never
cross a fork; this process is spawned, not forked), and an end of input
without a line ends it quietly.  numpy and the core's fuzzy numbers and
landmarks are imported too: seven of the nine services use them, and a
Coordinator or Communicator started from a spare carries them (about 7 MB
more private memory than a fresh one).  A service's own modules (OpenCV
for Vision) are imported once the command names it."""
from __future__ import annotations

import json
import os
import runpy
import sys


def main() -> int:
    from services.launch.supervisor import follow_parent

    follow_parent()
    import zenoh  # noqa: F401  (the imports are the point)

    import schemas.messages  # noqa: F401
    import services.core.fuzzy  # noqa: F401  (numpy: seven of the nine services use it)
    import services.core.landmarks  # noqa: F401
    import services.launch.process  # noqa: F401
    import services.runtime.host  # noqa: F401
    import services.runtime.node  # noqa: F401

    os.write(1, b"ready\n")  # to the supervisor (Supervisor.spare_ready)
    line = sys.stdin.readline()
    if not line.strip():
        return 0
    req = json.loads(line)
    fd = os.open(req.get("log") or os.devnull, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    argv = [str(a) for a in req["argv"]]
    sys.argv = ["qnav", *argv]
    # exactly what `python -m services.cli ARGV` runs (the supervisor's qnav_cmd)
    runpy.run_module("services.cli", run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
