"""The console's FastAPI application (docs/API.md, HTTP endpoints and Websocket).

`create_app` builds it from one `Settings`: the runtime (driver, control loop thread, run-log
writer, viser view), the persistence, one router per resource, the bearer token, the body-size
limit and the mapping of errors to HTTP status codes, all in ONE error shape
(`server.api.models.ErrorResponse`, documented on every operation):
``{"detail": ..., "message": str, "errors": [{"message", "field", "index", "value", "limit", "unit"}]}``
where ``detail`` keeps its earlier form:

- TrajectoryError → 422, detail ``{"message", "index", "field", "value", "limit", "unit"}`` (index:
  sample index, or CSV line with the header as line 1);
- a value outside ``[limits]`` (server/operation/limits.py `Refusal`) → 422 with the same detail object,
  409 or 429 (with Retry-After) with detail the message;
- any other ControlCoreError (payload, safety-check options, workspace) → 422, detail ``{"message"}``;
- StateError (the console is not in a state that allows it) → 409, detail the message;
- StorageError (the data directory is full or read-only: 507; the database unusable: 503),
  detail ``{"message"}``;
- LoopUnavailable (the control loop process died, stalled or is being restarted) → 503, detail
  the message naming the reason;
- a body over ``settings.max_body_bytes`` → 413 before it is parsed (except the emergency halt,
  which never reads its body);
- malformed JSON (including NaN/Infinity, nesting deeper than ``limits.trajectory.max_depth``),
  wrong types, missing or unknown fields → 422, detail FastAPI's list of ``{"loc", "msg", "type"}``.

Text in an error never holds a lone UTF-16 surrogate (it is shown escaped), so every error body
is valid UTF-8 JSON.
"""
from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import re
import sys
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic.json_schema import models_json_schema
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException

from control_core.errors import ControlCoreError, TrajectoryError
from control_core.runtime.loop import StateError
from control_core.model.pose import POSE_UNITS

from .loop_host import workers
from .api.auth import FailureThrottle
from .persistence.journal import CommandJournal, StateWatcher
from .operation.limits import Refusal, apply_limits, item
from .loop_host.process import LoopUnavailable
from .api.models import SCHEMA_ONLY_MODELS
from .operation.alarms import AlarmError
from .operation.control import ControlRefused
from .persistence.kept_state import Keeper, KeptState
from .api.routers import (alarms, calibrating, calibrations, config, control, docs, events, experiments, halt, health,
                      motion, payload, runs, safety, sessions, state, telemetry, trajectories, web, workspace)
from .api.routers.control import may_hold_control
from .api.routers.halt import HALT_PATH
from .api.routers.telemetry import WS_HALT_REASON, TelemetryHub
from .operation.runtime import RunRefused, Runtime
from .api.security import HostPolicy, WebGuard
from .settings import Settings, resolve_token
from .persistence import StorageError, Store
from .api.stream_ws import with_gate
from .persistence.users import UserStore

log = logging.getLogger(__name__)

API_DESCRIPTION = """Operator console of a hydraulic Stewart platform with computed-force feedback
(Hsu & Fong 2001). Units everywhere: cm, degrees (poses), kgf, s, V.

Every request that changes state, except the emergency halt, needs `Authorization: Bearer <token>`.
Commands are accepted from the console's own origin (or one allowed with `--allow-origin`), with a
JSON body (CSV for trajectory uploads); the halt from anywhere. Request bodies larger than the
limit in `GET /api/config` (`console.max_body_bytes`, 5 MB by default) are refused with 413 (the
halt ignores its body, whatever its size). While the control loop process is down (died or
stalled: the console is halted with that reason) the requests that need it answer 503 naming the
reason, until `POST /api/halt/reset` starts a new one. Live telemetry: `WS /ws/telemetry` (frames
of `TelemetryFrame`; send `{"type": "halt"}` to halt)."""


