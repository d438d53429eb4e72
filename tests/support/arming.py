"""The arm step a console on live hardware asks before each motion command (docs/API.md, Arming
on live hardware): `arm(client)` takes control for the client's user and arms, where the console
needs it (on the simulator it does nothing)."""
from __future__ import annotations


def arm(c) -> None:
    """Take control and arm for one motion command when the console requires an arm."""
    if not c.get("/api/control").json().get("arm_required"):
        return
    r = c.post("/api/control/take")
    assert r.status_code == 200, r.text
    r = c.post("/api/control/arm")
    assert r.status_code == 200, r.text
