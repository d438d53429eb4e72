"""Validated configuration (Table 1 of the paper plus the product's settings).

Sources: "paper" (Table 1), "SPEC" (docs/SPEC.md section 2 and the configuration rules), "property".
"""
from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from control_core.config import (DEFAULT_CONFIG_PATH, ActuatorConfig, Config, config_from_dict,
                                 load_config)
from control_core.errors import ConfigError, ControlCoreError


def test_paper_table1_is_the_default_platform():
    """Paper, Table 1 (docs/SPEC.md section 2): the shipped config/platform.toml holds the paper's platform."""
    cfg = load_config()
    g, w, links, act, s = cfg.geometry, cfg.weights, cfg.links, cfg.actuator, cfg.sensors
    assert (g.base_radius_cm, g.platform_radius_cm) == (84.0, 56.0)
    assert g.theta_b_rad == pytest.approx(2 * math.pi / 9, abs=1e-15)
    assert g.theta_p_rad == pytest.approx(4 * math.pi / 9, abs=1e-15)
    assert (w.platform_kgf, w.link_kgf) == (150.0, 25.0)
    assert (links.min_length_cm, links.max_length_cm, links.retracted_length_cm) == (74.68, 124.68, 74.68)
    assert (act.a1_cm2, act.a2_cm2, act.c_w, act.p_s_kgf_cm2) == (19.635, 12.584, 25.0, 12.0)
    assert cfg.control.rate_hz == 100.0 and cfg.control.k_star == 1.8
    assert s.lvdt_v_per_cm == 0.2 and (s.gyro_full_scale_v, s.gyro_full_scale_dps) == (2.5, 50.0)


def test_file_and_model_defaults_agree():
    """Property: the TOML file and the pydantic defaults describe the same Table 1 sections."""
    cfg = load_config(DEFAULT_CONFIG_PATH)
    default = Config()
    for section in ("geometry", "weights", "links", "actuator", "sensors"):
        assert getattr(cfg, section) == getattr(default, section), section


def test_paper_capacities_from_the_config():
    """Paper, eq. (50): p_s·a_1 = 235.62 kgf, p_s·a_2 = 151.01 kgf."""
    act = load_config().actuator
    assert act.push_capacity == pytest.approx(235.62, abs=5e-3)
    assert act.pull_capacity == pytest.approx(151.01, abs=5e-3)


BAD_VALUES = [
    # (section, field, value, unit named in the message)
    ("geometry", "base_radius_cm", -84.0, "cm"),
    ("geometry", "base_radius_cm", 0.0, "cm"),
    ("geometry", "platform_radius_cm", -1.0, "cm"),
    ("geometry", "theta_b_rad", 0.0, "rad"),
    ("geometry", "theta_b_rad", -0.1, "rad"),
    ("geometry", "theta_b_rad", 2 * math.pi / 3, "rad"),
    ("geometry", "theta_p_rad", 2.5, "rad"),
    ("actuator", "a1_cm2", -19.635, "cm²"),
    ("actuator", "a2_cm2", 0.0, "cm²"),
    ("actuator", "p_s_kgf_cm2", 0.0, "kgf/cm²"),
    ("actuator", "p_s_kgf_cm2", -12.0, "kgf/cm²"),
    ("actuator", "c_w", -25.0, "cm⁴"),
    ("weights", "platform_kgf", -150.0, "kgf"),
    ("weights", "link_kgf", -25.0, "kgf"),
    ("links", "min_length_cm", -1.0, "cm"),
    ("sensors", "lvdt_v_per_cm", 0.0, "V per cm"),
    ("control", "rate_hz", 0.0, "Hz"),
    ("safety", "cond_halt", 0.5, "dimensionless"),
    ("logs", "session_max_mb", 0.0, "MB"),
    ("logs", "session_max_mb", 1e6, "MB"),
]