class BodyLimit:
    """ASGI middleware: 413 for a request body over ``max_bytes``, before the app parses it
    (announced by Content-Length, or counted while a chunked body arrives)."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    def _too_large(self) -> HTTPException:
        return HTTPException(413, detail=f"request body larger than the limit of {self.max_bytes} bytes")

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or (scope["method"] == "POST" and scope["path"] == HALT_PATH):
            return await self.app(scope, receive, send)
        length = Headers(scope=scope).get("content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            if int(length) <= 8 * self.max_bytes:
                # Read (and drop) the body first: a server that closes a connection with unread
                # data gets it reset, and the client may then lose the 413 itself (seen with
                # uvicorn's h11 protocol). Far larger bodies are cut off without reading them.
                while True:
                    message = await receive()
                    if message["type"] != "http.request" or not message.get("more_body", False):
                        break
            response = error_response(413, self._too_large().detail, headers={"Connection": "close"})
            return await response(scope, receive, send)
        received = 0

        async def limited_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    # An HTTPException passes FastAPI's body reading unchanged and becomes the 413.
                    raise self._too_large()
            return message

        await self.app(scope, limited_receive, send)


# --- the one error shape (server.api.models.ErrorResponse) ------------------------------------------

_SURROGATE = re.compile("[\ud800-\udfff]")
# Units of the request fields FastAPI's validation names (for its error items).
_FIELD_UNITS = {"weight_kgf": "kgf", "position_cm": "cm", "gain": "V/cm", "tau": "s", "dt": "s", "cond_halt":
                "dimensionless", "cond_rate_warn": "1/s", "t": "s", **POSE_UNITS, "name": "characters",
                "trajectory_id": "characters", "seed": "dimensionless", "number": "dimensionless"}
_VIOLATION_UNITS = {"cond": "dimensionless", "length": "cm", "load_margin": "kgf", "speed": "cm/s", "valve": "V"}


def _clean(obj: Any) -> Any:
    """JSON-safe: lone surrogates escaped in every string, non-finite floats as null."""
    if isinstance(obj, str):
        return _SURROGATE.sub(lambda m: f"\\u{ord(m.group()):04x}", obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {_clean(str(k)): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if obj is None or isinstance(obj, (bool, int)):
        return obj
    return _clean(str(obj))


def error_response(status: int, message: str, errors: list[dict] | None = None, detail: Any = None,
                   headers: dict[str, str] | None = None) -> JSONResponse:
    """A 4xx answer in the console's error shape (for routers and middleware alike)."""
    body = {"detail": message if detail is None else detail, "message": message,
            "errors": errors if errors else [item(message)]}
    return JSONResponse(_clean(body), status_code=status, headers=headers)


def _scalar(v: Any) -> Any:
    """A JSON scalar to echo in an error item (a long text shortened), else null."""
    if isinstance(v, str):
        return v if len(v) <= 200 else v[:200] + "…"
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 10 ** 18:
        return None
    return v if v is None or isinstance(v, (bool, int, float)) else None


def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    detail, items = [], []
    for err in exc.errors():
        msg = err.get("msg", "invalid")
        if err.get("type") == "json_invalid":
            msg = f"malformed JSON: {err.get('ctx', {}).get('error', msg)}"
        loc = list(err.get("loc", ()))
        detail.append({"loc": loc, "msg": msg, "type": err.get("type")})
        path = loc[1:] if loc and loc[0] in ("body", "query", "path", "header") else loc
        field = ".".join(str(p) for p in path) or None
        index = next((p for p in path if isinstance(p, int)), None)
        ctx = err.get("ctx") or {}
        limit = next((ctx[k] for k in ("gt", "ge", "lt", "le", "max_length", "min_length") if k in ctx), None)
        name = next((p for p in reversed(path) if isinstance(p, str)), None)
        items.append(item(f"{field}: {msg}" if field else msg, field, _scalar(err.get("input")), _scalar(limit),
                          _FIELD_UNITS.get(name), index))
    message = "; ".join(i["message"] for i in items[:5]) + (f" (and {len(items) - 5} more)" if len(items) > 5 else "")
    return error_response(422, message or "invalid request", items, detail)


