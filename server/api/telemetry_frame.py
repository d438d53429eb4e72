"""The API's telemetry frame (docs/API.md websocket shape plus run_id, halt_reason, margins, pose_cmd,
payload, cond_halt, cycle, motion), built at the server's edge from the loop's plain status.
"""
from __future__ import annotations

from control_core.model.pose import pose_to_dict
from control_core.runtime.records import LoopStatus

__all__ = ["telemetry_frame"]


def telemetry_frame(status: LoopStatus) -> dict:
    """The telemetry frame of `status` (the latest cycle's record, or the loop at rest before one)."""
    rec = status.record
    common = {"warnings": list(status.warnings), "loop": dict(status.loop), "payload": status.payload.to_document(),
              "cond_halt": status.cond_halt}
    if rec is None:
        zeros = [0.0] * 6
        return {"t": 0.0, "state": status.state, "xi": zeros, "r": zeros, "u": zeros, "k": zeros, "f": zeros,
                "pose": pose_to_dict(status.pose), "cond": 0.0, **common, "run_id": status.run_id,
                "halt_reason": status.halt_reason, "margins": [[0.0, 0.0]] * 6, "pose_cmd": None,
                "cycle": 0, "motion": None}
    return {"t": rec.t, "state": rec.state, "xi": rec.xi.tolist(), "r": rec.r.tolist(), "u": rec.u.tolist(),
            "k": rec.k.tolist(), "f": rec.f.tolist(), "pose": pose_to_dict(rec.pose), "cond": rec.cond,
            **common, "run_id": rec.run_id, "halt_reason": rec.halt_reason, "margins": rec.margins.tolist(),
            "pose_cmd": pose_to_dict(rec.pose_cmd), "cycle": rec.cycle, "motion": status.motion}
