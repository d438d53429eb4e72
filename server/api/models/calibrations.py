"""The calibrations' responses (docs/API.md "Calibrations"; docs/SPEC.md section 12b)."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from .common import _Response

__all__ = ["CalibrationRecord", "CalibrationActive"]


class CalibrationRecord(_Response):
    id: str = Field(description="identifier of the calibration (text)")
    status: Literal["exciting", "identifying", "done", "refused", "failed"] = Field(
        description="exciting, identifying, done, refused (the data cannot determine the model) or failed (text)")
    reason: str | None = Field(None, description="why it was refused or failed (text)")
    run_ids: list[str] = Field(default_factory=list, description="the runs it was identified from (text)")
    parameters: dict[str, Any] | None = Field(None, description=(
        "p_s_kgf_cm2 (kgf/cm²) and valve_lag_s (s), each {value, ci95: [lo, hi], determined}, and links: six "
        "objects of c_w_push, c_w_pull (cm⁴ s⁻¹ V⁻¹ kgf^-½), coulomb_friction_kgf (kgf), "
        "viscous_friction_kgf_s_cm (kgf per cm/s), deadband_v, null_offset_v (V), each the same shape; "
        "null until identified"))
    fit: dict[str, Any] | None = Field(None, description="fit_pct: six NRMSE fits of link velocity on held-out "
                                                         "data, %; validation: how it was measured (text)")
    created: str | None = Field(None, description="when it was made, ISO 8601 UTC (text)")
    config_hash: str | None = Field(None, description="sha256 of the configuration it was identified on (text)")
    payload: dict[str, Any] | None = Field(None, description="the payload it was identified with (kgf, cm)")
    active: bool = Field(description="whether it is the calibration in force")
    excitation: dict[str, Any] | None = Field(None, description=(
        "made from the console's excitation (GET of one calibration only): name (text), scale (dimensionless), "
        "duration_s (s), samples (count), cond_max (dimensionless), violation_count (count)"))
    series: dict[str, Any] | None = Field(None, description=(
        "the held-out data (GET of one calibration only, once done): t (s), measured and predicted link speeds "
        "(six per point, cm/s), at most 600 points"))
    seconds: float | None = Field(None, description="how long the identification took, s")
    spreads: dict[str, Any] | None = Field(None, description=(
        "Experiment 1 before and after on the calibrated simulator (GET of one calibration only, once done): "
        "plant (text), constant_cm, nominal_cm, calibrated_cm — the spread max_t (max_i ξ_i − min_i ξ_i) under "
        "the constant gain, the nominal and the calibrated computed-force gain, cm (null and <name>_halted "
        "(text) for a run that halted); or error (text) when they could not run"))


class CalibrationActive(_Response):
    calibration: str | None = Field(description="the calibration in force, null: the nominal Table 1 model (text)")
