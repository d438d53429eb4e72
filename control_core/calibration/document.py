"""A calibration document: the identified link model of one platform, with its evidence.

The JSON form (docs/API.md "Calibrations", docs/SPEC.md section 12b)::

    {"format": "stewart-calibration/1", "id": "cal-…", "created": ISO time,
     "config_hash": sha256 of the configuration it was identified on, "payload": {…},
     "run_ids": [...],
     "parameters": {"p_s_kgf_cm2": {"value": v, "ci95": [lo, hi], "determined": true},
                    "valve_lag_s": {…},
                    "links": [six × {"c_w_push": {…}, "c_w_pull": {…}, "coulomb_friction_kgf": {…},
                                     "viscous_friction_kgf_s_cm": {…}, "deadband_v": {…},
                                     "null_offset_v": {…}}]},
     "fit": {"fit_pct": [six numbers], "validation": "how the fit % was measured"}}

A value marked ``"determined": false`` (the data could not pin it down: its interval is wide) is
not used: the model keeps the nominal value there, so an undetermined value never acts as a
confident number. Pure: no server, no network.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from ..config import ActuatorConfig
from ..model.link_model import LINK_PARAMETERS, SHARED_PARAMETERS, LinkModel

__all__ = ["FORMAT", "Estimate", "CalibrationDocument", "DocumentError"]

FORMAT = "stewart-calibration/1"
LINK_NAMES = tuple(doc for _f, doc, _u, _l in LINK_PARAMETERS)
SHARED_NAMES = tuple(doc for _f, doc, _u in SHARED_PARAMETERS)


class DocumentError(ValueError):
    """A calibration document that is malformed or physically impossible; the message names the
    field (a JSON path such as ``parameters.links[3].c_w_pull.value``) and the value."""


@dataclass(frozen=True)
class Estimate:
    """One identified value with its 95 % interval; ``determined`` False when the data could not
    determine it (then it is reported, never used)."""

    value: float
    ci95: tuple[float, float]
    determined: bool = True

    def to_json(self) -> dict[str, Any]:
        return {"value": self.value, "ci95": [self.ci95[0], self.ci95[1]], "determined": self.determined}

    @classmethod
    def from_json(cls, obj: Any, where: str) -> "Estimate":
        if isinstance(obj, (int, float)) and not isinstance(obj, bool):
            obj = {"value": obj, "ci95": [obj, obj]}
        if not isinstance(obj, Mapping):
            raise DocumentError(f"{where}: expected an object with value and ci95, got {type(obj).__name__}")
        value = _number(obj.get("value"), f"{where}.value")
        ci = obj.get("ci95")
        if not (isinstance(ci, (list, tuple)) and len(ci) == 2):
            raise DocumentError(f"{where}.ci95: expected [low, high], got {ci!r}")
        lo, hi = (_number(c, f"{where}.ci95[{i}]", allow_inf=True) for i, c in enumerate(ci))
        if not lo <= hi:
            raise DocumentError(f"{where}.ci95: low {lo:g} is above high {hi:g}")
        determined = obj.get("determined", True)
        if not isinstance(determined, bool):
            raise DocumentError(f"{where}.determined: expected true or false, got {determined!r}")
        return cls(value, (lo, hi), determined)


def _number(v: Any, where: str, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DocumentError(f"{where}: expected a number, got {v!r}")
    v = float(v)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise DocumentError(f"{where}: {v!r} is not a finite number")
    return v


@dataclass(frozen=True)
class CalibrationDocument:
    """The parsed document. ``shared``: {name: Estimate} for p_s and the valve lag; ``links``: six
    {name: Estimate}; ``meta``: id, created, config_hash, payload, run_ids, fit (as given)."""

    id: str
    shared: dict[str, Estimate]
    links: tuple[dict[str, Estimate], ...]
    meta: dict[str, Any]

    @classmethod
    def from_json(cls, obj: Any, act: ActuatorConfig) -> "CalibrationDocument":
        """Parse and validate; the model it describes must be physically possible (checked by
        building it). Raises DocumentError naming the field."""
        if not isinstance(obj, Mapping):
            raise DocumentError(f"a calibration document is a JSON object, got {type(obj).__name__}")
        if obj.get("format") != FORMAT:
            raise DocumentError(f"format: expected {FORMAT!r}, got {obj.get('format')!r}")
        doc_id = obj.get("id")
        if not (isinstance(doc_id, str) and 0 < len(doc_id) <= 80 and doc_id.replace("-", "").replace("_", "").isalnum()):
            raise DocumentError(f"id: expected 1-80 letters, digits, '-' or '_', got {doc_id!r}")
        params = obj.get("parameters")
        if not isinstance(params, Mapping):
            raise DocumentError("parameters: missing or not an object")
        shared = {}
        for name in SHARED_NAMES:
            if name not in params:
                raise DocumentError(f"parameters.{name}: missing")
            shared[name] = Estimate.from_json(params[name], f"parameters.{name}")
        links = params.get("links")
        if not (isinstance(links, list) and len(links) == 6):
            raise DocumentError(f"parameters.links: expected six objects (one per link), got {links!r:.80}")
        parsed = []
        for i, link in enumerate(links):
            where = f"parameters.links[{i}]"
            if not isinstance(link, Mapping):
                raise DocumentError(f"{where}: expected an object")
            unknown = sorted(set(link) - set(LINK_NAMES))
            if unknown:
                raise DocumentError(f"{where}: unknown parameter(s) {unknown}; known: {list(LINK_NAMES)}")
            parsed.append({n: Estimate.from_json(link[n], f"{where}.{n}") for n in LINK_NAMES if n in link})
        meta = {k: obj.get(k) for k in ("created", "config_hash", "payload", "run_ids", "fit")}
        document = cls(doc_id, shared, tuple(parsed), meta)
        try:
            document.model(act)
        except ValueError as exc:
            raise DocumentError(f"parameters: not a physically possible platform: {exc}") from None
        return document

    def model(self, act: ActuatorConfig) -> LinkModel:
        """The link model it describes: each determined value; nominal where a value is missing
        or undetermined."""
        nominal = LinkModel.nominal(act).values()
        values: dict[str, object] = {}
        for name in SHARED_NAMES:
            est = self.shared[name]
            values[name] = est.value if est.determined else nominal[name]
        for name in LINK_NAMES:
            values[name] = [link[name].value if name in link and link[name].determined else nominal[name][i]
                            for i, link in enumerate(self.links)]
        return LinkModel.from_values(act, values)

    def to_json(self) -> dict[str, Any]:
        params: dict[str, Any] = {n: e.to_json() for n, e in self.shared.items()}
        params["links"] = [{n: e.to_json() for n, e in link.items()} for link in self.links]
        out = {"format": FORMAT, "id": self.id, "parameters": params}
        out.update({k: v for k, v in self.meta.items() if v is not None})
        return out

    @classmethod
    def from_model(cls, doc_id: str, model: LinkModel, meta: Mapping[str, Any] | None = None,
                   intervals: Mapping[str, Any] | None = None) -> "CalibrationDocument":
        """A document for a known model (e.g. a plant's true values); ``intervals`` maps a name to
        (lo, hi) shared or six (lo, hi) per link; without one the interval is the value itself."""
        intervals = intervals or {}
        values = model.values()
        shared = {n: Estimate(float(values[n]), tuple(intervals.get(n, (values[n], values[n])))) for n in SHARED_NAMES}
        links = tuple({n: Estimate(float(values[n][i]),
                                   tuple(intervals[n][i]) if n in intervals else (values[n][i], values[n][i]))
                       for n in LINK_NAMES} for i in range(6))
        return cls(doc_id, shared, links, dict(meta or {}))

    @property
    def undetermined(self) -> list[str]:
        """The names (``p_s_kgf_cm2``, ``link 3 c_w_pull``) the data did not determine."""
        out = [n for n, e in self.shared.items() if not e.determined]
        out += [f"link {i + 1} {n}" for i, link in enumerate(self.links) for n, e in link.items() if not e.determined]
        return out

