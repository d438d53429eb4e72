"""Dependencies shared by the routers, as ``Annotated`` aliases, and strict JSON bodies.

Python's json module accepts the non-standard tokens NaN, Infinity and -Infinity; no NaN may
ever reach a valve, so every JSON body of the API is parsed by `parse_json`, which refuses them
(and refuses duplicate keys, which would silently drop a value, and arrays/objects nested deeper
than ``[limits.trajectory] max_depth``, which would exhaust the parser's recursion).

The event loop answers the emergency halt: nothing slow runs on it (server/loop_host/workers.py). A large
JSON body is parsed in a worker thread. The dependencies are coroutines: a plain function would
be sent to the thread pool, and a halt would wait there behind whatever fills it.
"""
from __future__ import annotations

import json
import re
from typing import Annotated, Any, Callable, Coroutine

import numpy as np
from fastapi import Depends, Request, Response
from starlette.requests import HTTPConnection
from fastapi.routing import APIRoute

from control_core.planning.trajectory import MAX_DEPTH

from ..auth import Authorized, Engineer, Observer, Operator
from ...operation.runtime import Runtime
from ...settings import Settings
from ...persistence import Store
from ...loop_host.workers import offload, offload_process, offload_work

__all__ = ["Authorized", "Engineer", "Observer", "Operator", "RuntimeDep", "SettingsDep", "StoreDep", "StrictJSONRoute", "offload", "offload_process",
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


_QUOTE = ord('"')


def nesting_depth(text: str) -> tuple[int, int]:
    """(deepest nesting of arrays/objects, byte offset where it is first reached) of JSON text,
    brackets inside strings left out; linear time, no recursion."""
    if text.count("[") + text.count("{") == 0:
        return 0, 0
    raw = text.encode("utf-8", "surrogatepass")
    if b"\\" in raw:  # escaped backslashes, then escaped quotes: what is left of '"' delimits strings
        raw = raw.replace(b"\\\\", b"").replace(b'\\"', b"")
    b = np.frombuffer(raw, np.uint8)
    quotes = np.flatnonzero(b == _QUOTE)
    brackets = np.flatnonzero((b == 91) | (b == 123) | (b == 93) | (b == 125))   # [ { ] }
    # A bracket is outside every string when an even number of quotes precede it.
    outside = (np.searchsorted(quotes, brackets) & 1) == 0
    brackets = brackets[outside]
    step = np.where((b[brackets] == 91) | (b[brackets] == 123), 1, -1)
    if step.size == 0:
        return 0, 0
    depth = np.cumsum(step)
    k = int(np.argmax(depth))
    return int(depth[k]), int(brackets[k])


def parse_json(body: bytes | str, allow_non_finite: bool = False, max_depth: int = MAX_DEPTH) -> Any:
    """Parse strict JSON. Raises json.JSONDecodeError saying what and where (line, column).

    allow_non_finite: let NaN/Infinity through as floats, for a caller that rejects them itself
    with a better location (the trajectory parser names the sample index and field).
    max_depth: arrays and objects nested deeper are refused before parsing."""
    text = body.decode("utf-8") if isinstance(body, bytes) else body
    depth, _ = nesting_depth(text)
    if depth > max_depth:
        raise json.JSONDecodeError(f"arrays/objects nested {depth} deep, more than the limit of {max_depth}",
                                   text, 0)
    constant = float if allow_non_finite else _refuse_constant
    try:
        return json.loads(text, parse_constant=constant, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError:
        raise
    except RecursionError:  # not reached within max_depth; a last guard
        raise json.JSONDecodeError(f"arrays/objects nested too deeply (limit {max_depth})", text, 0) from None
    except _NonFiniteToken as exc:
        token = str(exc)
        raise json.JSONDecodeError(f"{token} is not a JSON number: send finite numbers", text,
                                   _token_position(text, token)) from None
    except ValueError as exc:
        raise json.JSONDecodeError(str(exc), text, 0) from None


_UNPARSED = object()


class _StrictJSONRequest(Request):
    _json: Any = _UNPARSED

    async def json(self) -> Any:
        if self._json is _UNPARSED:
            body = await self.body()
            try:
                depth = _max_depth(self)
                if len(body) >= OFFLOAD_JSON_BYTES:
                    self._json = await offload(parse_json, body, max_depth=depth)
                else:
                    self._json = parse_json(body, max_depth=depth)
            except UnicodeDecodeError as exc:
                raise json.JSONDecodeError(f"body is not UTF-8 ({exc.reason} at byte {exc.start})", "", 0) from None
            except json.JSONDecodeError as exc:
                # FastAPI reports only msg and the character offset: say the line and column too.
                raise json.JSONDecodeError(f"{exc.msg} (line {exc.lineno}, column {exc.colno})", exc.doc,
                                           exc.pos) from None
        return self._json


def _max_depth(request: Request) -> int:
    runtime = getattr(request.app.state, "runtime", None)
    return runtime.cfg.limits.trajectory.max_depth if runtime is not None else MAX_DEPTH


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
