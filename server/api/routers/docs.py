"""GET /docs (Swagger UI) and GET /redoc (ReDoc) with their scripts and styles served by the console
itself (vendored under web/static/vendor/, licences beside them): the API documentation works on
a network without internet, and no script of another site runs in the console's origin."""
from __future__ import annotations

import html

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from ...settings import DEFAULT_WEB_DIR

router = APIRouter(include_in_schema=False)

ASSETS_PATH = "/docs/assets"
ASSETS_DIR = DEFAULT_WEB_DIR / "static" / "vendor"

_SWAGGER = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>{title} — API (Swagger UI)</title>
<link rel="icon" type="image/png" href="{assets}/swagger-ui/favicon-32x32.png">
<link rel="stylesheet" href="{assets}/swagger-ui/swagger-ui.css">
</head><body>
<div id="swagger-ui"></div>
<script src="{assets}/swagger-ui/swagger-ui-bundle.js"></script>
<script>
window.ui = SwaggerUIBundle({{
  url: "{openapi}", dom_id: "#swagger-ui", layout: "BaseLayout", deepLinking: true,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
  validatorUrl: null, persistAuthorization: false, showExtensions: true, showCommonExtensions: true
}});
</script>
</body></html>
"""

_REDOC = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>{title} — API (ReDoc)</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>body {{ margin: 0; padding: 0; }}</style>
</head><body>
<redoc spec-url="{openapi}"></redoc>
<script src="{assets}/redoc/redoc.standalone.js"></script>
</body></html>
"""


# Nothing of these pages is loaded from elsewhere: ReDoc's "powered by" logo, which it would
# fetch from its vendor's site, is not requested at all.
DOCS_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' blob:; worker-src 'self' blob:; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data:; font-src 'self' data:; connect-src 'self'; "
            "object-src 'none'; base-uri 'self'; frame-ancestors 'self'")


def _page(template: str, request: Request) -> HTMLResponse:
    app = request.app
    text = template.format(title=html.escape(app.title), assets=ASSETS_PATH, openapi=html.escape(app.openapi_url))
    return HTMLResponse(text, headers={"Cache-Control": "no-cache", "Content-Security-Policy": DOCS_CSP})


@router.get("/docs")
def swagger_ui(request: Request) -> HTMLResponse:
    return _page(_SWAGGER, request)


@router.get("/redoc")
def redoc(request: Request) -> HTMLResponse:
    return _page(_REDOC, request)
