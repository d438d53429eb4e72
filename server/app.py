"""The console's FastAPI application (API.md, HTTP endpoints and Websocket).

`create_app` builds it from one `Settings`: the runtime (driver, control loop thread, run-log
writer, viser view), the persistence, one router per resource, the bearer token, the body-size
limit and the mapping of the core's typed errors to HTTP status codes:

- TrajectoryError → 422 ``{"detail": {"message", "index", "field"}}`` (index: sample index, or
  CSV line with the header as line 1);
- any other ControlCoreError (payload, safety-check options, workspace) → 422
  ``{"detail": {"message"}}``;
- StateError (the console is not in a state that allows it) → 409 ``{"detail": message}``;
- a body over ``settings.max_body_bytes`` → 413 before it is parsed;
- malformed JSON (including the non-standard NaN/Infinity tokens), wrong types, missing or
  unknown fields → 422 with FastAPI's list of ``{"loc", "msg", "type"}``.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import sys

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from pydantic.json_schema import models_json_schema
from starlette.datastructures import Headers

from control_core.errors import ControlCoreError, TrajectoryError
from control_core.loop import StateError

from .auth import FailureThrottle
from .journal import CommandJournal, StateWatcher
from .models import SCHEMA_ONLY_MODELS
from .routers import (config, docs, events, experiments, halt, health, payload, runs, safety, state, telemetry,
                      trajectories, web)
from .routers.telemetry import WS_HALT_REASON, TelemetryHub
from .runtime import Runtime
from .security import HostPolicy, WebGuard
from .settings import Settings, resolve_token
from .store import RecordQueue, Store

log = logging.getLogger(__name__)

API_DESCRIPTION = """Operator console of a hydraulic Stewart platform with computed-force feedback
(Hsu & Fong 2001). Units everywhere: cm, degrees (poses), kgf, s, V.

Every request that changes state, except the emergency halt, needs `Authorization: Bearer <token>`.
Commands are accepted from the console's own origin (or one allowed with `--allow-origin`), with a
JSON body (CSV for trajectory uploads); the halt from anywhere. Request bodies larger than the limit in `GET /api/config` (`console.max_body_bytes`, 5 MB by
default) are refused with 413. Live telemetry: `WS /ws/telemetry` (frames of `TelemetryFrame`;
send `{"type": "halt"}` to halt)."""


class BodyLimit:
    """ASGI middleware: 413 for a request body over ``max_bytes``, before the app parses it
    (announced by Content-Length, or counted while a chunked body arrives)."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    def _too_large(self) -> HTTPException:
        return HTTPException(413, detail=f"request body larger than the limit of {self.max_bytes} bytes")

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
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
            response = JSONResponse({"detail": self._too_large().detail}, status_code=413,
                                    headers={"Connection": "close"})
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


def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = []
    for err in exc.errors():
        msg = err.get("msg", "invalid")
        if err.get("type") == "json_invalid":
            msg = f"malformed JSON: {err.get('ctx', {}).get('error', msg)}"
        errors.append({"loc": list(err.get("loc", ())), "msg": msg, "type": err.get("type")})
    return JSONResponse({"detail": errors}, status_code=422)


def _trajectory_error(request: Request, exc: TrajectoryError) -> JSONResponse:
    return JSONResponse({"detail": {"message": str(exc), "index": exc.index, "field": exc.field}}, status_code=422)


def _core_error(request: Request, exc: ControlCoreError) -> JSONResponse:
    return JSONResponse({"detail": {"message": str(exc)}}, status_code=422)


def _state_error(request: Request, exc: StateError) -> JSONResponse:
    return JSONResponse({"detail": str(exc)}, status_code=409)


_GUARD_RESPONSES = {
    "400": "the Host header is not one of the console's names (DNS rebinding guard)",
    "403": "the Origin header is a foreign site's",
    "415": "the body is not JSON (or CSV where CSV is accepted)",
}


def _document_guard_responses(schema: dict) -> None:
    """The refusals of `WebGuard` and of the token throttle, on the operations they apply to."""
    for path, item in schema.get("paths", {}).items():
        for method, op in item.items():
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
            _document_guard_responses(schema)
            app.openapi_schema = schema
        return app.openapi_schema
    return build


