"""A run's log in other forms: its metadata (``log.json``), an MCAP file for Foxglove and the tools
robotics people use, and the series several runs are compared on (docs/API.md "Run records, export
and comparison").

Every reader goes through the log's complete rows as of the request (`files.open_complete_rows`):
memory is one chunk of the log plus what is built from it (the MCAP file is spooled to a temporary
file past ``SPOOL_BYTES``; a comparison keeps at most ``points`` samples per run).
"""
from __future__ import annotations

import codecs
import csv
import json
import math
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .files import dumps, open_complete_rows

__all__ = ["iter_log_rows", "log_metadata", "write_mcap", "compare_series", "MCAP_CHANNELS", "SPOOL_BYTES",
           "COLUMN_MEANINGS"]

#: An MCAP export is kept in memory up to this size, then in a temporary file, bytes.
SPOOL_BYTES = 8 * 1024 * 1024

#: What each log.csv quantity is (the column's name without its link number and unit).
COLUMN_MEANINGS = {
    "t": "trajectory time: 0 when the running phase starts, negative during initial test and homing",
    "cycle": "the control cycle's number (the loop's counter)",
    "state": "the console's state in that cycle",
    "r": "reference length r_i (extension from the retracted length)",
    "xi": "measured extension xi_i",
    "u_cmd": "valve command before saturation",
    "u": "valve command after saturation, as sent",
    "k": "gain k_i",
    "f": "static link force f_P_ix (negative in compression)",
    "push_margin": "push load margin p_s a_1 + f_P_ix (<= 0: the cylinder cannot push its load)",
    "pull_margin": "pull load margin p_s a_2 - f_P_ix (<= 0: the cylinder cannot pull its load)",
    "x": "pose estimated on-line", "y": "pose estimated on-line", "z": "pose estimated on-line",
    "alpha": "pose estimated on-line (Z-Y-X Euler yaw)", "beta": "pose estimated on-line (pitch)",
    "gamma": "pose estimated on-line (roll)",
    "cond": "cond(D) of the static force matrix",
    "calibration": "the calibration in force (its id), empty without one",
}


def _quantity(column: str) -> str:
    """A column's quantity: "u_cmd3_V" → "u_cmd", "k1_V_per_cm" → "k", "t_s" → "t", "cond" → "cond"."""
    if column in COLUMN_MEANINGS:
        return column
    base = column[:-len("_V_per_cm")] if column.endswith("_V_per_cm") else column.rsplit("_", 1)[0]
    return base.rstrip("0123456789")


def iter_log_rows(path: Path, header: str) -> Iterator[dict]:
    """A log's complete rows as of now, each a dict by column name (text values)."""
    chunks, _ = open_complete_rows(path, header)
    decoder = codecs.getincrementaldecoder("utf-8")()

    def lines() -> Iterable[str]:
        tail = ""
        for chunk in chunks:
            text = tail + decoder.decode(chunk)
            parts = text.split("\n")
            tail = parts.pop()
            yield from parts
        if tail:
            yield tail

    yield from csv.DictReader(lines())


def log_metadata(run: dict, columns: Iterable[str], units: dict[str, str], rate_hz: float) -> dict:
    """log.json: the run's record and what each column of its log.csv is, with its unit."""
    record = {k: v for k, v in run.items() if k != "spec"}
    return {"format": "stewart-console log.csv", "run": record, "control_rate_hz": rate_hz,
            "columns": [{"name": c, "unit": units.get(c, ""), "description": COLUMN_MEANINGS.get(_quantity(c), "")}
                        for c in columns]}


def _num(v: str) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _six(row: dict, name: str, unit: str) -> list:
    return [_num(row[f"{name}{i}_{unit}"]) for i in range(1, 7)]


def _arr(items: int = 6) -> dict:
    return {"type": "array", "items": {"type": ["number", "null"]}, "minItems": items, "maxItems": items}


_T = {"t_s": {"type": "number", "description": "trajectory time, s"},
      "cycle": {"type": "integer", "description": "control cycle"}}

#: The MCAP channels: topic → (schema name, JSON schema properties, the message of one log row).
MCAP_CHANNELS: dict[str, tuple[str, dict, object]] = {
    "/links/length": ("stewart.LinkLengths", {"xi_cm": _arr()}, lambda r: {"xi_cm": _six(r, "xi", "cm")}),
    "/links/reference": ("stewart.LinkReferences", {"r_cm": _arr()}, lambda r: {"r_cm": _six(r, "r", "cm")}),
    "/valves": ("stewart.Valves", {"u_cmd_V": _arr(), "u_V": _arr()},
                lambda r: {"u_cmd_V": _six(r, "u_cmd", "V"), "u_V": _six(r, "u", "V")}),
    "/gains": ("stewart.Gains", {"k_V_per_cm": _arr()}, lambda r: {"k_V_per_cm": _six(r, "k", "V_per_cm")}),
    "/forces": ("stewart.Forces", {"f_kgf": _arr(), "push_margin_kgf": _arr(), "pull_margin_kgf": _arr()},
                lambda r: {"f_kgf": _six(r, "f", "kgf"), "push_margin_kgf": _six(r, "push_margin", "kgf"),
                           "pull_margin_kgf": _six(r, "pull_margin", "kgf")}),
    "/pose": ("stewart.Pose", {k: {"type": ["number", "null"]} for k in
                               ("x_cm", "y_cm", "z_cm", "alpha_deg", "beta_deg", "gamma_deg")},
              lambda r: {k: _num(r[k]) for k in ("x_cm", "y_cm", "z_cm", "alpha_deg", "beta_deg", "gamma_deg")}),
    "/cond": ("stewart.Cond", {"cond": {"type": ["number", "null"]}}, lambda r: {"cond": _num(r["cond"])}),
    "/state": ("stewart.State", {"state": {"type": "string"}, "calibration": {"type": "string"}},
               lambda r: {"state": r["state"], "calibration": r.get("calibration", "")}),
}
_EVENT_SCHEMA = {"t_s": {"type": ["number", "null"]}, "kind": {"type": "string"}, "source": {"type": "string"},
                 "message": {"type": "string"}}


