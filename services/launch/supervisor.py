"""Start service processes and stop them all, leaving nothing behind.

Processes are started with subprocess (never forked from a process that has
a Zenoh session open: the child would hang in ``zenoh.open``), each in its
own process group, and stopped with SIGTERM then, after a grace period,
SIGKILL.
"""
from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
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


def qnav_cmd(*args: str) -> list[str]:
    """The command line that runs ``qnav ARGS`` with this interpreter."""
    return [sys.executable, "-m", "services.cli", *args]


@dataclass
class Child:
    name: str
    cmd: list[str]
    proc: subprocess.Popen | None = None
    log_path: str | None = None
    _log_file: object = field(default=None, repr=False)


class Supervisor:
    def __init__(self, log_dir: str | None = None, env: dict[str, str] | None = None) -> None:
        self.children: dict[str, Child] = {}
        self.log_dir = log_dir
        # one BLAS thread per service: a robot computer runs many of them on few cores
        self.env = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", **os.environ, **(env or {})}

    def start(self, name: str, cmd: list[str]) -> Child:
        child = Child(name, cmd)
        out = subprocess.DEVNULL
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            child.log_path = os.path.join(self.log_dir, f"{name}.log")
            child._log_file = out = open(child.log_path, "ab")
        child.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env=self.env, start_new_session=True)
        self.children[name] = child
        log.info("started %s (pid %d)", name, child.proc.pid)
        return child

    def start_router(self, port: int | None = None, name: str = "router", host: str = "127.0.0.1",
                     connect: list[str] | tuple[str, ...] = (), tls_dir: str | None = None,
                     tls_name: str | None = None, acl: bool = False, trust: list[str] | tuple[str, ...] = (),
                     args: list[str] | tuple[str, ...] = ()) -> str:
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
        child = self.start(name, qnav_cmd(*cmd, *args))
        try:
            wait_port(port, host=host, proc=child.proc)
        except RuntimeError:
            self.stop(name, grace=1.0)
            raise
        return endpoint

    def poll(self) -> dict[str, int]:
        """Children that have exited, with their return codes."""
        return {n: c.proc.returncode for n, c in self.children.items() if c.proc and c.proc.poll() is not None}

    def stop(self, name: str, grace: float = 5.0, sig: int = signal.SIGTERM) -> int | None:
        child = self.children.pop(name, None)
        if child is None or child.proc is None:
            return None
        rc = _stop_proc(child.proc, grace, sig)
        if child._log_file:
            child._log_file.close()
        return rc

    def stop_all(self, grace: float = 5.0) -> dict[str, int | None]:
        procs = list(self.children.items())
        for _, c in procs:
            if c.proc and c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        end = time.monotonic() + grace
        rcs = {}
        for name, c in procs:
            try:
                rcs[name] = c.proc.wait(timeout=max(0.05, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGTERM; killing it", name)
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                rcs[name] = c.proc.wait()
            if c._log_file:
                c._log_file.close()
        self.children.clear()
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
