"""The console's API and telemetry messages (docs/API.md), as pydantic models.

Every field has a description with its unit (cm, deg, kgf, s, V, V/cm, Hz, ms; "dimensionless"
or "text" where there is none), so FastAPI's OpenAPI page documents all of it. Request models
are strict (no string-to-number coercion) and refuse NaN and infinities; the websocket sends
exactly `TelemetryFrame`.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from control_core.config import (ActuatorConfig, Config, ControlConfig, GeometryConfig, LimitsConfig, LinksConfig,
                                 LogsConfig, MotionConfig, PlantConfig, SafetyConfig, SensorsConfig, StreamConfig, WeightsConfig)
from control_core.loop import CONTROLLERS, POSE_NAMES, STATES
from control_core.trajectory import FIELDS as TRAJECTORY_FIELDS
from control_core.states import RUN_STATUSES

# The core's lists, each defined once there (control_core.states, control_core.controllers, control_core.records).
ConsoleState = Literal[STATES]
RunStatus = Literal[RUN_STATUSES]
Controller = Literal[CONTROLLERS]

#: Each pose field of the API (control_core.loop.POSE_NAMES): what it is and its unit.
POSE_FIELD_TEXT = dict(zip(POSE_NAMES, ("x of O_P in {B}, cm", "y of O_P in {B}, cm", "z of O_P in {B}, cm",
                                        "yaw α about Z_B, deg", "pitch β about the new Y axis, deg",
                                        "roll γ about the newest X axis, deg"), strict=True))
POSE_UNITS = {name: text.rsplit(", ", 1)[1] for name, text in POSE_FIELD_TEXT.items()}


class _Request(BaseModel):
    """A request body: unknown fields, wrong types and non-finite numbers are refused."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _Response(BaseModel):
    model_config = ConfigDict(extra="ignore")


def _six(what: str, unit: str) -> Any:
    return Field(min_length=6, max_length=6, description=f"{what} of links 1-6, {unit}")


Six = list[float | None]


# --- errors -------------------------------------------------------------------------------------

class ErrorItem(_Response):
    """One thing wrong with a request: what, where, the value, the limit it crosses and its unit."""

    message: str = Field(description="what is wrong and where (text)")
    field: str | None = Field(None, description="the offending field (text), dotted for a nested one "
                                                "(masses.0.weight_kgf); null when about the whole request")
    index: int | None = Field(None, description="sample index (JSON, 0-based), CSV line (1-based, header = 1) or "
                                                "list index (count); null when not about one element")
    value: Any = Field(None, description="the offending value, in `unit` (null when not a JSON value)")
    limit: Any = Field(None, description="the limit it crosses, in `unit` (null when there is none)")
    unit: str | None = Field(None, description="unit of value and limit (text): cm, kgf, s, V/cm, 1/s, "
                                               "dimensionless, samples, characters, count, ...")
    link: int | None = Field(None, description="link number 1-6 when about one link (count)")
    t: float | None = Field(None, description="trajectory time the error is about, s")


class ErrorResponse(_Response):
    """The body of every 4xx answer. `message` and `errors` are always there; `detail` keeps the
    earlier forms: a string (401, 404, 409, 413, 415, 429), an object {message, index, field, ...}
    (an invalid document or value, 422) or FastAPI's list of {loc, msg, type} (a body or
    parameter of the wrong shape, 422)."""

    detail: str | dict[str, Any] | list[dict[str, Any]] = Field(
        description="the reason, as text, as an object with message/index/field/value/limit/unit, or as a list "
                    "of {loc, msg, type} (text)")
    message: str = Field(description="the reason in one line (text)")
    errors: list[ErrorItem] = Field(min_length=1, description="every thing wrong, each with field, index, value, "
                                                              "limit and unit where they apply")


# --- shared objects ---------------------------------------------------------------------------

def _pose_fields(kind: Any, bounds: dict[str, dict] | None = None) -> dict[str, Any]:
    """The six pose fields of a model, typed `kind`, with their descriptions and optional bounds."""
    return {name: (kind, Field(description=text, **(bounds or {}).get(POSE_UNITS[name], {})))
            for name, text in POSE_FIELD_TEXT.items()}


Pose = create_model("Pose", __doc__="Position of O_P in {B} and the Z-Y-X Euler angles (docs/SPEC.md section 3).",
                    __module__=__name__, **_pose_fields(float | None))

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



class PayloadMass(_Request):
    """One point mass on the platform, within the envelope of GET /api/config limits.payload."""

    weight_kgf: float = Field(gt=0, description="weight of the mass, kgf (> 0)")
    position_cm: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        description="position [x, y, z] of the mass in the platform frame {P}, cm")


