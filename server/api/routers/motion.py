"""Operating modes (docs/API.md, "Additions"): POST /api/park, /api/engage, /api/move,
/api/stream/start, /api/stream/stop (token), and WS /ws/stream (targets; the token first).

Each command answers 409 with the reason where the state does not allow it. A move's target and
its whole generated path are checked off-line first (the safety report's rules); a target or
path that fails → 422 with the violations, nothing moves. Streamed targets are checked on-line
by the loop's envelope; one outside it is not followed (the reply says why)."""
from __future__ import annotations

import asyncio
import json
import logging
import time

import numpy as np
from fastapi import APIRouter, HTTPException, WebSocket
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from control_core.control.laws import ParameterLimitError
from control_core.model.pose import pose_from_dict
from control_core.runtime.modes import canonical_source

from ..auth import user_of_token
from ...operation.limits import Refusal, check_run_parameters, item, parameter_items
from ..models.motion import (ModeRequest, MotionAnswer, MoveRequest, StreamAcceptAnswer, StreamAcceptRequest,
                             StreamStartRequest, WsStreamAuth, WsStreamTarget)
from ..stream_ws import WS_SOURCE, next_session_id
from .deps import Operator, RuntimeDep, StrictJSONRoute, parse_json

log = logging.getLogger(__name__)

router = APIRouter(prefix="/api", tags=["motion"], route_class=StrictJSONRoute)
ws_router = APIRouter(tags=["motion"])

#: Longest websocket message on /ws/stream, characters (a pose needs about 120).
MAX_STREAM_MESSAGE = 1024
_409 = {409: {"description": "the console's state does not allow it (the reason in detail)"},
        401: {"description": "no valid token"}}


def _pose_q(pose) -> np.ndarray:
    """API Pose (cm, deg) → the loop's units (cm, rad)."""
    return pose_from_dict(pose.model_dump())


def _refused(exc: ValueError) -> Exception:
    """422 for a value the loop refused: with its items (field, value, limit, unit) when it names
    them (a controller parameter outside [limits.controller]), else its message."""
    if isinstance(exc, ParameterLimitError):
        return Refusal(422, str(exc), parameter_items(exc.items))
    return HTTPException(422, detail={"message": str(exc), "violations": []})


def _check_path(runtime, q: np.ndarray, speed_scale: float, what: str) -> None:
    """The off-line check along the generated path to ``q``: 422 with its violations on failure."""
    try:
        report = runtime.checks.check_motion(q, speed_scale)
    except ValueError as exc:
        raise _refused(exc) from None
    if not report["ok"]:
        raise HTTPException(422, detail={
            "message": report.get("message") or f"the path {what} fails the safety check "
                       f"({report.get('violation_count', len(report['violations']))} violation(s))",
            "violations": report["violations"]})


@router.post("/park", response_model=MotionAnswer, responses=_409)
def park(runtime: RuntimeDep, user: Operator, req: ModeRequest | None = None) -> dict:
    """From wherever the platform is to the park pose (config): parking → parked, valves zero there."""
    with runtime.control.motion(user, "park"):
        runtime.note_command("park", user.name)
        try:
            runtime.loop.park(feedforward=(req or ModeRequest()).feedforward)
        except ValueError as exc:
            raise _refused(exc) from None
    return {"state": runtime.loop.state}


@router.post("/engage", response_model=MotionAnswer, responses={
    **_409, 422: {"description": "the path to the neutral pose fails the check (detail.violations)"}})
def engage(runtime: RuntimeDep, user: Operator, req: ModeRequest | None = None) -> dict:
    """To the neutral pose (config): moving → holding there, closed-loop."""
    with runtime.control.motion(user, "engage"):
        runtime.note_command("engage", user.name)
        _check_path(runtime, runtime.neutral_pose(), 1.0, "to the neutral pose")
        try:
            runtime.loop.engage(feedforward=(req or ModeRequest()).feedforward)
        except ValueError as exc:
            raise _refused(exc) from None
    return {"state": runtime.loop.state}


@router.post("/move", response_model=MotionAnswer, responses={
    **_409, 422: {"description": "the target or its path is not admissible (detail.violations)"}})
def move(req: MoveRequest, runtime: RuntimeDep, user: Operator) -> dict:
    """A jerk-limited move to the pose at ``speed_scale`` of the limits: moving → holding there."""
    with runtime.control.motion(user, "move"):
        runtime.note_command("move", user.name)
        q = _pose_q(req.pose)
        _check_path(runtime, q, req.speed_scale, "to the pose")
        try:
            runtime.loop.move(q, req.speed_scale, feedforward=req.feedforward)
        except ValueError as exc:
            raise _refused(exc) from None
    return {"state": runtime.loop.state}


@router.post("/stream/start", response_model=MotionAnswer, responses={
    **_409, 422: {"description": "a gain or τ outside GET /api/config limits.controller (the limits of a run; "
                                 "errors[] names field, value, limit and unit)"}})
def stream_start(req: StreamStartRequest, runtime: RuntimeDep, user: Operator) -> dict:
    """From holding: follow streamed targets (WS /ws/stream; UDP with serve --stream-udp) → streaming.
    The constant gain must be within limits.controller's [gain_min_k_star, gain_max_k_star]·k* and
    τ within [tau_min_s, tau_max_s], as for a run (422 otherwise, nothing changed). Without τ the
    stream's τ is (49)'s at the pose held, never an earlier stream's."""
    check_run_parameters(runtime.cfg, req.gain, req.tau)
    source = _check_source(req.source)
    with runtime.control.motion(user, "stream start"):
        runtime.note_command("stream", user.name)
        try:
            runtime.loop.stream_start(req.controller, req.gain, req.tau, None if source == WS_SOURCE else source,
                                      feedforward=req.feedforward)
        except ValueError as exc:
            raise _refused(exc) from None
    runtime.stream_gate.start(source)
    if runtime.stream_udp is not None:
        runtime.stream_udp.follow(source)
    return {"state": runtime.loop.state}


