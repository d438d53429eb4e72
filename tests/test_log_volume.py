"""No log line per request or per websocket message by default: a client, authenticated or not,
cannot flood the console's log (the event journal records every state-changing request).
`serve --access-log` brings uvicorn's line per request back."""
from __future__ import annotations

import httpx
import pytest
from websockets.sync.client import connect


def _traffic(console) -> None:
    with httpx.Client(base_url=console.url, timeout=10) as c:
        for _ in range(30):
            assert c.get("/api/state").status_code == 200
        assert c.get("/api/no-such-thing").status_code == 404
    for _ in range(5):
        with connect(console.ws_url) as ws:
            ws.recv(timeout=5)
            ws.send('{"type": "not a halt"}')
            ws.send("garbage")


@pytest.mark.slow
def test_requests_and_websocket_connections_are_not_logged_one_by_one(start_console):
    console = start_console("--plant", "ideal", "--no-viewer")
    before = len(console.log().splitlines())
    _traffic(console)
    new = console.log().splitlines()[before:]
    assert not [ln for ln in new if "GET /api/" in ln or "WebSocket" in ln or "connection open" in ln
                or "ignored a client message" in ln], new
    assert len(new) < 5, new


@pytest.mark.slow
def test_the_access_log_on_request(start_console):
    console = start_console("--plant", "ideal", "--no-viewer", "--access-log")
    _traffic(console)
    log = console.log()
    assert log.count('"GET /api/state HTTP/1.1" 200') == 30
    assert log.count('"WebSocket /ws/telemetry" [accepted]') == 5
    assert "ignored a client message" not in log  # websocket messages: never one line each
