"""Web security of the running console (server/api/security.py, server/api/auth.py): Host names against
DNS rebinding, foreign origins and non-JSON bodies refused for commands and websockets, the halt
open to anyone whatever these rules say, failed tokens slowed down without slowing anyone else,
and binding beyond loopback only with an explicitly set token."""
from __future__ import annotations

import asyncio
import hmac
import os
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest
import websockets

from server.api.auth import FailureThrottle, token_matches
from server.api.security import HostPolicy
from server.settings import Settings, is_loopback

from support import REPO

THRESHOLDS = "/api/safety/threshold"


def _thresholds(console) -> dict:
    return httpx.get(console.url + THRESHOLDS).json()


# --- Host: no DNS rebinding --------------------------------------------------------------------

def test_a_foreign_host_name_is_refused_for_reads_and_commands(shared_console):
    c = shared_console
    for method, path in (("GET", "/api/state"), ("GET", "/"), ("GET", "/openapi.json"), ("PUT", THRESHOLDS)):
        r = httpx.request(method, c.url + path, headers={**c.headers, "Host": f"rebound.example:{c.port}"},
                          json={"cond_halt": 500.0} if method == "PUT" else None)
        assert r.status_code == 400, (method, path)
        detail = r.json()["detail"]
        assert detail["field"] == "Host" and "rebound.example" in detail["message"] and "--allow-host" in detail["message"]
    assert _thresholds(c)["cond_halt"] != 500.0


def test_the_console_answers_to_its_own_names(shared_console):
    c = shared_console
    for host in (f"127.0.0.1:{c.port}", f"localhost:{c.port}", "localhost", f"[::1]:{c.port}"):
        assert httpx.get(c.url + "/api/health", headers={"Host": host}).status_code == 200, host


def test_host_policy_names_and_patterns():
    p = HostPolicy("0.0.0.0", ["console.lab", "*.plant.local"])
    assert p.host_allowed("console.lab:8000") and p.host_allowed("a.plant.local")
    assert not p.host_allowed("0.0.0.0:8000")  # a wildcard bind is no name
    assert not p.host_allowed("plant.local.evil.com") and not p.host_allowed(None) and not p.host_allowed("")
    assert not p.host_allowed("localhost:80x")
    assert HostPolicy("10.0.0.5").host_allowed("10.0.0.5:8000")
    assert p.origin_allowed("http://console.lab:8000", "console.lab:8000")
    assert not p.origin_allowed("http://console.lab:8001", "console.lab:8000")
    assert not p.origin_allowed("null", "console.lab:8000")
    assert not p.origin_allowed("https://console.lab:8000", None)


def test_settings_refuse_malformed_names_and_origins():
    with pytest.raises(ValueError, match="allowed host"):
        Settings(allowed_hosts=("bad host/",))
    with pytest.raises(ValueError, match="allowed origin"):
        Settings(allowed_origins=("console.lab",))
    with pytest.raises(ValueError, match="allowed origin"):
        Settings(allowed_origins=("http://console.lab/path",))


# --- Origin and content type -------------------------------------------------------------------

def test_a_command_from_a_foreign_origin_is_refused_and_changes_nothing(shared_console):
    c = shared_console
    before = _thresholds(c)
    for origin in ("http://evil.example", "null", f"http://127.0.0.1:{c.port + 1}"):
        r = httpx.put(c.url + THRESHOLDS, headers={**c.headers, "Origin": origin}, json={"cond_halt": 777.0})
        assert r.status_code == 403, origin
        assert r.json()["detail"]["field"] == "Origin" and origin in r.json()["detail"]["message"]
        assert "access-control-allow-origin" not in r.headers
    assert _thresholds(c) == before
    own = httpx.put(c.url + THRESHOLDS, headers={**c.headers, "Origin": c.url}, json=before)
    assert own.status_code == 200


def test_an_allowed_origin_gets_cors_and_may_send_commands(start_console):
    c = start_console("--plant", "ideal", "--no-viewer", "--allow-origin", "http://panel.lab:9000")
    pre = httpx.options(c.url + THRESHOLDS, headers={"Origin": "http://panel.lab:9000",
                                                     "Access-Control-Request-Method": "PUT"})
    assert pre.status_code == 204 and pre.headers["access-control-allow-origin"] == "http://panel.lab:9000"
    assert "authorization" in pre.headers["access-control-allow-headers"]
    r = httpx.put(c.url + THRESHOLDS, headers={**c.headers, "Origin": "http://panel.lab:9000"},
                  json=_thresholds(c))
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == "http://panel.lab:9000"
    other = httpx.put(c.url + THRESHOLDS, headers={**c.headers, "Origin": "http://panel.lab:9001"},
                      json=_thresholds(c))
    assert other.status_code == 403