class PayloadDocument(_Request):
    """Point masses on the platform; an empty list is the bare platform (its own weight is in the config).
    The total is at most the rated load (GET /api/config limits.payload.rated_load_kgf); PUT /api/payload
    also refuses a payload that leaves a link without push or pull margin at the current pose."""

    masses: list[PayloadMass] = Field(description="the point masses (weights in kgf, positions in cm in {P})")


class PayloadResponse(_Response):
    """The payload in force, with its totals."""

    masses: list[PayloadMass] = Field(description="the point masses (weights in kgf, positions in cm in {P})")
    total_weight_kgf: float = Field(ge=0, description="sum of the masses' weights, kgf (platform excluded)")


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
    created: float = Field(description="start time, s since the Unix epoch")
    ended: float | None = Field(description="end time, s since the Unix epoch; null while active")
    halt_reason: str | None = Field(description="why the run was halted or interrupted (text)")


class SessionRecord(_Response):
    id: str = Field(description="identifier of the session: KIND-YYYYmmddTHHMMSS-xxxxxx, UTC (text)")
    kind: Literal["park", "engage", "move", "stream"] = Field(description="the mode command that started it (text)")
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


# --- state, halt, misc --------------------------------------------------------------------------

class StateResponse(_Response):
    mode: Literal["simulator", "hardware"] = Field(description="which driver the loop runs on (text)")
    state: ConsoleState = Field(description="console state (text)")
    halt_reason: str | None = Field(description="why the console is halted (text), null when not halted")
    pose: Pose | None = Field(description="pose estimated on-line (cm, deg)")
    run_id: str | None = Field(description="the current or last run (text)")
    stream: "StreamCounts | None" = Field(None, description="while streaming: the source followed and the counts")


class TimingResponse(_Response):
    """The control loop's schedule over its recent cycles (a window of about 60 s at 100 Hz)."""

    period_ms: float = Field(description="median measured control period, ms")
    jitter_ms_p50: float = Field(description="median lateness of a cycle's start after its deadline, ms")
    jitter_ms_p99: float = Field(description="99th percentile of that lateness, ms")
    jitter_ms_max: float = Field(description="largest lateness, ms")
    overruns: int = Field(description="cycles that started more than one period late since start (count)")
    gap_ms_max: float = Field(0.0, description="largest interval between two cycle starts, ms")
    stalls: int = Field(0, description="cycles that started more than safety.stall_s late since start "
                                       "(count; each halts an active run)")
    cycles: int = Field(description="cycles run since start (count)")


class HaltResponse(_Response):
    state: ConsoleState = Field(description="console state after the request (text)")


class HaltPortStatus(_Response):
    """The halt port's listener process (server/halt_port.py)."""

    url: str = Field(description="where it answers POST /api/halt, http://host:port/api/halt (text)")
    state: Literal["starting", "listening", "restarting", "stopped"] = Field(
        description="listening, or restarting after its listener died or stopped answering (text)")
    pid: int | None = Field(description="process id of the listener, null while none runs (dimensionless)")
    realtime: bool = Field(description="whether the listener runs at real-time priority (SCHED_FIFO)")
    restarts: int = Field(description="listeners started again after a failure since the console started (count)")
    last_failure: str | None = Field(description="why the last listener was replaced, null if none was (text)")
    halts: int = Field(description="halts taken on the halt port since the console started (count)")


class HealthResponse(_Response):
    status: Literal["ok"] = Field(description="always ok while the server answers (text)")
    halt_port: HaltPortStatus | None = Field(None, description="the halt port, null when it is off")


class ViewerResponse(_Response):
    url: str | None = Field(description="URL of the viser 3D view (text), null when it is disabled")


class ConsoleSettings(_Response):
    mode: Literal["simulator", "hardware"] = Field(description="which driver the loop runs on (text)")
    plant: str | None = Field(description="simulated plant fidelity, ideal or realistic (text); null on hardware")
    telemetry_hz: float = Field(description="websocket telemetry frame rate, Hz")
    sim_speed: float = Field(description="simulated cycles per real-time cycle, dimensionless (1: real time)")
    max_body_bytes: int = Field(description="largest accepted request body, bytes")
    control_idle_s: float | None = Field(None, description="control is released after this long without a "
                                                           "command from its holder, at rest, s")
    alarm_max_shelve_min: float | None = Field(None, description="longest an alarm may be shelved, minutes "
                                                                 "(of 60 s)")
    halt_port: int | None = Field(None, description="TCP port of the halt port on the console's host (POST "
                                                     "/api/halt there, no token), null when it is off (dimensionless)")