def _schema(name: str, props: dict, with_cycle: bool = True) -> bytes:
    return json.dumps({"title": name, "type": "object",
                       "properties": {**(_T if with_cycle else {}), **props}}).encode()


def write_mcap(out, run: dict, rows: Iterable[dict], rate_hz: float, events: Iterable[dict] = ()) -> int:
    """Write a run as MCAP to the binary file `out`: one message per logged cycle on every channel of
    MCAP_CHANNELS, one per event on /events (the log's state changes, with the halt reason on a
    halt, and the journal's `events`: dicts with time unix s, kind, source, message); log times are
    the run's wall clock: its start (``created``) plus its cycles at the control period. A metadata
    record "run" carries the run's record. Returns the number of cycles written."""
    from mcap.writer import CompressionType, Writer

    w = Writer(out, compression=CompressionType.ZSTD)
    w.start(profile="", library="stewart-console")
    channels = {}
    for topic, (name, props, _) in MCAP_CHANNELS.items():
        sid = w.register_schema(name=name, encoding="jsonschema", data=_schema(name, props))
        channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
    eid = w.register_schema(name="stewart.Event", encoding="jsonschema", data=_schema("stewart.Event", _EVENT_SCHEMA, False))
    events_ch = w.register_channel(topic="/events", message_encoding="json", schema_id=eid)
    start_ns, period_ns = int(float(run["created"]) * 1e9), int(round(1e9 / rate_hz))
    first, last_state, n, seq = None, None, 0, 0
    for row in rows:
        cycle = int(row["cycle"])
        first = cycle if first is None else first
        t_ns = start_ns + (cycle - first) * period_ns
        head = {"t_s": _num(row["t_s"]), "cycle": cycle}
        for topic, (_, _, build) in MCAP_CHANNELS.items():
            w.add_message(channels[topic], log_time=t_ns, publish_time=t_ns, sequence=n,
                          data=json.dumps({**head, **build(row)}, allow_nan=False).encode())
        if row["state"] != last_state:
            text = f"state {row['state']}" + (f": {run.get('halt_reason')}" if row["state"] == "halted"
                                              and run.get("halt_reason") else "")
            w.add_message(events_ch, log_time=t_ns, publish_time=t_ns, sequence=seq, data=json.dumps(
                {"t_s": head["t_s"], "kind": "state", "source": "log", "message": text}).encode())
            seq += 1
            last_state = row["state"]
        n += 1
    for e in events:
        t_ns = int(float(e["time"]) * 1e9)
        w.add_message(events_ch, log_time=t_ns, publish_time=t_ns, sequence=seq, data=json.dumps(
            {"t_s": None, "kind": str(e["kind"]), "source": str(e["source"]), "message": str(e["message"])}).encode())
        seq += 1
    w.add_metadata("run", {k: v if isinstance(v, str) else dumps(v) for k, v in run.items() if k != "spec"})
    w.finish()
    return n


def mcap_file(run: dict, rows: Iterable[dict], rate_hz: float, events: Iterable[dict] = ()):
    """The run's MCAP in a spooled temporary file, rewound: (file, size in bytes)."""
    out = tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES)
    try:
        write_mcap(out, run, rows, rate_hz, events)
        size = out.tell()
        out.seek(0)
    except BaseException:
        out.close()
        raise
    return out, size


def _running(rows: Iterable[dict]) -> Iterator[dict]:
    for r in rows:
        t = _num(r["t_s"])
        if t is not None and t >= 0.0 and r["state"] in ("running", "done", "halted"):
            yield r


def compare_series(path: Path, header: str, points: int) -> dict:
    """A run's series against trajectory time over its running phase, at most `points` samples
    (every k-th row, the last one kept): t (s), spread (max ξ − min ξ, cm), error (r_i − ξ_i per
    link, cm), f (kgf), u (V, as sent). Two passes over the log: one counts, one picks."""
    count = sum(1 for _ in _running(iter_log_rows(path, header)))
    step = max(1, math.ceil(count / points)) if count else 1
    out = {"t_s": [], "spread_cm": [], "error_cm": [[] for _ in range(6)], "f_kgf": [[] for _ in range(6)],
           "u_V": [[] for _ in range(6)], "rows": count, "step": step}
    for k, r in enumerate(_running(iter_log_rows(path, header))):
        if k % step and k != count - 1:
            continue
        xi, ref = _six(r, "xi", "cm"), _six(r, "r", "cm")
        f, u = _six(r, "f", "kgf"), _six(r, "u", "V")
        out["t_s"].append(_num(r["t_s"]))
        good = [x for x in xi if x is not None]
        out["spread_cm"].append(max(good) - min(good) if good else None)
        for i in range(6):
            out["error_cm"][i].append(None if xi[i] is None or ref[i] is None else ref[i] - xi[i])
            out["f_kgf"][i].append(f[i])
            out["u_V"][i].append(u[i])
    return out
