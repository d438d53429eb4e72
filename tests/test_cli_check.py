"""`stewart-console check FILE` through the installed console script (docs/API.md, Command line)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
UNBALANCED = EXAMPLES / "payload_unbalanced.json"

pytestmark = pytest.mark.slow   # a process of the console script per test


def console_script() -> str:
    found = shutil.which("stewart-console") or shutil.which("stewart-console", path=str(Path(sys.executable).parent))
    assert found, "the stewart-console script is not installed (pip install -e .)"
    return found


def check(*args: str | Path, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([console_script(), "check", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_experiment1_with_unbalanced_payload_passes():
    """Paper, Experiment 1 (48) with 150 kgf at P_1: exit 0 and a readable PASS summary."""
    res = check(EXAMPLES / "experiment1.json", "--payload", UNBALANCED)
    assert res.returncode == 0, res.stderr
    assert "PASS" in res.stdout and "cond(D)" in res.stdout and "74.6751" in res.stdout
    assert "payload 150 kgf" in res.stdout


def test_experiment2_csv_passes_as_json_report():
    """Paper, Experiment 2 (51) as CSV, --json: exit 0 and the docs/API.md safety report on stdout."""
    res = check(EXAMPLES / "experiment2.csv", "--payload", UNBALANCED, "--json")
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["ok"] is True and report["violations"] == []
    assert {"ok", "cond_halt", "cond_max", "t_cond_max", "samples", "violations"} <= set(report)
    assert len(report["samples"]) == 201 and len(report["samples"][0]["forces"]) == 6


def test_too_fast_trajectory_fails_with_speed_violations():
    """Closed form: 65 → 95 cm in 0.5 s asks about 56 cm/s of links that deliver 27-40 cm/s: exit 1."""
    res = check(EXAMPLES / "too_fast.json", "--payload", UNBALANCED)
    assert res.returncode == 1, res.stderr
    listed = [line.split() for line in res.stdout.splitlines() if line.startswith("  t =")]
    assert "FAIL: 6 violations" in res.stdout and [row[4] for row in listed] == ["speed"] * 6
    res = check(EXAMPLES / "too_fast.json", "--json")
    assert res.returncode == 1
    report = json.loads(res.stdout)
    assert report["ok"] is False and {v["kind"] for v in report["violations"]} == {"speed"}


def test_cond_halt_and_dt_options():
    """Property: --cond-halt below Experiment 1's cond_max (≈ 240) fails on cond; --dt sets the period."""
    res = check(EXAMPLES / "experiment1.json", "--payload", UNBALANCED, "--cond-halt", "200", "--dt", "0.05", "--json")
    assert res.returncode == 1, res.stderr
    report = json.loads(res.stdout)
    assert report["cond_halt"] == 200 and report["dt"] == 0.05 and report["checked_periods"] == 121
    assert [v["kind"] for v in report["violations"]] == ["cond"]


def test_invalid_csv_names_line_and_column(tmp_path):
    """Bad input: a malformed CSV gives exit 2 and the reason with line number and column."""
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,alpha,beta,gamma\n0,0,0,65,0,0,0\n1,0,0,abc,0,0,0\n")
    res = check(bad)
    assert res.returncode == 2
    assert "line 3" in res.stderr and "column z" in res.stderr and res.stdout == ""
    res = check(bad, "--json")
    assert res.returncode == 2
    assert json.loads(res.stdout) == {"error": json.loads(res.stdout)["error"], "index": 3, "field": "z"}


def test_invalid_json_samples_name_sample_and_field(tmp_path):
    """Bad input: t not increasing in a JSON document: exit 2 naming the sample index and t."""
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"samples": [
        {"t": 0, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 0.3, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0},
        {"t": 0.2, "x": 0, "y": 0, "z": 80, "alpha": 0, "beta": 0, "gamma": 0}]}))
    res = check(bad)
    assert res.returncode == 2 and "sample 2, field t" in res.stderr and "strictly increasing" in res.stderr


def test_unreadable_files(tmp_path):
    """Bad input: a missing trajectory, a malformed payload, an impossible config: exit 2 with the reason."""
    res = check(tmp_path / "missing.csv")
    assert res.returncode == 2 and "cannot read" in res.stderr
    payload = tmp_path / "payload.json"
    payload.write_text(json.dumps({"masses": [{"weight_kgf": -5, "position_cm": [0, 0, 0]}]}))
    res = check(EXAMPLES / "experiment1.json", "--payload", payload)
    assert res.returncode == 2 and "weight_kgf" in res.stderr
    payload.write_text("{not json")
    res = check(EXAMPLES / "experiment1.json", "--payload", payload)
    assert res.returncode == 2 and "payload" in res.stderr
    cfg = tmp_path / "platform.toml"
    cfg.write_text("[links]\nmin_length_cm = 130.0\nmax_length_cm = 124.68\n")
    res = check(EXAMPLES / "experiment1.json", "--config", cfg)
    assert res.returncode == 2 and "min_length_cm" in res.stderr


@pytest.mark.parametrize("option", [["--dt", "0"], ["--dt", "nan"], ["--cond-halt", "1"], ["--cond-halt", "x"]])
def test_bad_options_exit_2(option):
    """Bad input: a non-positive or non-finite --dt, a --cond-halt <= 1: exit 2 with the option named."""
    res = check(EXAMPLES / "experiment1.json", *option)
    assert res.returncode == 2 and option[0] in res.stderr