class Vocabulary(_Response):
    """The names the API uses, each list defined once in the control core: a client derives its
    own lists from these instead of spelling them out."""

    states: list[ConsoleState] = Field(description="every console state (text)")
    run_states: list[ConsoleState] = Field(description="the states of a run, in order (text)")
    motion_states: list[ConsoleState] = Field(description="the operating modes outside runs in which the valves "
                                                           "are driven (text)")
    active_states: list[ConsoleState] = Field(description="states in which the loop drives the valves: a run or "
                                                           "a motion (text)")
    start_states: list[ConsoleState] = Field(description="states from which a run, park, engage or move may "
                                                          "start (text)")
    stream_start_states: list[ConsoleState] = Field(description="states from which a stream may start (text)")
    tracking_states: list[ConsoleState] = Field(description="states in which the loop follows a reference, so "
                                                             "that tracking errors mean something (text)")
    run_statuses: list[RunStatus] = Field(description="every status of a run in the history (text)")
    controllers: list[Controller] = Field(description="the controllers a run or a stream may use (text)")
    pose_fields: list[str] = Field(description="the fields of a pose, in order: x, y, z in cm, then the Z-Y-X "
                                               "angles in deg (text)")
    pose_units: dict[str, str] = Field(description="the unit of each pose field (text): cm or deg")


class ConfigResponse(Config):
    """The configuration in force (Table 1, controller, safety, plant) and where to find the 3D view."""

    model_config = ConfigDict(frozen=True, extra="ignore")

    geometry: GeometryConfig = Field(description="platform geometry, Table 1 (cm, rad)")
    weights: WeightsConfig = Field(description="platform and link weights, Table 1 (kgf)")
    links: LinksConfig = Field(description="link length range (cm)")
    actuator: ActuatorConfig = Field(description="cylinders and valves, Table 1 (cm², kgf/cm², V)")
    sensors: SensorsConfig = Field(description="LVDT and gyro scales (V/cm, V, deg/s)")
    control: ControlConfig = Field(description="control loop (Hz, V/cm, s, cm/s)")
    safety: SafetyConfig = Field(description="safety defaults at start (dimensionless, 1/s)")
    plant: PlantConfig = Field(description="realistic simulator's assumed parameters (kgf, s, V, deg/s)")
    motion: MotionConfig = Field(description="park and neutral poses, generator limits, on-line envelope "
                                             "(cm, deg, cm/s, deg/s, kgf, ms, s)")
    stream: StreamConfig = Field(description="text format of streamed pose targets (text, cm, deg)")
    logs: LogsConfig = Field(description="the bound of a session's per-cycle log (MB)")
    limits: LimitsConfig = Field(description="what a request may ask: payload (kgf, cm), controller (k*, s), "
                                             "thresholds (dimensionless, 1/s), trajectories (count, s)")
    viewer_url: str | None = Field(description="URL of the viser 3D view (text), null when it is disabled")
    vocabulary: Vocabulary = Field(description="the names of states, run statuses, controllers and pose fields "
                                               "(text)")
    halt_url: str | None = Field(None, description="URL of the halt port's POST /api/halt (text), null when it is off")
    console: ConsoleSettings = Field(description="the server's own settings (Hz, bytes)")


# --- telemetry ------------------------------------------------------------------------------------

class LoopTiming(_Response):
    period_ms: float | None = Field(description="measured control period, ms")
    jitter_ms_p99: float | None = Field(description="99th percentile of the deadline jitter, ms")
    overruns: int = Field(description="cycles that missed their deadline since start (count)")


