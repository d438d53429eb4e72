"""The payload and thresholds in force survive a restart of the console (server/operation/in_force.py).

Source: the console's requirements: "after a restart the console comes back with the last
accepted payload and thresholds, validated again on load against the current config limits; an
invalid stored value is refused with a one-line log and the defaults used, journaled".
"""
from __future__ import annotations

import re

import pytest
from support import REPO

from control_core.model.statics import Payload
from server.operation import in_force
from server.persistence import StorageError, Store

PAYLOAD = {"masses": [{"weight_kgf": 150.0, "position_cm": [10.0, -5.0, 20.0]},
                      {"weight_kgf": 20.5, "position_cm": [0.0, 0.0, 0.0]}]}
THRESHOLDS = {"cond_halt": 900.0, "cond_rate_warn": 400.0}
DEFAULT_THRESHOLDS = {"cond_halt": 1000.0, "cond_rate_warn": 500.0}
ARGS = ("--plant", "ideal", "--no-viewer")


def _config(tmp_path, **replace: str) -> str:
    """A copy of the default config with `key = value` lines replaced."""
    text = (REPO / "config" / "platform.toml").read_text()
    for key, value in replace.items():
        text, n = re.subn(rf"(?m)^{key} = [0-9.]+", f"{key} = {value}", text)
        assert n == 1, key
    path = tmp_path / f"platform-{len(list(tmp_path.glob('platform-*.toml')))}.toml"
    path.write_text(text)
    return str(path)


def _events(client, kind: str) -> list[dict]:
    return client.get("/api/events", params={"kind": kind, "limit": 100}).json()


@pytest.mark.slow
def test_payload_and_thresholds_survive_a_kill_and_a_restart(start_console, tmp_path):
    data = tmp_path / "data"
    first = start_console(*ARGS, data_dir=data)
    with first.client() as c:
        assert c.put("/api/payload", json=PAYLOAD).status_code == 200
        assert c.put("/api/safety/threshold", json=THRESHOLDS).status_code == 200
        # A refused change is not stored: what comes back is the last accepted one.
        assert c.put("/api/payload", json={"masses": [{"weight_kgf": 5000.0, "position_cm": [0, 0, 0]}]}).status_code == 422
        assert c.put("/api/safety/threshold", json={"cond_halt": 1e308}).status_code == 422
        # Only the rate changes: the stored thresholds are both as in force.
        assert c.put("/api/safety/threshold", json={"cond_rate_warn": 450.0}).json() == {**THRESHOLDS,
                                                                                       "cond_rate_warn": 450.0}
    first.kill()  # SIGKILL: no shutdown code runs

    second = start_console(*ARGS, data_dir=data)
    with second.client() as c:
        assert c.get("/api/payload").json() == {**PAYLOAD, "total_weight_kgf": 170.5}
        assert c.get("/api/safety/threshold").json() == {**THRESHOLDS, "cond_rate_warn": 450.0}
        restored = [e for e in _events(c, "state") if e["message"].startswith("restored from the store")]
        assert len(restored) == 1 and "170.5 kgf" in restored[0]["message"], restored
        assert restored[0]["data"]["payload"] == PAYLOAD
        assert not [e for e in _events(c, "refused") if "not restored" in e["message"]]
        # The restored payload is the one the checks and the loop use.
        r = c.post("/api/safety/check", json={"trajectory": {"preset": "experiment1"}, "dt": 0.1})
        assert r.status_code == 200
        # Back to the bare platform: that is stored too.
        assert c.put("/api/payload", json={"masses": []}).status_code == 200
    assert second.stop() == 0

    third = start_console(*ARGS, data_dir=data)
    with third.client() as c:
        assert c.get("/api/payload").json() == {"masses": [], "total_weight_kgf": 0.0}
        assert c.get("/api/safety/threshold").json() == {**THRESHOLDS, "cond_rate_warn": 450.0}


