"""GET/PUT /api/payload: the point masses the loop's statics and the checks use."""
from __future__ import annotations

from fastapi import APIRouter

from control_core.model.statics import Payload

from ...operation import in_force
from ...operation.limits import check_payload
from ..models.config import PayloadDocument, PayloadResponse
from .deps import Engineer, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["payload"], route_class=StrictJSONRoute)


def _document(payload: Payload) -> dict:
    return {**payload.to_document(), "total_weight_kgf": payload.weight}


@router.get("/payload", response_model=PayloadResponse)
def get_payload(runtime: RuntimeDep) -> dict:
    """The payload in force (weights kgf, positions cm in {P})."""
    return _document(runtime.loop.payload)


@router.put("/payload", response_model=PayloadResponse,
            responses={409: {"description": "a run is active"}, 401: {"description": "no valid token"},
                       422: {"description": "a weight or position outside GET /api/config limits.payload (finite, "
                                            "weight > 0, total within the rated load, within the envelope), or a "
                                            "link left without push or pull margin at the current pose"},
                       507: {"description": "the data directory cannot be written: not stored, nothing changed"}})
def put_payload(doc: PayloadDocument, runtime: RuntimeDep, user: Engineer) -> dict:
    """Set the payload in force (409 while a run is active). Refused (422, nothing changed) when
    outside the limits of GET /api/config limits.payload or when it would leave a link without
    load margin at the current pose. On the simulator the simulated plant carries it too. It is
    stored and in force again after a restart (checked again then; 507 when it cannot be stored,
    nothing changed)."""
    masses = doc.model_dump()["masses"]
    check_payload(runtime.cfg, masses)
    runtime.control.require(user, "set payload")
    payload = Payload.from_document({"masses": masses})
    in_force.set_payload(runtime, payload)
    return _document(payload)
