"""GET /api/calibrations, GET /api/calibrations/{id}, GET /api/calibrations/{id}/document,
POST /api/calibrations/import, POST /api/calibrations/{id}/activate, DELETE /api/calibrations/active
(docs/API.md "Calibrations"; the link model: docs/SPEC.md section 12b).

Worst-case cost: the list reads every record of ``<data>/calibrations/`` (a few kB each); the
others one record. Activation sends one command to the loop."""
from __future__ import annotations

import re
from typing import Any

from fastapi import APIRouter, Body, Response

from ..models.calibrations import CalibrationActive, CalibrationRecord
from .deps import Operator, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api/calibrations", tags=["calibrations"], route_class=StrictJSONRoute)

_404 = {404: {"description": "no such calibration"}}
_CHANGE = {401: {"description": "no valid token"},
           409: {"description": "a run or a motion is under way (the calibration changes in idle, done, parked, "
                                "holding and halted), another operator holds control, or the calibration has no "
                                "document (not done)"}}


@router.get("", response_model=list[CalibrationRecord])
def list_calibrations(runtime: RuntimeDep) -> list[dict]:
    """Every calibration, newest first, each with whether it is in force."""
    return runtime.calibrations.list()


@router.get("/active", response_model=CalibrationActive)
def get_active(runtime: RuntimeDep) -> dict:
    """The calibration in force (null: nominal)."""
    return {"calibration": runtime.calibrations.active_id}


@router.delete("/active", response_model=CalibrationActive, responses=_CHANGE)
def deactivate(runtime: RuntimeDep, user: Operator) -> dict:
    """Back to the nominal Table 1 model: the gain, τ, the feedforward and the off-line checks."""
    runtime.control.require(user, "deactivate the calibration")
    runtime.calibrations.deactivate()
    return {"calibration": None}


@router.post("/import", status_code=201, response_model=CalibrationRecord, responses={
    401: {"description": "no valid token"},
    409: {"description": "a different calibration with that id is stored already"},
    422: {"description": "not a valid calibration document (the field named: errors[0].field)"}})
def import_document(runtime: RuntimeDep, user: Operator, document: dict[str, Any] = Body(
        description='a calibration document (format "stewart-calibration/1")')) -> dict:
    """Store a calibration document (GET /api/calibrations/{id}/document of another console, or
    ``calibrate --out``) as a finished calibration; not put in force."""
    return runtime.calibrations.import_document(document)


@router.get("/{cal_id}", response_model=CalibrationRecord, responses=_404)
def get_calibration(cal_id: str, runtime: RuntimeDep) -> dict:
    """A calibration: status, reason, runs, parameters with their 95 % intervals, fit."""
    return runtime.calibrations.get(cal_id)


@router.get("/{cal_id}/document", responses={**_404, 409: {"description": "not done: no document"},
                                             200: {"description": "the calibration document (JSON)"}})
def get_document(cal_id: str, runtime: RuntimeDep, response: Response) -> dict:
    """The calibration document of a finished calibration (for ``--calibration FILE``)."""
    document = runtime.calibrations.document(cal_id)
    safe_name = re.sub(r"[^A-Za-z0-9._-]", "_", cal_id)   # a header carries latin-1 only
    response.headers["Content-Disposition"] = f'attachment; filename="{safe_name}.json"'
    return document


@router.post("/{cal_id}/activate", response_model=CalibrationRecord, responses={**_404, **_CHANGE, 422: {
    "description": "its document does not fit the configuration in force"}})
def activate(cal_id: str, runtime: RuntimeDep, user: Operator) -> dict:
    """Put a finished calibration in force: the computed-force gain and its τ, the feedforward
    and the off-line checks (load margins with friction, valve speeds) use its model from the
    next run or motion on."""
    runtime.control.require(user, "activate a calibration")
    return runtime.calibrations.activate(cal_id)
