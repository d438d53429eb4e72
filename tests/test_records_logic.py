"""The run history's and the comparison's pure logic (web/static/js/history.js, compare.js), run in
Node without a browser: a payload in words, the controller with its parameter, the runs' series on
one trajectory-time axis, and the compare button following the ticks (2 to 6 runs). Skipped where
Node is not installed (tests/test_browser_records.py covers the same code in Chromium)."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

JS = Path(__file__).resolve().parent.parent / "web" / "static" / "js"
NODE = shutil.which("node")

pytestmark = pytest.mark.skipif(NODE is None, reason="Node.js is not installed")

#: A stand-in for the page's elements, enough for compare.js's button (id → {disabled, textContent, title}).
FAKE_DOCUMENT = """
const nodes = new Map();
globalThis.document = { getElementById: (id) => {
  if (!nodes.has(id)) nodes.set(id, { id, disabled: false, textContent: "", title: "" });
  return nodes.get(id);
} };
"""


def _run(body: str):
    script = (f"{FAKE_DOCUMENT}\n"
              f'const history = await import("{(JS / "history.js").as_uri()}");\n'
              f'const compare = await import("{(JS / "compare.js").as_uri()}");\n'
              f"const out = (v) => console.log(JSON.stringify(v));\n{body}\n")
    res = subprocess.run([NODE, "--input-type=module", "-e", script], capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_a_payload_in_words():
    got = _run("""out([
      history.payloadText({payload: {masses: [{weight_kgf: 150, position_cm: [52.6228, 19.1531, 0]}]}, payload_kgf: 150}),
      history.payloadText({payload: {masses: [{weight_kgf: 80, position_cm: [0, 0, 0]}, {weight_kgf: 40, position_cm: [1, 2, 3]}]}}),
      history.payloadText({payload: {masses: []}, payload_kgf: 0}),
      history.payloadText({}),
      history.payloadDetail({payload: {masses: [{weight_kgf: 150, position_cm: [52.6228, 19.1531, 0]}]}}),
      history.payloadDetail({payload: {masses: []}}),
      history.payloadDetail({payload: null}),
    ]);""")
    assert got == ["150.0 kgf (1 mass)", "120.0 kgf (2 masses)", "none (bare platform)", "—",
                   "150.0 kgf at (52.6, 19.2, 0.0) cm in {P}", "none (bare platform)", "—"]


def test_the_controller_feedforward_and_calibration_in_words():
    got = _run("""out([
      history.controllerText({controller: "constant", gain: 1.8}),
      history.controllerText({controller: "constant", gain: null}),
      history.controllerText({controller: "computed_force", tau: 0.162713, tau_source: "default"}),
      history.controllerText({controller: "computed_force", tau: 0.2, tau_source: "given"}),
      history.feedforwardText({feedforward: true}), history.feedforwardText({}),
      history.calibrationText({calibration_id: "cal-2026-12-22"}), history.calibrationText({calibration_id: null}),
    ]);""")
    assert got == ["constant, k = 1.8 V/cm", "constant, k = —", "computed force, τ = 0.1627 s (default of (49))",
                   "computed force, τ = 0.2000 s (given)", "feedforward on", "feedforward off",
                   "calibration cal-2026-12-22", "no calibration"]


def test_runs_on_one_time_axis():
    """Two runs sampled at different times: the axis is the sorted union of their times, each run
    null where it has no sample; a sample without a finite time or value has no point."""
    got = _run("""
      const a = {series: {t_s: [0, 0.5, 1.0], spread_cm: [0.1, 0.2, 0.3]}};
      const b = {series: {t_s: [0, 0.25, null, 1.0], spread_cm: [1, 2, 3, null]}};
      const empty = {series: {t_s: [], spread_cm: []}};
      out(compare.alignSeries([a, b, empty], (s) => s.spread_cm));""")
    assert got == [[0, 0.25, 0.5, 1.0], [0.1, None, 0.2, 0.3], [1, 2, None, None], [None, None, None, None]]


@pytest.mark.parametrize("ticked,enabled,text", [
    (0, False, "compare ticked"), (1, False, "compare ticked (1)"), (2, True, "compare ticked (2)"),
    (6, True, "compare ticked (6)"), (7, False, "compare ticked (7)")])
def test_the_compare_button_follows_the_ticks(ticked, enabled, text):
    got = _run(f"""
      const view = new compare.CompareView();
      view.ticked = new Set(Array.from({{length: {ticked}}}, (_, i) => "run" + i));
      view.updateButton();
      const b = document.getElementById("runs-compare");
      out({{disabled: b.disabled, text: b.textContent, title: b.title}});""")
    assert got["disabled"] is (not enabled) and got["text"] == text
    if ticked > 6:   # compare.MAX_COMPARE, as GET /api/runs/compare allows (docs/API.md)
        assert got["title"] == f"at most 6 runs at once: untick {ticked - 6}"


def test_a_run_without_a_running_phase_is_named():
    got = _run("""
      const ran = {run: {id: "a1", status: "done"}, series: {t_s: [0, 0.5]}};
      const halted = {run: {id: "b2", status: "halted"}, series: {t_s: []}};
      const interrupted = {run: {id: "c3", status: "interrupted"}, series: {t_s: []}};
      out([compare.missingNote([ran, halted]), compare.missingNote([halted, interrupted]), compare.missingNote([ran, ran])]);""")
    assert got == ["Nothing to draw for run b2 (halted): it never reached the running phase; only the records are compared.",
                   "Nothing to draw for run b2 (halted), run c3 (interrupted): they never reached the running phase; "
                   "only the records are compared.", ""]