def test_a_read_from_another_site_gets_no_cors_permission(shared_console):
    r = httpx.get(shared_console.url + "/api/state", headers={"Origin": "http://evil.example"})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    pre = httpx.options(shared_console.url + THRESHOLDS, headers={
        "Origin": "http://evil.example", "Access-Control-Request-Method": "PUT"})
    assert "access-control-allow-origin" not in pre.headers


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded",
                                          "multipart/form-data; boundary=x", "text/csv"])
def test_a_command_body_that_is_not_json_is_refused(shared_console, content_type):
    c = shared_console
    before = _thresholds(c)
    r = httpx.put(c.url + THRESHOLDS, headers={**c.headers, "Content-Type": content_type},
                  content=b'{"cond_halt": 555.0}')
    assert r.status_code == 415
    assert r.json()["detail"]["field"] == "Content-Type" and "application/json" in r.json()["detail"]["message"]
    assert _thresholds(c) == before


def test_csv_uploads_stay_allowed(shared_console):
    c = shared_console
    csv_text = "t,x,y,z,alpha,beta,gamma\n0,0,0,65,0,0,0\n1,0,0,66,0,0,0\n"
    r = httpx.post(c.url + "/api/trajectories", headers={**c.headers, "Content-Type": "text/csv"}, content=csv_text)
    assert r.status_code == 201, r.text
    form = httpx.post(c.url + "/api/trajectories", headers={**c.headers, "Content-Type": "text/plain"},
                      content=csv_text)
    assert form.status_code == 415 and "text/csv" in form.json()["detail"]["message"]


def test_html_pages_allow_no_script_from_elsewhere(shared_console):
    for path in ("/", "/docs", "/redoc"):
        r = httpx.get(shared_console.url + path)
        csp = r.headers["content-security-policy"]
        script = next(d for d in csp.split(";") if d.strip().startswith("script-src")).split()[1:]
        assert "'self'" in script and not [s for s in script if "http" in s or s in ("*", "https:", "http:")]
        assert "frame-ancestors 'self'" in csp and r.headers["x-content-type-options"] == "nosniff"


# --- the halt is never blocked -------------------------------------------------------------------

def test_the_halt_passes_every_rule(shared_console):
    c = shared_console
    try:
        r = httpx.post(c.url + "/api/halt", headers={"Host": "rebound.example", "Origin": "http://evil.example",
                                                     "Content-Type": "application/x-www-form-urlencoded"},
                       content=b"stop=now")
        assert r.status_code == 200 and r.json() == {"state": "halted"}
        assert r.headers["access-control-allow-origin"] == "*"
        assert httpx.get(c.url + "/api/state").json()["state"] == "halted"
        pre = httpx.options(c.url + "/api/halt", headers={"Origin": "http://evil.example",
                                                          "Access-Control-Request-Method": "POST",
                                                          "Access-Control-Request-Headers": "content-type"})
        assert pre.status_code == 204 and pre.headers["access-control-allow-origin"] == "*"
        assert "POST" in pre.headers["access-control-allow-methods"]
    finally:
        httpx.post(c.url + "/api/halt/reset", headers=c.headers)


# --- websockets ----------------------------------------------------------------------------------

def test_a_websocket_from_a_foreign_origin_is_refused(shared_console):
    c = shared_console

    async def attempt(**kw):
        async with websockets.connect(c.ws_url, open_timeout=10, **kw) as ws:
            return await asyncio.wait_for(ws.recv(), 10)

    with pytest.raises(websockets.InvalidStatus) as refused:
        asyncio.run(attempt(origin="http://evil.example"))
    assert refused.value.response.status_code == 403
    assert b"Origin" in refused.value.response.body
    with pytest.raises(websockets.InvalidStatus) as doubled:  # a second Host header is no way round it
        asyncio.run(attempt(additional_headers={"Host": "rebound.example"}))
    assert doubled.value.response.status_code == 400
    status, _ = _raw_upgrade(c, "rebound.example")
    assert status.startswith(b"HTTP/1.1 400")
    assert '"state"' in asyncio.run(attempt(origin=c.url))
    assert '"state"' in asyncio.run(attempt())  # a program, not a browser: no Origin at all


