"""A fault-injecting TCP proxy: delay and loss on a TCP link, for tests.

    python tests/support/faultproxy.py --listen 127.0.0.1:17447 --upstream 10.77.0.1:7447 --delay 0.1 --loss 0.1

Every connection accepted on ``--listen`` is joined to a new connection to
``--upstream``; both directions pass through the same fault model.  (tc's
netem qdisc is missing on these machines; tbf and htb shape rate, not delay
or loss.)

The fault model, and why it is honest for TCP.  A TCP application never sees
a lost segment: the sender retransmits it and the receiver's kernel hands
the stream over in order, so loss shows as *latency*, and a late segment
holds back every byte behind it (head-of-line blocking).  The proxy cuts
each direction's stream into segments of at most ``--mss`` bytes (1448: an
Ethernet MSS with timestamps) and delivers each one ``--delay`` seconds
after it was read (the one-way delay: ``--delay 0.1`` is a 200 ms round
trip).  Each transmission of a segment is lost with probability ``--loss``,
independently; a lost transmission is repeated after the retransmission
timeout, which doubles with each loss of the same segment (Linux: RTO at
least 200 ms, ``--rto``), so a segment lost k times arrives
``rto * (2**k - 1)`` late.  A segment is never delivered before the ones
before it.  Nothing is dropped for good and no connection is reset, as
with real TCP; a connection only ends when one side closes it (or the
kernel gives up, as when the link is cut: ``ip link set ... down``).

What the model leaves out: fast retransmit and RACK (which recover a
single loss in about one round trip instead of an RTO when more data
follows), the sender's congestion window (shrinking after a loss), and the
delayed ACKs of the real connections; these tests send little data, so
RTO-driven recovery is the pessimistic and common case.

Counters (segments, losses, bytes, the longest hold-up) are written as JSON
to ``--stats`` every second and at the end (SIGTERM or SIGINT).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import signal
import sys
import time


class Stats:
    def __init__(self) -> None:
        self.connections = 0
        self.failed_upstream = 0
        self.segments = 0
        self.lost = 0
        self.bytes = 0
        self.max_extra_s = 0.0

    def as_dict(self) -> dict:
        return {"connections": self.connections, "failed_upstream": self.failed_upstream,
                "segments": self.segments, "lost_transmissions": self.lost, "bytes": self.bytes,
                "loss_rate": self.lost / max(1, self.segments + self.lost), "max_extra_delay_s": self.max_extra_s}


class Faults:
    """The fault model of one proxy: delay, loss as retransmission delay."""

    def __init__(self, delay: float, loss: float, rto: float, mss: int, seed: int | None, stats: Stats) -> None:
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"--loss {loss}: must be in [0, 1)")
        if delay < 0 or rto <= 0 or mss <= 0:
            raise ValueError("--delay must be >= 0, --rto and --mss > 0")
        self.delay, self.loss, self.rto, self.mss = delay, loss, rto, mss
        self.rng = random.Random(seed)
        self.stats = stats

    def extra(self) -> float:
        """The retransmission delay of one segment."""
        extra, k = 0.0, 0
        while self.loss > 0 and self.rng.random() < self.loss:
            extra += self.rto * (2 ** k)
            k += 1
        self.stats.lost += k
        self.stats.max_extra_s = max(self.stats.max_extra_s, extra)
        return extra


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, faults: Faults) -> None:
    """Copy one direction: read, schedule each segment, write it in order when it is due."""
    loop = asyncio.get_running_loop()
    q: asyncio.Queue = asyncio.Queue()

    async def deliver() -> None:
        while True:
            due, data = await q.get()
            if data is None:
                break
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()

    sender = asyncio.create_task(deliver())
    last_due = 0.0
    try:
        while True:
            chunk = await reader.read(65536)
            if not chunk:
                break
            now = loop.time()
            for i in range(0, len(chunk), faults.mss):
                seg = chunk[i:i + faults.mss]
                due = max(last_due, now + faults.delay + faults.extra())  # in order: never before the one before
                last_due = due
                faults.stats.segments += 1
                faults.stats.bytes += len(seg)
                q.put_nowait((due, seg))
    except (ConnectionError, OSError):
        pass
    finally:
        q.put_nowait((0.0, None))
        try:
            await sender
        except (ConnectionError, OSError):
            pass
        try:
            if writer.can_write_eof():
                writer.write_eof()
        except (ConnectionError, OSError):
            pass


async def _handle(down_r, down_w, upstream: tuple[str, int], faults: Faults) -> None:
    try:
        await _join(down_r, down_w, upstream, faults)
    except asyncio.CancelledError:  # the proxy is stopping
        down_w.close()


async def _join(down_r, down_w, upstream: tuple[str, int], faults: Faults) -> None:
    faults.stats.connections += 1
    try:
        up_r, up_w = await asyncio.wait_for(asyncio.open_connection(*upstream), timeout=5.0)
    except (OSError, asyncio.TimeoutError):
        faults.stats.failed_upstream += 1
        down_w.close()
        return
    pipes = [asyncio.create_task(_pipe(down_r, up_w, faults)), asyncio.create_task(_pipe(up_r, down_w, faults))]
    try:
        # zenoh never half-closes: when one side is done, let what is in flight arrive, then end both
        _, pending = await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
        if pending:
            await asyncio.wait(pending, timeout=faults.delay + 1.0)
    finally:
        for t in pipes:
            t.cancel()
        for w in (up_w, down_w):
            w.close()


def _addr(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{s!r}: must be HOST:PORT")
    return host, int(port)


async def serve(a) -> None:
    stats = Stats()
    faults = Faults(a.delay, a.loss, a.rto, a.mss, a.seed, stats)
    server = await asyncio.start_server(lambda r, w: _handle(r, w, a.upstream, faults), *a.listen)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def dump() -> None:
        if a.stats:
            tmp = a.stats + ".tmp"
            with open(tmp, "w") as f:
                json.dump({"t": time.time(), **stats.as_dict()}, f)
            os.replace(tmp, a.stats)

    print(f"faultproxy {a.listen[0]}:{a.listen[1]} -> {a.upstream[0]}:{a.upstream[1]}: delay {a.delay} s, "
          f"loss {a.loss}, rto {a.rto} s", file=sys.stderr, flush=True)
    async with server:
        while not stop.is_set():
            dump()
            try:
                await asyncio.wait_for(stop.wait(), timeout=1.0)
            except asyncio.TimeoutError:
                pass
    dump()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", type=_addr, required=True, help="HOST:PORT to accept connections on")
    p.add_argument("--upstream", type=_addr, required=True, help="HOST:PORT to connect each one to")
    p.add_argument("--delay", type=float, default=0.0, help="one-way delay, seconds")
    p.add_argument("--loss", type=float, default=0.0, help="probability that a segment transmission is lost")
    p.add_argument("--rto", type=float, default=0.2, help="first retransmission timeout, seconds")
    p.add_argument("--mss", type=int, default=1448, help="segment size, bytes")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--stats", help="write the counters here as JSON")
    a = p.parse_args(argv)
    try:
        asyncio.run(serve(a))
    except ValueError as e:
        print(f"faultproxy: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
