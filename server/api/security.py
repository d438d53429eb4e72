"""Web security of the console, as one ASGI middleware (`WebGuard`) in front of the app.

- Host: every request and websocket must name the console by one of its names (127.0.0.1,
  localhost, ::1, the bound host, ``settings.allowed_hosts``): a page of another site whose DNS
  name was re-pointed at this machine (DNS rebinding) is refused with 400 and can read nothing.
- Origin: a state-changing request (any method but GET/HEAD/OPTIONS) that carries a foreign
  ``Origin`` is refused with 403; so is a websocket from a foreign ``Origin`` (before it is
  accepted). The console's own origin is the one its Host header names; more can be allowed with
  ``settings.allowed_origins`` (those get CORS headers; nobody else does, so other sites cannot
  read the console's answers).
- Content type: a state-changing request with a body must send JSON (``application/json`` or
  ``*+json``); ``text/csv`` is also accepted where CSV is (trajectory uploads). Anything else
  (forms, ``text/plain``: what another site can send without asking) is refused with 415.
- The emergency halt ``POST /api/halt`` is exempt from all of it: from anywhere, any origin,
  any or no content type, no token (and it answers CORS preflights, so any page can stop the
  platform).
- Every HTML page gets a Content-Security-Policy under which no script can come from outside
  the console (``script-src 'self'``), and may not be framed by another site.
"""
from __future__ import annotations

import ipaddress
import json
import logging
from collections.abc import Iterable
from fnmatch import fnmatch
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

HALT_PATH = "/api/halt"
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")
CSV_PATHS = ("/api/trajectories",)
# Scripts only from the console itself (its inline ones and string evaluation included: what
# matters here is where a script comes from); no plug-ins; not framed by other sites.
CSP = ("script-src 'self' 'unsafe-inline' 'unsafe-eval' blob:; worker-src 'self' blob:; object-src 'none'; "
       "base-uri 'self'; frame-ancestors 'self'")