def _raw_upgrade(console, host: str) -> tuple[bytes, bytes]:
    """A websocket upgrade request naming ``host``, by hand: (status line, rest of the answer)."""
    with socket.create_connection(("127.0.0.1", console.port), timeout=10) as sock:
        sock.sendall((f"GET /ws/telemetry HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
                      "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                      "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        answer = b""
        while b"\r\n\r\n" not in answer:
            chunk = sock.recv(4096)
            if not chunk:
                break
            answer += chunk
    status, _, rest = answer.partition(b"\r\n")
    return status, rest


# --- tokens --------------------------------------------------------------------------------------

def test_tokens_are_compared_in_constant_time(monkeypatch):
    calls = []
    real = hmac.compare_digest
    monkeypatch.setattr(hmac, "compare_digest", lambda a, b: calls.append((a, b)) or real(a, b))
    assert token_matches("s" * 32, "s" * 32) and not token_matches("s" * 32, "t" * 32)
    assert not token_matches("s" * 32, None) and not token_matches("s" * 32, "\udcff")
    assert len(calls) == 3


def test_failure_throttle_escalates_and_forgets():
    t = FailureThrottle(free=2, first_delay_s=0.5, max_delay_s=4.0, forget_s=60.0, max_pending=1)
    assert [t.failed("a")[1] for _ in range(6)] == [0.0, 0.0, 0.5, 1.0, 2.0, 4.0]
    assert t.failed("b") == (1, 0.0)  # per client
    t._clients["a"][2] = 1  # one delayed answer pending: the next gets 429 at once
    assert t.failed("a")[1] is None
    t._clients["a"][1] -= 61  # a minute quiet: forgotten
    assert t.failures("a") == 0


@pytest.mark.timing
def test_repeated_failures_are_slowed_without_slowing_anyone_else(start_console):
    c = start_console("--plant", "ideal", "--no-viewer")
    bad = {"Authorization": "Bearer " + "x" * 32}
    for _ in range(3):  # the first few are answered at once
        assert httpx.post(c.url + "/api/halt/reset", headers=bad).status_code == 401
    durations = []
    for _ in range(3):
        t0 = time.monotonic()
        assert httpx.post(c.url + "/api/halt/reset", headers=bad, timeout=30).status_code == 401
        durations.append(time.monotonic() - t0)
    assert durations[0] >= 0.25 and durations[1] >= 0.5 and durations[2] >= 1.0, durations

    # The next failure waits 2 s: meanwhile the halt, a reset with the token and reads are answered.
    done = threading.Event()
    slow = threading.Thread(target=lambda: (httpx.post(c.url + "/api/halt/reset", headers=bad, timeout=30),
                                            done.set()))
    slow.start()
    time.sleep(0.3)
    try:
        assert httpx.post(c.url + "/api/halt").status_code == 200
        assert httpx.post(c.url + "/api/halt/reset", headers=c.headers).json()["state"] == "idle"
        assert httpx.get(c.url + "/api/state").status_code == 200
        assert not done.is_set(), "the delayed 401 came first: the others waited for it"
    finally:
        slow.join(30)
    with c.client() as client:
        events = client.get("/api/events", params={"kind": "refused", "limit": 50}).json()
    assert any("failed authentications from 127.0.0.1" in e["message"] for e in events)
    assert sum(1 for e in events if e["data"].get("status") == 401) >= 5


# --- binding beyond loopback --------------------------------------------------------------------

def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.2") and not is_loopback("console.lab")


@pytest.mark.slow
def test_binding_beyond_loopback_needs_an_explicit_token(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "STEWART_TOKEN"}
    r = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--host", "0.0.0.0", "--port", "0",
                        "--data", str(tmp_path / "data"), "--no-viewer"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = [line for line in (r.stdout + r.stderr).splitlines() if line.strip()]
    assert len(lines) == 1 and "0.0.0.0" in lines[0] and "STEWART_TOKEN" in lines[0], lines
    assert not (tmp_path / "data" / "console.sqlite3").exists()  # nothing was started
