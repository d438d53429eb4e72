"""The API models of trajectories, their safety check and thresholds, runs and experiments
(docs/API.md): documents, reports, records."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field, create_model

from control_core.planning.trajectory import FIELDS as TRAJECTORY_FIELDS

from .common import Controller, RunStatus, Six, _Request, _Response, _pose_fields, _six
from .config import PayloadDocument


TrajectorySample = create_model(
    "TrajectorySample", __doc__="One commanded pose of a trajectory document.", __module__=__name__,
    t=(float, Field(description="time from the start of the trajectory, s (strictly increasing, first 0)")),
    **_pose_fields(float))


class TrajectoryDocument(BaseModel):
    """A trajectory as samples; the console interpolates linearly between them. Limits (GET
    /api/config limits.trajectory): 2 to max_samples samples, at most max_duration_s, a name of
    printable text up to max_name_chars characters, JSON nested at most max_depth deep."""

    name: str = Field("trajectory", description="name of the trajectory (text): printable, not starting with a "
                                                "space, no control, separator or formatting characters")
    samples: list[TrajectorySample] = Field(description="commanded poses in time order (t in s, cm, deg)")


class PresetDocument(BaseModel):
    """One of the paper's commands: experiment1 is (48), experiment2 is (51)."""

    preset: Literal["experiment1", "experiment2"] = Field(description="name of the paper's command (text)")


TRAJECTORY_CSV_HEADER = ",".join(TRAJECTORY_FIELDS)


# --- safety -------------------------------------------------------------------------------------

class SafetySample(_Response):
    t: float = Field(description="trajectory time, s")
    cond: float | None = Field(description="cond(D) of the static force matrix, dimensionless (null: singular)")
    lengths: Six = _six("lengths l_i", "cm")
    forces: Six = _six("static link forces f_P_ix (negative in compression)", "kgf")


class SafetyViolation(_Response):
    t: float = Field(description="trajectory time of the violation, s")
    kind: str = Field(description="what is violated (text): cond, length, load_margin, speed, ...")
    link: int | None = Field(None, description="link number 1-6, null when not about one link (count)")
    value: float | None = Field(description="the offending value, in the unit of its kind "
                                            "(cond: dimensionless, length: cm, load_margin: kgf, speed: cm/s)")
    limit: float | None = Field(description="the limit it crosses, in the unit of value (dimensionless, cm, kgf "
                                            "or cm/s)")
    t_start: float | None = Field(None, description="start of the interval this violation stands for, s")
    t_end: float | None = Field(None, description="end of the interval this violation stands for, s")
    detail: str | None = Field(None, description="readable explanation (text)")


class SafetyReport(_Response):
    """Off-line check along every control period of a trajectory (docs/API.md, Safety report)."""

    ok: bool = Field(description="true when no violation was found (boolean)")
    cond_halt: float = Field(description="halt threshold on cond(D) the check used, dimensionless")
    cond_max: float | None = Field(description="largest cond(D) along the trajectory, dimensionless (null: singular)")
    t_cond_max: float | None = Field(description="trajectory time of cond_max, s")
    samples: list[SafetySample] = Field(description="one entry per checked instant (t in s, lengths cm, forces kgf)")
    violations: list[SafetyViolation] = Field(description="every violation found (t in s; value/limit in their kind's unit)")
    dt: float | None = Field(None, description="step of the check (one control period), s")
    duration: float | None = Field(None, description="duration of the trajectory, s")
    checked_periods: int | None = Field(None, description="number of poses checked (count)")
    violation_count: int | None = Field(None, description="violations before collapsing/capping (count)")
    violations_truncated: int | None = Field(None, description="violations left out of the list (count)")
    trajectory: str | None = Field(None, description="name of the trajectory checked (text)")
    payload_kgf: float | None = Field(None, description="total payload weight of the check, kgf")
    summary: dict[str, Any] | None = Field(None, description="extremes along the trajectory (lengths cm, "
                                                             "margins kgf, speeds cm/s)")


class SafetyCheckRequest(_Request):
    """Check a trajectory and a payload off-line without storing or running anything."""

    trajectory: dict[str, Any] = Field(
        description="a trajectory document: {name, samples: [{t s, x y z cm, alpha beta gamma deg}]} "
                    "or {preset: experiment1|experiment2}",
        json_schema_extra={"anyOf": [{"$ref": "#/components/schemas/TrajectoryDocument"},
                                     {"$ref": "#/components/schemas/PresetDocument"}]})
    payload: PayloadDocument | None = Field(None, description="point masses (kgf, cm in {P}); default: the payload in force")
    dt: float | None = Field(None, gt=0, le=1.0, description="check step, s (default: the control period, 0.01)")
    cond_halt: float | None = Field(None, gt=1.0, description="halt threshold on cond(D), dimensionless (default: the one in force)")