class TelemetryFrame(_Response):
    """One websocket frame (docs/API.md, Websocket): the latest control cycle."""

    t: float | None = Field(description="trajectory time, s (negative during initial test and homing)")
    state: ConsoleState = Field(description="console state (text)")
    xi: Six = _six("piston displacements ξ_i", "cm")
    r: Six = _six("reference displacements r_i", "cm")
    u: Six = _six("valve voltages u_i", "V")
    k: Six = _six("gains k_i", "V/cm")
    f: Six = _six("static link forces f_P_ix (negative in compression)", "kgf")
    pose: Pose | None = Field(description="pose estimated on-line (cm, deg)")
    cond: float | None = Field(description="cond(D), dimensionless (null: singular)")
    warnings: list[str] = Field(description="warnings of this cycle (text)")
    loop: LoopTiming = Field(description="loop timing (ms, count)")
    run_id: str | None = Field(None, description="the current or last run (text)")
    halt_reason: str | None = Field(None, description="why the console is halted (text)")
    margins: list[Annotated[list[float | None], Field(min_length=2, max_length=2)]] | None = Field(
        None, description="load margins [push p_s·a1 + f, pull p_s·a2 − f] of links 1-6, kgf")
    pose_cmd: Pose | None = Field(None, description="commanded pose (cm, deg)")
    cond_halt: float | None = Field(None, description="the on-line halt threshold on cond(D) in force, dimensionless")
    cycle: int | None = Field(None, description="control cycle number since start (count): a gap between two "
                                                "frames is frames this client missed or the loop ran between them")
    motion: "MotionStatus | None" = Field(None, description="the active park / move / hold / stream motion; "
                                                           "null during runs and at rest")
    alarms: list[str] = Field(default_factory=list, description="ids of the standing alarms not shelved, newest "
                                                                "first (GET /api/alarms has them) (text)")
    alarms_rev: int = Field(0, description="goes up at every change of the alarms (raised, cleared, acknowledged, "
                                           "shelved): a client asks GET /api/alarms again when it changes (count)")
    control: str | None = Field(None, description="the user in control, or null: nobody (text)")


class WsHaltMessage(_Request):
    """Client → server on /ws/telemetry: latch the emergency halt (no token needed)."""

    model_config = ConfigDict(extra="ignore", strict=True)

    type: Literal["halt"] = Field(description="message type (text)")


class _TargetPoseBase(_Request):
    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=False)


TargetPose = create_model(
    "TargetPose", __base__=_TargetPoseBase, __module__=__name__,
    __doc__="A target pose: every field required and finite (cm, deg; docs/SPEC.md section 3).",
    **_pose_fields(float, {"cm": {"ge": -500, "le": 500}, "deg": {"ge": -180, "le": 180}}))


class MoveRequest(_Request):
    pose: TargetPose = Field(description="the target pose (cm, deg)")
    speed_scale: float = Field(1.0, gt=0.0, le=1.0, description="fraction of the configured velocity limits; "
                                                                 "acceleration and jerk scale with its square and "
                                                                 "cube, dimensionless, 0 < s <= 1")


class StreamStartRequest(_Request):
    controller: Controller = Field("computed_force",
                                   description="constant gain (45) or computed-force gain (46) (text)")
    gain: float | None = Field(None, gt=0.0, description="constant gain, V/cm (default k*); the limits of a "
                                                          "run (GET /api/config limits.controller)")
    tau: float | None = Field(None, gt=0.0, description="τ of the computed-force gain, s (default from (49) at the "
                                                        "pose held, never an earlier mode's); the limits of a run")
    source: str | None = Field(None, max_length=64,
                               description="udp:HOST:PORT (HOST an IPv4 address): only datagrams from that "
                                           "sender are followed (the listener drops every other one, counted); "
                                           "\"ws\": only the first WS /ws/stream session that sends after the "
                                           "start is followed (other sessions and UDP dropped, counted); "
                                           "default: the first sender after the start is bound (text)")


class StreamAcceptRequest(_Request):
    source: str | None = Field(None, max_length=64,
                               description="udp:HOST:PORT to follow from now on instead of the bound source "
                                           "(a sender restarted on another port); null (or \"ws\" for a ws "
                                           "stream): the first sender (session) from now on is bound (text)")


class StreamAcceptAnswer(_Response):
    state: ConsoleState = Field(description="console state after the command (text)")
    source: str | None = Field(description="the source now followed, null until the next sender (text)")
    previous: str | None = Field(description="the source given up, null when none was bound (text)")


class StreamCounts(_Response):
    source: str | None = Field(description="the stream's source: udp:HOST:PORT or ws:HOST:PORT (text)")
    named: bool = Field(False, description="true: the source was named by stream/start or an accept; false: the "
                                           "first sender after the start was bound (or none yet)")
    received: int = Field(description="targets received (count)")
    limited: int = Field(description="targets outside the on-line envelope, not followed (count)")
    dropped: int = Field(description="targets refused before the loop: garbled, a second source (count)")
    rate_hz: float = Field(description="rate of received targets, Hz")
    held: bool = Field(description="no target for stream_timeout_ms: holding in place")
    session_user: str | None = Field(None, description="a \"ws\" stream: the user of the websocket session "
                                                       "followed, null until one sends (text)")
    dropped_by: dict[str, int] | None = Field(None, description="a \"ws\" stream: targets dropped before the "
                                                               "loop per reason: other_session, udp (count)")


