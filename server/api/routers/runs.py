"""POST /api/runs (start a stored trajectory), GET /api/runs (history, newest first, paged),
GET /api/runs/compare (several runs' series, aligned on trajectory time), GET /api/runs/{id},
GET /api/runs/{id}/recheck (its safety check with the payload it ran with, and what changed),
GET /api/runs/{id}/log.csv (every control cycle of the run, streamed), GET /api/runs/{id}/log.json
(its metadata), GET /api/runs/{id}/export (log.csv or MCAP).

Worst-case cost: GET /api/runs one page (at most paging.MAX_LIMIT runs, each a few kB of spec
and metrics; one indexed query and a count); GET /api/runs/{id} one row; log.csv streamed from
the file in chunks of persistence.LOG_CHUNK_BYTES (memory: one chunk; time: the log's size, about
0.6 kB per control cycle); recheck one off-line check (bounded as every check); export MCAP one
pass over the log (memory: one chunk, the file spooled to disk past run_export.SPOOL_BYTES);
compare at most MAX_COMPARE runs, two passes over each log, at most MAX_POINTS samples each."""
from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response, StreamingResponse

from control_core.runtime.records import LOG_UNITS
from ...operation.limits import check_run_parameters
from ..models.runs import RunCreated, RunRecheck, RunRecord, RunRequest
from ...persistence import LOG_CHUNK_BYTES, open_complete_rows
from ...persistence.run_export import compare_series, iter_log_rows, log_metadata, mcap_file
from .deps import Operator, RuntimeDep, StoreDep, StrictJSONRoute
from .paging import PAGED_200, PageDep, set_total

router = APIRouter(prefix="/api/runs", tags=["runs"], route_class=StrictJSONRoute)


@router.post("", status_code=201, response_model=RunCreated, responses={
    401: {"description": "no valid token"},
    404: {"description": "no such trajectory"},
    409: {"description": "a run is active or the console is halted"},
    422: {"description": "the trajectory fails its safety check (detail.violations, errors[] one per violation) or "
                         "a gain or τ outside GET /api/config limits.controller"},
    429: {"description": "limits.trajectory.check_concurrency off-line checks already being computed (Retry-After)"}})
def start_run(req: RunRequest, runtime: RuntimeDep, user: Operator) -> dict:
    """Start a stored trajectory: initial_test → homing → running → done. Its safety check is
    run again with the payload and halt threshold in force (and stored as its last check); a
    failing check refuses the run. The constant gain must be within limits.controller's
    [gain_min_k_star, gain_max_k_star]·k* and τ within [tau_min_s, tau_max_s] (422 otherwise)."""
    check_run_parameters(runtime.cfg, req.gain, req.tau)
    with runtime.control.motion(user, "start run"):
        return {"id": runtime.start_run(req.trajectory_id, req.controller, req.gain, req.tau, req.feedforward)}


@router.get("", response_model=list[RunRecord], responses=PAGED_200)
def list_runs(store: StoreDep, page: PageDep, response: Response) -> list[dict]:
    """The runs, newest first, with their metrics: one page (limit, offset; X-Total-Count says
    how many there are)."""
    set_total(response, store.count("runs"))
    return store.list_runs(page.limit, page.offset)


#: Most runs compared at once, and most samples of each run's series.
MAX_COMPARE = 6
MAX_POINTS = 2000


@router.get("/compare", responses={422: {"description": "fewer than 2 or more than 6 ids, or points outside 10..2000"},
                                   404: {"description": "no such run"}})
def compare_runs(ids: Annotated[str, Query(max_length=MAX_COMPARE * 201, description=(
                     f"2 to {MAX_COMPARE} run ids, comma-separated (text)"))],
                 points: Annotated[int, Query(ge=10, le=MAX_POINTS, description=(
                     f"at most this many samples per run, 10..{MAX_POINTS} (dimensionless; default 500)"))] = 500,
                 *, runtime: RuntimeDep, store: StoreDep) -> dict:
    """Two or more runs on one time axis: for each, its record (the metadata compared side by
    side) and its running phase against trajectory time (t s ≥ 0), downsampled to at most
    `points` samples: link spread (cm), per-link error r_i − ξ_i (cm), static forces (kgf) and
    valve commands as sent (V)."""
    wanted = [i.strip() for i in ids.split(",") if i.strip()]
    if not 2 <= len(wanted) <= MAX_COMPARE or len(set(wanted)) != len(wanted):
        raise HTTPException(422, detail={"message": f"ids must name 2 to {MAX_COMPARE} different runs, "
                                                    f"comma-separated; got {len(wanted)} ({ids[:200]!r})",
                                         "field": "ids", "value": ids[:200]})
    runs = [_run_or_404(store, i) for i in wanted]
    header = ",".join(runtime.log_columns)
    return {"points": points, "runs": [
        {"run": {k: v for k, v in run.items() if k != "spec"},
         "series": compare_series(store.log_path(run["id"]), header, points)} for run in runs]}


