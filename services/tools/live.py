"""``qnav ls``, ``qnav tap`` and ``qnav hz``: looking at live traffic.

Every sample is decoded and validated the way a service's subscriber does
it (:func:`decode_sample`, the same reasons as ``Node.decode``), but a tool
never drops a bad message silently: ``tap`` shows it as rejected, with the
reason.  Bus callbacks only enqueue; the main thread prints.
"""
from __future__ import annotations

import json
import math
import queue
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ValidationError

from schemas import keys
from schemas.fuzzy import FuzzyMsg



HEADER_FIELDS = ("stamp", "sender", "seq")


# ------------------------------------------------------------------ decoding
@dataclass
class Decoded:
    """One sample, decoded: ``msg`` is the validated model, or ``reason`` says why not."""

    key: str
    sender: str
    topic: keys.Topic | None
    msg: BaseModel | None = None
    reason: str | None = None
    detail: str = ""
    payload_bytes: int = 0
    attachment_bytes: int = 0

    @property
    def ok(self) -> bool:
        return self.msg is not None


def decode_sample(key: str, payload: bytes, attachment: bytes | None) -> Decoded:
    """Validate one sample against its topic's model, as every service does."""
    parsed = keys.parse_key(key)
    sender = parsed[1] if parsed else "?"
    topic = keys.topic_for_key(key)
    d = Decoded(key, sender, topic, payload_bytes=len(payload), attachment_bytes=len(attachment or b""))
    if topic is None:
        d.reason = "unknown_topic"
        return d
    raw = attachment if topic.binary else payload
    if topic.binary and attachment is None:
        d.reason, d.detail = "missing_header", "a frame needs its header as the attachment"
        return d
    try:
        msg = topic.model.model_validate_json(raw)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err.get("loc", ()))
        d.reason, d.detail = err.get("type", "invalid"), f"at {loc or '<root>'}: {err.get('msg', '')}"
        return d
    if msg.sender != sender:
        d.reason, d.detail = "sender_mismatch", f"header says {msg.sender!r}"
        return d
    d.msg = msg
    return d


# ----------------------------------------------------------------- rendering
MAX_ITEMS = 6


def _num(x: float) -> str:
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, int):
        return str(x)
    if not math.isfinite(x):
        return str(x)
    return f"{x:.4g}"


def render_fuzzy(f: FuzzyMsg) -> str:
    """A fuzzy number as ``[support (core) support]``; a crisp one as its value."""
    s_lo, s_hi, c_lo, c_hi = f.lo[0], f.hi[0], f.lo[-1], f.hi[-1]
    if s_lo == s_hi:
        return _num(s_lo)
    core = _num(c_lo) if c_lo == c_hi else f"{_num(c_lo)} {_num(c_hi)}"
    return f"[{_num(s_lo)} ({core}) {_num(s_hi)}]"


def render_value(v: Any) -> str:
    if isinstance(v, FuzzyMsg):
        return render_fuzzy(v)
    if isinstance(v, BaseModel):
        return "{" + render_fields(v) + "}"
    if isinstance(v, (tuple, list)):
        items = [render_value(x) for x in v[:MAX_ITEMS]]
        more = f" …+{len(v) - MAX_ITEMS}" if len(v) > MAX_ITEMS else ""
        return "[" + ", ".join(items) + more + "]"
    if isinstance(v, dict):
        items = [f"{k}: {render_value(x)}" for k, x in list(v.items())[:MAX_ITEMS]]
        more = f" …+{len(v) - MAX_ITEMS}" if len(v) > MAX_ITEMS else ""
        return "{" + ", ".join(items) + more + "}"
    if isinstance(v, (int, float)):
        return _num(v)
    if v is None:
        return "-"
    return str(v)


def render_fields(msg: BaseModel, skip: tuple[str, ...] = ()) -> str:
    parts = []
    for name in type(msg).model_fields:
        if name in skip:
            continue
        v = getattr(msg, name)
        if name == "kind" and isinstance(v, str):
            parts.insert(0, v)
            continue
        if v is None or v == () or v == {}:
            continue
        parts.append(f"{name}={render_value(v)}")
    return " ".join(parts)


