"""The link model a calibration identifies (docs/SPEC.md section 12b) and its document.

Sources: the nominal model is (43)/(44) exactly (section 12b "Nominal values"); the friction
speed is the stable root of the quadratic given there; the inverse deadband undoes the deadband;
the closed-form identification identity (ξ̇/v)² linear in f holds without viscous friction.
"""
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from control_core.calibration.document import CalibrationDocument, DocumentError, FORMAT
from control_core.config import load_config
from control_core.model.hydraulics import link_velocity
from control_core.model.link_model import LinkModel

ACT = load_config().actuator
F = np.array([-57.4, -60.0, -50.0, -40.0, -70.0, -55.0])
TRUE = {"c_w_push": [24.0, 25.5, 26.0, 27.0, 23.0, 22.5], "c_w_pull": [21.5, 28.0, 25.0, 24.0, 26.0, 27.5],
        "coulomb_friction_kgf": [10, 15, 20, 25, 30, 12], "viscous_friction_kgf_s_cm": 0.5,
        "deadband_v": [0.2, 0.3, 0.4, 0.5, 0.25, 0.35], "null_offset_v": [0.1, -0.1, 0.05, 0.0, -0.05, 0.08],
        "p_s_kgf_cm2": 11.0, "valve_lag_s": 0.01}


def test_the_nominal_model_is_43_44_exactly():
    m = LinkModel.nominal(ACT)
    u = np.array([1.0, -2.0, 3.0, -4.0, 5.0, 0.0])
    np.testing.assert_allclose(m.speed(u, F)[0], link_velocity(u, F, ACT), rtol=1e-14, atol=0)
    assert m.is_nominal_form


def test_the_friction_speed_solves_the_quadratic_of_12b():
    m = LinkModel.from_values(ACT, TRUE)
    v = np.array([2.0, -3.0, 4.0, -5.0, 6.0, -7.0])
    xd, radicand = m.speed(v, F)
    c = np.where(v >= 0, m.c_push, m.c_pull)
    g = c * np.abs(v) / m.area_factor
    # |ξ̇|²/g² + b|ξ̇| = M − F_c with M − F_c the radicand.
    np.testing.assert_allclose(xd ** 2 / g ** 2 + m.viscous_kgf_s_cm * np.abs(xd), radicand, rtol=1e-12)
    assert np.all(np.sign(xd) == np.sign(v))


def test_a_stall_is_zero_speed_never_nan():
    m = LinkModel.from_values(ACT, {"coulomb_friction_kgf": 300.0})
    xd, radicand = m.speed(np.full(6, 5.0), F)
    assert np.all(xd == 0) and np.all(radicand <= 0)
    assert np.all(np.isnan(m.spool_for_speed(np.full(6, 1.0), F)))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-9.0, 9.0), min_size=6, max_size=6))
def test_spool_for_speed_inverts_speed(v):
    m = LinkModel.from_values(ACT, TRUE)
    v = np.array(v)
    xd, rad = m.speed(v, F)
    back = m.spool_for_speed(xd, F)
    np.testing.assert_allclose(back, np.where(xd == 0, 0.0, v), atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-9.0, 9.0), min_size=6, max_size=6))
def test_the_inverse_deadband_undoes_the_deadband(w):
    m = LinkModel.from_values(ACT, TRUE)
    w = np.array(w)
    np.testing.assert_allclose(m.deadband(m.inverse_deadband(w)), w, atol=1e-12)


def test_closed_form_identity_speed_squared_linear_in_f():
    # 12b "Identification, in closed form": with b = 0, (ξ̇/v)² = (c/S)² (p_s a_1 − F_c + f) extending.
    m = LinkModel.from_values(ACT, {**TRUE, "viscous_friction_kgf_s_cm": 0.0})
    fs = np.linspace(-90, -20, 8)
    y = np.array([(m.speed(np.full(6, 3.0), np.full(6, f))[0] / 3.0) ** 2 for f in fs])   # (8, 6)
    slope = np.polyfit(fs, y, 1)[0]
    np.testing.assert_allclose(slope, (m.c_push / m.area_factor) ** 2, rtol=1e-10)


def test_max_speeds_remove_the_offset_and_deadband():
    m = LinkModel.from_values(ACT, TRUE)
    ext, ret = m.max_speeds(F)
    reach = ACT.u_max_v - np.abs(m.null_offset_v) - m.deadband_v
    np.testing.assert_allclose(ext, m.speed(reach, F)[0])
    assert np.all(ret > 0) and np.all(ext > 0)