def _trajectory_error(request: Request, exc: TrajectoryError) -> JSONResponse:
    one = item(str(exc), exc.field, getattr(exc, "value", None), getattr(exc, "limit", None),
               getattr(exc, "unit", None), exc.index)
    return error_response(422, str(exc), [one], {"message": str(exc), "index": exc.index, "field": exc.field,
                                                 "value": one["value"], "limit": one["limit"], "unit": one["unit"]})


def _core_error(request: Request, exc: ControlCoreError) -> JSONResponse:
    return error_response(422, str(exc), detail={"message": str(exc)})


def _state_error(request: Request, exc: StateError) -> JSONResponse:
    return error_response(409, str(exc))


def _refusal(request: Request, exc: Refusal) -> JSONResponse:
    detail = {**exc.errors[0], "message": exc.message} if exc.status == 422 else exc.message
    return error_response(exc.status, exc.message, exc.errors, detail, exc.headers)


def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    detail = exc.detail
    if isinstance(detail, dict):
        message = str(detail.get("message", detail))
        items = [item(f"t = {v.get('t')} s: {v.get('detail') or v.get('kind')}", v.get("kind"), v.get("value"),
                      v.get("limit"), _VIOLATION_UNITS.get(v.get("kind")), link=v.get("link"), t=v.get("t"))
                 for v in detail.get("violations", []) if isinstance(v, dict)]
        items = items or [item(message, detail.get("field"), index=detail.get("index"))]
    else:
        message = str(detail)
        items = None
    return error_response(exc.status_code, message, items, detail, getattr(exc, "headers", None))


_ERROR_REF = {"$ref": "#/components/schemas/ErrorResponse"}
_UNUSED = ("HTTPValidationError", "ValidationError", "TrajectoryErrorDetail")


def _document_errors(schema: dict) -> None:
    """Every operation answers its 4xx in the ErrorResponse shape: each listed 4xx and a "4XX"."""
    for path in schema.get("paths", {}).values():
        for op in path.values():
            if not isinstance(op, dict) or "responses" not in op:
                continue
            responses = op["responses"]
            for code, resp in responses.items():
                if code.startswith("4"):
                    resp["content"] = {"application/json": {"schema": dict(_ERROR_REF)}}
                    if code == "422" and resp.get("description") == "Validation Error":
                        resp["description"] = ("invalid request: the value, field, index, limit and unit in "
                                               "errors")
            responses.setdefault("4XX", {"description": "refused (the console's error shape)",
                                         "content": {"application/json": {"schema": dict(_ERROR_REF)}}})
    components = schema.get("components", {}).get("schemas", {})
    text = None
    for name in _UNUSED:
        if name in components:
            text = text or json.dumps(schema.get("paths", {}))
            if f"#/components/schemas/{name}" not in text:
                del components[name]


def _run_refused(request: Request, exc: RunRefused) -> JSONResponse:
    return _http_error(request, HTTPException(exc.status, detail=exc.detail))


def _control_refused(request: Request, exc: ControlRefused) -> JSONResponse:
    return error_response(exc.status, exc.message, [item(exc.message, exc.field, exc.value)],
                          {"message": exc.message, "field": exc.field, "value": exc.value})


def _alarm_error(request: Request, exc: AlarmError) -> JSONResponse:
    one = item(exc.message, exc.field, exc.value, exc.limit, "min" if exc.field == "minutes" else None)
    return error_response(exc.status, exc.message, [one], {"message": exc.message, "field": exc.field,
                                                           "value": one["value"], "limit": exc.limit})


def _loop_unavailable(request: Request, exc: LoopUnavailable) -> JSONResponse:
    return error_response(503, str(exc))


def _storage_error(request: Request, exc: StorageError) -> JSONResponse:
    return error_response(exc.status, str(exc), detail={"message": str(exc)})