@pytest.mark.parametrize("section,field,value,unit", BAD_VALUES)
def test_impossible_values_are_refused_naming_field_and_unit(section, field, value, unit):
    """docs/SPEC.md: an impossible value (negative radius or area, θ outside (0, 2π/3),
    p_s <= 0, ...) raises ConfigError naming the field and its unit."""
    with pytest.raises(ConfigError) as info:
        config_from_dict({section: {field: value}})
    message = str(info.value)
    assert f"{section}.{field}" in message
    assert unit in message


@pytest.mark.parametrize("section,field", [("geometry", "base_radius_cm"), ("actuator", "a1_cm2"),
                                           ("actuator", "p_s_kgf_cm2"), ("links", "max_length_cm"),
                                           ("geometry", "theta_p_rad"), ("plant", "gyro_bias_cold_dps")])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused(section, field, value):
    """Bad input: NaN or inf is never a valid configuration value (an infinite radius or supply
    pressure passes a "> 0" bound but is impossible)."""
    with pytest.raises(ConfigError, match=rf"{section}\.{field}"):
        config_from_dict({section: {field: value}})


@pytest.mark.parametrize("lo,hi", [(124.68, 124.68), (130.0, 124.68)])
def test_min_length_not_below_max_length_is_refused(lo, hi):
    """docs/SPEC.md: min length >= max length raises ConfigError naming both fields in cm."""
    with pytest.raises(ConfigError) as info:
        config_from_dict({"links": {"min_length_cm": lo, "max_length_cm": hi}})
    message = str(info.value)
    assert "links.min_length_cm" in message and "links.max_length_cm" in message and "cm" in message


def test_unknown_fields_are_refused():
    """Property: a misspelt field is refused by name instead of silently using the default."""
    with pytest.raises(ConfigError, match="base_radius"):
        config_from_dict({"geometry": {"base_radius": 84.0}})
    with pytest.raises(ConfigError, match="geometri"):
        config_from_dict({"geometri": {}})


def test_configuration_is_immutable():
    """Property: a loaded configuration cannot be changed behind the controller's back."""
    cfg = load_config()
    with pytest.raises(ValidationError):
        cfg.actuator.p_s_kgf_cm2 = 100.0  # type: ignore[misc]


def test_config_error_is_a_control_core_error():
    """Property: ConfigError belongs to the typed errors (a ValueError) the server maps to 4xx."""
    assert issubclass(ConfigError, ControlCoreError) and issubclass(ConfigError, ValueError)


def test_load_config_refuses_a_bad_file(tmp_path):
    """Bad input: a TOML file with an impossible value, a broken TOML file and a missing file all
    raise ConfigError naming what is wrong."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[actuator]\na1_cm2 = -3.0\n")
    with pytest.raises(ConfigError, match=r"actuator\.a1_cm2.*cm²"):
        load_config(bad)
    broken = tmp_path / "broken.toml"
    broken.write_text("[actuator\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(broken)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")


def test_a_valid_override_file_loads(tmp_path):
    """Property: a partial file overrides only what it names; the rest keeps Table 1."""
    good = tmp_path / "good.toml"
    good.write_text("[actuator]\np_s_kgf_cm2 = 14.0\n")
    cfg = load_config(good)
    assert cfg.actuator.p_s_kgf_cm2 == 14.0
    assert cfg.actuator.a1_cm2 == 19.635
    assert cfg.actuator.push_capacity == pytest.approx(14.0 * 19.635)


def test_area_factor():
    """Paper (43)/(44): sqrt(a_1³ + a_2³) in cm³."""
    act = ActuatorConfig()
    assert act.area_factor == pytest.approx(math.sqrt(19.635 ** 3 + 12.584 ** 3), rel=1e-15)


# ---- [limits]: what a request may ask of the machine ---------------------------------------------

def test_limits_file_and_model_defaults_agree():
    """The shipped [limits] tables are the model's defaults (the OpenAPI schema states them)."""
    cfg = load_config()
    assert cfg.limits == Config().limits
    assert cfg.gain_range == pytest.approx((0.18, 9.0))  # [0.1 k*, 5 k*], k* = 1.8 V/cm


