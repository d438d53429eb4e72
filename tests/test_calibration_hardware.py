"""The standard excitation and the identification over the hardware path (docs/SPEC.md section
12b): a ControlLoop drives the realistic plant with hidden values (tests/support/hidden_plant.py)
through the UDP I/O-unit emulator and through the Modbus TCP emulator on loopback, both in
lockstep (one period per command), with the estimator's orientation from the gyros and from FK;
the identification (forces from the logged lengths, as the console's worker) meets the recovery
targets, and with the identified values in force Experiment 1 meets the calibration's claim. One seed
per transport here; the five-seed sweep is bench/bench_identify.py."""
from __future__ import annotations

import json

import pytest
from support.hidden_plant import excitation_log, experiment1_spreads, recovery

from control_core.calibration.excitation import standard_excitation
from control_core.calibration.identify import identify
from control_core.calibration.loads import forces_from_lengths
from control_core.config import load_config
from control_core.model.kinematics import Geometry
from control_core.model.statics import Payload

CFG = load_config()
GEOM = Geometry.from_config(CFG)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("transport, orientation, seed", [("udp", "gyro", 1), ("modbus", "fk", 2)])
def test_excitation_over_the_hardware_path_recovers_the_hidden_values(transport, orientation, seed, tmp_path):
    """The recovery targets over `transport` with the orientation from `orientation`: c⁺, c⁻, p_s
    within ±5 %, F_c within ±20 % or 3 kgf, d within ±20 % or 0.05 V, u0 within 0.03 V, each
    determined; every link's validation fit >= 85 %; the excitation never halts (excitation_log
    asserts it ends done)."""
    traj = standard_excitation(CFG, GEOM, Payload()).trajectory
    log = excitation_log(CFG, seed, traj, transport=transport, orientation=orientation)
    result = identify([forces_from_lengths(CFG, GEOM, Payload(), log)], CFG.actuator, f"cal-{transport}")
    assert min(result.fit_pct) >= 85.0, result.fit_pct
    for name, got in recovery(result.document, CFG, seed).items():
        assert got["determined"] and got["ratio"] <= 1.0, (name, got, result.notes)
    if transport != "udp":
        return
    # The calibration's claim with the identified values in force, on the same hidden plant: Experiment
    # 1's computed-force spread <= 0.5 x the nominal gain's and <= 0.2 x the constant gain's; the
    # calibrated simulator predicts the constant gain's spread within 25 % or 0.1 cm.
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(result.document.to_json()))
    s = experiment1_spreads(CFG, seed, result.document.model(CFG.actuator), path)
    assert s["calibrated"] <= 0.5 * s["nominal"] and s["calibrated"] <= 0.2 * s["constant"], s
    assert abs(s["predicted"] - s["constant"]) <= max(0.25 * s["constant"], 0.1), s