_GUARD_RESPONSES = {
    "400": "the Host header is not one of the console's names (DNS rebinding guard)",
    "403": "the Origin header is a foreign site's",
    "415": "the body is not JSON (or CSV where CSV is accepted)",
}


def _document_guard_responses(schema: dict) -> None:
    """The refusals of `WebGuard` and of the token throttle, on the operations they apply to."""
    for path, path_item in schema.get("paths", {}).items():
        for method, op in path_item.items():
            if method not in ("post", "put", "patch", "delete") or path == "/api/halt":
                continue
            responses = op.setdefault("responses", {})
            for code, text in _GUARD_RESPONSES.items():
                responses.setdefault(code, {"description": text})
            if any("console token" in sec for sec in op.get("security", ())):
                responses.setdefault("429", {"description": "too many failed authentications from this client "
                                                            "are pending; retry later with the right token"})


def _openapi(app: FastAPI):
    def build() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version=app.version, description=app.description,
                                 routes=app.routes)
            _, defs = models_json_schema([(m, "validation") for m in SCHEMA_ONLY_MODELS],
                                         ref_template="#/components/schemas/{model}")
            schema.setdefault("components", {}).setdefault("schemas", {}).update(defs["$defs"])
            apply_limits(schema, app.state.runtime.cfg)
            _document_guard_responses(schema)
            _document_errors(schema)
            app.openapi_schema = schema
        return app.openapi_schema
    return build


JOURNAL_POLL_S = 0.05


def _operator_sources() -> dict[str, str]:
    """Halt reasons of the halts an operator or the console asks for → journal source."""
    from .halt.port import HALT_PORT_REASON, JOURNAL_SOURCE
    from .api.routers.halt import REST_HALT_REASON
    sources = {REST_HALT_REASON: "rest", WS_HALT_REASON: "ws", "console shutdown": "cli",
               HALT_PORT_REASON: JOURNAL_SOURCE}
    viewer = sys.modules.get("server.viewer")  # loaded only when the 3D view runs
    if viewer is not None:
        sources[viewer.HALT_REASON] = "viewer"
    return sources


async def _watch(watcher: StateWatcher, runtime: Runtime, keeper: Keeper) -> None:
    """Journal what the loop does by itself (halts, faults, warnings, state changes), raise and
    clear its alarms; release control after its idle time; follow its motion modes in the data
    directory (server/persistence/motion_marker.py); keep the standing alarms and the holder there
    (server/persistence/kept_state.py)."""
    while True:
        try:
            watcher.poll()
            runtime.alarms.observe(runtime.loop.snapshot(), watcher.operator_sources)
            runtime.control.expire()
            runtime.motion_marker.update(runtime.loop.state)
            if keeper.due():
                await asyncio.to_thread(keeper.save)
        except Exception:  # a snapshot the watcher cannot read must not end the journaling
            log.exception("event journal: could not read the loop's state")
            await asyncio.sleep(1.0)
        await asyncio.sleep(JOURNAL_POLL_S)


