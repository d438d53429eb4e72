"""POST /api/runs (start a stored trajectory), GET /api/runs (history, newest first, paged),
GET /api/runs/{id}, GET /api/runs/{id}/log.csv (every control cycle of the run, streamed).

Worst-case cost: GET /api/runs one page (at most paging.MAX_LIMIT runs, each a few kB of spec
and metrics; one indexed query and a count); GET /api/runs/{id} one row; log.csv streamed from
the file in chunks of persistence.LOG_CHUNK_BYTES (memory: one chunk; time: the log's size, about
0.5 kB per control cycle)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response, StreamingResponse

from ...operation.limits import check_run_parameters
from ..models.runs import RunCreated, RunRecord, RunRequest
from ...persistence import open_complete_rows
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


def _run_or_404(store, run_id: str) -> dict:
    run = store.get_run(run_id)
    if run is None:
        raise HTTPException(404, detail=f"no run {run_id!r}")
    return run


@router.get("/{run_id}", response_model=RunRecord, responses={404: {"description": "no such run"}})
def get_run(run_id: str, store: StoreDep) -> dict:
    """A run's status and, once it ended, its metrics."""
    return _run_or_404(store, run_id)


@router.get("/{run_id}/log.csv", response_class=Response, responses={
    200: {"content": {"text/csv": {}}, "description": "one row per control cycle: t s, state, r1..r6 cm, "
          "xi1..xi6 cm, u1..u6 V, k1..k6 V/cm, f1..f6 kgf, x y z cm, alpha beta gamma deg, cond"},
    404: {"description": "no such run"}})
def get_log(run_id: str, runtime: RuntimeDep, store: StoreDep) -> Response:
    """Every control cycle of the run so far (complete rows only, as of the request); a halted
    run's last row is the halt cycle, valves zero. Streamed from the file (Content-Length
    given), whatever its size."""
    _run_or_404(store, run_id)
    header = ",".join(runtime.log_columns)
    chunks, size = open_complete_rows(store.log_path(run_id), header)
    return StreamingResponse(chunks, media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="run-{run_id}.csv"',
                                      "Content-Length": str(size)})
