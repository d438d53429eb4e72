"""Reading the loop's telemetry frames for the 3D view (a pose document, vectors, numbers), the
view's constants, and the browser origins the view serves."""
from __future__ import annotations

import ipaddress
import socket
from typing import Any

import numpy as np

from control_core.model.pose import POSE_FIELDS, pose_from_api

#: cond(D) is shown in red from this fraction of cond_halt on.
COND_WARN_FRACTION = 0.8
#: The reason the HALT button passes to halt().
HALT_REASON = "operator halt (3D view)"

_BASE_RGB = (110, 110, 120)
_GHOST_RGB = (120, 200, 255)
_GHOST_OPACITY = 0.3
_PAYLOAD_RGB = (90, 60, 40)
_JOINT_RGB = (60, 60, 60)
_STATUS_OK_COLOUR = "#1b5e20"
_STATUS_WARN_COLOUR = "#d32f2f"
#: The frame keys the scene shows; a frame equal to the last one on these is not re-applied.
_SCENE_KEYS = ("pose", "pose_cmd", "f", "margins", "payload", "state", "cond", "cond_halt",
               "warnings", "halt_reason")
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


# --------------------------------------------------------------------------- frame reading

def pose_from_document(doc: Any) -> np.ndarray | None:
    """docs/API.md Pose {"x","y","z" cm, "alpha","beta","gamma" deg} → (6,) cm/rad, or None when
    absent or not six finite numbers."""
    if not isinstance(doc, dict):
        return None
    try:
        q = pose_from_api([float(doc[k]) for k in POSE_FIELDS])
    except (KeyError, TypeError, ValueError):
        return None
    return q if np.all(np.isfinite(q)) else None


def _vector(frame: dict, key: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """frame[key] as a float array of the given shape (NaN allowed), or None."""
    value = frame.get(key)
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    return arr if arr.shape == shape else None


def _float(frame: dict, key: str) -> float | None:
    value = frame.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def own_origins(host: str, port: int) -> list[str]:
    """The origins a browser shows for a view served on host:port: the loopback names, the bind
    address itself, and on a wildcard bind the machine's host names."""
    names = set(_LOOPBACK_NAMES)
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        names.add(host)
    else:
        if address.is_unspecified:
            names.update({socket.gethostname(), socket.getfqdn()})
        else:
            names.add(f"[{host}]" if address.version == 6 else host)
    return sorted(f"http://{name}:{port}" for name in names if name)
