"""What a run records about the conditions it ran with, and what changed since (docs/API.md, "Run
records").

A run's ``spec`` (stored with it, server/persistence/database.py) carries: the trajectory (id, name
and ``trajectory_sha256``, the sha256 of its canonical form), the controller and its parameter (gain
in V/cm, or τ in s with ``tau_source``: "given" by the request or "default" of eq. (49)), the
feedforward flag, the payload and the on-line thresholds in force, the calibration in force
(``calibration_id``, null while none is active), ``config_sha256`` (the sha256 of the canonical form
of the configuration the console loaded) and ``software_version``.

The canonical form of a document is its JSON with sorted keys, no spaces, numbers as Python writes
them (``json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)``), UTF-8.
"""
from __future__ import annotations

import hashlib
import json
import math
from importlib import metadata
from typing import Any

__all__ = ["canonical_sha256", "config_sha256", "software_version", "run_spec_document", "changes_since"]


def canonical_sha256(doc: Any) -> str:
    """sha256 (hex) of a JSON document's canonical form (sorted keys, no spaces, UTF-8)."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def config_sha256(cfg) -> str:
    """sha256 of the canonical form of the loaded configuration (every table, as JSON)."""
    return canonical_sha256(cfg.model_dump(mode="json"))


def software_version() -> str:
    """The console's version (the installed stewart-console distribution), "unknown" when not installed."""
    try:
        return metadata.version("stewart-console")
    except metadata.PackageNotFoundError:
        return "unknown"


def payload_weight(doc: dict | None) -> float:
    """Total weight of a payload document, kgf (0 for none)."""
    masses = (doc or {}).get("masses") or []
    return float(sum(float(m.get("weight_kgf", 0.0)) for m in masses if isinstance(m, dict)))


def run_spec_document(*, trajectory_id: str, trajectory: dict, trajectory_name: str, controller: str,
                      gain: float | None, tau: float | None, tau_given: bool, feedforward: bool, payload: dict,
                      thresholds: dict, calibration_id: str | None, cfg) -> dict:
    """The spec stored with a run: everything it ran with (module docstring)."""
    return {"trajectory_id": trajectory_id, "trajectory_name": trajectory_name,
            "trajectory_sha256": canonical_sha256(trajectory), "controller": controller, "gain": gain,
            "tau": tau, "tau_source": None if tau is None else ("given" if tau_given else "default"),
            "feedforward": bool(feedforward), "payload": payload, "payload_kgf": payload_weight(payload),
            "thresholds": {k: thresholds[k] for k in ("cond_halt", "cond_rate_warn") if k in thresholds},
            "calibration_id": calibration_id, "config_sha256": config_sha256(cfg),
            "software_version": software_version()}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)
    return a == b


def _payload_masses_text(doc: dict | None) -> str:
    masses = (doc or {}).get("masses") or []
    if not masses:
        return "none, the bare platform"
    return "; ".join(f"{float(m['weight_kgf']):g} kgf at ({', '.join(f'{float(v):g}' for v in m['position_cm'])}) cm"
                     for m in masses)


def changes_since(then: dict, now: dict) -> list[dict]:
    """What differs between a run's spec (``then``) and the conditions in force (``now``, the same
    keys): one item per change, {"what": payload | thresholds.cond_halt | ... | configuration |
    trajectory | calibration | software_version, "then", "now", "message"}."""
    out: list[dict] = []
    if not _same(then.get("payload") or {"masses": []}, now.get("payload") or {"masses": []}):
        out.append({"what": "payload", "then": then.get("payload"), "now": now.get("payload"),
                    "message": f"payload changed since: {payload_weight(then.get('payload')):g} → "
                               f"{payload_weight(now.get('payload')):g} kgf (then {_payload_masses_text(then.get('payload'))}; "
                               f"now {_payload_masses_text(now.get('payload'))})"})
    for key, unit in (("cond_halt", ""), ("cond_rate_warn", " 1/s")):
        a, b = (then.get("thresholds") or {}).get(key), (now.get("thresholds") or {}).get(key)
        if a is not None and b is not None and not _same(float(a), float(b)):
            out.append({"what": f"thresholds.{key}", "then": a, "now": b,
                        "message": f"threshold {key}: then {a:g}{unit}, now {b:g}{unit}"})
    for key, what in (("config_sha256", "configuration"), ("trajectory_sha256", "trajectory"),
                      ("calibration_id", "calibration"), ("software_version", "software_version")):
        a, b = then.get(key), now.get(key)
        if key in then and a != b:
            text = {"configuration": "the configuration changed (sha256 " + f"{str(a)[:12]} → {str(b)[:12]})",
                    "trajectory": "the stored trajectory differs from the one run",
                    "calibration": f"calibration: then {a or 'none'}, now {b or 'none'}",
                    "software_version": f"software version: then {a}, now {b}"}[what]
            out.append({"what": what, "then": a, "now": b, "message": text})
    return out
