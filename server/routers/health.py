"""GET /api/health."""
from __future__ import annotations

from fastapi import APIRouter

from ..models import HealthResponse
from .deps import StrictJSONRoute

router = APIRouter(prefix="/api", tags=["health"], route_class=StrictJSONRoute)


@router.get("/health", response_model=HealthResponse)
def health() -> dict:
    """The server answers."""
    return {"status": "ok"}
