"""The former home of the loop process, kept as an import path: the loop process lives in
`server.loop_host` (`process.LoopProcess`, the server's side; `child`, the loop's side;
`commands`, `shared_state`, `supervisor`)."""
from __future__ import annotations

from .loop_host.child import publish_time
from .loop_host.process import STALL_TIMEOUT_S, LoopProcess, LoopUnavailable

__all__ = ["LoopProcess", "LoopUnavailable", "STALL_TIMEOUT_S", "publish_time"]
