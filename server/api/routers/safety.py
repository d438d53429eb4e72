"""POST /api/safety/check (off-line check, stores and runs nothing) and GET/PUT
/api/safety/threshold (the on-line halt threshold on cond(D) and the warning rate)."""
from __future__ import annotations

from fastapi import APIRouter

from control_core.model.statics import Payload
from control_core.planning.trajectory import parse_document

from ...operation import in_force
from ...operation.limits import check_payload, check_thresholds
from ..models.runs import SafetyCheckRequest, SafetyReport, Thresholds, ThresholdsUpdate
from .deps import Engineer, RuntimeDep, StrictJSONRoute, offload

router = APIRouter(prefix="/api/safety", tags=["safety"], route_class=StrictJSONRoute)


def _check_inputs(req: SafetyCheckRequest, runtime):
    """The trajectory and payload of a check request, each within the limits."""
    cfg = runtime.cfg
    traj = parse_document(req.trajectory, cfg.limits.trajectory)
    payload = None
    if req.payload is not None:
        masses = req.payload.model_dump()["masses"]
        check_payload(cfg, masses)
        payload = Payload.from_document({"masses": masses})
    if req.cond_halt is not None:
        check_thresholds(cfg, req.cond_halt, None)
    return traj, payload


@router.post("/check", response_model=SafetyReport, responses={
    422: {"description": "invalid trajectory, payload, dt or cond_halt, or more poses (duration / dt + 1) than "
                         "GET /api/config limits.trajectory.check_max_poses"},
    429: {"description": "limits.trajectory.check_public_concurrency checks already being computed (Retry-After)"}})
async def check(req: SafetyCheckRequest, runtime: RuntimeDep) -> dict:
    """The safety report of a trajectory and a payload (default: the one in force), along the
    whole trajectory at every dt (default: one control period). Stores and runs nothing. At most
    limits.trajectory.check_max_poses poses (422 beyond) and check_public_concurrency such checks
    at once (429 with Retry-After beyond); parsed and computed off the event loop."""
    traj, payload = await offload(_check_inputs, req, runtime)
    return await runtime.checks.check_in_worker(traj, payload=payload, dt=req.dt, cond_halt=req.cond_halt, public=True)


@router.get("/threshold", response_model=Thresholds)
def get_threshold(runtime: RuntimeDep) -> dict:
    """The on-line halt threshold on cond(D) and the warning rate in force."""
    return runtime.loop.thresholds()


@router.put("/threshold", response_model=Thresholds, responses={
    401: {"description": "no valid token"},
    409: {"description": "during a run, cond_halt below the running trajectory's cond(D) still ahead: names the "
                         "trajectory time at which it would halt (send force: true to set it anyway)"},
    422: {"description": "a threshold outside GET /api/config limits.thresholds"},
    507: {"description": "the data directory cannot be written: not stored, nothing changed"}})
def put_threshold(update: ThresholdsUpdate, runtime: RuntimeDep, user: Engineer) -> dict:
    """Set the threshold and/or the rate, within GET /api/config limits.thresholds (422 outside);
    the loop uses them from its next cycle. During a run, a cond_halt below the cond(D) the
    running trajectory still reaches is refused (409 naming the time it would halt) unless the
    request says "force": true. They are stored and in force again after a restart (checked
    again then; 507 when they cannot be stored, nothing changed)."""
    check_thresholds(runtime.cfg, update.cond_halt, update.cond_rate_warn)
    runtime.control.require(user, "set thresholds")
    if update.cond_halt is not None and not update.force:
        runtime.checks.check_halt_lowering(update.cond_halt)
    return in_force.set_thresholds(runtime, update.cond_halt, update.cond_rate_warn)