@router.post("/stream/source/accept", response_model=StreamAcceptAnswer, responses={
    **_409, 422: {"description": "source is not udp:HOST:PORT (field, value, limit, unit in errors[])"}})
def stream_accept(runtime: RuntimeDep, user: Operator, req: StreamAcceptRequest | None = None) -> dict:
    """While streaming: follow another source from now on — ``{"source": "udp:HOST:PORT"}`` (a
    sender restarted on another port), or with no body / ``{"source": null}`` the first sender
    from now on. The source given up is named in the answer and journaled; 409 when not
    streaming."""
    source = _check_source(req.source if req is not None else None)
    if source is None and runtime.stream_gate.active:
        source = WS_SOURCE   # a "ws" stream takes the next websocket session, never a UDP sender
    runtime.control.require(user, "stream source accept")
    try:
        previous = runtime.loop.stream_accept(None if source == WS_SOURCE else source)
    except ValueError as exc:
        raise _refused(exc) from None
    runtime.stream_gate.accept(source)
    if runtime.stream_udp is not None:
        runtime.stream_udp.follow(source)
    log.info("stream source accepted: %s (was %s)", source or "the next sender", previous)
    return {"state": runtime.loop.state, "source": source, "previous": previous}


@router.post("/stream/stop", response_model=MotionAnswer, responses=_409)
def stream_stop(runtime: RuntimeDep, user: Operator) -> dict:
    """streaming → holding where the platform is."""
    runtime.control.require(user, "stream stop")
    runtime.loop.stream_stop()
    runtime.stream_gate.stop()
    if runtime.stream_udp is not None:
        runtime.stream_udp.idle()
    return {"state": runtime.loop.state}


def _check_source(source: str | None) -> str | None:
    """A named stream source in its canonical form; Refusal 422 naming the field otherwise."""
    if source is None or source == WS_SOURCE:
        return source
    try:
        return canonical_source(source)
    except ValueError as exc:
        raise Refusal(422, str(exc), [item(str(exc), "source", source[:64], "udp:IPv4:PORT (PORT 1-65535) or ws",
                                           "text")]) from None


async def _reply(ws: WebSocket, message: dict) -> None:
    try:
        await asyncio.wait_for(ws.send_text(json.dumps(message)), timeout=1.0)
    except Exception:  # a client that does not read its replies only misses them
        pass


@ws_router.websocket("/ws/stream")
async def stream(ws: WebSocket, runtime: RuntimeDep) -> None:
    """Targets: the first message ``{"token": str}``, then one ``{"pose": Pose}`` per target.
    Replies only when a target is not followed: ``{"followed": false, "reason": str}``, or
    ``{"error": str}`` for a message that is not a target."""
    await ws.accept()
    try:
        first = await asyncio.wait_for(ws.receive_text(), timeout=5.0)
        auth = WsStreamAuth.model_validate(parse_json(first[:MAX_STREAM_MESSAGE]))
    except Exception:
        await ws.close(code=1008, reason="the first message must be {\"token\": ...}")
        return
    user = user_of_token(ws.app, auth.token)
    if user is None:
        await ws.close(code=1008, reason="a valid token is required")
        return
    if not user.may("operator"):
        await ws.close(code=1008, reason=f"streaming targets needs the operator role; {user.name} is a {user.role}")
        return
    client = ws.client
    source = f"ws:{client.host}:{client.port}" if client else "ws"
    session = next_session_id()   # this connection: what a "ws" stream binds
    event_loop = asyncio.get_running_loop()

    def reply_soon(message: dict) -> None:   # from the forwarder's thread
        try:
            asyncio.run_coroutine_threadsafe(_reply(ws, message), event_loop)
        except RuntimeError:   # the server's event loop has ended: nobody left to tell
            pass

    while True:
        message = await ws.receive()
        arrived = time.monotonic()   # the target's arrival, for the console's stream latency
        if message["type"] == "websocket.disconnect":
            return
        text = message.get("text")
        if text is None or len(text) > MAX_STREAM_MESSAGE:
            await _reply(ws, {"error": f"a target is a JSON text message of at most {MAX_STREAM_MESSAGE} characters"})
            continue
        try:
            target = WsStreamTarget.model_validate(parse_json(text))
        except (ValueError, ValidationError, RecursionError) as exc:
            await run_in_threadpool(runtime.loop.stream_dropped, 1)
            await _reply(ws, {"error": f"not a target {{\"pose\": Pose}}: {str(exc)[:200]}"})
            continue
        if not runtime.control.holds(user.name):
            await _reply(ws, {"followed": False, "reason": f"{user.name} is not in control "
                              f"({runtime.control.holder or 'nobody'} is): only the holder's targets are followed"})
            continue
        refused = runtime.stream_gate.admit(session, user.name) if runtime.loop.state == "streaming" else None
        if refused is not None:   # another session's stream: dropped here, counted, never a target
            await run_in_threadpool(runtime.loop.stream_dropped, 1)
            await _reply(ws, {"followed": False, "reason": refused})
            continue
        # Queued for the forwarder's thread: the next message is read (and stamped) at once.
        runtime.stream_forwarder.submit(_pose_q(target.pose), source, arrived, reply_soon)