class Thresholds(_Response):
    cond_halt: float = Field(description="on-line halt threshold on cond(D), dimensionless (> 1)")
    cond_rate_warn: float = Field(description="cond(D) rise rate above which a warning is raised, 1/s (> 0)")


class ThresholdsUpdate(_Request):
    """New on-line thresholds; an omitted field keeps its value. The loop uses them from its next cycle."""

    cond_halt: float | None = Field(None, gt=1.0, description="on-line halt threshold on cond(D), dimensionless (> 1)")
    cond_rate_warn: float | None = Field(None, gt=0.0, description="warning rate of cond(D), 1/s (> 0)")
    force: bool = Field(False, description="lower cond_halt during a run even below the running trajectory's "
                                           "largest cond(D), which will halt it (boolean; default false: 409)")


# --- trajectories -------------------------------------------------------------------------------

class TrajectoryCreated(_Response):
    id: str = Field(description="identifier of the stored trajectory (text)")
    check: SafetyReport = Field(description="its off-line safety report (t in s, cm, kgf)")
    default_tau_s: float | None = Field(
        None, description="τ a computed-force run of it uses when none is given: eq. (49) with k* and the "
                          "balanced force at the middle of its z range, with the payload in force, s")


class TrajectorySummary(_Response):
    id: str = Field(description="identifier of the stored trajectory (text)")
    name: str = Field(description="name of the trajectory (text)")
    created: float = Field(description="upload time, s since the Unix epoch")
    duration: float = Field(description="duration of the trajectory, s")
    samples: int = Field(description="number of samples in the document (count)")
    check_ok: bool = Field(description="whether its last safety check passed (boolean)")
    checked: float = Field(description="time of its last safety check, s since the Unix epoch")


class TrajectoryRecord(TrajectorySummary):
    document: TrajectoryDocument = Field(description="the trajectory as samples (t in s, cm, deg)")
    check: SafetyReport = Field(description="its last off-line safety report (t in s, cm, kgf)")
    default_tau_s: float | None = Field(
        None, description="default τ of a computed-force run of it with the payload in force, eq. (49), s")


class TrajectoryErrorDetail(_Response):
    """Why a trajectory document was refused."""

    message: str = Field(description="what is wrong and where (text)")
    index: int | None = Field(None, description="sample index (JSON, 0-based) or CSV line (1-based, header = 1), "
                                                "null when about the whole document (count)")
    field: str | None = Field(None, description="the offending field (text): t, x, y, z, alpha, beta, gamma, "
                                                "'pose' for a pose outside the workspace, null when about the document")


# --- runs ---------------------------------------------------------------------------------------

class RunRequest(_Request):
    trajectory_id: str = Field(min_length=1, max_length=200, description="a stored trajectory's identifier (text)")
    controller: Controller = Field(description="constant gain (45) or computed-force gain (46) (text)")
    gain: float = Field(1.8, gt=0.0, description="constant gain k*, V/cm (constant controller)")
    tau: float | None = Field(None, gt=0.0,
                              description="time constant τ of the ideal response (47), s (computed_force; "
                                          "default from (49) with k* = 1.8 at the trajectory's middle z)")
    feedforward: bool = Field(False, description="feed the reference's link speeds forward (docs/SPEC.md "
                                                 "section 21); false (default): the paper's law u = k·e")


class RunCreated(_Response):
    id: str = Field(description="identifier of the new run (text)")


class RunRecord(_Response):
    id: str = Field(description="identifier of the run (text)")
    status: RunStatus = Field(description="initial_test, homing, running, done, halted, or interrupted (the "
                                          "console process ended during the run) (text)")
    metrics: dict[str, Any] | None = Field(description="metrics at the end of the run (spread cm, max errors cm/deg, "
                                                       "max cond(D), loop timing ms); null until it ends")
    trajectory_id: str = Field(description="the trajectory run (text)")
    controller: str | None = Field(description="constant or computed_force (text)")
    gain: float | None = Field(description="constant gain k*, V/cm")
    tau: float | None = Field(description="τ of the computed-force gain, s")
    feedforward: bool = Field(False, description="the reference's link speeds fed forward (docs/SPEC.md "
                                                 "section 21)")
    calibration_id: str | None = Field(None, description="the calibration in force during the run (GET "
                                                         "/api/calibrations/{id}); null: the nominal model (text)")
    created: float = Field(description="start time, s since the Unix epoch")
    ended: float | None = Field(description="end time, s since the Unix epoch; null while active")
    halt_reason: str | None = Field(description="why the run was halted or interrupted (text)")


