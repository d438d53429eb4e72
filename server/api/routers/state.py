"""GET /api/state: mode, console state, halt reason, estimated pose, current run."""
from __future__ import annotations

from fastapi import APIRouter

from ..models.telemetry import StateResponse, TimingResponse
from ..stream_ws import with_gate
from .deps import RuntimeDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["state"], route_class=StrictJSONRoute)


@router.get("/state", response_model=StateResponse)
def get_state(runtime: RuntimeDep) -> dict:
    """The console's state now (the pose is the latest cycle's on-line estimate, cm and deg)."""
    loop = runtime.loop
    snap = with_gate(loop.snapshot(), runtime.stream_gate)
    motion = snap.get("motion") or {}
    return {"mode": loop.mode, "state": loop.state, "halt_reason": loop.halt_reason,
            "pose": snap.get("pose"), "run_id": snap.get("run_id"), "stream": motion.get("stream")}


@router.get("/timing", response_model=TimingResponse)
def get_timing(runtime: RuntimeDep) -> dict:
    """Period, jitter (p50, p99, max) and overruns of the real-time loop."""
    return runtime.loop.timing()
