"""GET /api/config (the configuration in force) and GET /api/viewer (the 3D view's URL)."""
from __future__ import annotations

from fastapi import APIRouter

from control_core.runtime import loop, states
from control_core.model.pose import POSE_FIELDS, POSE_UNITS

from ..models.config import ConfigResponse, ViewerResponse
from .deps import RuntimeDep, SettingsDep, StrictJSONRoute

router = APIRouter(prefix="/api", tags=["config"], route_class=StrictJSONRoute)

#: `ConfigResponse.vocabulary`: the core's lists of names, as they are there.
VOCABULARY = {"states": loop.STATES, "run_states": loop.RUN_STATES, "motion_states": loop.MOTION_STATES,
              "active_states": loop.ACTIVE_STATES, "start_states": loop.START_STATES,
              "stream_start_states": states.STREAM_START_STATES, "tracking_states": states.TRACKING_STATES,
              "run_statuses": states.RUN_STATUSES, "controllers": loop.CONTROLLERS,
              "pose_fields": POSE_FIELDS, "pose_units": POSE_UNITS}


@router.get("/config", response_model=ConfigResponse)
def get_config(runtime: RuntimeDep, settings: SettingsDep) -> dict:
    """Platform, actuator, sensor, controller, safety and plant parameters in force, the viser
    view's URL, the halt port's URL and the server's own settings."""
    mode = runtime.mode
    halt_port = runtime.halt_port
    return {**runtime.cfg.model_dump(), "vocabulary": VOCABULARY, "viewer_url": runtime.viewer_url,
            "halt_url": runtime.halt_url, "calibration": runtime.calibrations.active_id,
            "console": {"mode": mode, "plant": settings.plant if mode == "simulator" else None,
                        "telemetry_hz": settings.telemetry_hz, "sim_speed": settings.sim_speed,
                        "max_body_bytes": settings.max_body_bytes, "control_idle_s": settings.control_idle_s,
                        "alarm_max_shelve_min": settings.alarm_max_shelve_min, "arm_timeout_s": settings.arm_timeout_s,
                        "halt_port": halt_port.port if halt_port is not None else None}}


@router.get("/viewer", response_model=ViewerResponse)
def get_viewer(runtime: RuntimeDep) -> dict:
    """URL of the viser 3D view, null when it is disabled (--no-viewer)."""
    return {"url": runtime.viewer_url}
