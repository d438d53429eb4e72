"""GET /api/workspace/map: cond(D), reachability and load margins over a grid of poses in one
plane (control_core/safety/workspace.py), computed in a worker thread.

Worst-case cost: MAX_RESOLUTION² poses (40000) through the batched statics, at most
MAP_CONCURRENCY maps at once (429 beyond, a gate apart from the off-line checks' so that a page's
map never refuses its own re-check), the answer a few MB of JSON at most."""
from __future__ import annotations

import math
import re
import threading
import time

import numpy as np
from fastapi import APIRouter, Query

from control_core.model.pose import POSE_FIELDS, POSE_UNITS
from control_core.planning.trajectory import MAX_ABS_ANGLE_DEG, MAX_ABS_POSITION_CM
from control_core.safety.workspace import MAX_RESOLUTION, MIN_RESOLUTION, PLANES, workspace_map

from ...operation.limits import CHECK_RETRY_AFTER_S, Refusal, item
from ..models.workspace import WorkspaceMap
from .deps import RuntimeDep, StrictJSONRoute, offload

router = APIRouter(prefix="/api/workspace", tags=["workspace"], route_class=StrictJSONRoute)

#: The default number of values per axis.
DEFAULT_RESOLUTION = 60
#: A decimal number as a person writes it (no hexadecimal, no digit separators), spaces around allowed.
_NUMBER = re.compile(r"\s*[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?\s*")
#: Characters of the query's text echoed in a refusal.
_ECHO_CHARS = 60
#: Maps computed at once (a gate of their own: a page's map never takes the slot of its re-check).
MAP_CONCURRENCY = 2
_maps = threading.BoundedSemaphore(MAP_CONCURRENCY)


def _echo(text: str) -> str:
    return repr(text if len(text) <= _ECHO_CHARS else text[:_ECHO_CHARS] + "…")


def parse_at(text: str) -> list[float]:
    """The query's pose, "x,y,z,alpha,beta,gamma" (cm, deg) → 6 floats; Refusal 422 naming what is
    wrong (the count, a value that is not a finite number, one past its bound) with the value and
    the limit."""
    parts = text.split(",")
    if len(parts) != 6:
        raise Refusal(422, f"at: a pose is 6 comma-separated numbers {','.join(POSE_FIELDS)} (cm, deg), got "
                           f"{len(parts)} in {_echo(text)}", [item(
                               f"at: 6 comma-separated numbers expected, got {len(parts)}", "at", text, 6, "count")])
    values = []
    for name, part in zip(POSE_FIELDS, parts):
        unit = POSE_UNITS[name]
        v = float(part) if _NUMBER.fullmatch(part) else math.nan
        if not math.isfinite(v):
            shown = _echo(part.strip())
            raise Refusal(422, f"at.{name}: {shown} is not a finite decimal number ({unit})",
                          [item(f"at.{name}: {shown} is not a finite decimal number", f"at.{name}", part[:_ECHO_CHARS],
                                None, unit)])
        limit = 90.0 if name == "beta" else MAX_ABS_ANGLE_DEG if unit == "deg" else MAX_ABS_POSITION_CM
        if abs(v) >= limit if name == "beta" else abs(v) > limit:
            msg = f"at.{name}: |{name}| = {abs(v):g} {unit} is past the bound of {limit:g} {unit}"
            raise Refusal(422, msg, [item(msg, f"at.{name}", v, limit, unit)])
        values.append(v)
    return values


def check_plane(plane: str) -> None:
    if plane not in PLANES:
        msg = f"plane: {plane!r} is not one of {', '.join(PLANES)}"
        raise Refusal(422, msg, [item(msg, "plane", plane, list(PLANES), "text")])


def check_resolution(resolution: int) -> None:
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        msg = (f"resolution: {resolution} values per axis is outside [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
        limit = MIN_RESOLUTION if resolution < MIN_RESOLUTION else MAX_RESOLUTION
        raise Refusal(422, msg, [item(msg, "resolution", resolution, limit, "count")])


@router.get("/map", response_model=WorkspaceMap, responses={
    422: {"description": "plane not one of xy, xz, yz, alpha-beta; at not 6 finite numbers within their bounds; "
                         "resolution outside [10, 200]: names the field, the value and the limit"},
    429: {"description": "MAP_CONCURRENCY (2) maps already being computed (Retry-After)"}})
async def get_map(runtime: RuntimeDep,
                  plane: str = Query("xy", description="the plane (text): xy, xz, yz or alpha-beta",
                                     json_schema_extra={"enum": list(PLANES)}),
                  at: str | None = Query(None, description="the pose the plane goes through (text): "
                                         "x,y,z,alpha,beta,gamma in cm and deg; default the current pose"),
                  resolution: int = Query(DEFAULT_RESOLUTION, description=f"values per axis (count), "
                                          f"{MIN_RESOLUTION} to {MAX_RESOLUTION}")) -> dict:
    """cond(D), reachability (every link length within its stroke) and the smallest load margin over
    a resolution × resolution grid of poses in one plane through the pose `at` (default: the
    current pose), with the payload in force. Computed in a worker thread, never on the event loop;
    at most MAP_CONCURRENCY at once, apart from the off-line checks (429 beyond). Stores nothing."""
    check_plane(plane)
    check_resolution(resolution)
    pose = parse_at(at) if at is not None else _current_pose(runtime)
    payload = runtime.loop.payload
    cond_halt = runtime.loop.thresholds()["cond_halt"]
    if not _maps.acquire(blocking=False):
        msg = f"too many workspace maps at once (at most {MAP_CONCURRENCY}): retry in {CHECK_RETRY_AFTER_S} s"
        raise Refusal(429, msg, [item(msg, None, None, MAP_CONCURRENCY, "count")],
                      headers={"Retry-After": str(CHECK_RETRY_AFTER_S)})
    try:
        t0 = time.perf_counter()
        out = await offload(workspace_map, runtime.cfg, runtime.geom, payload, pose, plane, resolution)
        elapsed = (time.perf_counter() - t0) * 1000.0
    finally:
        _maps.release()
    return {**out, "cond_halt": cond_halt, "elapsed_ms": round(elapsed, 3)}


def _current_pose(runtime) -> list[float]:
    """The latest cycle's estimated pose (cm, deg); the neutral pose before the first."""
    pose = runtime.loop.snapshot().get("pose")
    if isinstance(pose, dict) and all(isinstance(pose.get(k), (int, float)) for k in POSE_FIELDS):
        values = [float(pose[k]) for k in POSE_FIELDS]
        if np.all(np.isfinite(values)):
            return values
    return [float(v) for v in runtime.cfg.motion.neutral_pose]
