"""Dependencies shared by the routers, as ``Annotated`` aliases, and strict JSON bodies.

Python's json module accepts the non-standard tokens NaN, Infinity and -Infinity; no NaN may
ever reach a valve, so every JSON body of the API is parsed by `parse_json`, which refuses them
(and refuses duplicate keys, which would silently drop a value).

The event loop answers the emergency halt: nothing slow runs on it (server/workers.py). A large
JSON body is parsed in a worker thread. The dependencies are coroutines: a plain function would
be sent to the thread pool, and a halt would wait there behind whatever fills it.
"""
from __future__ import annotations

import json
import re
from typing import Annotated, Any, Callable, Coroutine

from fastapi import Depends, Request, Response
from starlette.requests import HTTPConnection
from fastapi.routing import APIRoute

from ..auth import Authorized
from ..runtime import Runtime
from ..settings import Settings
from ..store import Store
from ..workers import offload, offload_process, offload_work

__all__ = ["Authorized", "RuntimeDep", "SettingsDep", "StoreDep", "StrictJSONRoute", "offload", "offload_process",
           "offload_work", "parse_json"]

#: A JSON body at least this large is parsed in a worker thread, bytes.
OFFLOAD_JSON_BYTES = 64 * 1024


class _NonFiniteToken(ValueError):
    pass


def _refuse_constant(token: str) -> Any:
    raise _NonFiniteToken(token)


# A JSON string, or one of the non-standard tokens outside strings.
_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|(-?Infinity|NaN)')


def _token_position(text: str, token: str) -> int:
    for m in _TOKEN.finditer(text):
        if m.group(1) is not None:
            return m.start(1)
    return 0


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r} in a JSON object")
        out[key] = value
    return out


def parse_json(body: bytes | str, allow_non_finite: bool = False) -> Any:
    """Parse strict JSON. Raises json.JSONDecodeError saying what and where (line, column).

    allow_non_finite: let NaN/Infinity through as floats, for a caller that rejects them itself
    with a better location (the trajectory parser names the sample index and field)."""
    text = body.decode("utf-8") if isinstance(body, bytes) else body
    constant = float if allow_non_finite else _refuse_constant
    try:
        return json.loads(text, parse_constant=constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError:
        raise
    except _NonFiniteToken as exc:
        token = str(exc)
        raise json.JSONDecodeError(f"{token} is not a JSON number: send finite numbers", text,
                                   _token_position(text, token)) from None
    except ValueError as exc:
        raise json.JSONDecodeError(str(exc), text, 0) from None


class _StrictJSONRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            body = await self.body()
            try:
                if len(body) >= OFFLOAD_JSON_BYTES:
                    self._json = await offload(parse_json, body)
                else:
                    self._json = parse_json(body)
            except UnicodeDecodeError as exc:
                raise json.JSONDecodeError(f"body is not UTF-8 ({exc.reason} at byte {exc.start})", "", 0) from None
            except json.JSONDecodeError as exc:
                # FastAPI reports only msg and the character offset: say the line and column too.
                raise json.JSONDecodeError(f"{exc.msg} (line {exc.lineno}, column {exc.colno})", exc.doc,
                                           exc.pos) from None
        return self._json


class StrictJSONRoute(APIRoute):
    """Route class whose JSON bodies go through `parse_json` (FastAPI's custom-request pattern)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict_handler(request: Request) -> Response:
            return await handler(_StrictJSONRequest(request.scope, request.receive))

        return strict_handler


async def get_runtime(conn: HTTPConnection) -> Runtime:
    return conn.app.state.runtime


async def get_settings(conn: HTTPConnection) -> Settings:
    return conn.app.state.settings


async def get_store(conn: HTTPConnection) -> Store:
    return conn.app.state.runtime.store


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