class MotionStatus(_Response):
    kind: str = Field(description="park, move, hold or stream (text)")
    label: str = Field(description="what the motion does, in words (text)")
    target: Pose | None = Field(description="the motion's target pose (cm, deg)")
    seconds_left: float = Field(description="time to reach the target at the motion limits, s")
    controller: str = Field(description="constant or computed_force (text)")
    gain: float | None = Field(None, description="the constant gain in force, V/cm (constant controller)")
    tau: float | None = Field(None, description="τ of the computed-force gain in force, s (computed_force)")
    stream: StreamCounts | None = Field(None, description="stream counters while streaming")
    session: str | None = Field(None, description="the id of the mode's session (GET /api/sessions/{id}), null "
                                                  "outside one (text)")


class MotionAnswer(_Response):
    state: ConsoleState = Field(description="console state after the request (text)")


class WsStreamAuth(_Request):
    """Client → server, first message on /ws/stream: the operator token."""

    token: str = Field(min_length=1, max_length=512, description="the bearer token (text)")


class WsStreamTarget(_Request):
    """Client → server on /ws/stream after the token: one target pose."""

    pose: TargetPose = Field(description="the target pose (cm, deg)")


TelemetryFrame.model_rebuild()
StateResponse.model_rebuild()


# Models that no HTTP route names (request bodies parsed by the core, websocket messages), added
# to the OpenAPI components so that the page documents them too.
SCHEMA_ONLY_MODELS = (TrajectoryDocument, PresetDocument, TelemetryFrame, WsHaltMessage, WsStreamAuth,
                      WsStreamTarget, ErrorResponse)


# --- named operators, control authority, alarms (server/users.py, server/control.py, server/alarms.py) ---

class ControlStatus(_Response):
    """Who is in control (the one user whose commands move the platform)."""

    holder: str | None = Field(description="the user in control, or null: nobody (text)")
    since: float | None = Field(description="when they took it, unix time s (null: nobody)")
    last_command: float | None = Field(None, description="the holder's last command, unix time s")
    idle_release_s: float = Field(description="control is released after this long without a command from the "
                                              "holder while the platform is at rest, s")


class ControlTake(_Request):
    """POST /api/control/take: ``force`` (engineers only) takes control from another holder."""

    force: bool = Field(False, description="take it even while another user holds it (engineer role; journaled)")


class SessionInfo(_Response):
    """Who the presented token names, and how the console authenticates."""

    user: str | None = Field(description="the user of the bearer token, or null: none or not valid (text)")
    role: Literal["observer", "operator", "engineer"] | None = Field(description="their role (text)")
    named_users: int = Field(description="live named users of this console, a count (0: only the console token)")
    loopback_only: bool = Field(description="the console listens on loopback only: reachable from this machine only")
    single_user: bool = Field(description="no named users: one console token (an engineer's) for everything, a "
                                          "single-user bench")


class AlarmRecord(_Response):
    """One alarm held by the server (server/alarms.py): one per cause."""

    id: str = Field(description="the alarm's id (text)")
    cause: str = Field(description="what it is about, its key: one alarm per cause (text)")
    priority: Literal["low", "medium", "high", "critical"] = Field(description="its priority (text)")
    text: str = Field(description="what happened, in words (text)")
    raised: float = Field(description="when it was raised, unix time s")
    last_raised: float | None = Field(None, description="when its cause last came back, unix time s")
    count: int = Field(1, description="how often its cause came while it stood (count)")
    cleared: float | None = Field(description="when its condition went away, unix time s (null: still present)")
    acknowledged: float | None = Field(None, description="when it was acknowledged, unix time s (null: not yet)")
    acknowledged_by: str | None = Field(description="who acknowledged it (text; null: nobody yet)")
    shelved_until: float | None = Field(description="hidden from the alarm bar until then, unix time s (null: not "
                                                    "shelved)")
    shelved_by: str | None = Field(None, description="who shelved it (text)")
    reason: str | None = Field(None, description="a halt's reason, as the loop gave it (text)")
    kind: str | None = Field(None, description="halt (an operator's or the console's) or fault (the loop's) (text)")
    t: float | None = Field(None, description="trajectory time when it was raised, s")
    run_id: str | None = Field(None, description="the run in progress or last run then (text)")
    during: str | None = Field(None, description="the console's state before (text)")


class ShelveRequest(_Request):
    """POST /api/alarms/{id}/shelve: hide the alarm for a limited time."""

    model_config = ConfigDict(extra="forbid", strict=False, allow_inf_nan=False)

    minutes: float = Field(gt=0, description="how long, minutes of 60 s (at most GET /api/config "
                                             "console.alarm_max_shelve_min)")
