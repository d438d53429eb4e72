"""GET /api/health: the server answers; the halt port's listener and its restarts."""
from __future__ import annotations

from fastapi import APIRouter, Request

from ..models.config import HealthResponse
from .deps import StrictJSONRoute

router = APIRouter(prefix="/api", tags=["health"], route_class=StrictJSONRoute)


@router.get("/health", response_model=HealthResponse)
def health(request: Request) -> dict:
    """The server answers; with the halt port on, its listener's state, restarts and halts."""
    runtime = getattr(request.app.state, "runtime", None)
    halt_port = getattr(runtime, "halt_port", None)
    return {"status": "ok", "halt_port": halt_port.status() if halt_port is not None else None}