class SessionRecord(_Response):
    id: str = Field(description="identifier of the session: KIND-YYYYmmddTHHMMSS-xxxxxx, UTC (text)")
    kind: str = Field(description="the mode command that started it: park, engage, move, stream, or a mode of a "
                                  "loop of one's own (text)")
    started: float = Field(description="its first cycle, s since the Unix epoch")
    ended: float | None = Field(description="end time, s since the Unix epoch; null while active")
    user: str | None = Field(description="who commanded it, null when unknown (text)")
    status: Literal["active", "ended", "interrupted"] = Field(description="active, ended, or interrupted (the "
                                                                          "console stopped during it) (text)")
    end_state: str | None = Field(description="the console state of its last cycle (text)")
    halt_reason: str | None = Field(description="why it was halted or interrupted (text)")
    rows: int = Field(description="cycles in its log (count)")
    log_bytes: int = Field(description="size of its log, bytes")
    log_error: str | None = Field(description="why its later cycles are not logged: the bound [logs] "
                                              "session_max_mb reached, or the log cannot be written (text)")


# --- experiments --------------------------------------------------------------------------------

ExperimentStatus = Literal["computing", "done", "failed", "interrupted"]


class ExperimentRequest(_Request):
    """Run one of the paper's experiments (docs/SPEC.md section 11) with both controllers, on a simulator
    of its own (never the live platform or loop): unbalanced payload, 150 kgf at P_1."""

    number: int = Field(ge=1, le=2, json_schema_extra={"enum": [1, 2]},
                        description="which experiment of the paper, dimensionless: 1 (command (48), z 65 → 95 cm "
                                    "in 5 s) or 2 (command (51): x, y, α, β, γ ramps)")
    plant: Literal["ideal", "realistic"] = Field(
        "realistic", description="simulated plant fidelity (text): ideal (the model (43)/(44) exactly) or "
                                 "realistic (rigid-body dynamics, friction, noise; config [plant])")
    seed: int | None = Field(None, ge=0, le=2 ** 63 - 1,
                             description="seed of the realistic plant's per-link spread and sensor noise, "
                                         "dimensionless integer >= 0 (default: the config's [plant] seed; "
                                         "no effect on the ideal plant)")


class ExperimentCreated(_Response):
    id: str = Field(description="identifier of the new experiment (text); follow it with GET /api/experiments/{id}")


class ExperimentFile(_Response):
    name: str = Field(description="file name (text): log_<controller>.csv, fig_*.png or report.json")
    url: str = Field(description="where to fetch it (text): /api/experiments/{id}/files/{name}")
    media_type: str = Field(description="its content type (text): image/png, text/csv or application/json")
    bytes: int | None = Field(description="its size, bytes (null: missing on disk)")


class ExperimentControllerSummary(_Response):
    """One controller's figures of merit in an experiment's report (running phase only)."""

    status: str | None = Field(description="how its run ended (text): done or halted")
    halt_reason: str | None = Field(None, description="why its run was halted (text), null when done")
    spread_max_cm: float | None = Field(description="largest, over time, longest minus shortest ξ_i, cm")
    max_abs_error: dict[str, float | None] | None = Field(
        description="max |commanded − pose by full FK of the logged lengths| per pose variable: x, y, z in cm; "
                    "alpha, beta, gamma in deg")
    static_dynamic_force_diff_max_pct: float | None = Field(
        description="max |dynamic − static link force| over the largest static force of the instant, "
                    "% (a dimensionless ratio × 100)")


class ExperimentSummary(_Response):
    """An experiment of the console's history with the key numbers of its report."""

    id: str = Field(description="identifier of the experiment (text)")
    number: int = Field(description="experiment of the paper, dimensionless: 1 or 2")
    plant: str = Field(description="simulated plant (text): ideal or realistic")
    seed: int | None = Field(description="seed of the realistic plant used, dimensionless integer")
    status: ExperimentStatus = Field(description="computing, done, failed, or interrupted (the console process "
                                                 "ended while it was computing) (text)")
    created: float = Field(description="start time, s since the Unix epoch")
    finished: float | None = Field(description="end time, s since the Unix epoch; null while computing")
    error: str | None = Field(description="why it failed or was interrupted (text), null otherwise")
    tau_s: float | None = Field(description="τ of the computed-force gain from (49), s (null until done)")
    spread_ratio_computed_over_constant: float | None = Field(
        description="largest link spread with the computed-force gain over that with the constant gain, "
                    "dimensionless (paper, Experiment 1 on hardware: 0.952 / 2.393 = 0.40)")
    controllers: dict[str, ExperimentControllerSummary] | None = Field(
        description="per controller (constant, computed_force): status, spread cm, max errors cm/deg, force diff %")
    files: list[ExperimentFile] = Field(description="its files (logs, PNG figures, report.json); empty until done")


class ExperimentRecord(ExperimentSummary):
    report: dict[str, Any] | None = Field(
        description="report.json: per controller spread_max_cm (cm), max_abs_error (cm, deg), "
                    "static_dynamic_force_diff_max_pct (%), ...; τ (s), payload (kgf, cm); null until done")
