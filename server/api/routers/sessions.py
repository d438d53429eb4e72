"""GET /api/sessions (every operating mode's session, newest first, paged), GET /api/sessions/{id},
GET /api/sessions/{id}/log.csv (its control cycles, streamed): server/persistence/sessions.py.

Worst-case cost: one page (at most paging.MAX_LIMIT small rows; one indexed query and a count);
one row; a log streamed from its file in chunks of persistence.LOG_CHUNK_BYTES (memory: one chunk;
its size is bounded by [logs] session_max_mb)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response, StreamingResponse

from ..models.runs import SessionRecord
from ...persistence import open_complete_rows
from .deps import RuntimeDep, StoreDep, StrictJSONRoute
from .paging import PAGED_200, PageDep, set_total

router = APIRouter(prefix="/api/sessions", tags=["sessions"], route_class=StrictJSONRoute)


@router.get("", response_model=list[SessionRecord], responses=PAGED_200)
def list_sessions(store: StoreDep, page: PageDep, response: Response) -> list[dict]:
    """The sessions of park, engage, move and stream, newest first: one page (limit, offset;
    X-Total-Count says how many there are)."""
    set_total(response, store.count_sessions())
    return store.list_sessions(page.limit, page.offset)


def _session_or_404(store, session_id: str) -> dict:
    session = store.get_session(session_id)
    if session is None:
        raise HTTPException(404, detail=f"no session {session_id[:80]!r}")
    return session


@router.get("/{session_id}", response_model=SessionRecord, responses={404: {"description": "no such session"}})
def get_session(session_id: str, store: StoreDep) -> dict:
    """A session: kind, who commanded it, its times, end state and halt reason, rows logged."""
    return _session_or_404(store, session_id)


@router.get("/{session_id}/log.csv", response_class=Response, responses={
    200: {"content": {"text/csv": {}}, "description": "one row per control cycle, the columns of a run's "
          "log.csv (t_s is 0): t_s, cycle, state, r1_cm.., xi1_cm.., u_cmd1_V.., u1_V.., k1_V_per_cm.., "
          "f1_kgf.., push_margin1_kgf.., pull_margin1_kgf.., x_cm y_cm z_cm, alpha_deg beta_deg gamma_deg, cond, "
          "calibration"},
    404: {"description": "no such session"}})
def get_session_log(session_id: str, runtime: RuntimeDep, store: StoreDep) -> Response:
    """Every control cycle of the session logged so far (complete rows only, as of the request); a
    halted session's last row is the halt cycle. Streamed from the file (Content-Length given)."""
    session = _session_or_404(store, session_id)
    header = ",".join(runtime.log_columns)
    chunks, size = open_complete_rows(store.session_log_path(session["id"]), header)
    return StreamingResponse(chunks, media_type="text/csv",
                             headers={"Content-Disposition": f'attachment; filename="session-{session["id"]}.csv"',
                                      "Content-Length": str(size)})
