"""The console's event journal (docs/API.md, GET /api/events): every state-changing command, accepted
or refused, every halt, fault, warning burst, reset and state change, kept in the SQLite store.

One entry point, `Journal.record(kind, source, message, data)`: it scrubs the console's secrets
(the bearer token) from the text, puts the event on a bounded in-memory queue and returns; it
never blocks and never raises, so request handlers, the websocket halt and the loop's watchers
may call it on any thread. A writer thread inserts the queued events in batches and prunes the
table to its configured size (the oldest go first). A storage error drops the batch and is
logged once a minute, never per event.

`StateWatcher` turns what the server sees of the loop (its snapshot: state, halt reason,
warnings) into events: each transition into ``halted`` once (``halt`` for an operator's or the
console's own stop, ``fault`` for one the loop decided), every other state change, and warning
bursts, throttled per kind of warning.

`CommandJournal` is the ASGI middleware that journals every state-changing HTTP request (every
method but GET/HEAD/OPTIONS under /api) with its outcome and the user who sent it (``data.user``,
``data.role``, and "by NAME" in the message): ``command`` when accepted, ``refused``
with the status and the reason when not; its request body is kept when it is small JSON.
Refusals are throttled per client so a flood of them cannot push the history out.
"""
from __future__ import annotations

import hmac
import json
import logging
import queue
import re
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

KINDS = ("command", "refused", "halt", "fault", "warning", "state", "alarm")
SOURCES = ("rest", "ws", "viewer", "cli", "loop", "io", "halt port")

REDACTED = "[redacted]"
MAX_MESSAGE_CHARS = 500
MAX_DATA_CHARS = 4000
#: Throttle keys followed at once (beyond: the stalest half summed up and forgotten).
MAX_THROTTLE_KEYS = 1000
#: Requests without a valid token that are journaled (a halt, a public safety check, a refusal):
#: per cause (endpoint and status) and client, at most UNAUTHENTICATED_BURST events per
#: UNAUTHENTICATED_INTERVAL_S, then one "N more ... in the last S s".
UNAUTHENTICATED_BURST = 5
UNAUTHENTICATED_INTERVAL_S = 10.0
_MAX_DEPTH = 6


def _scrub_text(text: str, secrets: tuple[str, ...]) -> str:
    for secret in secrets:
        if secret and secret in text:
            text = text.replace(secret, REDACTED)
    return text


def _scrub(obj: Any, secrets: tuple[str, ...], depth: int = 0) -> Any:
    """A JSON-safe copy of ``obj`` with every secret replaced, strings and nesting bounded."""
    if depth > _MAX_DEPTH:
        return "…"
    if isinstance(obj, str):
        return _scrub_text(obj[:MAX_MESSAGE_CHARS], secrets)
    if isinstance(obj, bool) or obj is None or isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {_scrub_text(str(k)[:100], secrets): _scrub(v, secrets, depth + 1)
                for k, v in list(obj.items())[:50]}
    if isinstance(obj, (list, tuple)):
        return [_scrub(v, secrets, depth + 1) for v in list(obj)[:50]]
    if isinstance(obj, (np.ndarray, np.generic)):
        return _scrub(obj.tolist(), secrets, depth)
    return _scrub_text(str(obj)[:MAX_MESSAGE_CHARS], secrets)


