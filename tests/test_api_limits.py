"""The same controller limits at every entry point, through a real console on loopback: a stream
is refused the gain or τ a run would be refused (422 naming field, value, limit and unit, nothing
changed, nothing oscillating); a mode change puts the controller back to its own validated
parameters; the on-line envelope's cond(D) limit follows the halt threshold in force.

Sources: the limits are ``[limits.controller]`` and ``motion.stream_cond_margin`` of
config/platform.toml; τ of eq. (49) (docs/SPEC.md) at the pose held; cond(D) of eq. (33)."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
import websockets.sync.client as ws_client

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.runtime.loop import default_tau_at
from control_core.model.statics import Payload, StaticsModel, static_forces
from support.modes import ensure_holding

CFG = load_config()
GEOM = Geometry.from_config(CFG)
LO, HI = CFG.gain_range
TAU_LO, TAU_HI = CFG.limits.controller.tau_min_s, CFG.limits.controller.tau_max_s
POSE = ("x", "y", "z", "alpha", "beta", "gamma")


def as_pose(values) -> dict:
    return dict(zip(POSE, (float(v) for v in values)))


def cond_of(values) -> float:
    q = np.array(values, float)
    q[3:] = np.radians(q[3:])
    return static_forces(StaticsModel.build(CFG, GEOM, Payload()), q).cond


@pytest.fixture(scope="module")
def limits_console(tmp_path_factory):
    from support.console import Console
    import secrets
    base = tmp_path_factory.mktemp("limits-console")
    c = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "realistic", "--no-viewer"],
                base / "console.log")
    yield c
    c.stop()


def frames(console, seconds: float) -> list[dict]:
    out = []
    with ws_client.connect(console.ws_url, open_timeout=10) as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out.append(json.loads(ws.recv(timeout=5)))
    return out


def motion_now(console) -> dict:
    """The motion of the latest telemetry frame (polled until one carries it)."""
    deadline = time.monotonic() + 5
    while True:
        f = frames(console, 0.3)[-1]
        if f.get("motion") is not None or time.monotonic() > deadline:
            return f
        time.sleep(0.02)




def default_tau_here(frame: dict) -> float:
    return default_tau_at(CFG, GEOM, frame["pose"]["z"], Payload())


BAD_STREAMS = [
    ({"controller": "constant", "gain": 50}, "gain", 50.0, HI, "V/cm"),
    ({"controller": "constant", "gain": 100}, "gain", 100.0, HI, "V/cm"),
    ({"controller": "constant", "gain": 1e-6}, "gain", 1e-6, LO, "V/cm"),
    ({"controller": "constant", "gain": HI * 1.0001}, "gain", HI * 1.0001, HI, "V/cm"),
    ({"controller": "computed_force", "tau": 50}, "tau", 50.0, TAU_HI, "s"),
    ({"controller": "computed_force", "tau": 0.02}, "tau", 0.02, TAU_LO, "s"),
    # A gain given with the other controller is refused too (as for a run), not ignored.
    ({"controller": "computed_force", "gain": 50}, "gain", 50.0, HI, "V/cm"),
    ({"tau": 100}, "tau", 100.0, TAU_HI, "s"),
]


def test_stream_start_refuses_what_a_run_refuses_and_nothing_moves(limits_console):
    with limits_console.client() as c:
        ensure_holding(limits_console, c)
        before = motion_now(limits_console)
        for body, field, value, limit, unit in BAD_STREAMS:
            r = c.post("/api/stream/start", json=body)
            assert r.status_code == 422, (body, r.text)
            err = r.json()["errors"][0]
            assert (err["field"], err["unit"]) == (field, unit), (body, err)
            assert err["value"] == pytest.approx(value) and err["limit"] == pytest.approx(limit), (body, err)
            assert c.get("/api/state").json()["state"] == "holding", body
            # The run endpoint refuses the same values with the same item.
            run = c.post("/api/runs", json={"trajectory_id": "none", **{"controller": "constant", **body}})
            assert run.status_code == 422 and run.json()["errors"][0]["field"] == field, run.text
        # A number too large for a double (JSON 1e400 reads as infinity) is refused, named.
        r = c.post("/api/stream/start", content=b'{"controller": "constant", "gain": 1e400}',
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "gain", r.text
        # Nothing changed and nothing oscillates: holding with the holding controller, valves quiet.
        held = frames(limits_console, 1.0)
        assert all(f["state"] == "holding" for f in held)
        assert held[-1]["motion"]["controller"] == "computed_force"
        assert held[-1]["motion"]["tau"] == pytest.approx(before["motion"]["tau"])
        u_peak = max(max(abs(v) for v in f["u"]) for f in held)
        xi = np.array([f["xi"] for f in held])
        assert u_peak < 1.0, u_peak
        # Peak to peak within a few ADC counts of the realistic plant's LVDTs (0.024 cm each); the
        # unstable loop a gain of 50 V/cm gave swung the links by 1.4-1.7 cm.
        assert float(np.max(xi.max(axis=0) - xi.min(axis=0))) < 0.15
        # The limits themselves are accepted: the largest constant gain holds without a target.
        r = c.post("/api/stream/start", json={"controller": "constant", "gain": HI})
        assert r.status_code == 200, r.text
        streamed = frames(limits_console, 1.5)
        while streamed and streamed[0]["state"] == "holding":   # frames built before the start
            streamed.pop(0)
        assert len(streamed) > 20 and all(f["state"] == "streaming" for f in streamed), streamed[-1]["halt_reason"]
        assert streamed[-1]["motion"]["gain"] == pytest.approx(HI)
        xi = np.array([f["xi"] for f in streamed[20:]])
        assert float(np.max(xi.max(axis=0) - xi.min(axis=0))) < 0.2
        assert c.post("/api/stream/stop").status_code == 200


def test_a_mode_change_resets_the_controller(limits_console):
    with limits_console.client() as c:
        ensure_holding(limits_console, c)
        f = motion_now(limits_console)
        tau0 = default_tau_here(f)
        assert f["motion"]["tau"] == pytest.approx(tau0, rel=0.02)
        # A constant-gain stream, stopped: the hold is computed-force again, with τ of (49).
        assert c.post("/api/stream/start", json={"controller": "constant", "gain": HI}).status_code == 200
        assert c.post("/api/stream/stop").json()["state"] == "holding"
        m = motion_now(limits_console)["motion"]
        assert (m["kind"], m["controller"], m["gain"]) == ("hold", "computed_force", None)
        assert m["tau"] == pytest.approx(tau0, rel=0.02)
        # A stream with τ = 1.5 s, stopped; the next stream without τ does not reuse 1.5 s.
        assert c.post("/api/stream/start", json={"tau": 1.5}).status_code == 200
        assert motion_now(limits_console)["motion"]["tau"] == pytest.approx(1.5)
        assert c.post("/api/stream/stop").status_code == 200
        assert motion_now(limits_console)["motion"]["tau"] == pytest.approx(tau0, rel=0.02)
        assert c.post("/api/stream/start", json={}).status_code == 200
        m = motion_now(limits_console)["motion"]
        assert (m["controller"], m["tau"]) == ("computed_force", pytest.approx(tau0, rel=0.02))
        assert c.post("/api/stream/stop").status_code == 200
        # A move after a stream: the move's own controller.
        assert c.post("/api/stream/start", json={"tau": 1.5}).status_code == 200
        assert c.post("/api/stream/stop").status_code == 200
        r = c.post("/api/move", json={"pose": as_pose([0, 0, 95, 0, 0, 0])})
        assert r.status_code == 200, r.text
        m = motion_now(limits_console)["motion"]
        assert m["controller"] == "computed_force" and m["tau"] != pytest.approx(1.5)
        assert TAU_LO <= m["tau"] <= TAU_HI
        limits_console.wait_state(("holding",), 30)


def test_the_envelope_follows_the_halt_threshold(limits_console):
    """Lowering cond_halt lowers the envelope's cond(D) limit a margin below it: a streamed
    target above the new limit is not followed (counted as limited) rather than accepted and
    halted on mid-motion."""
    neutral = list(CFG.motion.neutral_pose)
    target = neutral[:5] + [15.0]
    assert cond_of(neutral) < 200 < cond_of(target) < CFG.motion.stream_cond_limit
    with limits_console.client() as c:
        ensure_holding(limits_console, c)
        try:
            r = c.put("/api/safety/threshold", json={"cond_halt": 200})
            assert r.status_code == 200, r.text
            assert c.post("/api/stream/start", json={}).status_code == 200
            with ws_client.connect(limits_console.url.replace("http", "ws") + "/ws/stream", open_timeout=10) as ws:
                ws.send(json.dumps({"token": limits_console.token}))
                for values in (target, neutral[:5] + [10.0]):
                    ws.send(json.dumps({"pose": as_pose(values)}))
                    reply = json.loads(ws.recv(timeout=5))
                    assert reply["followed"] is False and "cond(D)" in reply["reason"], reply
                    limit = (1 - CFG.motion.stream_cond_margin) * 200
                    assert f"{limit:g}" in reply["reason"], reply
            tail = frames(limits_console, 0.5)
            assert all(f["state"] == "streaming" for f in tail), tail[-1]["halt_reason"]
            assert tail[-1]["motion"]["stream"]["limited"] >= 2
            assert c.post("/api/stream/stop").status_code == 200
        finally:
            assert c.put("/api/safety/threshold", json={"cond_halt": CFG.safety.cond_halt}).status_code == 200


def test_a_mode_whose_own_tau_is_outside_the_limits_is_refused_over_http(start_console, tmp_path):
    """A configuration whose τ range excludes τ of (49) at the neutral pose (0.16 s): engage,
    park and a move are refused with 422 naming tau, its value, the limit and the unit, and the
    console stays idle."""
    import re as _re
    from support.console import lenient_stall_config
    path = lenient_stall_config(tmp_path)
    text, n = _re.subn(r"(?m)^tau_min_s = [0-9.]+", "tau_min_s = 0.5", path.read_text())
    assert n == 1
    path.write_text(text)
    console = start_console("--plant", "ideal", "--no-viewer", "--config", str(path))
    with console.client() as c:
        for method, body in (("/api/engage", None), ("/api/park", None),
                             ("/api/move", {"pose": as_pose(CFG.motion.neutral_pose)})):
            r = c.post(method, json=body)
            assert r.status_code == 422, (method, r.text)
            err = r.json()["errors"][0]
            assert (err["field"], err["unit"], err["limit"]) == ("tau", "s", 0.5), (method, err)
            assert 0.1 < err["value"] < 0.5
            assert c.get("/api/state").json()["state"] == "idle"
