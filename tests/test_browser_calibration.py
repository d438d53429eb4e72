"""The calibration panel in a real browser (Chromium, 1366x768) on a real console (docs/API.md
"Dashboard: the calibration panel") whose realistic plant has hidden per-link values
(tests/support/hidden_plant.py): the operator starts the standard excitation, sees it exciting,
a second start is refused with the reason, and when done the parameter table (six links,
intervals, fit %), the six measured-vs-predicted link speed plots and Experiment 1's spreads
before and after are there. The same calibration, read over HTTP, meets the recovery targets
against the hidden values."""
from __future__ import annotations

import httpx
import pytest
from support.console import Console
from support.dashboard import TOKEN, Page
from support.hidden_plant import hidden_config_file, recovery, wait_calibration

from control_core.calibration.document import FORMAT, CalibrationDocument
from control_core.config import load_config

CFG = load_config()
SEED = 3


@pytest.fixture
def console(tmp_path):
    config = hidden_config_file(tmp_path / "hidden.toml", CFG, SEED)
    console = Console(tmp_path / "data", TOKEN, ["--plant", "realistic", "--config", str(config), "--no-viewer",
                                                  "--speed", "4"], tmp_path / "console.log")
    yield console
    console.stop()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_start_excitation_follow_it_and_read_the_result(browser, console):
    http = httpx.Client(base_url=console.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
    page = Page(browser, console.url, TOKEN)
    try:
        p = page.page
        p.set_viewport_size({"width": 1366, "height": 768})
        p.set_default_timeout(60000)
        p.wait_for_selector("[data-testid=token-state].rw")
        p.click("[data-testid=cal-start]")
        p.wait_for_function("() => document.querySelector('[data-testid=cal-status]').dataset.status === 'exciting'",
                            timeout=60000)
        assert "standard excitation" in p.text_content("[data-testid=cal-msg]")
        assert "scale 1" in p.text_content("[data-testid=cal-status]")
        p.click("[data-testid=cal-start]")            # clumsy: a second start while the first runs
        p.wait_for_function("() => document.querySelector('[data-testid=cal-msg]').textContent.includes('409')",
                            timeout=60000)
        assert "a run can start only when" in p.text_content("[data-testid=cal-msg]")
        cal_id = http.get("/api/calibrations").json()[0]["id"]
        assert wait_calibration(http, cal_id, ("identifying", "done", "refused", "failed"), timeout=540)["status"] == "identifying"
        p.wait_for_function("() => ['done', 'refused', 'failed'].includes("
                            "document.querySelector('[data-testid=cal-status]').dataset.status)", timeout=540000)
        assert p.get_attribute("[data-testid=cal-status]", "data-status") == "done", p.text_content("[data-testid=cal-status]")
        rows = p.locator("[data-testid=cal-params] tbody tr")
        assert rows.count() == 9                      # six per-link values, p_s, T_v, fit %
        push = p.locator("[data-testid=cal-params] tr[data-param=c_w_push] td")
        assert push.count() == 6 and "[" in push.first.text_content()
        fit = [float(t) for t in p.locator("[data-testid=cal-params] tr[data-param=fit_pct] td").all_text_contents()]
        assert len(fit) == 6 and min(fit) >= 85.0
        assert p.locator("[data-testid=cal-plots] .cal-plot canvas").count() >= 6
        # Experiment 1 before and after on the calibrated simulator: three spreads (cm); the
        # computed-force gain, nominal or calibrated, beats the constant one (paper, 11)
        spreads = {run: p.text_content(f"[data-testid=cal-spreads] td[data-run={run}]")
                   for run in ("constant", "nominal", "calibrated")}
        values = {run: float(text) for run, text in spreads.items()}
        assert all(v >= 0 for v in values.values()), spreads
        assert values["calibrated"] < values["constant"] and values["nominal"] < values["constant"], spreads
        p.evaluate("document.querySelector('[data-testid=cal-plots]').scrollIntoView()")
        page.screenshot("calibration", full_page=False)
        # Over HTTP: c⁺, c⁻ and p_s within ±5 %, F_c within ±20 % or 3 kgf, d within ±20 % or
        # 0.05 V, u0 within 0.03 V, each determined (the recovery targets); the excitation never halted.
        record = wait_calibration(http, cal_id, ("done",), timeout=10)
        assert http.get(f"/api/runs/{record['run_ids'][0]}").json()["status"] == "done"
        doc = CalibrationDocument.from_json({"format": FORMAT, "id": record["id"], "parameters": record["parameters"]},
                                            CFG.actuator)
        for name, got in recovery(doc, CFG, SEED).items():
            assert got["determined"] and got["ratio"] <= 1.0, (name, got, record["fit"]["undetermined"])
        assert min(record["fit"]["fit_pct"]) >= 85.0, record["fit"]
        assert len(record["series"]["measured"]) == len(record["series"]["t"]) > 100
    finally:
        http.close()
        page.close()
