"""Trials on a Dask distributed cluster: ``qnav experiment/tune --cluster tcp://HOST:8786``.

Dask distributed rather than Ray: it is pure Python and small (dask,
distributed and a few pure-Python dependencies, no native object store or
raylet daemon to build, version and open ports for), a scheduler and its
workers are plain processes any machine with Python runs, and its futures
are what ``qnav experiment`` and ``qnav tune`` need: submit a trial, take
the results as they finish, cancel the rest.  A task on a worker that dies
is rescheduled on another worker (the scheduler's ``allowed-failures``, 3:
a trial that kills four workers is recorded as an error).

The pieces:

* ``qnav cluster scheduler`` (:func:`run_scheduler`): a Dask scheduler on
  port 8786;
* ``qnav cluster worker tcp://HOST:8786`` (:func:`run_worker`): worker
  processes (``--nworkers``, default one per core), one thread each, under
  a nanny that restarts one that dies;
* :class:`ClusterPool`: the part of ``multiprocessing.Pool`` that the
  experiment and the tuner use (``imap_unordered``, ``close``,
  ``terminate``, ``join``), on a scheduler.

Workers need the same qnav code and the packages a trajectory depends on,
not the scenario files: a job carries its scenario's text
(``experiment.Job.text``).  :func:`fingerprint` hashes the code and those
packages' versions; the pool compares every worker's with its own when it
connects, and every task checks again on its worker (a worker that joins
later), so a mismatch stops the run with one line, never a silently
different record.  A worker process runs one trial at a time (a lock, for a
worker started with more threads), as a local pool's process does, so the
records are those of a local run with the same seeds, but for
``wall_time_s``.
"""
from __future__ import annotations

import hashlib
import logging
import os
import sys
import threading
from typing import Any, Callable, Iterable, Iterator

from services.runtime.errors import QnavError

DEFAULT_PORT = 8786
CONNECT_TIMEOUT_S = 10.0
# the packages whose versions can change a trajectory (the code itself is hashed)
TRAJECTORY_PACKAGES = ("numpy", "pymunk", "opencv-python-headless", "shapely", "pydantic", "networkx", "PyYAML",
                       "eclipse-zenoh")

_FP: str | None = None
_TRIAL_LOCK = threading.Lock()  # one trial at a time in a worker process


class ClusterFailed(QnavError):
    """The scheduler went away, or a worker could not run a trial, during a run: exit status 1 (the records
    so far are kept)."""

    exit_code = 1


class WorkerLeft(QnavError):
    """``qnav cluster worker`` ended without being told to: exit status 1, for a restart policy."""

    exit_code = 1


class CodeMismatch(RuntimeError):
    """A worker runs other qnav code or packages than the client."""


def fingerprint() -> str:
    """A hash of qnav's Python code (the schemas, services and sim packages) and of
    the versions of Python and of :data:`TRAJECTORY_PACKAGES`."""
    global _FP
    if _FP is None:
        from importlib import metadata

        import schemas
        import services
        import sim

        h = hashlib.sha256()
        for pkg in (schemas, services, sim):  # the wire contract shapes a trial as much as the code
            root = os.path.dirname(os.path.abspath(pkg.__file__))
            base = os.path.dirname(root)
            files = []
            for d, dirs, names in os.walk(root):
                dirs[:] = sorted(x for x in dirs if x != "__pycache__")
                files += [os.path.join(d, n) for n in names if n.endswith(".py")]
            for p in sorted(files):
                h.update(os.path.relpath(p, base).replace(os.sep, "/").encode() + b"\0")
                with open(p, "rb") as f:
                    h.update(f.read() + b"\0")
        h.update(f"python {sys.version_info[0]}.{sys.version_info[1]}\0".encode())
        for name in TRAJECTORY_PACKAGES:
            try:
                v = metadata.version(name)
            except metadata.PackageNotFoundError:
                v = "-"
            h.update(f"{name} {v}\0".encode())
        _FP = h.hexdigest()[:16]
    return _FP


def _worker_info() -> dict:
    """What the client checks of a worker (run on it by ``Client.run``)."""
    from distributed import get_worker

    try:
        nthreads = get_worker().state.nthreads
    except ValueError:
        nthreads = None
    return {"fingerprint": fingerprint(), "nthreads": nthreads, "host": os.uname().nodename}


def _task(expected: str, fn: Callable, arg: Any) -> Any:
    """One task on a worker: the code check, then ``fn(arg)``, one at a time."""
    got = fingerprint()
    if got != expected:
        from distributed import get_worker

        try:
            where = get_worker().address
        except ValueError:
            where = "a worker"
        raise CodeMismatch(f"{where} runs other qnav code or packages (fingerprint {got}) than the client "
                           f"({expected})")
    with _TRIAL_LOCK:
        return fn(arg)


