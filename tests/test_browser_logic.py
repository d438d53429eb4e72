"""The dashboard's pure logic (web/static/js), run in Node without a browser: the halt reasons of
the loop in operator words, the sane gain range, the link-colour hysteresis, the safety report's
fixes and halt forecast, the telemetry buffer's trajectory-time axis, the phase words and the
shared formatter. Skipped where Node is not installed (the browser tests cover the same code)."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from server.api.routers.config import VOCABULARY

JS = Path(__file__).resolve().parent.parent / "web" / "static" / "js"
NODE = shutil.which("node")

pytestmark = pytest.mark.skipif(NODE is None, reason="Node.js is not installed")

CFG = {
    "links": {"min_length_cm": 74.68, "max_length_cm": 124.68, "length_tolerance_cm": 0.01, "retracted_length_cm": 74.68},
    "actuator": {"a1_cm2": 19.635, "a2_cm2": 12.584, "c_w": 25.0, "p_s_kgf_cm2": 12.0, "u_max_v": 10.0},
    "safety": {"sensor_range_margin_cm": 0.1, "speed_margin": 1.0, "cond_halt": 1000},
    "control": {"k_star": 1.8, "rate_hz": 100.0, "homing_min_s": 1.0, "homing_speed_cm_s": 3.0},
}


def _run(body: str):
    """Run an ES-module snippet that ends with `out(value)`; returns the value. The page's names
    are adopted first from the vocabulary GET /api/config gives, as the dashboard does at start."""
    imports = "\n".join(
        f'import * as {name} from "{(JS / f"{name}.js").as_uri()}";'
        for name in ("alarms", "format", "links", "report", "runctl", "states", "telemetry", "vocabulary"))
    script = (f"{imports}\nvocabulary.adoptVocabulary({json.dumps(VOCABULARY)});\nconst cfg = {json.dumps(CFG)};\n"
              f"const out = (v) => console.log(JSON.stringify(v));\n{body}\n")
    res = subprocess.run([NODE, "--input-type=module", "-e", script], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


# The loop's halt reasons (control_core/runtime/loop.py) and what an operator must read instead.
REASONS = [
    ("operator halt (websocket)", "Emergency HALT pressed", "Reset"),
    ("cond(D) = 200.0 above the halt threshold 200", "singular pose", "threshold"),
    ("link 3 load margin push -1.20 kgf <= 0", "link 3 out of force", "payload"),
    ("link 2 length 130.000 cm out of range [74.68, 124.68] cm (LVDT 11.064 V)", "Link 2 measured outside its stroke", "LVDT of link 2"),
    ("gyro R saturated (2.600 V, range ±2.5 V)", "faster than the gyro can measure", "gain"),
    ("LVDT 4 stuck at 1.2345 V for 25 cycles while driven", "Link 4 does not move", "hydraulic supply"),
    ("lost I/O frames: 4 consecutive frames missing", "I/O unit lost", "network cable"),
    ("internal error in the control cycle", "Internal error", "server log"),
]


@pytest.mark.parametrize("reason,cause,step", REASONS)
def test_halt_reasons_in_operator_words(reason, cause, step):
    got = _run(f"out(alarms.explainReason({json.dumps(reason)}));")
    assert cause in got["cause"] and step in got["next"], got
    assert "websocket" not in got["cause"]


def test_unknown_reason_is_shown_as_it_is():
    got = _run('out(alarms.explainReason("valve 3 driver overheated"));')
    assert got["cause"] == "Halted: valve 3 driver overheated" and got["next"]


def test_gain_and_tau_guards_name_the_range():
    got = _run("out([runctl.gainError(18, cfg), runctl.gainError(1.8, cfg), runctl.gainError(0.17, cfg),"
               " runctl.gainError(9, cfg), runctl.gainError(NaN, cfg), runctl.tauError(0.01, cfg), runctl.tauError(null, cfg),"
               " runctl.tauError(0.16, cfg)]);")
    assert "18 V/cm refused" in got[0] and "between 0.18 and 9 V/cm" in got[0]
    assert got[1] is None and got[3] is None
    assert "0.17 V/cm refused" in got[2] and "V/cm" in got[4]
    assert "0.020 s" in got[5] and got[6] is None and got[7] is None


def test_link_colour_hysteresis():
    got = _run("""const h = links.hysteresis;
    out([h("", {bad: false, warnEnter: false, warnStay: true}), h("warn", {bad: false, warnEnter: false, warnStay: true}),
         h("warn", {bad: false, warnEnter: false, warnStay: false}), h("", {bad: false, warnEnter: true, warnStay: true}),
         h("", {bad: true, warnEnter: false, warnStay: false}), links.loopLimits(cfg)]);""")
    assert got[:5] == ["", "warn", "", "warn", "bad"]
    limits = got[5]
    assert limits["haltTol"] == pytest.approx(0.11) and limits["stroke"] == pytest.approx(50)
    assert limits["pushCap"] == pytest.approx(235.62) and limits["pullCap"] == pytest.approx(151.008)


def test_report_fix_and_halt_forecast():
    got = _run("""const check = {duration: 0.5, cond_halt: 1000, samples: [
        {t: 0, cond: 120, lengths: [74.68, 74.68, 74.68, 74.68, 74.68, 74.68]}, {t: 1, cond: 140}, {t: 2, cond: 160}, {t: 3, cond: 150}]};
    out([report.suggestFix({kind: "speed", link: 1, value: 55.93, limit: 36.78}, check, cfg),
         report.suggestFix({kind: "load_margin", link: 4, value: -3, limit: 0}, check, cfg),
         report.haltTimeFor(check, 150, 0), report.haltTimeFor(check, 150, 2.5), report.haltTimeFor(check, 170, 0),
         report.homingDuration(check, [10, 0, 0, 0, 0, 0], cfg), report.homingDuration(check, [0, 0, 0, 0, 0, 0], cfg)]);""")
    assert "×1.52" in got[0] and "needs ≥ 0.8 s" in got[0] and "0.5 s" in got[0]
    assert "link 4" in got[1] and "payload" in got[1]
    assert got[2] == 2 and got[3] is None and got[4] is None
    assert got[5] == pytest.approx(3.14159 / 2 * 10 / 3, rel=1e-4) and got[6] == 1.0


def test_telemetry_axis_is_trajectory_time_and_a_new_run_starts_a_new_buffer():
    got = _run("""const b = new telemetry.RollingBuffer(15);
    const f = (state, t, run_id) => ({state, t, run_id, xi: [0,0,0,0,0,0], r: [1,1,1,1,1,1], u: [0,0,0,0,0,0],
        k: [0,0,0,0,0,0], f: [0,0,0,0,0,0], cond: 120, warnings: ["valve saturated on link(s) 2,5"], loop: {}});
    b.push(100.0, f("idle", 0, null)); b.push(100.5, f("idle", 0, null));
    const idle = b.x.slice();
    b.push(101.0, f("initial_test", -3.0, "r1")); b.push(101.1, f("homing", -0.9, "r1")); b.push(101.2, f("running", 0.1, "r1"));
    const run = b.x.slice(), seen = b.states.slice(), errs = b.cols.err1.slice(), sat = b.cols.warn_sat.slice();
    b.push(101.3, f("halted", 0.0, "r1"));
    const halted = b.x[b.x.length - 1];
    b.push(110.0, f("initial_test", -3.0, "r2"));
    out({idle, run, seen, errs, sat, halted, next: b.x.slice(),
         warn: telemetry.classifyWarnings(["valve saturated on link(s) 1,6", "cond(D) rising at 900/s (warning above 500/s)", "other"])});""")
    assert got["idle"] == [0, pytest.approx(0.5)]
    assert got["run"] == [-3.0, -0.9, 0.1] and got["seen"] == ["initial_test", "homing", "running"]
    assert got["errs"] == [None, 1, 1]          # no reference in the initial test
    assert got["sat"][-1] == [2, 5]
    assert got["halted"] == pytest.approx(0.2)  # counting on from the last trajectory time
    assert got["next"] == [-3.0]                # a new run: a new axis
    assert got["warn"] == {"sat": [1, 6], "cond": ["cond(D) rising at 900/s (warning above 500/s)"], "other": ["other"]}


def test_phase_words_and_formatter():
    got = _run("""out([states.phaseWords("homing", {t: -10.2}), states.phaseWords("running", {t: 2.0, duration: 6, name: "experiment1"}),
        states.phaseWords("initial_test", {t: -4.5, homingS: 2.5}), states.phaseWords("parked"), states.phaseWords("streaming"),
        states.STATE_LABELS.holding, states.RUNNABLE_STATES.has("parked"), states.DRIVEN_STATES.has("moving"),
        format.fmtNum(-0.001, 2), format.fmtNum(null, 2), format.fmtUnit(3.14159, 2, "cm"), format.fmtAge(135), format.fmtPct(-0.04)]);""")
    assert got[0] == "to the start pose, 11 s left"
    assert got[1] == "experiment1: t = 2.0 s of 6.0 s, 4 s left"
    assert got[2] == "at rest, measuring the gyro bias, 2 s left; homing next"
    assert got[3] == "at the park pose, valves closed" and got[4] == "following streamed targets"
    assert got[5] == "HOLDING" and got[6] is True and got[7] is True
    assert got[8:] == ["0.00", "—", "3.14 cm", "2 min 15 s", "0.0 %"]
