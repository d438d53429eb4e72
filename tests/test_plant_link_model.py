"""The realistic plant with the link model of docs/SPEC.md section 12b as ``[plant]`` values per
link (one number or six), the hidden plants of the tests, and the calibrated simulator's URL.

Sources: docs/SPEC.md section 12b (the model: deadband u_db = sign(u − u0)·max(|u − u0| − d, 0),
the push/pull speed laws with friction and one supply pressure); section 12 (the realistic
plant's defaults, kept: the paper's numbers are untouched); docs/API.md (driver URLs).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from control_core.calibration.use import CalibrationFileError
from control_core.config import ConfigError, config_from_dict, load_config
from control_core.hardware.registry import DriverUrlError, build_driver, parse_driver_url, simulator_url
from control_core.hardware.sim.plant import make_plant
from control_core.hardware.sim.plant_realistic import configured_link_model
from control_core.model.kinematics import Geometry
from control_core.model.link_model import LinkModel
from control_core.model.statics import unbalanced_payload
from support.hidden_plant import (COULOMB_KGF, DEADBAND_V, NULL_OFFSET_V, SUPPLY_KGF_CM2, VALVE_SPREAD,
                                  hidden_config, hidden_config_file, hidden_model, hidden_values, true_document)

CFG = load_config()
ACT = CFG.actuator
GEOM = Geometry.from_config(CFG)
UNBALANCED = unbalanced_payload(GEOM)
Z80 = np.array([0.0, 0.0, 80.0, 0.0, 0.0, 0.0])
DT = 0.01


def plant_cfg(**plant):
    data = CFG.model_dump()
    data["plant"] = {**data["plant"], **plant}
    return config_from_dict(data)


def test_defaults_keep_the_plant_as_it_was():
    """Nothing new in force by default: no deadband or offset, push = pull = c_w with the spread,
    Table 1's supply pressure."""
    p = make_plant("realistic", CFG, UNBALANCED, Z80, seed=5)
    m = p.model
    assert not m.deadband_v.any() and not m.null_offset_v.any()
    np.testing.assert_array_equal(m.c_push, m.c_pull)
    assert m.p_s == ACT.p_s_kgf_cm2
    spread = CFG.plant.spread_pct / 100
    assert np.all(np.abs(m.c_push / ACT.c_w - 1) <= spread)
    assert np.all(np.abs(m.coulomb_kgf / CFG.plant.coulomb_friction_kgf - 1) <= spread)


def test_one_number_or_six_per_link():
    six = [0.2, 0.25, 0.3, 0.35, 0.4, 0.45]
    cfg = plant_cfg(deadband_v=six, null_offset_v=0.05, c_w_pull=20.0, p_s_kgf_cm2=11.0, spread_pct=0.0)
    m = configured_link_model(cfg)
    np.testing.assert_array_equal(m.deadband_v, six)
    np.testing.assert_array_equal(m.null_offset_v, np.full(6, 0.05))
    np.testing.assert_array_equal(m.c_pull, np.full(6, 20.0))
    np.testing.assert_array_equal(m.c_push, np.full(6, ACT.c_w))
    assert m.p_s == 11.0


def test_the_spread_stays_seeded_and_multiplies_the_configured_values():
    cfg = plant_cfg(c_w_push=[20.0, 21, 22, 23, 24, 25], coulomb_friction_kgf=20.0)
    a = make_plant("realistic", cfg, UNBALANCED, Z80, seed=9).model
    b = make_plant("realistic", cfg, UNBALANCED, Z80, seed=9).model
    c = make_plant("realistic", cfg, UNBALANCED, Z80, seed=10).model
    np.testing.assert_array_equal(a.c_push, b.c_push)
    assert not np.array_equal(a.c_push, c.c_push)
    ratio = a.c_push / np.array([20.0, 21, 22, 23, 24, 25])
    assert np.all(np.abs(ratio - 1) <= cfg.plant.spread_pct / 100)
    np.testing.assert_allclose(a.c_pull / ACT.c_w, ratio)     # the same factor on push and pull