def _rated_workspace(cfg, steps: int = 5):
    """Reachable poses of the rated workspace: z over the whole link range, |x|, |y| and the three
    angles at their bounds and between (cm, rad)."""
    import itertools

    import numpy as np

    from control_core.model.kinematics import Geometry, inverse_kinematics_batch
    lim = cfg.limits.payload
    geom = Geometry.from_config(cfg)
    xy = np.linspace(-lim.rated_workspace_xy_cm, lim.rated_workspace_xy_cm, 3)
    ang = np.radians(np.linspace(-lim.rated_workspace_angle_deg, lim.rated_workspace_angle_deg, 3))
    zs = np.linspace(60.0, 125.0, 4 * steps + 1)
    q = np.array([[x, y, z, a, b, c] for x, y, z, a, b, c in itertools.product(xy, xy, zs, ang, ang, ang)])
    lengths = inverse_kinematics_batch(geom, q)
    reach = ((lengths >= cfg.links.min_length_cm) & (lengths <= cfg.links.max_length_cm)).all(axis=1)
    return geom, q[reach]


def test_rated_load_is_consistent_with_the_load_margins_over_the_workspace():
    """limits.payload.rated_load_kgf at O_P (balanced) leaves every link a push and a pull margin
    at every reachable pose of the rated workspace; 20 % more would not (the rating is not
    arbitrarily small), and the paper's 150 kgf payload is within it."""
    from control_core.model.hydraulics import load_margins
    from control_core.model.statics import Payload, PointMass, StaticsModel, static_forces_batch
    cfg = load_config()
    geom, poses = _rated_workspace(cfg)
    assert len(poses) > 1000
    rated = cfg.limits.payload.rated_load_kgf

    def worst_margin(weight):
        model = StaticsModel.build(cfg, geom, Payload((PointMass(weight, (0.0, 0.0, 0.0)),)))
        push, pull = load_margins(static_forces_batch(model, poses).f_p, cfg.actuator)
        return min(float(push.min()), float(pull.min()))

    assert worst_margin(rated) > 0.0
    assert worst_margin(1.2 * rated) <= 0.0
    assert 150.0 <= rated


BAD_LIMITS = [
    ({"limits": {"controller": {"gain_min_k_star": 2.0, "gain_max_k_star": 1.5}}}, "gain_min_k_star"),
    ({"limits": {"controller": {"gain_min_k_star": 1.5, "gain_max_k_star": 3.0}}}, "contain k*"),
    ({"limits": {"controller": {"tau_min_s": 0.02}}}, "control periods"),
    ({"limits": {"controller": {"tau_min_s": 0.03}}, "plant": {"valve_lag_s": 0.02}}, "valve lag"),
    ({"limits": {"controller": {"tau_min_s": 0.5, "tau_max_s": 0.4}}}, "tau_min_s"),
    ({"limits": {"thresholds": {"cond_halt_max": 900.0}}}, "safety.cond_halt"),
    ({"safety": {"cond_rate_warn": 1e6}}, "safety.cond_rate_warn"),
    ({"limits": {"payload": {"envelope_z_min_cm": 5.0}}}, "top plate"),
    ({"limits": {"payload": {"rated_load_kgf": -1.0}}}, "kgf"),
    ({"limits": {"trajectory": {"check_public_concurrency": 3, "check_concurrency": 2}}}, "check_public_concurrency"),
    ({"limits": {"trajectory": {"check_dt_min_s": 0.05}}}, "control period"),
    ({"limits": {"trajectory": {"max_depth": 2}}}, "max_depth"),
]


@pytest.mark.parametrize("data,word", BAD_LIMITS)
def test_inconsistent_limits_are_refused(data, word):
    """Bad input: limits that contradict each other or the platform are refused, naming them."""
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert word in str(info.value)