JOURNAL_POLL_S = 0.05


def _operator_sources() -> dict[str, str]:
    """Halt reasons of the halts an operator or the console asks for → journal source."""
    from .routers.halt import REST_HALT_REASON
    sources = {REST_HALT_REASON: "rest", WS_HALT_REASON: "ws", "console shutdown": "cli"}
    viewer = sys.modules.get("server.viewer")  # loaded only when the 3D view runs
    if viewer is not None and hasattr(viewer, "HALT_REASON"):
        sources[viewer.HALT_REASON] = "viewer"
    return sources


async def _watch(watcher: StateWatcher) -> None:
    """Journal what the loop does by itself (halts, faults, warnings, state changes)."""
    while True:
        try:
            watcher.poll()
        except Exception:  # a snapshot the watcher cannot read must not end the journaling
            log.exception("event journal: could not read the loop's state")
            await asyncio.sleep(1.0)
        await asyncio.sleep(JOURNAL_POLL_S)


def create_app(settings: Settings, *, loop=None, records: RecordQueue | None = None, driver=None,
               viewer=None, store: Store | None = None, cfg=None, loop_factory=None) -> FastAPI:
    """Build the console app. Without ``loop`` the runtime builds the driver and the loop from
    the settings; a given loop must write its cycle records to ``records`` (see `Runtime`).
    The loop thread, the log writer, the viewer and the telemetry hub start with the app's
    lifespan and stop with it."""
    store = store if store is not None else Store(settings.data_dir)
    runtime = Runtime(settings, store, cfg=cfg, loop=loop, records=records, driver=driver, viewer=viewer,
                      loop_factory=loop_factory)

    journal = runtime.journal

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        hub = TelemetryHub(runtime.loop.snapshot, settings.telemetry_hz)
        app.state.hub = hub
        runtime.start()
        journal.record("state", "cli", f"console started ({runtime.mode}, {settings.host}:{settings.port})",
                       {"mode": runtime.mode, "host": settings.host, "port": settings.port,
                        "plant": settings.plant if settings.hardware is None else None})
        hub_task = asyncio.create_task(hub.run(), name="telemetry-hub")
        watch_task = asyncio.create_task(_watch(StateWatcher(journal, runtime.loop.snapshot, _operator_sources())),
                                         name="journal-watcher")
        try:
            yield
        finally:
            for task in (hub_task, watch_task):
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
            snap = runtime.loop.snapshot()
            journal.record("state", "cli", "console stopping", {"state": snap.get("state"), "run_id": snap.get("run_id")})
            await asyncio.to_thread(runtime.stop)
            store.close()

    app = FastAPI(title="Stewart platform console", version="0.1.0", description=API_DESCRIPTION,
                  lifespan=lifespan, docs_url=None, redoc_url=None)
    app.state.settings = settings
    app.state.runtime = runtime
    app.state.token = resolve_token(settings)
    app.state.journal = journal
    app.state.auth_throttle = FailureThrottle()
    journal.add_secret(app.state.token)

    # Security and journal middleware (outermost last): the journal sees every refusal, the
    # guard refuses foreign hosts, origins and content types before anything is parsed.
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(WebGuard, policy=HostPolicy(settings.host, settings.allowed_hosts, settings.allowed_origins),
                       journal=journal)
    app.add_middleware(CommandJournal, journal=journal)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(TrajectoryError, _trajectory_error)
    app.add_exception_handler(ControlCoreError, _core_error)
    app.add_exception_handler(StateError, _state_error)

    for module in (health, state, config, payload, trajectories, safety, runs, experiments, halt, telemetry,
                   events, docs, web):
        app.include_router(module.router)
    app.mount(docs.ASSETS_PATH, StaticFiles(directory=docs.ASSETS_DIR), name="docs-assets")
    static = settings.web_dir / "static"
    if static.is_dir():
        app.mount("/static", StaticFiles(directory=static), name="static")
    app.openapi = _openapi(app)
    return app