def test_deadband_and_offset_hold_a_link_still_below_the_band():
    """u_db = 0 for |u − u0| <= d: a command inside the band moves nothing, one outside moves."""
    cfg = plant_cfg(deadband_v=0.4, null_offset_v=0.1, spread_pct=0.0, valve_lag_s=0.0)
    p = make_plant("realistic", cfg, UNBALANCED, Z80, seed=1)
    xi0 = p.xi.copy()
    for _ in range(20):
        p.step(np.array([0.45, -0.25, 0.3, 0.0, 0.49, -0.29]), DT)   # all inside [u0 − d, u0 + d]
    np.testing.assert_allclose(p.xi, xi0, atol=1e-9)
    for _ in range(20):
        p.step(np.array([1.5, -1.5, 1.5, -1.5, 1.5, -1.5]), DT)
    moved = p.xi - xi0
    assert np.all(moved[::2] > 0.05) and np.all(moved[1::2] < -0.05)


def test_push_and_pull_constants_set_each_directions_speed():
    """Section 12b's speed law: with no friction or lag, the speed ratio of two plants that differ
    only in c⁻ is the ratio of their c⁻ when retracting, 1 when extending."""
    base = dict(spread_pct=0.0, coulomb_friction_kgf=0.0, viscous_friction_kgf_s_cm=0.0, valve_lag_s=0.0)
    a = make_plant("realistic", plant_cfg(c_w_pull=25.0, **base), UNBALANCED, Z80, seed=1)
    b = make_plant("realistic", plant_cfg(c_w_pull=20.0, **base), UNBALANCED, Z80, seed=1)
    u = np.array([-2.0, 2.0, -2.0, 2.0, -2.0, 2.0])
    xa, xb = a.xi.copy(), b.xi.copy()
    a.step(u, DT)
    b.step(u, DT)
    da, db = a.xi - xa, b.xi - xb
    np.testing.assert_allclose(db[::2] / da[::2], 20.0 / 25.0, rtol=2e-3)
    np.testing.assert_allclose(db[1::2] / da[1::2], 1.0, rtol=2e-3)


def test_the_supply_pressure_sets_the_load_margins():
    p = make_plant("realistic", plant_cfg(p_s_kgf_cm2=10.5), UNBALANCED, Z80, seed=1)
    push, pull = p.load_margins
    f = p.dynamic_forces
    np.testing.assert_allclose(push, 10.5 * ACT.a1_cm2 + f)
    np.testing.assert_allclose(pull, 10.5 * ACT.a2_cm2 - f)


@pytest.mark.parametrize("plant,needle", [
    ({"deadband_v": [0.1] * 5}, "array of six"),
    ({"deadband_v": -0.1}, "plant.deadband_v = -0.1 V"),
    ({"c_w_push": [25, 25, 0, 25, 25, 25]}, "plant.c_w_push (link 3) = 0"),
    ({"coulomb_friction_kgf": [1, 2, 3, 4, 5, math.nan]}, "finite number (got nan)"),
    ({"null_offset_v": math.inf}, "plant.null_offset_v"),
    ({"deadband_v": [0.1, 0.1, 10.0, 0.1, 0.1, 0.1]}, "plant.deadband_v (link 3) = 10 V"),
    ({"p_s_kgf_cm2": 0.0}, "p_s_kgf_cm2"),
    ({"deadband_v": "wide"}, "deadband_v"),
])
def test_bad_plant_values_are_refused_with_key_link_and_unit(plant, needle):
    with pytest.raises((ConfigError, ValueError)) as exc:
        plant_cfg(**plant)
    assert needle in str(exc.value)


# -- the hidden plants --------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(1, 9))
def test_hidden_values_are_in_a_real_platforms_ranges(seed):
    v = hidden_values(CFG, seed)
    for key in ("c_w_push", "c_w_pull"):
        assert np.all(np.abs(np.array(v[key]) / ACT.c_w - 1) <= VALVE_SPREAD)
    assert COULOMB_KGF[0] <= min(v["coulomb_friction_kgf"]) and max(v["coulomb_friction_kgf"]) <= COULOMB_KGF[1]
    assert DEADBAND_V[0] <= min(v["deadband_v"]) and max(v["deadband_v"]) <= DEADBAND_V[1]
    assert max(abs(x) for x in v["null_offset_v"]) <= NULL_OFFSET_V
    assert SUPPLY_KGF_CM2[0] <= v["p_s_kgf_cm2"] <= SUPPLY_KGF_CM2[1]
    assert hidden_values(CFG, seed) == v and hidden_values(CFG, seed + 1) != v