def _split_host(value: str) -> tuple[str, str | None]:
    """('host', 'port' or None) of a Host header or an origin's netloc; IPv6 without brackets."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return value, None
        host, rest = value[1:end], value[end + 1:]
        return host, rest[1:] if rest.startswith(":") else None
    if value.count(":") == 1:
        host, port = value.split(":")
        return host, port
    return value, None


class HostPolicy:
    """The console's names and web origins.

    bound_host : the address the server binds (a wildcard such as 0.0.0.0 is no name).
    extra_hosts : more names (exact, or ``*.domain``).
    extra_origins : more origins (``scheme://host[:port]``) allowed to send commands.
    """

    def __init__(self, bound_host: str, extra_hosts: Iterable[str] = (), extra_origins: Iterable[str] = ()):
        names = {"127.0.0.1", "localhost", "::1"}
        bound = bound_host.strip("[]").lower()
        try:
            wildcard = ipaddress.ip_address(bound).is_unspecified
        except ValueError:
            wildcard = False
        if not wildcard:
            names.add(bound)
        self.names = frozenset(names)
        self.patterns = tuple(h.lower() for h in extra_hosts if h.startswith("*."))
        self.names |= frozenset(h.lower() for h in extra_hosts if not h.startswith("*."))
        self.extra_origins = frozenset(o.lower().rstrip("/") for o in extra_origins)

    def host_allowed(self, host_header: str | None) -> bool:
        if not host_header:
            return False
        host, port = _split_host(host_header)
        if port is not None and not port.isdigit():
            return False
        return host in self.names or any(fnmatch(host, p) for p in self.patterns)

    def origin_allowed(self, origin: str, host_header: str | None) -> bool:
        """The console's own origin (the one its Host header names) or a configured one."""
        origin = origin.strip().lower().rstrip("/")
        if origin in self.extra_origins:
            return True
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or not parts.netloc or not host_header:
            return False  # "null" (sandboxed frames, files) and anything odd is foreign
        return _split_host(parts.netloc) == _split_host(host_header)


def _headers(scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", ()):
        key = k.decode("latin-1").lower()
        if key not in out:  # the first of duplicated headers, as Starlette reads it
            out[key] = v.decode("latin-1")
    return out


def _has_body(headers: dict[str, str]) -> bool:
    length = headers.get("content-length")
    if length is not None:
        return length.strip() not in ("", "0")
    return "transfer-encoding" in headers


def _json_type(content_type: str) -> bool:
    kind = content_type.split(";")[0].strip().lower()
    return kind == "application/json" or (kind.startswith("application/") and kind.endswith("+json"))


async def _refuse(send, status: int, message: str, extra: dict | None = None, headers=()) -> None:
    # The console's one error shape (server.api.models.ErrorResponse): detail, message, errors.
    detail = {"message": message, **(extra or {})}
    error = {"message": message, "field": detail.get("field"), "index": None, "value": detail.get("value"),
             "limit": None, "unit": None}
    body = json.dumps({"detail": detail, "message": message, "errors": [error]}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


_HALT_CORS = [(b"access-control-allow-origin", b"*"), (b"access-control-allow-methods", b"POST, OPTIONS"),
              (b"access-control-allow-headers", b"content-type"), (b"access-control-max-age", b"600")]


class WebGuard:
    """ASGI middleware enforcing the Host, Origin and content-type rules (module docstring)."""

    def __init__(self, app, policy: HostPolicy, journal=None):
        self.app = app
        self.policy = policy
        self.journal = journal

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        if kind == "http" and scope["path"] == HALT_PATH:
            return await self._halt(scope, receive, send)
        headers = _headers(scope)
        host = headers.get("host")
        hosts = sum(1 for k, _ in scope.get("headers", ()) if k.lower() == b"host")
        if hosts > 1 or not self.policy.host_allowed(host):
            shown = (host or "")[:100]
            return await self._deny(scope, receive, send, 400,
                                    f"Host {shown!r} is not a name of this console (allowed: "
                                    f"{', '.join(sorted(self.policy.names))}; add one with --allow-host)",
                                    {"field": "Host", "value": shown})
        origin = headers.get("origin")
        method = scope.get("method", "GET")
        if origin is not None and (kind == "websocket" or method not in SAFE_METHODS):
            if not self.policy.origin_allowed(origin, host):
                return await self._deny(scope, receive, send, 403,
                                        f"Origin {origin[:100]!r} is not the console's own: commands and websockets "
                                        f"are accepted from its own pages only (add one with --allow-origin)",
                                        {"field": "Origin", "value": origin[:100]})
        if kind == "http" and method not in SAFE_METHODS and _has_body(headers):
            content_type = headers.get("content-type", "")
            csv_ok = scope["path"] in CSV_PATHS and content_type.split(";")[0].strip().lower() == "text/csv"
            if content_type and not _json_type(content_type) and not csv_ok:
                return await self._deny(scope, receive, send, 415,
                                        f"Content-Type {content_type[:100]!r}: this request takes application/json"
                                        + (" (or text/csv)" if scope["path"] in CSV_PATHS else ""),
                                        {"field": "Content-Type", "value": content_type[:100]})
        if kind == "http":
            cors = origin is not None and origin.strip().lower().rstrip("/") in self.policy.extra_origins
            if cors and method == "OPTIONS" and "access-control-request-method" in headers:
                await send({"type": "http.response.start", "status": 204, "headers": [
                    (b"access-control-allow-origin", origin.encode("latin-1")), (b"vary", b"Origin"),
                    (b"access-control-allow-methods", b"GET, POST, PUT, DELETE, OPTIONS"),
                    (b"access-control-allow-headers", b"authorization, content-type"),
                    (b"access-control-max-age", b"600")]})
                await send({"type": "http.response.body", "body": b""})
                return
            return await self.app(scope, receive, self._decorate(send, origin if cors else None))
        return await self.app(scope, receive, send)

    async def _halt(self, scope, receive, send):
        if scope["method"] == "OPTIONS":  # a CORS preflight of a page that wants to halt
            await send({"type": "http.response.start", "status": 204, "headers": list(_HALT_CORS)})
            await send({"type": "http.response.body", "body": b""})
            return

        async def with_cors(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), _HALT_CORS[0]]}
            await send(message)

        await self.app(scope, receive, with_cors)

    @staticmethod
    def _decorate(send, cors_origin: str | None):
        async def decorated(message):
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                content_type = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                headers.append((b"x-content-type-options", b"nosniff"))
                if content_type.startswith(b"text/html") and not any(
                        k.lower() == b"content-security-policy" for k, _ in headers):
                    headers.append((b"content-security-policy", CSP.encode()))
                    headers.append((b"referrer-policy", b"same-origin"))
                if cors_origin is not None:
                    headers += [(b"access-control-allow-origin", cors_origin.encode("latin-1")),
                                (b"vary", b"Origin")]
                message = {**message, "headers": headers}
            await send(message)
        return decorated

    async def _deny(self, scope, receive, send, status: int, message: str, extra: dict) -> None:
        if scope["type"] == "websocket":
            if self.journal is not None:
                client = (scope.get("client") or ("?", 0))[0]
                self.journal.record("refused", "ws", f"refused websocket {scope['path']} ({status}): {message}",
                               {"client": client, "status": status, **extra}, key=f"refused-ws:{client}:{status}")
            await receive()  # websocket.connect
            if "websocket.http.response" in scope.get("extensions", {}):
                body = json.dumps({"detail": {"message": message, **extra}}).encode()
                await send({"type": "websocket.http.response.start", "status": status,
                            "headers": [(b"content-type", b"application/json"),
                                        (b"content-length", str(len(body)).encode())]})
                await send({"type": "websocket.http.response.body", "body": body})
            else:
                await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
            return
        await _refuse(send, status, message, extra)


class RedactingFilter(logging.Filter):
    """Replaces secrets (the bearer token) in every log record that passes a handler."""

    def __init__(self, secrets: Iterable[str]):
        super().__init__()
        self.secrets = tuple(s for s in secrets if s)

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:  # a malformed record is the logging module's business
            return True
        if any(s in text for s in self.secrets):
            # Redact the arguments in place (formatters such as uvicorn's access log read them),
            # the whole message only if that is not enough.
            if isinstance(record.msg, str):
                record.msg = self._redact(record.msg)
            if isinstance(record.args, tuple):
                record.args = tuple(self._redact(a) if isinstance(a, str) else a for a in record.args)
            elif isinstance(record.args, dict):
                record.args = {k: self._redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
            if any(s in record.getMessage() for s in self.secrets):
                record.msg, record.args = self._redact(text), ()
        if record.exc_text:
            record.exc_text = self._redact(record.exc_text)
        return True

    def _redact(self, text: str) -> str:
        for s in self.secrets:
            text = text.replace(s, "[redacted]")
        return text


def redact_logs(*secrets: str) -> None:
    """Put a `RedactingFilter` on every handler configured now (root and named loggers)."""
    flt = RedactingFilter(secrets)
    loggers = [logging.getLogger()] + [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)]
    for logger in loggers:
        for handler in getattr(logger, "handlers", ()):
            if not any(isinstance(f, RedactingFilter) for f in handler.filters):
                handler.addFilter(flt)