def render_line(d: Decoded, recv: float) -> str:
    """One readable line: receive time, key, sender, stamp, seq and the fields."""
    clock = time.strftime("%H:%M:%S", time.localtime(recv)) + f".{int(recv % 1 * 1000):03d}"
    if not d.ok:
        size = f" ({d.payload_bytes} B)"
        return f"{clock} REJECTED {d.key} from {d.sender}: {d.reason}{' ' + d.detail if d.detail else ''}{size}"
    msg = d.msg
    head = f"{clock} {d.key} {msg.sender} #{msg.seq} t={msg.stamp:.3f}"
    body = render_fields(msg, HEADER_FIELDS)
    if d.topic is not None and d.topic.binary:
        body += f" <{d.payload_bytes} bytes>"
    return f"{head} {body}"


def to_json(d: Decoded, recv: float) -> dict:
    out: dict[str, Any] = {"recv": recv, "key": d.key, "sender": d.sender, "ok": d.ok,
                           "model": d.topic.model.__name__ if d.topic else None,
                           "payload_bytes": d.payload_bytes}
    if d.attachment_bytes:
        out["attachment_bytes"] = d.attachment_bytes
    if d.ok:
        out["msg"] = d.msg.model_dump(mode="json")
    else:
        out["reason"], out["detail"] = d.reason, d.detail
    return out