def test_the_hidden_plant_is_the_same_three_ways(tmp_path):
    """As a model, as [plant] in a configuration, as a configuration file (the emulators'
    --config): the plants built from each move identically."""
    seed = 3
    from_file = load_config(hidden_config_file(tmp_path / "h.toml", CFG, seed))
    plants = [make_plant("realistic", CFG, UNBALANCED, Z80, seed=seed, link_model=hidden_model(CFG, seed)),
              make_plant("realistic", hidden_config(CFG, seed), UNBALANCED, Z80, seed=seed),
              make_plant("realistic", from_file, UNBALANCED, Z80, seed=seed)]
    u = np.array([1.0, -1.0, 2.0, -2.0, 0.6, -0.6])
    for _ in range(30):
        for p in plants:
            p.step(u, DT)
    for p in plants[1:]:
        np.testing.assert_allclose(p.xi, plants[0].xi, atol=1e-9)
        np.testing.assert_allclose(p.model.c_pull, plants[0].model.c_pull)


def test_a_true_document_describes_the_hidden_model():
    from control_core.calibration.document import CalibrationDocument
    doc = CalibrationDocument.from_json(true_document(CFG, 4), ACT)
    got, want = doc.model(ACT).values(), hidden_model(CFG, 4).values()
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-12)


# -- the calibrated simulator ----------------------------------------------------------------------

def test_calibrated_simulator_url_builds_the_documents_plant(tmp_path):
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(true_document(CFG, 2)))
    url = simulator_url("calibrated", 7, str(path))
    assert parse_driver_url(url).params == {"file": str(path), "seed": 7}
    driver = build_driver(url, CFG, payload=UNBALANCED, initial_pose=Z80)
    assert driver.plant.seed == 7
    want = hidden_model(CFG, 2)
    np.testing.assert_allclose(driver.plant.model.c_pull, want.c_pull, rtol=1e-12)
    np.testing.assert_allclose(driver.plant.model.deadband_v, want.deadband_v, rtol=1e-12)
    assert driver.plant.model.p_s == pytest.approx(want.p_s)


@pytest.mark.parametrize("url,needle", [
    ("sim:calibrated", "needs file=FILE"),
    ("sim:calibrated?file=", "file= must name"),
    ("sim:calibrated?file=x.json&seed=-1", "seed"),
    ("sim:calibrated?file=x.json&gain=2", "gain"),
    ("sim://calibrated?file=x.json", "no //"),
])
def test_bad_calibrated_urls_say_what_is_wrong(url, needle):
    with pytest.raises(DriverUrlError) as exc:
        parse_driver_url(url)
    assert needle in str(exc.value)


def test_simulator_url_of_the_calibrated_plant_needs_its_file():
    with pytest.raises(DriverUrlError, match="--calibration FILE"):
        simulator_url("calibrated", 1)


@pytest.mark.parametrize("content,needle", [
    (None, "not found"),
    ("{", "not valid JSON"),
    (json.dumps({"format": "stewart-calibration/1", "id": "x"}), "parameters"),
])
def test_a_bad_calibration_file_names_the_file_and_the_field(tmp_path, content, needle):
    path = tmp_path / "cal.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationFileError) as exc:
        build_driver(f"sim:calibrated?file={path}", CFG)
    assert str(path) in str(exc.value) and needle in str(exc.value)


def test_a_link_model_of_other_areas_is_refused():
    other = LinkModel.from_values(ACT, {})
    from dataclasses import replace
    wrong = replace(other, a1_cm2=ACT.a1_cm2 * 2)
    with pytest.raises(ValueError, match="areas"):
        make_plant("realistic", CFG, UNBALANCED, Z80, link_model=wrong)
    with pytest.raises(ValueError, match="ideal plant"):
        make_plant("ideal", CFG, UNBALANCED, Z80, link_model=other)