def normalise_address(address: str) -> str:
    """``HOST``, ``HOST:PORT`` or ``tcp://HOST:PORT`` -> ``tcp://HOST:PORT`` (a tls:// one is kept)."""
    a = address.strip()
    if not a:
        raise QnavError("--cluster: an empty scheduler address (give tcp://HOST:8786)")
    scheme, sep, rest = a.partition("://")
    if not sep:
        scheme, rest = "tcp", a
    if scheme not in ("tcp", "tls"):
        raise QnavError(f"--cluster {address}: the scheduler's address is tcp://HOST:PORT (or tls://), "
                        f"not {scheme}://")
    rest = rest.strip("/")
    host, colon, port = rest.rpartition(":")
    if not colon or "]" in port:
        host, port = rest, str(DEFAULT_PORT)
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise QnavError(f"--cluster {address}: not a scheduler address (give tcp://HOST:PORT, e.g. "
                        f"tcp://lab1:{DEFAULT_PORT})")
    return f"{scheme}://{host}:{int(port)}"


def _quiet_dask(level: int = logging.CRITICAL) -> None:
    """The client's side of Dask logs nothing of its own unless qnav runs with -v: qnav says what matters."""
    if logging.getLogger().getEffectiveLevel() > logging.DEBUG:
        for name in ("distributed", "distributed.client", "distributed.comm", "distributed.core",
                     "distributed.batched", "distributed.utils"):
            logging.getLogger(name).setLevel(level)


def connect(address: str, timeout: float = CONNECT_TIMEOUT_S, what: str = "qnav"):
    """A ``distributed.Client`` of the scheduler at ``address``; a QnavError
    (one line) when none answers within ``timeout`` seconds."""
    try:
        addr = normalise_address(address)
    except QnavError as e:
        raise QnavError(f"{what}: {e}") from None
    from distributed import Client

    _quiet_dask()  # after the import: importing distributed configures its loggers

    try:
        return Client(addr, timeout=timeout, set_as_default=False)
    except Exception as e:  # OSError, TimeoutError, a name that does not resolve ...
        why = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise QnavError(f"{what}: --cluster {addr}: no Dask scheduler answered ({why}); start one with "
                        f"`qnav cluster scheduler` and workers with `qnav cluster worker {addr}`") from None


class ClusterPool:
    """``imap_unordered``, ``close``, ``terminate`` and ``join``, as
    ``multiprocessing.Pool`` has them, on the Dask scheduler at ``address``.

    ``lost(arg, exc)``, when given, makes the result of a task whose
    workers all died under it (Dask's ``KilledWorker``) instead of ending
    the run."""

    def __init__(self, address: str, *, what: str = "qnav", stream=None) -> None:
        self.what = what
        self.stream = stream if stream is not None else sys.stderr
        self.client = connect(address, what=what)
        self.address = self.client.scheduler.address
        self.fp = fingerprint()
        self._futures: list = []
        self.workers = self.check_workers()

    def check_workers(self) -> int:
        """Compare every worker's fingerprint with ours; say what a user must know; the worker processes."""
        try:
            info = self.client.run(_worker_info)
        except Exception as e:
            raise QnavError(f"{self.what}: the workers of {self.address} cannot run qnav's code "
                            f"({type(e).__name__}: {(str(e).splitlines() or [''])[0]}): start them from the "
                            f"same qnav installation (or image) as this computer's") from None
        bad = sorted(a for a, i in info.items() if i["fingerprint"] != self.fp)
        if bad:
            raise QnavError(f"{self.what}: {len(bad)} worker(s) of {self.address} ({', '.join(bad[:4])}"
                            f"{' ...' if len(bad) > 4 else ''}) run other qnav code or packages than this computer "
                            f"(fingerprint {info[bad[0]]['fingerprint']}, here {self.fp}): start them from the same "
                            f"qnav version (the same image), or run the experiment from one of them")
        if not info:
            self.stream.write(f"{self.what}: no worker at {self.address} yet: the trials wait for one "
                              f"(qnav cluster worker {self.address})\n")
        many = sorted(a for a, i in info.items() if (i["nthreads"] or 1) > 1)
        if many:
            self.stream.write(f"{self.what}: worker(s) {', '.join(many[:4])} have more than one thread; qnav runs one "
                              f"trial at a time in a worker process: start workers with `qnav cluster worker "
                              f"--nworkers N` (one thread each)\n")
        return len(info)

    def imap_unordered(self, fn: Callable, iterable: Iterable, lost: Callable[[Any, BaseException], Any] | None = None
                       ) -> Iterator:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        args = list(iterable)
        if not args:
            return
        futures = [self.client.submit(_task, self.fp, fn, a, pure=False) for a in args]
        self._futures = futures
        arg_of = {f.key: a for f, a in zip(futures, args)}
        for fut in as_completed(futures, loop=self.client.loop):
            try:
                res = fut.result()
            except KilledWorker as e:
                if lost is None:
                    raise
                res = lost(arg_of[fut.key], e)
            except CodeMismatch as e:
                raise QnavError(f"{self.what}: {e}: start every worker from the same qnav version (the same "
                                f"image)") from None
            except Exception as e:
                if type(e).__name__ in ("CancelledError", "FutureCancelledError", "CommClosedError"):
                    raise ClusterFailed(f"{self.what}: lost the scheduler at {self.address} "
                                        f"({type(e).__name__}); the finished trials are kept: the same command "
                                        f"with --resume goes on") from None
                # a trial's own exceptions are records (run_job): this is the worker's, e.g. no qnav there
                why = (str(e).strip().splitlines() or [""])[0]
                raise ClusterFailed(f"{self.what}: a worker of {self.address} could not run a trial "
                                    f"({type(e).__name__}: {why}); the finished trials are kept: the same "
                                    f"command with --resume goes on") from None
            fut.release()
            yield res
        self._futures = []

    def terminate(self) -> None:
        """Cancel what is queued or running (a running trial goes on to its end on its worker, unseen: a
        Dask task cannot be interrupted) and leave the scheduler."""
        try:
            if self._futures:
                self.client.cancel(self._futures, force=True)
        except Exception:
            pass
        self._futures = []
        self.close()

    def close(self) -> None:
        if self.client is not None:
            try:
                self.client.close(timeout=5)
            except Exception:
                pass
            self.client = None

    def join(self) -> None:
        self.close()


