"""POST /api/calibrations: make a calibration, from the console's standard excitation or from
logged runs (server/operation/calibrating.py). The records are read with GET
/api/calibrations[/{id}].

Worst-case cost: the excitation's build and off-line check (about 11,000 poses, each part tried
at most three sizes) in the request; the run and the identification afterwards, in the loop and
in a worker process."""
from __future__ import annotations

from fastapi import APIRouter

from ..models.calibrating import CalibrationCreated, CalibrationRequest
from .deps import Operator, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api/calibrations", tags=["calibrations"], route_class=StrictJSONRoute)


@router.post("", status_code=202, response_model=CalibrationCreated, responses={
    401: {"description": "no valid token"},
    404: {"description": "a run of run_ids does not exist"},
    409: {"description": "the excitation: the console is not in a state a run starts from (idle, done, parked, "
                         "holding); run_ids: a run is still active"},
    422: {"description": "not exactly one of excitation and run_ids, or no excitation passes the safety check "
                         "with the payload in force (errors[] one per violation)"}})
def make_calibration(req: CalibrationRequest, runtime: RuntimeDep, user: Operator) -> dict:
    """Start a calibration: ``excitation`` runs the standard excitation like a run (constant
    gain k*, it halts like any run), then identifies; ``run_ids`` identifies from those runs'
    logs. Status exciting → identifying → done | refused | failed."""
    if req.excitation is not None:
        with runtime.control.motion(user, "calibrate"):
            return {"id": runtime.calibrator.start_excitation(req.excitation), "status": "exciting"}
    return {"id": runtime.calibrator.start_identification(req.run_ids), "status": "identifying"}