def create_app(settings: Settings, *, store: Store | None = None, halt_socket=None) -> FastAPI:
    """Build the console app from its settings: the runtime (driver, control loop, run-log
    writer, 3D view), the security and journal middleware, the error handlers and the routers.
    The loop, the log writer, the viewer and the telemetry hub start with the app's lifespan
    and stop with it. ``store``: the persistence (default: ``settings.data_dir``); ``halt_socket``:
    the bound, listening socket of the halt port (server/halt/port.py), whose listener starts and
    stops with the runtime (default: one bound on ``settings.halt_port`` when that is set)."""
    store = store if store is not None else Store(settings.data_dir)
    runtime = Runtime(settings, store, halt_socket=halt_socket)
    app = FastAPI(title="Stewart platform console", version="0.1.0", description=API_DESCRIPTION,
                  lifespan=_lifespan(runtime), docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.runtime = runtime
    app.state.token = resolve_token(settings)
    app.state.journal = runtime.journal
    app.state.auth_throttle = FailureThrottle()
    app.state.users = UserStore(settings.data_dir)
    app.state.control = runtime.control
    runtime.journal.add_secret(app.state.token)
    _add_middleware(app, settings, runtime.journal)
    _add_error_handlers(app)
    _add_routes(app, settings)
    app.openapi = _openapi(app)
    return app


def _frame_source(runtime: Runtime):
    """The loop's snapshot with what the server holds: the standing alarms and who is in control."""
    def snapshot() -> dict:
        return {**with_gate(runtime.loop.snapshot(), runtime.stream_gate), "alarms": runtime.alarms.active_ids(), "alarms_rev": runtime.alarms.version,
                "control": runtime.control.holder}
    return snapshot


def _lifespan(runtime: Runtime):
    """Start the runtime, the worker pool and the telemetry hub with the app; journal the start
    and the stop; stop everything in the reverse order."""
    settings, journal = runtime.settings, runtime.journal

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        hub = TelemetryHub(_frame_source(runtime), settings.telemetry_hz)
        app.state.hub = hub
        runtime.start()
        keeper = Keeper(KeptState(settings.data_dir), runtime.alarms, runtime.control)
        keeper.restore(lambda name: may_hold_control(app, name))
        workers.start()
        await halt.warm_up(app)
        journal.record("state", "cli", f"console started ({runtime.mode}, {settings.host}:{settings.port})",
                       {"mode": runtime.mode, "host": settings.host, "port": settings.port,
                        "plant": settings.plant if settings.hardware is None else None})
        tasks = [asyncio.create_task(hub.run(), name="telemetry-hub"),
                 asyncio.create_task(_watch(StateWatcher(journal, runtime.loop.snapshot, _operator_sources()),
                                            runtime, keeper),
                                     name="journal-watcher")]
        try:
            yield
        finally:
            for task in tasks:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            snap = runtime.loop.snapshot()
            journal.record("state", "cli", "console stopping", {"state": snap.get("state"), "run_id": snap.get("run_id")})
            await asyncio.to_thread(runtime.stop)
            workers.stop()
            runtime.store.close()

    return lifespan


def _add_middleware(app: FastAPI, settings: Settings, journal) -> None:
    """Security and journal middleware (outermost last): the journal sees every refusal, the
    guard refuses foreign hosts, origins and content types before anything is parsed."""
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(WebGuard, policy=HostPolicy(settings.host, settings.allowed_hosts, settings.allowed_origins),
                       journal=journal)
    app.add_middleware(CommandJournal, journal=journal)


#: Each error the core, the limits, the store or the loop process raises → its HTTP answer.
_ERROR_HANDLERS = ((RequestValidationError, _validation_error), (TrajectoryError, _trajectory_error),
                   (ControlCoreError, _core_error), (StateError, _state_error),
                   (LoopUnavailable, _loop_unavailable), (Refusal, _refusal),
                   (StarletteHTTPException, _http_error), (StorageError, _storage_error), (RunRefused, _run_refused),
                   (ControlRefused, _control_refused), (AlarmError, _alarm_error))


def _add_error_handlers(app: FastAPI) -> None:
    for error, handler in _ERROR_HANDLERS:
        app.add_exception_handler(error, handler)


def _add_routes(app: FastAPI, settings: Settings) -> None:
    """One router per resource, the API pages' assets and the dashboard's static files."""
    for module in (health, state, config, payload, calibrations, calibrating, trajectories, safety, runs, sessions,
                   experiments, halt, motion, control, alarms, telemetry, events, workspace, docs, web):
        app.include_router(module.router)
    app.include_router(motion.ws_router)
    app.mount(docs.ASSETS_PATH, StaticFiles(directory=docs.ASSETS_DIR), name="docs-assets")
    static = settings.web_dir / "static"
    if static.is_dir():
        app.mount("/static", StaticFiles(directory=static), name="static")
