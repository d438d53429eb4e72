"""The dashboard: ``web/index.html`` at "/" (its files under "/static" are mounted by the app)."""
from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse, HTMLResponse, Response

from .deps import SettingsDep

router = APIRouter(include_in_schema=False)

_MISSING = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Stewart console</title></head>
<body><h1>Stewart platform console</h1>
<p>The dashboard is not installed: web/index.html is missing.
The REST API is documented at <a href="/docs">/docs</a>; emergency halt: <code>POST /api/halt</code>.</p>
</body></html>
"""


@router.get("/")
def index(settings: SettingsDep) -> Response:
    page = settings.web_dir / "index.html"
    if page.is_file():
        return FileResponse(page, media_type="text/html", headers={"Cache-Control": "no-cache"})
    return HTMLResponse(_MISSING)
