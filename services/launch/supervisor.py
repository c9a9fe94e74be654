"""Start service processes, restart the ones that fail, and stop them all,
leaving nothing behind.

Processes are started with subprocess (never forked from a process that has
a Zenoh session open: the child would hang in ``zenoh.open``), each in its
own process group, and stopped with SIGTERM then, after a grace period,
SIGKILL.  Every child is told its supervisor's pid ($QNAV_SUPERVISOR_PID)
and asks the kernel for SIGTERM when that process dies
(:func:`follow_parent`), so a supervisor killed with SIGKILL leaves no
orphans either.

A child may have a :class:`RestartPolicy` (ROS 2 launch's ``respawn``,
systemd's ``Restart=on-failure``): when it exits with a failure (a non-zero
status or a signal), :meth:`Supervisor.tend` starts it again after a delay
that doubles with each recent restart, and gives up (state ``failed``,
reported) after ``burst`` restarts within ``interval_s``.

A supervisor with ``spare=True`` keeps one warm spare: a Python process that
has imported the runtime (zenoh, pydantic, the wire contract, the node and
host) and waits on its stdin for the command it becomes
(:mod:`services.launch.spare`).  A restart or a swap takes the spare, so the
new process skips its interpreter start and most of its imports.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

log = logging.getLogger("qnav.supervisor")


def free_port() -> int:
    """A TCP port on the loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 20.0, host: str = "127.0.0.1", proc: subprocess.Popen | None = None) -> None:
    """Wait until something listens on ``host:port`` (and ``proc``, if given, is still running)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"the zenoh router exited (status {proc.returncode}) before it listened on {host}:{port}")
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.02)
    raise RuntimeError(f"the zenoh router did not listen on {host}:{port} within {timeout} s")


def memory(pid: int) -> dict[str, float] | None:
    """A process's memory, MB, from /proc/PID/smaps_rollup: ``uss`` (private:
    Private_Clean + Private_Dirty + Private_Hugetlb), ``shared`` (pages
    mapped by other processes too: libraries, the interpreter), ``pss`` and
    ``rss``; None when it is gone."""
    kb = {"uss": 0, "shared": 0, "pss": 0, "rss": 0}
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                k, _, rest = line.partition(":")
                if k.startswith("Private_"):
                    kb["uss"] += int(rest.split()[0])
                elif k in ("Shared_Clean", "Shared_Dirty"):
                    kb["shared"] += int(rest.split()[0])
                elif k in ("Pss", "Rss"):
                    kb[k.lower()] = int(rest.split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return {k: v / 1024.0 for k, v in kb.items()}


def qnav_cmd(*args: str) -> list[str]:
    """The command line that runs ``qnav ARGS`` with this interpreter."""
    return [sys.executable, "-m", "services.cli", *args]


@dataclass(frozen=True)
class RestartPolicy:
    """When and how often an exited child is started again.

    ``mode``: ``no``, ``on-failure`` (a non-zero status or a death by signal;
    a clean exit, 0, stays down, as systemd's ``Restart=on-failure``) or
    ``always``.  The n-th restart within ``interval_s`` waits
    ``backoff_s * 2**(n-1)``, at most ``backoff_max_s``; past ``burst``
    restarts within ``interval_s`` the child is ``failed`` and stays down
    (systemd's StartLimitBurst / StartLimitIntervalSec)."""

    mode: str = "on-failure"
    backoff_s: float = 0.2
    backoff_max_s: float = 5.0
    burst: int = 5
    interval_s: float = 60.0

    def __post_init__(self) -> None:
        if self.mode not in ("no", "on-failure", "always"):
            raise ValueError(f"restart policy {self.mode!r}: one of no, on-failure, always")
        if not (self.backoff_s > 0 and self.backoff_max_s >= self.backoff_s and self.burst >= 1
                and self.interval_s > 0):
            raise ValueError("restart policy: backoff_s > 0, backoff_max_s >= backoff_s, burst >= 1, interval_s > 0")

    def wants(self, rc: int) -> bool:
        return self.mode == "always" or (self.mode == "on-failure" and rc != 0)


ON_FAILURE = RestartPolicy()


@dataclass
class Child:
    name: str
    cmd: list[str]
    proc: subprocess.Popen | None = None
    log_path: str | None = None
    _log_file: object = field(default=None, repr=False)
    restart: RestartPolicy | None = None
    state: str = "running"            # running, backoff (waiting to restart), failed, exited
    restarts: int = 0                 # restarts so far
    last_rc: int | None = None        # the last exit status (negative: the signal)
    started_at: float = 0.0           # time.monotonic() of the current process's start
    from_spare: bool = False
    _restart_at: float | None = field(default=None, repr=False)
    _recent: deque = field(default_factory=deque, repr=False)


@dataclass(frozen=True)
class Event:
    """Something :meth:`Supervisor.tend` did or saw: ``what`` is ``exited``,
    ``restarting`` (``delay`` s from now), ``restarted`` or ``failed``."""

    name: str
    what: str
    rc: int | None = None
    delay: float = 0.0
    pid: int | None = None

    def __str__(self) -> str:
        rc = "" if self.rc is None else f" (status {self.rc}{' = ' + _signame(self.rc) if self.rc < 0 else ''})"
        return {"exited": f"{self.name} exited{rc}",
                "restarting": f"{self.name} exited{rc}; restarting in {self.delay:.1f} s",
                "restarted": f"{self.name} restarted (pid {self.pid})",
                "failed": f"{self.name} exited{rc} too often: not restarted (failed)"}[self.what]


def _signame(rc: int) -> str:
    try:
        return signal.Signals(-rc).name
    except ValueError:
        return f"signal {-rc}"


# A child whose supervisor is gone has nobody to send it SIGKILL after the
# grace period: it ends itself this long after the supervisor died, however
# its own shutdown went (a close stuck on a link, a handler that never ran).
ORPHAN_GRACE_S = 5.0
_followed = False


def _watch_parent(parent: int, grace: float) -> None:
    """A daemon thread: once this process's parent is no longer ``parent``
    (it died; PR_SET_PDEATHSIG has sent SIGTERM), wait ``grace`` seconds for
    the orderly shutdown, then end the process outright (status 143, as
    killed by SIGTERM)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    time.sleep(grace)
    os._exit(128 + signal.SIGTERM)


def follow_parent() -> None:
    """In a supervised child ($QNAV_SUPERVISOR_PID set): ask the kernel for
    SIGTERM when the supervisor dies (Linux prctl PR_SET_PDEATHSIG), end at
    once if it is already gone, and end outright :data:`ORPHAN_GRACE_S` after
    it died if the orderly shutdown has not ended the process by then.  A
    no-op elsewhere, and done once per process (a warm spare calls it, then
    the service it becomes)."""
    global _followed
    want = os.environ.get("QNAV_SUPERVISOR_PID")
    if not want or not want.isdigit() or _followed:
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(want):  # the supervisor died before the prctl: nobody would stop this process
        sys.exit(f"qnav: the supervisor (pid {want}) is gone; not starting")
    _followed = True
    threading.Thread(target=_watch_parent, args=(int(want), ORPHAN_GRACE_S), name="qnav-follow-parent",
                     daemon=True).start()


class Supervisor:
    def __init__(self, log_dir: str | None = None, env: dict[str, str] | None = None, spare: bool = False) -> None:
        self.children: dict[str, Child] = {}
        self.log_dir = log_dir
        # one BLAS thread per service: a robot computer runs many of them on few cores
        self.env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **os.environ, **(env or {}),
                    "QNAV_SUPERVISOR_PID": str(os.getpid())}
        self.spare = spare
        self._spare: subprocess.Popen | None = None
        self._spare_ready = False
        self._last_start = 0.0

    # ------------------------------------------------------------ starting
    def _log_for(self, name: str):
        if not self.log_dir:
            return None, subprocess.DEVNULL
        os.makedirs(self.log_dir, exist_ok=True)
        path = os.path.join(self.log_dir, f"{name}.log")
        return path, open(path, "ab")

    def start(self, name: str, cmd: list[str], restart: RestartPolicy | None = None) -> Child:
        """Start ``cmd`` as child ``name`` (the warm spare becomes it when there is one and
        ``cmd`` is a qnav command); ``restart``: what :meth:`tend` does when it exits."""
        child = Child(name, cmd, restart=restart)
        self._spawn(child)
        self.children[name] = child
        return child

    def _spawn(self, child: Child) -> None:
        child.log_path, out = self._log_for(child.name)
        child.started_at = self._last_start = time.monotonic()
        child.proc, child.from_spare = self._take_spare(child), True
        if child.proc is not None:
            if out is not subprocess.DEVNULL:
                out.close()  # the spare opens the log itself
        else:
            child.from_spare = False
            child._log_file = None if out is subprocess.DEVNULL else out
            child.proc = subprocess.Popen(child.cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          env=self.env, start_new_session=True)
        child.state = "running"
        log.info("started %s (pid %d%s)", child.name, child.proc.pid, ", a warm spare" if child.from_spare else "")

    def _take_spare(self, child: Child) -> subprocess.Popen | None:
        base = qnav_cmd()
        spare, self._spare = self._spare, None
        if spare is not None and spare.poll() is not None:  # a spare that died (its log says why)
            spare.stdout.close()
            spare = None
        if spare is None or child.cmd[:len(base)] != base:
            self._spare = spare
            return None
        try:
            spare.stdin.write((json.dumps({"argv": child.cmd[len(base):], "log": child.log_path}) + "\n").encode())
            spare.stdin.close()
        except OSError:
            _stop_proc(spare, 1.0, signal.SIGTERM)
            return None
        finally:
            spare.stdout.close()
            self._spare_ready = False
        return spare

    def _start_spare(self) -> None:
        path, out = self._log_for("spare")
        self._spare = subprocess.Popen([sys.executable, "-m", "services.launch.spare"], stdin=subprocess.PIPE,
                                       stdout=subprocess.PIPE, stderr=out, env=self.env, start_new_session=True)
        self._spare_ready = False
        if out is not subprocess.DEVNULL:
            out.close()

    def spare_ready(self) -> bool:
        """Whether the warm spare has done its imports (it says ``ready`` on its stdout)."""
        import select

        sp = self._spare
        if sp is None or sp.poll() is not None:
            return False
        if not self._spare_ready and select.select([sp.stdout], [], [], 0)[0]:
            self._spare_ready = sp.stdout.readline().strip() == b"ready"
        return self._spare_ready

    def start_router(self, port: int | None = None, name: str = "router", host: str = "127.0.0.1",
                     connect: list[str] | tuple[str, ...] = (), tls_dir: str | None = None,
                     tls_name: str | None = None, acl: bool = False, trust: list[str] | tuple[str, ...] = (),
                     args: list[str] | tuple[str, ...] = (), restart: RestartPolicy | None = None) -> str:
        """Start an embedded Zenoh router listening on ``host`` (the loopback); its
        endpoint once it listens.  With ``tls_dir`` it speaks mutual TLS as
        ``tls_name`` (``tls/`` endpoint) and ``acl`` turns on access control
        (services/runtime/security.py)."""
        port = port or free_port()
        endpoint = f"{'tls' if tls_dir else 'tcp'}/{host}:{port}"
        cmd = ["router", "--listen", endpoint]
        for ep in connect:
            cmd += ["--connect", ep]
        if tls_dir:
            cmd += ["--tls-dir", tls_dir, "--tls-name", tls_name or name]
        if acl:
            cmd.append("--acl")
        for t in trust:
            cmd += ["--trust", t]
        child = self.start(name, qnav_cmd(*cmd, *args), restart=restart)
        try:
            wait_port(port, host=host, proc=child.proc)
        except RuntimeError:
            self.stop(name, grace=1.0)
            raise
        return endpoint

    # ------------------------------------------------------------ watching
    def poll(self) -> dict[str, int]:
        """Children that have exited, with their return codes."""
        return {n: c.proc.returncode for n, c in self.children.items() if c.proc and c.proc.poll() is not None}

    def tend(self, now: float | None = None) -> list[Event]:
        """Apply the restart policies: note who exited, restart who is due, give up
        on who failed too often; keep the warm spare.  Call it often (10 Hz).
        The caller reports the events (they are logged at INFO only)."""
        now = time.monotonic() if now is None else now
        events: list[Event] = []
        for name, c in list(self.children.items()):
            if c.state == "running" and c.proc is not None and c.proc.poll() is not None:
                c.last_rc = rc = c.proc.returncode
                if c._log_file:
                    c._log_file.close()
                    c._log_file = None
                pol = c.restart
                if pol is None or not pol.wants(rc):
                    c.state = "exited"
                    events.append(Event(name, "exited", rc))
                    continue
                while c._recent and now - c._recent[0] > pol.interval_s:
                    c._recent.popleft()
                if len(c._recent) >= pol.burst:
                    c.state = "failed"
                    log.info("%s exited (status %s) %d times within %.0f s: not restarted", name, rc,
                              len(c._recent) + 1, pol.interval_s)
                    events.append(Event(name, "failed", rc))
                    continue
                delay = min(pol.backoff_max_s, pol.backoff_s * 2 ** len(c._recent))
                c._recent.append(now)
                c.state, c._restart_at = "backoff", now + delay
                log.info("%s exited (status %s); restarting in %.1f s", name, rc, delay)
                events.append(Event(name, "restarting", rc, delay))
            elif c.state == "backoff" and now >= (c._restart_at or 0.0):
                c._restart_at = None
                c.restarts += 1
                self._spawn(c)
                events.append(Event(name, "restarted", pid=c.proc.pid))
        if self.spare and (self._spare is None or self._spare.poll() is not None) \
                and time.monotonic() - self._last_start > 2.0:  # not while a new process is still starting
            self._start_spare()
        return events

    # ------------------------------------------------------------ stopping
    def stop(self, name: str, grace: float = 5.0, sig: int = signal.SIGTERM) -> int | None:
        child = self.children.pop(name, None)
        if child is None or child.proc is None:
            return None
        rc = _stop_proc(child.proc, grace, sig)
        if child._log_file:
            child._log_file.close()
        return rc

    def stop_all(self, grace: float = 5.0, names: list[str] | None = None) -> dict[str, int | None]:
        """Stop every child (and the spare) at once: SIGTERM, then SIGKILL after ``grace``;
        with ``names``, only those children (the spare stays)."""
        if names is not None:
            procs = [(n, self.children[n]) for n in names if n in self.children]
            spare = None
        else:
            procs = list(self.children.items())
            spare, self._spare = self._spare, None
        if spare is not None and spare.stdout is not None:
            spare.stdout.close()
        extra = [("spare", spare)] if spare is not None else []
        for _, p in [(n, c.proc) for n, c in procs] + extra:
            if p and p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + grace
        rcs = {}
        for name, p in [(n, c.proc) for n, c in procs] + extra:
            try:
                rcs[name] = p.wait(timeout=max(0.05, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGTERM; killing it", name)
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                rcs[name] = p.wait()
        for _, c in procs:
            if c._log_file:
                c._log_file.close()
        if spare is not None:
            rcs.pop("spare", None)
        for name, _ in procs:
            self.children.pop(name, None)
        return rcs


def _stop_proc(proc: subprocess.Popen, grace: float, sig: int) -> int:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            return proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    return proc.wait()
