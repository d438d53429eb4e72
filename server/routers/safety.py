"""POST /api/safety/check (off-line check, stores and runs nothing) and GET/PUT
/api/safety/threshold (the on-line halt threshold on cond(D) and the warning rate)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException

from control_core.errors import ControlCoreError
from control_core.statics import Payload
from control_core.trajectory import parse_document

from ..models import SafetyCheckRequest, SafetyReport, Thresholds, ThresholdsUpdate, TrajectoryErrorDetail
from .deps import Authorized, RuntimeDep, StrictJSONRoute, offload

router = APIRouter(prefix="/api/safety", tags=["safety"], route_class=StrictJSONRoute)


@router.post("/check", response_model=SafetyReport,
             responses={422: {"model": TrajectoryErrorDetail, "description": "invalid trajectory, payload or dt"}})
async def check(req: SafetyCheckRequest, runtime: RuntimeDep) -> dict:
    """The safety report of a trajectory and a payload (default: the one in force), along the
    whole trajectory at every dt (default: one control period). Stores and runs nothing."""
    traj = await offload(parse_document, req.trajectory)
    payload = Payload.from_document(req.payload.model_dump()) if req.payload is not None else None
    try:
        return await runtime.check_in_worker(traj, payload=payload, dt=req.dt, cond_halt=req.cond_halt)
    except ControlCoreError:
        raise
    except ValueError as exc:  # too many control periods for this dt
        raise HTTPException(422, detail={"message": str(exc)}) from None


@router.get("/threshold", response_model=Thresholds)
def get_threshold(runtime: RuntimeDep) -> dict:
    """The on-line halt threshold on cond(D) and the warning rate in force."""
    return runtime.loop.thresholds()


@router.put("/threshold", response_model=Thresholds, responses={401: {"description": "no valid token"}})
def put_threshold(update: ThresholdsUpdate, runtime: RuntimeDep, _: Authorized) -> dict:
    """Set the threshold and/or the rate (finite; cond_halt > 1, cond_rate_warn > 0); the loop
    uses them from its next cycle."""
    try:
        runtime.loop.set_thresholds(cond_halt=update.cond_halt, cond_rate_warn=update.cond_rate_warn)
    except ValueError as exc:  # the loop's own check (the model checks first)
        raise HTTPException(422, detail={"message": str(exc)}) from None
    return runtime.loop.thresholds()
