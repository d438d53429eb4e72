"""The OpenAPI page, the token on every state-changing route, and the dashboard files.

Sources: docs/API.md ("FastAPI's generated OpenAPI page must document all of it"; "Units everywhere
at the interfaces ... Every field's description says its unit"; Authentication: every request
that changes state, except halting, carries the token, 401 without), the console's requirements (the server serves
the dashboard at /).
"""
from __future__ import annotations

import importlib
import re

import httpx
import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import Settings

UNIT = re.compile(r"\b(cm|cm²|cm/s|deg|degrees|rad|kgf|kgf/cm²|s|V|V/cm|Hz|ms|1/s|bytes|count|dimensionless|"
                  r"boolean|text|frames|bits|cycles|fraction|%)\b|°|per second")
# FastAPI's own error schemas and the control core's configuration models (documented in
# control_core/config.py) are checked for a description only.
FASTAPI_SCHEMAS = {"HTTPValidationError", "ValidationError"}


def _is_numeric(prop: dict) -> bool:
    kinds = [prop.get("type")] + [p.get("type") for p in prop.get("anyOf", [])]
    items = prop.get("items", {})
    kinds += [items.get("type")] + [p.get("type") for p in items.get("anyOf", [])]
    return bool({"number", "integer"} & set(kinds))


def test_every_field_is_documented_with_its_unit(shared_console):
    schema = httpx.get(shared_console.url + "/openapi.json").json()
    schemas = schema["components"]["schemas"]
    from server.api import models
    modules = [importlib.import_module(f"{models.__name__}.{m}") for m in models.MODULES]
    ours = {name for name in schemas for module in modules
            if getattr(getattr(module, name, None), "__module__", "") == module.__name__}
    assert {"TelemetryFrame", "TrajectoryDocument", "PresetDocument", "SafetyReport", "RunRequest",
            "ConfigResponse", "StateResponse", "PayloadDocument"} <= ours
    missing, unitless = [], []
    for name, model in schemas.items():
        if name in FASTAPI_SCHEMAS:
            continue
        for field, prop in model.get("properties", {}).items():
            description = prop.get("description", "")
            if not description:
                missing.append(f"{name}.{field}")
            elif name in ours and _is_numeric(prop) and not UNIT.search(description):
                unitless.append(f"{name}.{field}: {description}")
    assert not missing, f"fields without a description: {missing}"
    assert not unitless, f"numeric fields whose description names no unit: {unitless}"
    paths = schema["paths"]
    for path in ("/api/health", "/api/config", "/api/state", "/api/trajectories", "/api/trajectories/{traj_id}",
                 "/api/safety/check", "/api/safety/threshold", "/api/payload", "/api/runs", "/api/runs/{run_id}",
                 "/api/runs/{run_id}/log.csv", "/api/halt", "/api/halt/reset", "/api/viewer"):
        assert path in paths, path
    upload = paths["/api/trajectories"]["post"]["requestBody"]["content"]
    assert {"application/json", "text/csv"} <= set(upload)


# POST routes that change nothing: the halt (no token by design) and the off-line check.
NO_TOKEN = {"/api/halt", "/api/safety/check"}


def test_every_state_changing_route_needs_the_token_except_halt(shared_console):
    """Each refusal is followed by a request with the token (a body that is not JSON: refused after
    the authentication, changing nothing), which clears this client's failures: every 401 here is
    answered at once instead of after the growing delay of repeated failures."""
    schema = httpx.get(shared_console.url + "/openapi.json").json()
    checked = []
    with shared_console.client(auth=False) as anon, shared_console.client() as authed:
        for path, methods in schema["paths"].items():
            for method in methods:
                if method not in ("post", "put", "patch", "delete") or path in NO_TOKEN:
                    continue
                url = path.replace("{traj_id}", "x").replace("{run_id}", "x")
                r = anon.request(method.upper(), url)
                assert r.status_code == 401, (method, path, r.status_code)
                assert r.headers.get("www-authenticate") == "Bearer"
                checked.append((method, path))
                cleared = authed.post("/api/trajectories", content=b"{", headers={"content-type": "application/json"})
                assert cleared.status_code in (400, 422), cleared.text
        assert anon.get("/api/state").json()["state"] == "idle"
    assert set(checked) >= {("post", "/api/trajectories"), ("put", "/api/safety/threshold"), ("put", "/api/payload"),
                            ("post", "/api/runs"), ("post", "/api/halt/reset")}


def test_the_dashboard_is_served(shared_console):
    r = httpx.get(shared_console.url + "/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    srcs = re.findall(r'(?:src|href)="(/static/[^"]+)"', r.text)
    for src in srcs:
        assert httpx.get(shared_console.url + src).status_code == 200, src
    assert httpx.get(shared_console.url + "/static/no-such-file.js").status_code == 404


def test_a_missing_dashboard_says_so(tmp_path):
    """Without web/index.html, "/" is a short page saying so (the lifespan is not started here)."""
    app = create_app(Settings(data_dir=tmp_path / "data", viewer=False, token="t" * 16, web_dir=tmp_path / "web"))
    r = TestClient(app, base_url="http://127.0.0.1").get("/")
    assert r.status_code == 200 and "index.html is missing" in r.text and "/api/halt" in r.text


@pytest.mark.slow
def test_viewer_url_is_reported(start_console):
    """GET /api/viewer and GET /api/config name the viser view's URL (loopback, its real port);
    null with --no-viewer."""
    console = start_console("--plant", "ideal", "--viser-port", "0")
    url = httpx.get(console.url + "/api/viewer").json()["url"]
    assert re.fullmatch(r"http://127\.0\.0\.1:\d+", url) and not url.endswith(":0")
    assert httpx.get(console.url + "/api/config").json()["viewer_url"] == url
    assert httpx.get(url, timeout=10).status_code == 200  # viser serves its client page there


def test_no_viewer_url_without_the_viewer(shared_console):
    assert httpx.get(shared_console.url + "/api/viewer").json() == {"url": None}
    assert httpx.get(shared_console.url + "/api/config").json()["viewer_url"] is None
