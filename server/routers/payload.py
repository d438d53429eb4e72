"""GET/PUT /api/payload: the point masses the loop's statics and the checks use."""
from __future__ import annotations

from fastapi import APIRouter

from control_core.statics import Payload

from ..models import PayloadDocument, PayloadResponse
from .deps import Authorized, RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["payload"], route_class=StrictJSONRoute)


def _document(payload: Payload) -> dict:
    return {**payload.to_document(), "total_weight_kgf": payload.weight}


@router.get("/payload", response_model=PayloadResponse)
def get_payload(runtime: RuntimeDep) -> dict:
    """The payload in force (weights kgf, positions cm in {P})."""
    return _document(runtime.loop.payload)


@router.put("/payload", response_model=PayloadResponse,
            responses={409: {"description": "a run is active"}, 401: {"description": "no valid token"}})
def put_payload(doc: PayloadDocument, runtime: RuntimeDep, _: Authorized) -> dict:
    """Set the payload in force (409 while a run is active). On the simulator the simulated
    plant carries it too."""
    payload = Payload.from_document(doc.model_dump())
    runtime.set_payload(payload)
    return _document(payload)
