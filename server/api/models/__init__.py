"""The console's API and telemetry messages (docs/API.md), as pydantic models, one module per API
area: `common` (base classes, the core's literals, the error shape, the pose), `runs`
(trajectories, safety check, thresholds, runs, experiments), `calibrations`, `config` (payload, configuration,
vocabulary, health, halt, 3D view), `motion` (operating modes and the stream), `telemetry`
(state, timing, the websocket frame), `operators` (users, control authority, alarms).

Every field has a description with its unit (cm, deg, kgf, s, V, V/cm, Hz, ms; "dimensionless"
or "text" where there is none), so FastAPI's OpenAPI page documents all of it. Request models
are strict (no string-to-number coercion) and refuse NaN and infinities; the websocket sends
exactly `TelemetryFrame`.
"""
from __future__ import annotations

from .common import ErrorResponse
from .motion import WsStreamAuth, WsStreamTarget
from .runs import PresetDocument, TrajectoryDocument
from .telemetry import TelemetryFrame, WsHaltMessage

#: The modules of the package (tests walk them for every model).
MODULES = ("common", "runs", "config", "motion", "telemetry", "operators", "calibrations")

# Models that no HTTP route names (request bodies parsed by the core, websocket messages), added
# to the OpenAPI components so that the page documents them too.
SCHEMA_ONLY_MODELS = (TrajectoryDocument, PresetDocument, TelemetryFrame, WsHaltMessage, WsStreamAuth,
                      WsStreamTarget, ErrorResponse)
