"""`--calibration FILE` on the command line: `experiment --plant calibrated`, `check`, and a bad
file (docs/API.md, Command line and "Calibrations").

Sources: docs/API.md (the options and exit statuses); docs/SPEC.md section 12b (the calibrated
gain's τ and the checks' margins with friction)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import unbalanced_payload
from control_core.planning.trajectory import preset
from control_core.runtime.loop import default_tau
from support.hidden_plant import hidden_model, true_document

ROOT = Path(__file__).resolve().parent.parent
CFG = load_config(None)
pytestmark = pytest.mark.slow   # a process of the console per test


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_experiment_on_the_calibrated_plant_with_its_calibration(tmp_path):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(true_document(CFG, 3, "cal-three")))
    out = tmp_path / "exp"
    proc = cli("experiment", "1", "--plant", "calibrated", "--calibration", str(path), "--out", str(out),
               "--no-figures")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "calibration cal-three in force" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["calibration"] == "cal-three" and report["plant"] == "calibrated"
    geom = Geometry.from_config(CFG)
    assert report["tau_s"] == pytest.approx(default_tau(CFG, geom, preset("experiment1"), unbalanced_payload(geom),
                                                        hidden_model(CFG, 3)))
    nominal = cli("experiment", "1", "--plant", "calibrated", "--calibration", str(path), "--nominal-gain",
                  "--out", str(tmp_path / "nom"), "--no-figures")
    assert nominal.returncode == 0, nominal.stderr
    rep = json.loads((tmp_path / "nom" / "report.json").read_text())
    assert rep["calibration"] is None and rep["tau_s"] == pytest.approx(0.1629, rel=1e-3)  # (49): the paper's 0.1629 s
    assert (report["controllers"]["computed_force"]["spread_max_cm"]
            < rep["controllers"]["computed_force"]["spread_max_cm"])


@pytest.mark.parametrize("content,needle", [(None, "not found"), ("[]", "JSON object"),
                                            ('{"format": "stewart-calibration/1", "id": "x"}', "parameters")])
def test_a_bad_calibration_file_exits_2_naming_it(tmp_path, content, needle):
    path = tmp_path / "cal.json"
    if content is not None:
        path.write_text(content)
    for args in (("experiment", "1", "--plant", "calibrated", "--calibration", str(path), "--out", str(tmp_path)),
                 ("check", "--calibration", str(path), str(ROOT / "examples" / "experiment1.json"))):
        proc = cli(*args)
        assert proc.returncode == 2, (args, proc.stdout, proc.stderr)
        text = proc.stdout + proc.stderr
        assert str(path) in text and needle in text


def test_calibrated_plant_without_a_file_exits_2(tmp_path):
    proc = cli("experiment", "1", "--plant", "calibrated", "--out", str(tmp_path))
    assert proc.returncode == 2 and "--calibration FILE" in proc.stdout


def test_check_with_a_calibration_reports_the_margins_with_friction(tmp_path):
    path = tmp_path / "cal.json"
    doc = true_document(CFG, 5)
    path.write_text(json.dumps(doc))
    traj = str(ROOT / "examples" / "experiment1.json")
    nominal = json.loads(cli("check", "--json", traj).stdout)
    proc = cli("check", "--json", "--calibration", str(path), traj)
    assert proc.returncode == 0, proc.stderr
    calibrated = json.loads(proc.stdout)
    m = hidden_model(CFG, 5)
    link = calibrated["summary"]["push_margin_min_link"]
    # Experiment 1 on the bare platform: every link carries the same load (it is symmetric), so the
    # smallest push margin is the nominal one less the supply and friction of its link
    want = (nominal["summary"]["push_margin_min_kgf"] - (CFG.actuator.p_s_kgf_cm2 - m.p_s) * CFG.actuator.a1_cm2
            - m.coulomb_kgf[link - 1])
    assert calibrated["summary"]["push_margin_min_kgf"] == pytest.approx(want, abs=1e-6)