@pytest.mark.parametrize("values, message", [
    ({"c_w_pull": [25, 25, 25, 0, 25, 25]}, "c_w_pull: link 4 is 0, must be > 0"),
    ({"coulomb_friction_kgf": -1}, "coulomb_friction_kgf: link 1 is -1, must be >= 0"),
    ({"deadband_v": 12.0}, "deadband_v: link 1 is 12 V, not below the valve range 10 V"),
    ({"null_offset_v": [0, 0, float("nan"), 0, 0, 0]}, "null_offset_v: link 3 is nan"),
    ({"p_s_kgf_cm2": -3.0}, "p_s must be a finite number > 0"),
    ({"c_w_push": [1, 2, 3]}, "c_w_push: expected one number or six"),
    ({"bogus": 1}, "unknown link model parameter(s) ['bogus']"),
])
def test_an_impossible_model_is_refused_naming_the_parameter_and_link(values, message):
    with pytest.raises(ValueError) as err:
        LinkModel.from_values(ACT, values)
    assert message in str(err.value)


def _document(**over):
    m = LinkModel.from_values(ACT, TRUE)
    doc = CalibrationDocument.from_model("cal-test-1", m, {"run_ids": ["r1"], "fit": {"fit_pct": [95.0] * 6}}).to_json()
    doc.update(over)
    return doc


def test_a_document_round_trips_through_json_to_the_same_model():
    doc = json.loads(json.dumps(_document()))
    parsed = CalibrationDocument.from_json(doc, ACT)
    m, true = parsed.model(ACT), LinkModel.from_values(ACT, TRUE)
    for name, value in true.values().items():
        np.testing.assert_allclose(m.values()[name], value)
    assert parsed.to_json()["format"] == FORMAT and parsed.meta["run_ids"] == ["r1"]


def test_an_undetermined_value_is_not_used():
    doc = _document()
    doc["parameters"]["links"][2]["c_w_pull"] = {"value": 40.0, "ci95": [5.0, 90.0], "determined": False}
    parsed = CalibrationDocument.from_json(doc, ACT)
    assert parsed.model(ACT).c_pull[2] == ACT.c_w
    assert parsed.undetermined == ["link 3 c_w_pull"]


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="other/1"), "format: expected 'stewart-calibration/1'"),
    (lambda d: d.update(id="../x"), "id: expected 1-80 letters"),
    (lambda d: d["parameters"].pop("p_s_kgf_cm2"), "parameters.p_s_kgf_cm2: missing"),
    (lambda d: d["parameters"]["links"].pop(), "parameters.links: expected six objects"),
    (lambda d: d["parameters"]["links"][1]["c_w_push"].update(value="25"), "parameters.links[1].c_w_push.value: expected a number"),
    (lambda d: d["parameters"]["links"][1]["c_w_push"].update(ci95=[30, 20]), "parameters.links[1].c_w_push.ci95: low 30 is above high 20"),
    (lambda d: d["parameters"]["links"][4].update(extra={"value": 1, "ci95": [1, 1]}), "parameters.links[4]: unknown parameter(s) ['extra']"),
    (lambda d: d["parameters"]["links"][0]["c_w_push"].update(value=-2.0, ci95=[-3, -1]), "not a physically possible platform: c_w_push: link 1"),
    (lambda d: d["parameters"]["valve_lag_s"].update(value=math.inf), "parameters.valve_lag_s.value: inf is not a finite number"),
])
def test_a_bad_document_is_refused_naming_the_field(mutate, message):
    doc = _document()
    mutate(doc)
    with pytest.raises(DocumentError) as err:
        CalibrationDocument.from_json(doc, ACT)
    assert message in str(err.value)


def test_the_calibration_store_keeps_records_privately_and_refuses_foreign_ids(tmp_path):
    import os
    import stat

    from server.persistence.calibrations import CalibrationStore

    store = CalibrationStore(tmp_path / "calibrations")
    assert store.list() == []
    store.put({"id": "cal-a", "status": "done", "created": "2026-01-01T00:00:00Z", "document": _document()})
    store.put({"id": "cal-b", "status": "exciting", "created": "2026-01-02T00:00:00Z"})
    assert [r["id"] for r in store.list()] == ["cal-b", "cal-a"]
    assert store.get("cal-a")["document"]["id"] == "cal-test-1"
    assert stat.S_IMODE(os.stat(tmp_path / "calibrations" / "cal-a.json").st_mode) == 0o600
    for bad in ("../etc/passwd", "", "a/b", "x" * 81, None):
        with pytest.raises(KeyError):
            store.get(bad)
    with pytest.raises(ValueError, match="status must be one of"):
        store.put({"id": "cal-c", "status": "great"})
    (tmp_path / "calibrations" / "cal-d.json").write_text("{not json")
    assert store.get("cal-d")["status"] == "failed" and "unreadable" in store.get("cal-d")["reason"]
    assert not list((tmp_path / "calibrations").glob(".*.tmp"))
