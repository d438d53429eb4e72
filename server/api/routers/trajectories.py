"""POST /api/trajectories (upload: JSON samples, CSV or preset; checked off-line at once and
stored with its report), GET /api/trajectories (list, paged), GET /api/trajectories/{id}.

Worst-case cost: the upload is bounded by the body limit and limits.trajectory (samples, the
off-line check's poses and concurrency); the list one page (at most paging.MAX_LIMIT summaries
of a few hundred bytes; an indexed query and a count); GET of one trajectory its document (at
most limits.trajectory.max_samples samples) and its stored report."""
from __future__ import annotations

import json
import uuid
from typing import Callable
from urllib.parse import parse_qsl

from fastapi import APIRouter, HTTPException, Query, Request, Response

from control_core.planning.trajectory import MAX_SAMPLES, Trajectory, check_name, parse_csv_lines, parse_document

from ...operation.limits import compact_report
from ..models.runs import TRAJECTORY_CSV_HEADER, TrajectoryCreated, TrajectoryRecord, TrajectorySummary
from ...loop_host.workers import save_trajectory
from .deps import Operator, RuntimeDep, StoreDep, StrictJSONRoute, offload, offload_work, parse_json
from .paging import PAGED_200, PageDep, set_total

router = APIRouter(prefix="/api/trajectories", tags=["trajectories"], route_class=StrictJSONRoute)

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": f"a trajectory document (at most {MAX_SAMPLES} samples by default: GET /api/config "
                       "limits.trajectory; body limit console.max_body_bytes, larger → 413)",
        "content": {
            "application/json": {"schema": {"anyOf": [{"$ref": "#/components/schemas/TrajectoryDocument"},
                                                      {"$ref": "#/components/schemas/PresetDocument"}]}},
            "text/csv": {"schema": {"type": "string",
                                    "description": f"header {TRAJECTORY_CSV_HEADER} (t s; x y z cm; "
                                                   "alpha beta gamma deg), one sample per line; lines end with "
                                                   "LF or CR LF; numbers in ASCII digits"}},
        },
    }
}

_REFUSED = {
    401: {"description": "no valid token"},
    413: {"description": "body larger than the limit"},
    415: {"description": "neither application/json nor text/csv"},
    422: {"description": "invalid document: detail names the sample index (or CSV line) and the field; "
                         "errors[] also the value, the limit and its unit"},
    429: {"description": "limits.trajectory.check_concurrency off-line checks already being computed (Retry-After)"},
}


def trajectory_error(message: str, index: int | None = None, field: str | None = None) -> HTTPException:
    return HTTPException(422, detail={"message": message, "index": index, "field": field})


def parse_upload(body: bytes, content_type: str, name: str | None,
                 limits=None) -> tuple[Trajectory, str, Callable[[int], int]]:
    """A Trajectory from an upload body, with how errors name a sample: ("sample", its index) or
    ("line", its CSV line). HTTPException 415/422 naming what and where. limits: the configured
    ``[limits.trajectory]`` (samples, duration, name length, JSON nesting depth)."""
    from control_core.config import TrajectoryLimits
    limits = limits if limits is not None else TrajectoryLimits()
    if name is not None:
        check_name(name, limits.max_name_chars)
    kind = content_type.split(";")[0].strip().lower() or "application/json"
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise trajectory_error(f"the body is not UTF-8 text (byte {exc.start})") from None
    if kind == "text/csv":
        traj, lines = parse_csv_lines(text, name or "csv", limits)
        return traj, "line", lines.__getitem__
    if kind != "application/json" and not kind.endswith("+json"):
        raise HTTPException(415, detail=f"Content-Type {kind!r}: send application/json or text/csv")
    try:
        doc = parse_json(text, allow_non_finite=True, max_depth=limits.max_depth)
    except json.JSONDecodeError as exc:
        raise trajectory_error(f"malformed JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None
    if name is not None and isinstance(doc, dict):
        doc = {**doc, "name": name}
    return parse_document(doc, limits), "sample", _same_index


def _same_index(k: int) -> int:
    return k


@router.post("", status_code=201, response_model=TrajectoryCreated, openapi_extra=_UPLOAD_BODY, responses=_REFUSED)
async def upload_trajectory(request: Request, runtime: RuntimeDep, store: StoreDep, _: Operator,
                            name: str | None = Query(None, description="name to give the trajectory (text): "
                                                                       "printable, at most limits.trajectory."
                                                                       "max_name_chars characters")) -> dict:
    """Upload a trajectory (JSON samples, CSV with Content-Type text/csv, or a preset). Only a
    document that cannot be read as a trajectory is refused (422 naming the sample index or CSV
    line and the field). It is checked off-line at once with the payload and halt threshold in
    force and stored with its report, whether the check passes or not: a pose outside the
    workspace is a ``length`` violation naming the link, the time, the length and the limit; a
    failing one cannot be run. The report is stored with at most two samples more than the
    document has, besides each listed violation's worst (GET gives that; the upload's answer and
    POST /api/safety/check give them all)."""
    if name is not None:
        _query_is_utf8(request)
    body = await request.body()
    traj, _, _ = await offload_work(body, parse_upload, body, request.headers.get("content-type", ""), name,
                                               runtime.cfg.limits.trajectory)
    report = await runtime.checks.check_in_worker(traj)
    traj_id = uuid.uuid4().hex[:16]
    await save_trajectory(store, traj_id, traj, compact_report(report, len(traj.t)))
    return {"id": traj_id, "check": report, "default_tau_s": await offload(_default_tau, runtime, traj)}


def _query_is_utf8(request: Request) -> None:
    """422 when the query string's percent-encoded bytes are not UTF-8 (a lone UTF-16 surrogate
    encoded as bytes, a truncated sequence): the name would otherwise be stored with U+FFFD
    where the client's characters were."""
    try:
        parse_qsl(request.scope.get("query_string", b"").decode("latin-1"), keep_blank_values=True,
                  encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise HTTPException(422, detail={"message": f"name: the query string is not UTF-8 ({exc.reason} in its "
                                                    "percent-encoded bytes)", "index": None, "field": "name"}) from None


def _default_tau(runtime, traj: Trajectory) -> float | None:
    try:
        return runtime.checks.default_tau(traj)
    except ValueError:  # e.g. no push margin at the calibration point: no default, a run says why
        return None


@router.get("", response_model=list[TrajectorySummary], responses=PAGED_200)
def list_trajectories(store: StoreDep, page: PageDep, response: Response) -> list[dict]:
    """Stored trajectories, newest first (without their samples): one page (limit, offset;
    X-Total-Count says how many there are)."""
    set_total(response, store.count("trajectories"))
    return store.list_trajectories(page.limit, page.offset)


@router.get("/{traj_id}", response_model=TrajectoryRecord, responses={404: {"description": "no such trajectory"}})
def get_trajectory(traj_id: str, store: StoreDep, runtime: RuntimeDep) -> dict:
    """A stored trajectory (samples in s, cm, deg), its last check and its default τ."""
    record = store.get_trajectory(traj_id)
    if record is None:
        raise HTTPException(404, detail=f"no trajectory {traj_id!r}")
    return {**record, "default_tau_s": _default_tau(runtime, parse_document(record["document"]))}