# ------------------------------------------------------------------ commands
def _run_until_signalled(main) -> int:
    """Run the coroutine function ``main(stop_event)`` until it ends or SIGINT/SIGTERM set the event."""
    import asyncio
    import signal

    async def runner() -> int:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        return await main(stop)

    return asyncio.run(runner())


def run_scheduler(host: str | None = None, port: int = DEFAULT_PORT, http_port: int | None = 8787, out=None) -> int:
    """``qnav cluster scheduler``: a Dask scheduler until SIGINT/SIGTERM; prints its address.  ``http_port``:
    its HTTP server (``/health``, ``/metrics``; the dashboard needs bokeh; 0: any free port, None: the
    scheduler's port + 1)."""
    import asyncio

    from distributed import Scheduler

    out = out if out is not None else sys.stdout

    async def main(stop) -> int:
        try:
            hp = port + 1 if http_port is None else http_port
            s = Scheduler(host=host, port=port, dashboard=False, dashboard_address=f"{host or ''}:{hp}")
            await s
        except (OSError, RuntimeError) as e:  # distributed wraps the OSError: "Scheduler failed to start."
            cause = e if isinstance(e, OSError) else e.__cause__ or e
            why = getattr(cause, "strerror", None) or (str(cause).splitlines() or [type(cause).__name__])[0]
            raise QnavError(f"qnav cluster scheduler: cannot listen on {host or '*'}:{port} ({why})") from None
        out.write(f"qnav cluster scheduler at {s.address}: start workers with `qnav cluster worker {s.address}`, "
                  f"run trials with `qnav experiment ... --cluster {s.address}`\n")
        out.flush()
        done = asyncio.ensure_future(s.finished())
        waiter = asyncio.ensure_future(stop.wait())
        await asyncio.wait([done, waiter], return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        await s.close()
        return 0

    return _run_until_signalled(main)


def run_worker(address: str, nworkers: int | None = None, host: str | None = None, name: str | None = None,
               death_timeout: float = 60.0, memory_limit: str = "auto", out=None) -> int:
    """``qnav cluster worker``: ``nworkers`` worker processes of one thread each, each under a nanny that
    restarts it when it dies, until SIGINT/SIGTERM or the scheduler is gone ``death_timeout`` seconds."""
    import asyncio

    from distributed import Nanny

    addr = normalise_address(address)
    n = nworkers or os.cpu_count() or 1
    out = out if out is not None else sys.stdout

    async def main(stop) -> int:
        nannies = [Nanny(addr, nthreads=1, host=host, name=None if name is None else f"{name}-{i}",
                         death_timeout=death_timeout, memory_limit=memory_limit, silence_logs=logging.WARNING)
                   for i in range(n)]
        try:
            await asyncio.gather(*nannies)
        except Exception as e:
            for nn in nannies:
                try:
                    await nn.close(timeout=5)
                except Exception:
                    pass
            why = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise QnavError(f"qnav cluster worker: no Dask scheduler at {addr} within {death_timeout:g} s "
                            f"({why})") from None
        out.write(f"qnav cluster worker: {n} worker process(es) of {addr}: "
                  + ", ".join(str(nn.worker_address) for nn in nannies) + "\n")
        out.flush()
        ends = [asyncio.ensure_future(nn.finished()) for nn in nannies]
        waiter = asyncio.ensure_future(stop.wait())
        await asyncio.wait([*ends, waiter], return_when=asyncio.FIRST_COMPLETED)
        signalled = stop.is_set()
        waiter.cancel()
        for nn in nannies:
            try:
                await nn.close(timeout=10)
            except Exception:
                pass
        if not signalled:  # the scheduler closed it or was gone too long: a restart policy starts it again
            raise WorkerLeft(f"qnav cluster worker: a worker process left (the scheduler at {addr} closed it or "
                             f"was unreachable for {death_timeout:g} s)")
        return 0

    return _run_until_signalled(main)
