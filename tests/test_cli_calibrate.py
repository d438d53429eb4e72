"""`stewart-console calibrate` as a user runs it (docs/API.md): its exit statuses and reasons for
bad inputs, and a whole calibration of the ideal plant (Table 1 exactly: docs/SPEC.md section 12b's
nominal values are what it must find)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from control_core.config import load_config

CFG = load_config()


def calibrate(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", "calibrate", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_unreadable_config_or_payload_is_status_2(tmp_path):
    r = calibrate("--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "error" in r.stdout
    bad = tmp_path / "payload.json"
    bad.write_text('{"masses": "heavy"}')
    r = calibrate("--payload", str(bad), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "error" in r.stdout
    assert not (tmp_path / "o").exists()


def test_a_payload_no_excitation_passes_with_is_refused_with_status_1(tmp_path):
    heavy = tmp_path / "payload.json"
    heavy.write_text(json.dumps({"masses": [{"weight_kgf": 1500.0, "position_cm": [50.0, 0.0, -10.0]}]}))
    r = calibrate("--payload", str(heavy), "--out", str(tmp_path / "o"))
    assert r.returncode == 1 and "refused" in r.stdout and "safety check" in r.stdout
    assert not (tmp_path / "o").exists()


def test_plant_and_hardware_exclude_each_other(tmp_path):
    r = calibrate("--plant", "ideal", "--hardware", "udp://127.0.0.1:9", "--out", str(tmp_path))
    assert r.returncode == 2 and "not allowed with" in r.stderr


@pytest.mark.slow
def test_calibrating_the_ideal_plant_finds_table_1(tmp_path):
    """The ideal plant is the model with the nominal values (docs/SPEC.md 12b): c± = c_w = 25 within 5 %,
    d and u0 within 0.03 V of 0, validation fit >= 85 %."""
    r = calibrate("--plant", "ideal", "--out", str(tmp_path))
    assert r.returncode == 0, r.stdout + r.stderr
    doc = json.loads((tmp_path / "calibration.json").read_text())
    assert doc["format"] == "stewart-calibration/1" and doc["run_ids"] == ["excitation"]
    for link in doc["parameters"]["links"]:
        for name in ("c_w_push", "c_w_pull"):
            assert link[name]["value"] == pytest.approx(CFG.actuator.c_w, rel=0.05)
        assert abs(link["deadband_v"]["value"]) <= 0.03 and abs(link["null_offset_v"]["value"]) <= 0.03
    report = json.loads((tmp_path / "report.json").read_text())
    assert min(report["fit"]["fit_pct"]) >= 85.0
    assert (tmp_path / "excitation.csv").read_text().startswith("t_s,cycle,state,")
