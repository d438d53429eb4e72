"""docs/API.md, the contract, keeps up with the code: every route the app serves (each method and
path of the OpenAPI schema, the websockets, the pages outside the schema) and every subcommand of
`stewart-console` with each of its options appears in it.

Sources: docs/API.md ("FastAPI's generated OpenAPI page must document all of it"; this test is
the other direction: the document must name all of what the app serves)."""
from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest
from fastapi.routing import APIRoute, APIRouter, APIWebSocketRoute

from server.api import routers
from server.app import create_app
from server.cli import build_parser
from server.settings import Settings

API_MD = Path(__file__).resolve().parent.parent / "docs" / "API.md"


@pytest.fixture(scope="module")
def doc() -> str:
    return API_MD.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def schema(tmp_path_factory) -> dict:
    """The OpenAPI schema of an app built as `serve` builds it (the loop in a thread, not started)."""
    data = tmp_path_factory.mktemp("docs-api") / "data"
    app = create_app(Settings(data_dir=data, viewer=False, token="t" * 16, loop_process=False))
    try:
        return app.openapi()
    finally:
        app.state.runtime.store.close()


def _mentions(doc: str, method: str, path: str) -> bool:
    """Whether the document names `METHOD path`, in code, alone or in a list of methods sharing
    the path (`GET /api/payload`, `PUT /api/payload`). Path parameters may be spelled {id}."""
    pattern = re.escape(path)
    pattern = re.sub(r"\\\{[^}]*\\\}", r"\\{[a-z_]+\\}", pattern)
    return re.search(rf"`{method} {pattern}`", doc) is not None


def _router_routes() -> list:
    """Every route of every router module in server/api/routers/ (websockets and pages included)."""
    import importlib
    import pkgutil
    out = []
    for info in pkgutil.iter_modules(routers.__path__):
        module = importlib.import_module(f"{routers.__name__}.{info.name}")
        for value in vars(module).values():
            if isinstance(value, APIRouter):
                out.extend(value.routes)
    return out


def test_every_openapi_operation_is_in_the_document(schema, doc):
    operations = [(method.upper(), path) for path, item in schema["paths"].items() for method in item
                  if method in ("get", "put", "post", "patch", "delete")]
    assert len(operations) >= 29
    missing = [f"{m} {p}" for m, p in operations if not _mentions(doc, m, p)]
    assert not missing, f"routes of the OpenAPI schema missing from docs/API.md: {missing}"


def test_every_websocket_and_page_is_in_the_document(doc):
    routes = _router_routes()
    websockets = {r.path for r in routes if isinstance(r, APIWebSocketRoute)}
    assert {"/ws/telemetry", "/ws/stream"} <= websockets
    missing = [f"WS {p}" for p in sorted(websockets) if not _mentions(doc, "WS", p)]
    pages = {(m, r.path) for r in routes if isinstance(r, APIRoute) and not r.include_in_schema
             for m in r.methods if m != "HEAD"}
    assert ("GET", "/docs") in pages
    missing += [f"{m} {p}" for m, p in sorted(pages) if not _mentions(doc, m, p)]
    missing += [p for p in ("/openapi.json", "/static/", "/docs/assets/") if f"GET {p}" not in doc]
    assert not missing, f"websockets and pages missing from docs/API.md: {missing}"


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _section(doc: str, command: str) -> str:
    """The text of the subsection "### `stewart-console COMMAND`", up to the next heading."""
    m = re.search(rf"^### `stewart-console {command}`\n(.*?)(?=^#)", doc, re.S | re.M)
    assert m, f"docs/API.md has no section ### `stewart-console {command}`"
    return m.group(1)


def test_every_cli_subcommand_and_option_is_in_the_document(doc):
    commands = _subcommands()
    assert {"serve", "check", "experiment", "emulator", "stream", "halt"} <= set(commands)
    missing = []
    for name, sub in commands.items():
        if f"`stewart-console {name}" not in doc.split("## Command line", 1)[1].split("\n### ", 1)[0]:
            missing.append(f"{name} (the Command line table)")
        text = _section(doc, name)
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            longs = [s for s in action.option_strings if s.startswith("--")]
            if longs:
                missing += [f"{name} {s}" for s in longs if f"`{s}" not in text]
            elif action.metavar or action.choices:
                label = action.metavar or "|".join(str(c) for c in action.choices)
                if f"`{label}`" not in text and "`" + label.replace("|", "\\|") + "`" not in text:
                    missing.append(f"{name} {label}")
    assert not missing, f"CLI subcommands or options missing from docs/API.md: {missing}"


def test_the_document_points_nowhere_outside_the_repository(doc):
    assert "../" not in doc and "/work/" not in doc