def _run_or_404(store, run_id: str) -> dict:
    run = store.get_run(run_id)
    if run is None:
        raise HTTPException(404, detail=f"no run {run_id!r}")
    return run


@router.get("/{run_id}", response_model=RunRecord, responses={404: {"description": "no such run"}})
def get_run(run_id: str, store: StoreDep) -> dict:
    """A run's status and, once it ended, its metrics."""
    return _run_or_404(store, run_id)


@router.get("/{run_id}/recheck", response_model=RunRecheck, responses={
    404: {"description": "no such run, or its trajectory is no longer stored"},
    429: {"description": "limits.trajectory.check_concurrency off-line checks already being computed (Retry-After)"}})
def recheck_run(run_id: str, runtime: RuntimeDep) -> dict:
    """The run's trajectory checked again with the payload and halt threshold the run ran with
    (nothing stored), and what changed since (payload, thresholds, configuration, calibration,
    trajectory, software version)."""
    return runtime.recheck_run(run_id)


LOG_CSV_COLUMNS = ("one row per control cycle: t_s, cycle, state, r1_cm..r6_cm, xi1_cm..xi6_cm, u_cmd1_V..u_cmd6_V "
                   "(before saturation), u1_V..u6_V (as sent), k1_V_per_cm..k6_V_per_cm, f1_kgf..f6_kgf, "
                   "push_margin1_kgf..push_margin6_kgf, pull_margin1_kgf..pull_margin6_kgf, x_cm y_cm z_cm, "
                   "alpha_deg beta_deg gamma_deg, cond, calibration")


def _csv_response(runtime, store, run_id: str) -> Response:
    header = ",".join(runtime.log_columns)
    chunks, size = open_complete_rows(store.log_path(run_id), header)
    return StreamingResponse(chunks, media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"',
                                      "Content-Length": str(size)})


@router.get("/{run_id}/log.csv", response_class=Response, responses={
    200: {"content": {"text/csv": {}}, "description": LOG_CSV_COLUMNS},
    404: {"description": "no such run"}})
def get_log(run_id: str, runtime: RuntimeDep, store: StoreDep) -> Response:
    """Every control cycle of the run so far (complete rows only, as of the request); a halted
    run's last row is the halt cycle, valves zero. Streamed from the file (Content-Length
    given), whatever its size. Its metadata: log.json."""
    _run_or_404(store, run_id)
    return _csv_response(runtime, store, run_id)


@router.get("/{run_id}/log.json", responses={404: {"description": "no such run"}})
def get_log_metadata(run_id: str, runtime: RuntimeDep, store: StoreDep) -> dict:
    """log.csv's metadata: the run's record (payload kgf/cm, thresholds, controller and its
    parameter, feedforward, calibration, hashes, software version) and every column with its
    unit and meaning."""
    run = _run_or_404(store, run_id)
    return log_metadata(run, runtime.log_columns, LOG_UNITS, runtime.cfg.control.rate_hz)


@router.get("/{run_id}/export", response_class=Response, responses={
    200: {"content": {"application/x-mcap": {}, "text/csv": {}},
          "description": "format=mcap: the run as MCAP (JSON-schema channels, one message per cycle); csv: log.csv"},
    404: {"description": "no such run"}, 422: {"description": "format other than mcap or csv"}})
def export_run(run_id: str, format: Annotated[Literal["mcap", "csv"], Query(description=(
                   "mcap (Foxglove and the MCAP tools) or csv (log.csv) (text)"))],
               runtime: RuntimeDep, store: StoreDep) -> Response:
    """The run's log as MCAP (channels /links/length, /links/reference, /valves, /gains, /forces,
    /pose, /cond, /state: one message per logged cycle; /events: the state changes and the
    journal's events during the run; a metadata record "run" with its record) or as log.csv."""
    run = _run_or_404(store, run_id)
    if format == "csv":
        return _csv_response(runtime, store, run_id)
    events = [e for e in store.list_events(since=run["created"], limit=1000)
              if run["ended"] is None or e["time"] <= run["ended"]][::-1]
    fh, size = mcap_file(run, iter_log_rows(store.log_path(run_id), ",".join(runtime.log_columns)),
                         runtime.cfg.control.rate_hz, events)

    def chunks():
        with fh:
            while data := fh.read(LOG_CHUNK_BYTES):
                yield data

    return StreamingResponse(chunks(), media_type="application/x-mcap",
                             headers={"Content-Disposition": f'attachment; filename="run-{run_id}.mcap"',
                                      "Content-Length": str(size)})
