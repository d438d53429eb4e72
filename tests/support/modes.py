"""The operating modes over HTTP: bring a console to holding, whatever an earlier test left."""
from __future__ import annotations


def ensure_holding(console, c, timeout: float = 60.0) -> None:
    """`console` holding (a stream stopped, a halt reset, else engaged), within `timeout` s; `c` is
    an authorized httpx.Client on it."""
    state = c.get("/api/state").json()["state"]
    if state == "streaming":
        assert c.post("/api/stream/stop").status_code == 200
    if state == "halted":
        assert c.post("/api/halt/reset").status_code == 200
    if c.get("/api/state").json()["state"] != "holding":
        r = c.post("/api/engage")
        assert r.status_code == 200, r.text
    console.wait_state(("holding",), timeout)