@pytest.mark.slow
def test_stored_values_outside_the_current_limits_are_refused_and_the_defaults_used(start_console, tmp_path):
    data = tmp_path / "data"
    first = start_console(*ARGS, data_dir=data)
    with first.client() as c:
        assert c.put("/api/payload", json=PAYLOAD).status_code == 200
        assert c.put("/api/safety/threshold", json=THRESHOLDS).status_code == 200
    assert first.stop() == 0

    # The configuration changed meanwhile: a lower rated load, a higher floor under cond_halt.
    config = _config(tmp_path, rated_load_kgf="100.0", cond_halt_min="950.0")
    second = start_console(*ARGS, "--config", config, data_dir=data)
    with second.client() as c:
        assert c.get("/api/payload").json() == {"masses": [], "total_weight_kgf": 0.0}
        assert c.get("/api/safety/threshold").json() == DEFAULT_THRESHOLDS
        refused = [e for e in _events(c, "refused") if e["message"].startswith("stored ")]
        assert {e["source"] for e in refused} == {"cli"}
        by_what = {e["message"].split()[1]: e for e in refused}
        assert set(by_what) == {"payload", "thresholds"}
        assert "rated load of 100 kgf" in by_what["payload"]["message"]
        assert by_what["payload"]["data"]["stored"] == PAYLOAD
        assert "cond_halt" in by_what["thresholds"]["message"] and "950" in by_what["thresholds"]["message"]
        assert by_what["thresholds"]["data"]["stored"] == THRESHOLDS
    log = second.log()
    lines = [ln for ln in log.splitlines() if "not restored" in ln]
    assert len(lines) == 2, lines  # one line each, no traceback
    assert "Traceback" not in log
    assert "the bare platform is in force" in log and "the configured thresholds is in force" in log
    assert second.stop() == 0

    # The refused values were dropped: the next start is quiet, with the defaults.
    third = start_console(*ARGS, data_dir=data)
    with third.client() as c:
        assert c.get("/api/payload").json()["masses"] == []
        assert c.get("/api/safety/threshold").json() == DEFAULT_THRESHOLDS
    assert "not restored" not in third.log()


@pytest.mark.slow
@pytest.mark.parametrize("payload, payload_why, thresholds, thresholds_why", [
    ({"masses": [{"weight_kgf": -5.0, "position_cm": [0, 0, 0]}]}, "weight_kgf",
     {"cond_halt": "high", "cond_rate_warn": 400.0}, "cond_halt"),
    ({"masses": [{"weight_kgf": 10.0, "position_cm": [0, 0]}]}, "position_cm",
     {"cond_halt": 900.0}, "cond_rate_warn"),
    ([1, 2, 3], "dictionary", {"cond_halt": 0.5, "cond_rate_warn": 400.0}, "cond_halt"),
])
def test_a_damaged_stored_value_is_refused_at_start(start_console, tmp_path, payload, payload_why, thresholds,
                                                    thresholds_why):
    data = tmp_path / "data"
    store = Store(data)
    try:
        store.save_in_force("payload", payload)
        store.save_in_force("thresholds", thresholds)
    finally:
        store.close()
    console = start_console(*ARGS, data_dir=data)
    with console.client() as c:
        assert c.get("/api/payload").json()["masses"] == []
        assert c.get("/api/safety/threshold").json() == DEFAULT_THRESHOLDS
        refused = _events(c, "refused")
        for key, why in (("payload", payload_why), ("thresholds", thresholds_why)):
            mine = [e for e in refused if e["message"].startswith(f"stored {key} not restored")]
            assert len(mine) == 1 and why in mine[0]["message"], refused
    assert "Traceback" not in console.log()


def test_store_keeps_one_value_per_key(tmp_path):
    store = Store(tmp_path)
    try:
        assert store.load_in_force("payload") is None
        store.save_in_force("payload", PAYLOAD)
        store.save_in_force("payload", {"masses": []})
        value, updated = store.load_in_force("payload")
        assert value == {"masses": []} and updated > 0
        store.forget_in_force("payload")
        assert store.load_in_force("payload") is None
    finally:
        store.close()


class _Loop:
    def __init__(self):
        self.payload = Payload()
        self._thresholds = dict(DEFAULT_THRESHOLDS)

    def thresholds(self):
        return dict(self._thresholds)

    def set_thresholds(self, cond_halt=None, cond_rate_warn=None):
        if cond_halt is not None:
            self._thresholds["cond_halt"] = cond_halt
        if cond_rate_warn is not None:
            self._thresholds["cond_rate_warn"] = cond_rate_warn


class _FullStore:
    def save_in_force(self, key, value):
        raise StorageError("storage: cannot write the database: disk is full (free space)", 507)


class _Runtime:
    def __init__(self):
        self.loop = _Loop()
        self.store = _FullStore()

    def set_payload(self, payload):
        self.loop.payload = payload


def test_a_change_that_cannot_be_stored_is_undone():
    """A full data directory: the change is refused (StorageError → 507) and nothing changed."""
    runtime = _Runtime()
    with pytest.raises(StorageError):
        in_force.set_payload(runtime, Payload.from_document(PAYLOAD))
    assert runtime.loop.payload.weight == 0.0 and len(runtime.loop.payload.masses) == 0
    with pytest.raises(StorageError):
        in_force.set_thresholds(runtime, 900.0, None)
    assert runtime.loop.thresholds() == DEFAULT_THRESHOLDS
