"""The configuration of the server's input limits, ``[limits]``: the largest payload, controller
parameters, thresholds and trajectory documents an operator may submit."""
from __future__ import annotations

from pydantic import Field, model_validator

from .config_base import Frozen as _Frozen

__all__ = ["PayloadLimits", "ControllerLimits", "ThresholdLimits", "TrajectoryLimits", "LimitsConfig"]


class PayloadLimits(_Frozen):
    """What the platform may carry. The rated load is a balanced load (at O_P): with it every link
    keeps a push and a pull margin over the rated workspace (z over the whole link range,
    |x|, |y| <= rated_workspace_xy_cm, |α|, |β|, |γ| <= rated_workspace_angle_deg); an unbalanced
    payload is further checked pose by pose (at the current pose, and along every trajectory)."""

    rated_load_kgf: float = Field(250.0, gt=0, description="largest total payload weight (platform excluded), kgf")
    rated_workspace_xy_cm: float = Field(10.0, ge=0, description="|x|, |y| of the rated workspace, cm")
    rated_workspace_angle_deg: float = Field(10.0, ge=0, lt=90,
                                             description="|α|, |β|, |γ| of the rated workspace, deg")
    envelope_radius_cm: float = Field(60.0, gt=0, description="a mass's distance from the platform's z axis "
                                                              "(in {P}) at most this, cm")
    envelope_z_min_cm: float = Field(-20.0, description="a mass's z in {P} at least this (the top plate is z = 0), cm")
    envelope_z_max_cm: float = Field(80.0, description="a mass's z in {P} at most this, cm")
    max_masses: int = Field(20, ge=1, le=1000, description="most point masses in a payload document, count")

    @model_validator(mode="after")
    def _envelope(self) -> "PayloadLimits":
        if not self.envelope_z_min_cm <= 0.0 <= self.envelope_z_max_cm:
            raise ValueError(
                f"limits.payload: the envelope's z range [{self.envelope_z_min_cm}, {self.envelope_z_max_cm}] cm "
                "must contain the top plate (z = 0 cm)")
        return self


class ControllerLimits(_Frozen):
    """Controller parameters a run may ask: the constant gain as multiples of k*, τ in seconds."""

    gain_min_k_star: float = Field(0.1, gt=0, description="smallest constant gain, in multiples of k* "
                                                          "(dimensionless)")
    gain_max_k_star: float = Field(5.0, gt=0, le=100, description="largest constant gain, in multiples of k* "
                                                                  "(dimensionless)")
    tau_min_s: float = Field(0.04, gt=0, description="smallest τ of the computed-force gain, s (at least a few "
                                                     "control periods and valve lags)")
    tau_max_s: float = Field(2.0, gt=0, le=100, description="largest τ of the computed-force gain, s")

    @model_validator(mode="after")
    def _ranges(self) -> "ControllerLimits":
        if self.gain_min_k_star >= self.gain_max_k_star:
            raise ValueError(f"limits.controller: gain_min_k_star ({self.gain_min_k_star}) must be below "
                             f"gain_max_k_star ({self.gain_max_k_star})")
        if self.tau_min_s >= self.tau_max_s:
            raise ValueError(f"limits.controller: tau_min_s ({self.tau_min_s} s) must be below "
                             f"tau_max_s ({self.tau_max_s} s)")
        return self


class ThresholdLimits(_Frozen):
    """Bounds of the on-line thresholds (PUT /api/safety/threshold and [safety])."""

    cond_halt_min: float = Field(10.0, gt=1, description="smallest halt threshold on cond(D), dimensionless")
    cond_halt_max: float = Field(10000.0, gt=1, le=1e9, description="largest halt threshold on cond(D), "
                                                                    "dimensionless")
    cond_rate_warn_min: float = Field(1.0, gt=0, description="smallest warning rate of cond(D), 1/s")
    cond_rate_warn_max: float = Field(100000.0, gt=0, le=1e12, description="largest warning rate of cond(D), 1/s")

    @model_validator(mode="after")
    def _ranges(self) -> "ThresholdLimits":
        if self.cond_halt_min >= self.cond_halt_max:
            raise ValueError(f"limits.thresholds: cond_halt_min ({self.cond_halt_min}) must be below "
                             f"cond_halt_max ({self.cond_halt_max})")
        if self.cond_rate_warn_min >= self.cond_rate_warn_max:
            raise ValueError(f"limits.thresholds: cond_rate_warn_min ({self.cond_rate_warn_min} 1/s) must be "
                             f"below cond_rate_warn_max ({self.cond_rate_warn_max} 1/s)")
        return self


class TrajectoryLimits(_Frozen):
    """Trajectory documents and the off-line check's cost."""

    max_samples: int = Field(100_000, ge=2, le=1_000_000, description="most samples in a document, count")
    max_duration_s: float = Field(3600.0, gt=0, le=86400, description="longest trajectory, s")
    max_depth: int = Field(8, ge=4, le=64, description="deepest nesting of JSON arrays and objects in a "
                                                       "request body, count")
    max_name_chars: int = Field(200, ge=1, le=10_000, description="longest trajectory name, characters (count)")
    check_dt_min_s: float = Field(0.001, gt=0, description="smallest step of the off-line check, s")
    check_max_poses: int = Field(400_000, ge=1000, le=10_000_000,
                                 description="most poses one off-line check evaluates (duration / dt + 1), count")
    check_concurrency: int = Field(2, ge=1, le=8, description="off-line checks computed at once (uploads, runs "
                                                              "and POST /api/safety/check together), count")
    check_public_concurrency: int = Field(1, ge=1, le=8,
                                          description="of those, at most this many for POST /api/safety/check "
                                                      "(which needs no token), count")


class LimitsConfig(_Frozen):
    """What a request may ask of the machine. The same limits are in the OpenAPI schema."""

    payload: PayloadLimits = Field(PayloadLimits(), description="rated load, kgf; workspace it holds in, cm, deg; "
                                                                "envelope of the masses, cm")
    controller: ControllerLimits = Field(ControllerLimits(), description="constant gain range in multiples of k* "
                                                                         "(dimensionless); τ range, s")
    thresholds: ThresholdLimits = Field(ThresholdLimits(), description="ranges of cond_halt (dimensionless) and "
                                                                       "cond_rate_warn (1/s)")
    trajectory: TrajectoryLimits = Field(TrajectoryLimits(), description="document limits (count, s, characters) "
                                                                         "and the off-line check's cost (count, s)")