class Journal:
    """Persistent, bounded, thread-safe event journal over a `server.persistence.Store`.

    Parameters
    ----------
    store : has ``add_events(rows)``, ``list_events(...)`` and ``prune_events(keep)``.
    max_events : rows kept in the table (older ones are pruned).
    max_queued : events waiting for the writer beyond which new ones are dropped (counted, and
        the count is journaled when the writer catches up).
    """

    def __init__(self, store, max_events: int = 100_000, max_queued: int = 10_000, flush_s: float = 0.2):
        self.store = store
        self.max_events = max_events
        self.flush_s = flush_s
        self._queue: queue.Queue = queue.Queue(maxsize=max_queued)
        self._secrets: tuple[str, ...] = ()
        self._dropped = 0
        self._inserted_since_prune = 0
        self._last_error_log = 0.0
        self._throttle: dict[str, list] = {}
        self._throttle_lock = threading.Lock()
        self._summed: list = []
        self._thread = threading.Thread(target=self._run, name="event-journal", daemon=True)
        self._started = False

    # --- the entry point ------------------------------------------------------------------------

    def add_secret(self, secret: str | None) -> None:
        """Never store this text (the bearer token): it is replaced wherever it would appear."""
        if secret:
            self._secrets = (*self._secrets, secret)

    def record(self, kind: str, source: str, message: str, data: dict | None = None, *,
               key: str | None = None, every_s: float = 60.0, burst: int = 10, label: str | None = None) -> None:
        """Journal one event; returns at once. ``kind`` one of KINDS, ``source`` one of SOURCES.

        key : throttle events sharing it to ``burst`` per ``every_s`` seconds; the ones left out
            are counted and, once the interval is over, journaled as one event "N more <label> in
            the last S s" (``data.suppressed``, ``data.interval_s``), or with the next one journaled
            if that comes first (``data.suppressed``).
        label : what the events of the key are, for that summary (default: the first message).
        """
        try:
            if kind not in KINDS:
                raise ValueError(f"journal kind must be one of {KINDS}, got {kind!r}")
            if source not in SOURCES:
                raise ValueError(f"journal source must be one of {SOURCES}, got {source!r}")
            now = time.time()
            data = dict(data or {})
            if key is not None:
                suppressed = self._admit(key, now, every_s, burst, (kind, source, label or str(message)[:200]))
                if suppressed is None:
                    return
                if suppressed:
                    data["suppressed"] = suppressed
            text = json.dumps(_scrub(data, self._secrets), allow_nan=False, separators=(",", ":"))
            if len(text) > MAX_DATA_CHARS:
                text = json.dumps({"truncated": text[:MAX_DATA_CHARS]}, separators=(",", ":"))
            row = (now, kind, source, _scrub_text(str(message)[:MAX_MESSAGE_CHARS], self._secrets), text)
            self._queue.put_nowait(row)
        except queue.Full:
            self._dropped += 1
        except Exception:  # journaling must never break the caller (a command, a halt)
            log.exception("event journal: could not record an event")

    def _admit(self, key: str, now: float, every_s: float, burst: int, what: tuple) -> int | None:
        """None: leave this one out; else how many were left out since the last one kept."""
        with self._throttle_lock:
            entry = self._throttle.get(key)
            if entry is None or now - entry[0] >= every_s:
                suppressed = entry[2] if entry is not None else 0
                self._throttle[key] = [now, 1, 0, every_s, what]
                if len(self._throttle) > MAX_THROTTLE_KEYS:  # bounded: the stalest keys summed up, forgotten
                    stale = sorted(self._throttle, key=lambda k: self._throttle[k][0])[:MAX_THROTTLE_KEYS // 2]
                    for k in stale:
                        old = self._throttle.pop(k)
                        if old[2]:
                            self._summed.append(self._summary(old, now))
                return suppressed
            if entry[1] < burst:
                entry[1] += 1
                suppressed, entry[2] = entry[2], 0
                return suppressed
            entry[2] += 1
            return None

    @staticmethod
    def _summary(entry: list, now: float) -> tuple:
        """The row "N more <label> in the last S s" of a throttle entry with N left out."""
        start, _, suppressed, every_s, (kind, source, label) = entry
        text = json.dumps({"suppressed": suppressed, "interval_s": every_s, "since": start}, separators=(",", ":"))
        return (now, kind, source, f"{suppressed} more {label} in the last {every_s:g} s"[:MAX_MESSAGE_CHARS], text)

    def _summaries(self, now: float, every: bool = False) -> list:
        """Summary rows of the throttle entries whose interval is over (all of them: ``every``),
        their counts then cleared: each event left out is counted in exactly one summary."""
        with self._throttle_lock:
            rows, self._summed = self._summed, []
            for key, entry in list(self._throttle.items()):
                if now - entry[0] >= entry[3] or every:
                    if entry[2]:
                        rows.append(self._summary(entry, now))
                    del self._throttle[key]
            return [(now, kind, source, _scrub_text(message, self._secrets), text)
                    for now, kind, source, message, text in rows]

    # --- reading --------------------------------------------------------------------------------

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait until the events recorded so far are stored (True), at most ``timeout`` s."""
        if not self._started:
            self._write_batch(self._take(block=False) + self._summaries(time.time()))
            return True
        done = threading.Event()
        try:
            self._queue.put(done, timeout=timeout)
        except queue.Full:
            return False
        return done.wait(timeout)

    def events(self, kinds: Iterable[str] | None = None, since: float | None = None,
               after_id: int | None = None, limit: int = 100) -> list[dict]:
        """Stored events, newest first (see Store.list_events)."""
        return self.store.list_events(kinds=tuple(kinds) if kinds else None, since=since, after_id=after_id,
                                      limit=limit)

    # --- the writer -----------------------------------------------------------------------------

    def start(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Store what is queued and end the writer."""
        if self._started:
            self._queue.put(_STOP)
            self._thread.join(timeout)
            self._started = False
        else:
            self._write_batch(self._take(block=False))

    def _take(self, block: bool) -> list:
        items = []
        try:
            if block:
                items.append(self._queue.get(timeout=self.flush_s))
            while len(items) < 500:
                items.append(self._queue.get_nowait())
        except queue.Empty:
            pass
        return items

    def _run(self) -> None:
        while True:
            items = self._take(block=True)
            stop = any(item is _STOP for item in items)
            waiters = [item for item in items if isinstance(item, threading.Event)]
            self._write_batch([item for item in items if isinstance(item, tuple)] + self._summaries(time.time()))
            for w in waiters:
                w.set()
            if stop:  # what is left out so far is summed up now: nothing counted is lost
                self._write_batch(self._take(block=False) + self._summaries(time.time(), every=True))
                return

    def _write_batch(self, rows: list) -> None:
        rows = [r for r in rows if isinstance(r, tuple)]
        if self._dropped:
            dropped, self._dropped = self._dropped, 0
            rows.append((time.time(), "warning", "loop",
                         f"event journal: {dropped} event(s) dropped (the writer fell behind)",
                         json.dumps({"dropped": dropped})))
        if not rows:
            return
        try:
            self.store.add_events(rows)
            self._inserted_since_prune += len(rows)
            if self._inserted_since_prune >= max(100, self.max_events // 20):
                self.store.prune_events(self.max_events)
                self._inserted_since_prune = 0
        except Exception as exc:  # a full or read-only disk: keep the console going, say it once a minute
            now = time.monotonic()
            if now - self._last_error_log > 60.0:
                self._last_error_log = now
                log.error("event journal: %d event(s) not stored: %s", len(rows), exc)


_STOP = object()


# --- what the server sees of the loop --------------------------------------------------------

_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def warning_key(text: str) -> str:
    """Warnings that differ only in their numbers are one kind of warning."""
    return _NUMBER.sub("#", text)


class StateWatcher:
    """Journals what the loop does by itself, from its snapshot (cheap, read-only).

    operator_sources : halt reason → source, for the halts an operator (or the console) asked
        for; those are ``halt`` events, any other halt reason is a ``fault`` of the loop.
    """

    def __init__(self, journal: Journal, snapshot: Callable[[], dict], operator_sources: dict[str, str],
                 warning_every_s: float = 10.0):
        self.journal = journal
        self.snapshot = snapshot
        self.operator_sources = operator_sources
        self.warning_every_s = warning_every_s
        self._state: str | None = None
        self._reason: str | None = None
        self._warn_seen: dict[str, list] = {}  # key → [last journaled (monotonic), count since]

    def poll(self) -> None:
        """Look at the loop once; journal what changed since the last look."""
        snap = self.snapshot()
        state = snap.get("state")
        reason = snap.get("halt_reason")
        if state != self._state or (state == "halted" and reason != self._reason):
            self._transition(self._state, state, reason, snap)
            self._state, self._reason = state, reason
        self._warnings(snap.get("warnings") or (), snap)

    def _transition(self, before: str | None, state: str | None, reason: str | None, snap: dict) -> None:
        data = {"from": before, "to": state, "t": snap.get("t"), "run_id": snap.get("run_id")}
        if state == "halted":
            data["reason"] = reason
            source = self.operator_sources.get(reason or "")
            if source is not None:
                self.journal.record("halt", source, f"halted: {reason}", data)
            else:
                self.journal.record("fault", "loop", f"halted by the loop: {reason}", data)
        elif before is None:
            self.journal.record("state", "loop", f"console {state}", data)
        elif before == "halted":
            self.journal.record("state", "loop", f"halt cleared: {before} → {state}", data)
        else:
            self.journal.record("state", "loop", f"{before} → {state}", data)

    def _warnings(self, warnings: Iterable[str], snap: dict) -> None:
        now = time.monotonic()
        for text in warnings:
            key = warning_key(text)
            entry = self._warn_seen.get(key)
            if entry is None or now - entry[0] >= self.warning_every_s:
                repeats = entry[1] if entry is not None else 0
                self._warn_seen[key] = [now, 0]
                data = {"t": snap.get("t"), "run_id": snap.get("run_id"), "state": snap.get("state")}
                if repeats:
                    data["seen_since_last"] = repeats
                self.journal.record("warning", "loop", text, data)
            else:
                entry[1] += 1
        if len(self._warn_seen) > 200:
            self._warn_seen.clear()


# --- every state-changing HTTP request ---------------------------------------------------------

SAFE_METHODS = ("GET", "HEAD", "OPTIONS")
#: The ASGI scope key where authentication leaves the user (server/api/auth.py).
USER_SCOPE_KEY = "stewart.user"
_BODY_KEEP = 2048


def _summary(body: bytes, content_type: str) -> Any:
    if not body:
        return None
    if len(body) <= _BODY_KEEP and "json" in content_type:
        try:
            return json.loads(body)
        except ValueError:
            pass
    return {"bytes": len(body), "content_type": content_type[:100] or None}


def _reason(body: bytes) -> str:
    try:
        detail = json.loads(body).get("detail")
    except (ValueError, AttributeError):
        return body[:200].decode("utf-8", "replace")
    if isinstance(detail, dict):
        return str(detail.get("message", detail))
    if isinstance(detail, list) and detail and isinstance(detail[0], dict):
        first = detail[0]
        more = f" (+{len(detail) - 1} more)" if len(detail) > 1 else ""
        return f"{'.'.join(str(p) for p in first.get('loc', ()))}: {first.get('msg')}{more}"
    return str(detail)


class CommandJournal:
    """ASGI middleware: journals every state-changing request under /api with its outcome."""

    def __init__(self, app, journal: Journal):
        self.app = app
        self.journal = journal

    async def __call__(self, scope, receive, send):
        if (scope["type"] != "http" or scope["method"] in SAFE_METHODS
                or not scope["path"].startswith("/api/")):
            return await self.app(scope, receive, send)
        body = bytearray()
        status = 500
        reply = bytearray()

        async def watched_receive():
            message = await receive()
            if message["type"] == "http.request" and len(body) <= _BODY_KEEP:
                body.extend(message.get("body", b"")[:_BODY_KEEP + 1])
            return message

        async def watched_send(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            elif message["type"] == "http.response.body" and len(reply) <= _BODY_KEEP:
                reply.extend(message.get("body", b"")[:_BODY_KEEP + 1])
            await send(message)

        try:
            await self.app(scope, watched_receive, watched_send)
        finally:
            self._journal(scope, status, bytes(body), bytes(reply))

    def _journal(self, scope, status: int, body: bytes, reply: bytes) -> None:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", ())}
        route = scope.get("route")
        name = getattr(route, "name", None)  # None: refused before routing
        what = name.replace("_", " ") if name else None
        client = (scope.get("client") or ("?", 0))[0]
        request = f"{scope['method']} {scope['path']}"
        user = scope.get(USER_SCOPE_KEY) or {}
        who = f" by {user['name']}" if user.get("name") else ""
        data = {"request": request, "endpoint": name, "status": status, "client": client,
                "origin": headers.get("origin"), "body": _summary(body, headers.get("content-type", "")),
                "user": user.get("name"), "role": user.get("role")}
        if user.get("name") or _authenticated(scope, headers):
            throttle = {}
        else:  # anyone can send these: per cause and client, a few, then how many more
            throttle = {"key": f"unauthenticated:{client}:{name or 'unrouted'}:{status}",
                        "every_s": UNAUTHENTICATED_INTERVAL_S, "burst": UNAUTHENTICATED_BURST,
                        "label": f"unauthenticated {scope['method']} {what or 'unrouted request'} → {status} "
                                 f"from {client}"}
        if status < 400:
            if reply and len(reply) <= _BODY_KEEP:
                try:
                    data["response"] = json.loads(reply)
                except ValueError:
                    pass
            self.journal.record("command", "rest", f"{what or request}{who}: {request} → {status}", data, **throttle)
        else:
            reason = _reason(reply) if len(reply) <= _BODY_KEEP else f"{len(reply)} bytes of error"
            data["reason"] = reason
            self.journal.record("refused", "rest", f"refused {request}{who} ({status}): {reason}", data,
                                **(throttle or {"key": f"refused:{client}:{status}"}))


def _authenticated(scope, headers: dict) -> bool:
    """Whether the request carried the console's bearer token (a named user's is in the scope);
    compared in constant time, as server/api/auth.py does."""
    app = scope.get("app")
    expected = getattr(getattr(app, "state", None), "token", None)
    scheme, _, presented = headers.get("authorization", "").partition(" ")
    return (expected is not None and scheme.lower() == "bearer"
            and hmac.compare_digest(expected.encode(), presented.strip().encode("utf-8", "surrogateescape")))