# ------------------------------------------------------------------- helpers
def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (so every exit path closes the bus)."""
    ev = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: ev.set())
    return ev


def until_stopped(q, stop: threading.Event, duration: float | None):
    """The items put on ``q`` until ``stop`` is set or ``duration`` seconds pass."""
    import queue

    end = None if duration is None else time.monotonic() + duration
    while not stop.is_set():
        wait = 0.1 if end is None else min(0.1, end - time.monotonic())
        if wait <= 0:
            return
        try:
            yield q.get(timeout=wait)
        except queue.Empty:
            continue


def _emit(line: str) -> bool:
    """Print a line; False when stdout is gone (``qnav tap | head``)."""
    try:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()
        return True
    except BrokenPipeError:
        try:
            sys.stdout = open("/dev/null", "w")  # no second error at exit
        except OSError:
            pass
        return False


# ------------------------------------------------------------------------ tap
def cmd_tap(a) -> int:
    if a.count is not None and a.count <= 0:
        print("qnav tap: --count must be positive", file=sys.stderr)
        return 2
    stop = stop_event()
    q: queue.Queue = queue.Queue()
    bus = a.bus.open(f"qnav {a.cmd}")
    try:
        bus.subscribe(a.keyexpr, lambda k, p, at: q.put((time.time(), k, p, at)))
        print(f"qnav tap: {a.keyexpr}", file=sys.stderr, flush=True)
        end = None if a.duration is None else time.monotonic() + a.duration
        shown = 0
        while not stop.is_set():
            wait = 0.1 if end is None else min(0.1, end - time.monotonic())
            if wait <= 0:
                break
            try:
                recv, k, p, at = q.get(timeout=wait)
            except queue.Empty:
                continue
            topic = keys.topic_for_key(k)
            if a.no_frames and topic is not None and topic.binary:
                continue
            d = decode_sample(k, p, at)
            if a.rejected_only and d.ok:
                continue
            line = json.dumps(to_json(d, recv)) if a.json else render_line(d, recv)
            if not _emit(line):
                break
            shown += 1
            if a.count is not None and shown >= a.count:
                break
        return 0
    finally:
        bus.close()


# ------------------------------------------------------------------------- ls
@dataclass
class _Seen:
    alive: dict[str, set[str]] = field(default_factory=dict)      # robot -> instances with a token
    status: dict[tuple[str, str], tuple[float, Any]] = field(default_factory=dict)  # (robot, inst) -> (recv, status)
    lock: threading.Lock = field(default_factory=threading.Lock)


def gather(bus, robot: str | None, wait: float, min_wait: float = 0.3) -> _Seen:
    """Liveliness tokens and the latest status of every service, for up to ``wait`` seconds."""
    from schemas.messages import ServiceStatus

    seen = _Seen()
    rob = robot or "*"

    def on_alive(k: str, up: bool) -> None:
        parts = k.split("/")
        if len(parts) != 4:
            return
        with seen.lock:
            s = seen.alive.setdefault(parts[1], set())
            (s.add if up else s.discard)(parts[3])

    def on_status(k: str, p: bytes, at) -> None:
        parsed = keys.parse_key(k)
        if parsed is None:
            return
        try:
            st = ServiceStatus.model_validate_json(p)
        except ValidationError:
            return
        with seen.lock:
            seen.status[(parsed[0], parsed[1])] = (time.time(), st)

    bus.watch_alive(f"{keys.ROOT}/{rob}/alive/*", on_alive)
    bus.subscribe(f"{keys.ROOT}/{rob}/*/status", on_status)
    t0 = time.monotonic()
    while time.monotonic() - t0 < wait:
        time.sleep(0.05)
        if time.monotonic() - t0 < min_wait:
            continue
        with seen.lock:
            tokens = {(r, s) for r, ss in seen.alive.items() for s in ss}
            if tokens and tokens <= set(seen.status):
                break
    return seen


def ls_table(seen: _Seen) -> dict:
    """``{robot: {instance: {...}}}`` of every service with a token or a status."""
    now = time.time()
    out: dict[str, dict[str, dict]] = {}
    with seen.lock:
        names = {(r, s) for r, ss in seen.alive.items() for s in ss} | set(seen.status)
        for r, s in sorted(names):
            row: dict[str, Any] = {"alive": s in seen.alive.get(r, set())}
            if (r, s) in seen.status:
                recv, st = seen.status[(r, s)]
                row.update(st.model_dump(mode="json", exclude={"sender", "seq", "service"}))
                row["status_age_s"] = round(now - recv, 3)
            out.setdefault(r, {})[s] = row
    return out


def cmd_ls(a) -> int:
    if a.robot:
        try:
            keys.check_chunk(a.robot, "robot name")
        except ValueError as e:
            print(e, file=sys.stderr)
            return 2
    bus = a.bus.open(f"qnav {a.cmd}")
    try:
        table = ls_table(gather(bus, a.robot, a.wait))
    finally:
        bus.close()
    if a.json:
        print(json.dumps(table))
        return 0
    if not table:
        print(f"no live services{' on robot ' + a.robot if a.robot else ''} (waited {a.wait:g} s)", file=sys.stderr)
        return 1
    cols = ("service", "alive", "state", "clock", "pid", "in", "out", "rejects", "bids", "uptime")
    for robot, services in table.items():
        print(f"robot {robot}: {sum(r['alive'] for r in services.values())} alive")
        rows = []
        for name, r in services.items():
            has = "state" in r
            # the lifecycle state (starting, active, draining, stopped); an older sender's coarser state
            rows.append((name, "yes" if r["alive"] else "no", r.get("lifecycle") or r.get("state", "-"),
                         r.get("clock", "-"),
                         str(r.get("pid", "-")), str(r.get("msgs_in", "-")), str(r.get("msgs_out", "-")),
                         (f"{r['rejects']}" + (f" {r['rejects_by_reason']}" if r["rejects_by_reason"] else ""))
                         if has else "-", str(r.get("bids", "-")), f"{r['uptime_s']:.0f} s" if has else "-"))
        widths = [max(len(c), *(len(row[i]) for row in rows)) for i, c in enumerate(cols)]
        print("  " + "  ".join(c.ljust(w) for c, w in zip(cols, widths)))
        for row in rows:
            print("  " + "  ".join(v.ljust(w) for v, w in zip(row, widths)))
    return 0


# ------------------------------------------------------------------------- hz
class Rates:
    """Per-key arrival times and sizes over a sliding window."""

    def __init__(self, window: float) -> None:
        self.window = window
        self.start = time.monotonic()
        self.samples: dict[str, deque] = {}
        self.total: dict[str, int] = {}
        self.lock = threading.Lock()

    def add(self, key: str, nbytes: int, t: float | None = None) -> None:
        t = time.monotonic() if t is None else t
        with self.lock:
            self.samples.setdefault(key, deque()).append((t, nbytes))
            self.total[key] = self.total.get(key, 0) + 1

    def report(self, now: float | None = None) -> dict:
        now = time.monotonic() if now is None else now
        span = min(self.window, now - self.start)
        out = {}
        with self.lock:
            for k in sorted(self.samples):
                dq = self.samples[k]
                while dq and dq[0][0] < now - self.window:
                    dq.popleft()
                n = len(dq)
                row: dict[str, Any] = {"count": n, "total": self.total[k],
                                       "bytes_per_s": round(sum(b for _, b in dq) / span, 1) if span > 0 else 0.0}
                if n >= 2:
                    dts = [dq[i + 1][0] - dq[i][0] for i in range(n - 1)]
                    mean = (dq[-1][0] - dq[0][0]) / (n - 1)
                    row["hz"] = round(1.0 / mean, 3) if mean > 0 else None
                    row["min_dt"], row["max_dt"] = round(min(dts), 6), round(max(dts), 6)
                    row["std_dt"] = round((sum((x - mean) ** 2 for x in dts) / len(dts)) ** 0.5, 6)
                else:
                    row["hz"] = None
                out[k] = row
        return {"window_s": round(span, 3), "keys": out}


def _human_bytes(b: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if b < 1000 or unit == "GB":
            return f"{b:.0f} {unit}/s" if unit == "B" else f"{b:.1f} {unit}/s"
        b /= 1000
    return f"{b:.1f} GB/s"


def cmd_hz(a) -> int:
    if a.window <= 0 or a.every <= 0:
        print("qnav hz: --window and --every must be positive", file=sys.stderr)
        return 2
    stop = stop_event()
    rates = Rates(a.window)
    bus = a.bus.open(f"qnav {a.cmd}")
    try:
        bus.subscribe(a.keyexpr, lambda k, p, at: rates.add(k, len(p) + len(at or b"")))
        print(f"qnav hz: {a.keyexpr} (window {a.window:g} s)", file=sys.stderr, flush=True)
        end = None if a.duration is None else time.monotonic() + a.duration
        next_report = time.monotonic() + a.every
        while not stop.is_set():
            now = time.monotonic()
            if end is not None and now >= end:
                break
            if now < next_report:
                stop.wait(min(next_report, end or next_report) - now)
                continue
            next_report += a.every
            if not _emit(_format_hz(rates.report(), a.json)):
                break
        if end is not None and not stop.is_set():
            _emit(_format_hz(rates.report(), a.json))  # the final report at --duration
        return 0
    finally:
        bus.close()


def _format_hz(rep: dict, as_json: bool) -> str:
    if as_json:
        return json.dumps({"t": time.time(), **rep})
    if not rep["keys"]:
        return f"no messages (window {rep['window_s']:g} s)"
    w = max(len(k) for k in rep["keys"])
    lines = [f"{'key'.ljust(w)}  {'rate':>10}  {'min dt':>8}  {'max dt':>8}  {'bandwidth':>11}  msgs"]
    for k, r in rep["keys"].items():
        hz = f"{r['hz']:.2f} Hz" if r.get("hz") else "-"
        mn = f"{r['min_dt'] * 1000:.1f}ms" if "min_dt" in r else "-"
        mx = f"{r['max_dt'] * 1000:.1f}ms" if "max_dt" in r else "-"
        lines.append(f"{k.ljust(w)}  {hz:>10}  {mn:>8}  {mx:>8}  {_human_bytes(r['bytes_per_s']):>11}  {r['count']}")
    return "\n".join(lines)
