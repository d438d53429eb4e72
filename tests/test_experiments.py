"""The paper's experiments reproduced in the simulator (the published figures, docs/SPEC.md sections 10 and 11).

Sources: paper section V, Experiment 1 (eq. (48), Fig. 7: spread 2.393 cm constant vs 0.952 cm
computed-force on hardware) and Experiment 2 (eq. (51): smaller x and β errors with the
computed-force gain); docs/SPEC.md section 10 (the ideal system (47)).
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from control_core.config import load_config
from control_core.paper_experiments import run_experiment

CFG = load_config()

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def exp1_ideal():
    return run_experiment(CFG, 1, plant="ideal").report


@pytest.fixture(scope="module")
def exp1_realistic():
    return run_experiment(CFG, 1, plant="realistic").report


def test_ideal_plant_computed_force_is_the_ideal_first_order_system(exp1_ideal):
    """docs/SPEC.md section 10: with the model (43)/(44), (46) makes every link follow (47) exactly
    (sampled at the control period) whatever its load; the links are decoupled."""
    cf = exp1_ideal["controllers"]["computed_force"]
    assert cf["status"] == "done"
    assert cf["ideal_deviation_max_cm"] < 1e-3
    assert cf["spread_max_cm"] < 0.01


def test_ideal_plant_constant_gain_shows_the_coupling(exp1_ideal):
    """Paper Fig. 7: with one constant gain the unbalanced load makes links respond differently:
    a spread of a few mm on the paper's model (its hardware, with friction, showed 2.4 cm)."""
    c = exp1_ideal["controllers"]["constant"]
    assert 0.1 < c["spread_max_cm"] < 2.0
    assert c["ideal_deviation_max_cm"] > 0.05
    assert c["largest_compression_link"] == 6  # paper: link 6, not link 1, carries the largest force


def test_realistic_plant_computed_force_spread_at_most_40_percent(exp1_realistic):
    """The realistic plant against paper Experiment 1 (0.952 / 2.393 = 40 % on hardware)."""
    c = exp1_realistic["controllers"]["constant"]["spread_max_cm"]
    f = exp1_realistic["controllers"]["computed_force"]["spread_max_cm"]
    assert f <= 0.4 * c, (f, c)
    assert exp1_realistic["spread_ratio_computed_over_constant"] == pytest.approx(f / c)


def test_realistic_links_slower_than_ideal(exp1_realistic, exp1_ideal):
    """Paper: all links respond slower than the ideal system (neglected friction)."""
    real = exp1_realistic["controllers"]["computed_force"]["max_abs_link_error_cm"]
    ideal = exp1_ideal["controllers"]["computed_force"]["max_abs_link_error_cm"]
    assert real > ideal


def test_static_and_dynamic_forces_nearly_equal_along_experiment1(exp1_ideal):
    """Paper section V: static and dynamic link forces differ by at most 1e-5 % along
    Experiment 1 (inverse dynamics of the rigid bodies along the command, away from its kinks)."""
    assert exp1_ideal["static_dynamic_force_diff_commanded_pct"] < 1e-5


def test_experiment2_smaller_x_and_beta_errors_with_computed_force():
    """Paper Experiment 2 (eq. (51)): smaller maximal |x| and |β| tracking errors with (46);
    static vs dynamic force difference of the order of the paper's 0.1 %."""
    rep = run_experiment(CFG, 2, plant="realistic").report
    assert 0.01 < rep["static_dynamic_force_diff_commanded_pct"] < 0.5
    c, f = rep["controllers"]["constant"], rep["controllers"]["computed_force"]
    assert rep["tau_s"] == pytest.approx(0.1621, abs=1e-4)
    assert f["max_abs_error"]["x"] < c["max_abs_error"]["x"]
    assert f["max_abs_error"]["beta"] < c["max_abs_error"]["beta"]


def test_experiment_command_writes_report_logs_and_figures(tmp_path):
    """docs/API.md: `stewart-console experiment 1` writes report.json (spread_max_cm, max_abs_error,
    static_dynamic_force_diff_max_pct per controller), both logs and PNG figures."""
    out = tmp_path / "exp"
    proc = subprocess.run([sys.executable, "-m", "server.cli", "experiment", "1", "--plant", "ideal",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads((out / "report.json").read_text())
    for ctrl in ("constant", "computed_force"):
        m = rep["controllers"][ctrl]
        assert set(m["max_abs_error"]) == {"x", "y", "z", "alpha", "beta", "gamma"}
        assert m["static_dynamic_force_diff_max_pct"] == 0.0  # ideal plant: the forces are static
        header = (out / f"log_{ctrl}.csv").read_text().splitlines()[0]
        assert header.startswith("t_s,cycle,state,r1_cm,")   # units in the column names
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 3
    for p in out.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
