"""Commanded trajectories: the documents of docs/API.md, validation, interpolation, r_i(t).

A trajectory is a list of samples (t, pose) with t strictly increasing from exactly 0 s; the
commanded pose between samples is the linear interpolation of the six pose variables (each
Euler angle interpolated on its own). Documents carry positions in cm and angles in degrees;
inside the core poses are ``[x, y, z, alpha, beta, gamma]`` in cm and radians.

Document forms (docs/API.md, "Trajectory document"):

- JSON ``{"name": str, "samples": [{"t", "x", "y", "z", "alpha", "beta", "gamma"}, ...]}``;
- CSV text with the header ``t,x,y,z,alpha,beta,gamma``;
- JSON ``{"preset": "experiment1" | "experiment2"}``: the paper's commands (48) and (51).

Validation (shape and finiteness only; whether the platform can follow it is the safety check's
job, :mod:`control_core.safety.offline`):

- at least 2 and at most ``max_samples`` samples (``[limits.trajectory]``, default
  :data:`MAX_SAMPLES`); a trajectory always has a positive duration, at most ``max_duration_s``
  (default :data:`MAX_DURATION_S`). To hold a pose, give it twice (t = 0 and t = T);
- a name of 1 to ``max_name_chars`` characters matching :data:`NAME_PATTERN` (printable text:
  no control, separator or formatting character, no lone surrogate, not starting with a space);
- CSV: lines end with ``\\n`` or ``\\r\\n`` only (U+2028, form feed, a lone CR... are refused) and
  numbers are written with ASCII digits (``٦٥`` is not 65);
- every sample has exactly the seven fields, each a finite JSON number (not a bool, not a
  string); an unknown field is an error, never ignored;
- t[0] = 0 exactly and t strictly increasing;
- |beta| < 90° (at ±90° the Z-Y-X angles of docs/SPEC.md section 3 lose a degree of freedom);
  |alpha|, |gamma| <= :data:`MAX_ABS_ANGLE_DEG` and |x|, |y|, |z| <= :data:`MAX_ABS_POSITION_CM`
  (sanity bounds far outside the workspace that keep the arithmetic of the check finite).

Every error is a :class:`~control_core.errors.TrajectoryError` whose ``index`` is the sample
index (JSON, 0-based) or the CSV line number (1-based, the header is line 1) and whose
``field`` names the field; both are None when the error concerns the document as a whole.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..config import Config, TrajectoryLimits
from ..errors import NonFiniteInput, TrajectoryError
from ..model.kinematics import Geometry, inverse_kinematics_batch
from ..model.pose import POSE_FIELDS, POSE_UNITS, pose_to_api

_DEFAULT_LIMITS = TrajectoryLimits()
#: Most samples one document may hold (default of ``[limits.trajectory] max_samples``).
MAX_SAMPLES = _DEFAULT_LIMITS.max_samples
#: Longest trajectory, s (default of ``[limits.trajectory] max_duration_s``: one hour).
MAX_DURATION_S = _DEFAULT_LIMITS.max_duration_s
#: Most control periods :meth:`Trajectory.sampled` produces (an hour at 1 kHz fits); the
#: server's off-line check has its own, smaller ceiling (``[limits.trajectory] check_max_poses``).
MAX_PERIODS = 4_000_000
#: Largest file :func:`load_file` reads, bytes.
MAX_FILE_BYTES = 32 * 1024 * 1024
#: Sanity bound on |x|, |y|, |z| in a document, cm (the workspace spans about ±60 cm, z < 125 cm).
MAX_ABS_POSITION_CM = 1000.0
#: Sanity bound on |alpha| and |gamma| in a document, degrees.
MAX_ABS_ANGLE_DEG = 360.0
#: Longest trajectory name, characters (default of ``[limits.trajectory] max_name_chars``).
MAX_NAME_CHARS = _DEFAULT_LIMITS.max_name_chars
#: Deepest nesting of JSON arrays/objects in a request body (``[limits.trajectory] max_depth``).
MAX_DEPTH = _DEFAULT_LIMITS.max_depth

# Characters a name may not hold: C0/C1 controls, DEL, line and paragraph separators, zero-width
# and bidirectional formatting characters, the byte-order mark, UTF-16 surrogates (a lone one
# cannot be stored as UTF-8) and the non-characters U+FFFE/U+FFFF.
_NAME_FORBIDDEN = ("\\u0000-\\u001F\\u007F-\\u009F\\u2028\\u2029\\u200B-\\u200F\\u202A-\\u202E"
                   "\\u2060-\\u206F\\uFEFF\\uD800-\\uDFFF\\uFFFE\\uFFFF")
#: What a trajectory name looks like: one or more characters, none of the forbidden ones, the
#: first not a space. The same pattern is in the OpenAPI schema (ECMA-262 and Python ``re`` agree).
NAME_PATTERN = f"^[^ {_NAME_FORBIDDEN}][^{_NAME_FORBIDDEN}]*$"
_NAME_RE = re.compile(NAME_PATTERN)
_NAME_FORBIDDEN_RE = re.compile(f"[{_NAME_FORBIDDEN}]")
# What any Trajectory object may hold (the largest limits a configuration may set); documents
# are held to the configured ``[limits.trajectory]``.
_CEILING = TrajectoryLimits(max_samples=1_000_000, max_duration_s=86400.0)

#: Fields of a sample, in CSV column order. Units: s, cm, cm, cm, deg, deg, deg.
FIELDS = ("t",) + POSE_FIELDS
_UNITS = {"t": "s", **POSE_UNITS}
PRESETS = ("experiment1", "experiment2")

# ASCII digits only: Python's \\d and float() also take other scripts' digits ("٦٥" would be 65).
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
# Line ends other than \n and \r\n that str.splitlines() would also split at (and a lone \r).
_OTHER_LINE_BREAKS = re.compile("[\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029]")
_CELL_SPACE = " \t"


def refused(message: str, index: int | None = None, field: str | None = None, value: Any = None,
            limit: Any = None, unit: str | None = None) -> TrajectoryError:
    """A TrajectoryError that also carries the offending value, the limit and its unit (the
    server's error items name them)."""
    err = TrajectoryError(message, index, field)
    err.value, err.limit, err.unit = value, limit, unit
    return err


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A validated commanded trajectory.

    Attributes
    ----------
    name : label of the trajectory.
    t : shape (N,), s, strictly increasing from exactly 0, N >= 2.
    poses : shape (N, 6), [x, y, z] cm and [alpha, beta, gamma] rad, one row per sample.

    Both arrays are read-only copies. Constructing a Trajectory validates them like a document
    (raises TrajectoryError naming the sample index and field).
    """

    name: str
    t: np.ndarray
    poses: np.ndarray

    def __post_init__(self):
        t = np.array(self.t, dtype=float)
        poses = np.array(self.poses, dtype=float)
        if t.ndim != 1 or poses.ndim != 2 or poses.shape != (t.shape[0], 6):
            raise TrajectoryError(
                f"a trajectory needs t of shape (N,) and poses of shape (N, 6); got {t.shape} and {poses.shape}")
        if not isinstance(self.name, str):
            raise TrajectoryError(f"name must be a string, got {type(self.name).__name__}", field="name")
        in_degrees = poses.copy()
        in_degrees[:, 3:] = np.degrees(in_degrees[:, 3:])
        _validate_arrays(t, in_degrees, lambda k: k, "sample", "field", _CEILING)
        t.setflags(write=False)
        poses.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "poses", poses)

    @property
    def duration(self) -> float:
        """t of the last sample, s."""
        return float(self.t[-1])

    def _interpolate(self, times: np.ndarray) -> np.ndarray:
        """Linear interpolation at times (M,) s → poses (M, 6) cm/rad, held outside [0, duration].

        Uses (1 − w)·a + w·b so that a sample time returns that sample exactly.
        """
        t = self.t
        times = np.clip(times, 0.0, t[-1])
        k = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.shape[0] - 2)
        w = ((times - t[k]) / (t[k + 1] - t[k]))[:, None]
        return (1.0 - w) * self.poses[k] + w * self.poses[k + 1]

    def pose_at(self, t: float) -> np.ndarray:
        """The commanded pose at time t (s): shape (6,), cm/rad.

        Linear interpolation between samples; before 0 the first pose, after the end the last.
        Raises NonFiniteInput for a NaN or infinite t.
        """
        t = float(t)
        if not math.isfinite(t):
            raise NonFiniteInput(f"trajectory time must be finite, got {t} s")
        return self._interpolate(np.array([t]))[0]

    def sampled(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory at every control period: times (M,) s and poses (M, 6) cm/rad.

        times = 0, dt, 2·dt, ... up to and including the duration. When the duration is not a
        multiple of dt (within 1e-9·dt) the duration itself is appended as the last time, so the
        final pose is always included (the last step is then shorter than dt). Raises
        ValueError for dt not finite and > 0, or when M would exceed :data:`MAX_PERIODS`.
        """
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"control period dt must be a finite number > 0 s, got {dt!r}")
        steps = self.duration / dt
        whole = math.floor(steps + 1e-9)
        if whole + 2 > MAX_PERIODS:
            raise ValueError(
                f"dt = {dt} s over {self.duration} s gives {whole + 1} control periods, "
                f"more than the limit of {MAX_PERIODS}")
        times = np.arange(whole + 1, dtype=float) * dt
        if steps - whole > 1e-9:
            times = np.append(times, self.duration)
        else:
            times[-1] = self.duration
        return times, self._interpolate(times)

    def reference_displacements(self, geom: Geometry, cfg: Config, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference piston displacements r_i(t) = l_i(pose(t)) − retracted length (docs/SPEC.md section 10).

        l_i from the inverse kinematics (7) at the times of :meth:`sampled`. Returns times (M,) s
        and r (M, 6) cm (cfg.links.retracted_length_cm is 74.68 cm with Table 1).
        """
        times, poses = self.sampled(dt)
        return times, inverse_kinematics_batch(geom, poses) - cfg.links.retracted_length_cm

    def to_document(self) -> dict:
        """The JSON samples document of docs/API.md (t in s, positions in cm, angles in degrees)."""
        api = pose_to_api(self.poses).tolist()
        samples = [{"t": t, **dict(zip(POSE_FIELDS, row))} for t, row in zip(self.t.tolist(), api)]
        return {"name": self.name, "samples": samples}


def _validate_arrays(t: np.ndarray, poses_deg: np.ndarray, index_of: Callable[[int], int],
                     where: str, what: str, limits: TrajectoryLimits = _DEFAULT_LIMITS) -> None:
    """Check finite values, t from 0 strictly increasing, count, duration and angle/position
    bounds. poses_deg: (N, 6) with angles in degrees. Raises TrajectoryError naming the index."""
    n = t.shape[0]
    if n < 2:
        raise refused(
            f"a trajectory needs at least 2 samples (to hold a pose, give it at t = 0 and at the end), got {n}",
            field="samples", value=n, limit=2, unit="samples")
    if n > limits.max_samples:
        raise refused(f"a trajectory holds at most {limits.max_samples} samples, got {n}", field="samples",
                      value=n, limit=limits.max_samples, unit="samples")
    values = np.column_stack([t, poses_deg])
    bad = ~np.isfinite(values)
    if bad.any():
        k, j = (int(v) for v in np.argwhere(bad)[0])
        raise refused(
            f"{where} {index_of(k)}, {what} {FIELDS[j]}: not a finite number ({values[k, j]})",
            index_of(k), FIELDS[j], unit=_UNITS[FIELDS[j]])
    if t[0] != 0.0:
        raise TrajectoryError(f"{where} {index_of(0)}, {what} t: the first sample must be at t = 0 s, got {t[0]} s",
                              index_of(0), "t")
    steps = np.diff(t)
    if not np.all(steps > 0):
        k = int(np.argmax(~(steps > 0))) + 1
        raise TrajectoryError(
            f"{where} {index_of(k)}, {what} t: t must be strictly increasing ({t[k]:g} s after {t[k - 1]:g} s)",
            index_of(k), "t")
    if t[-1] > limits.max_duration_s:
        raise refused(
            f"{where} {index_of(n - 1)}, {what} t: the trajectory lasts {t[-1]:g} s, more than the limit of "
            f"{limits.max_duration_s:g} s", index_of(n - 1), "t", float(t[-1]), limits.max_duration_s, "s")
    limits = [(0, "x", MAX_ABS_POSITION_CM), (1, "y", MAX_ABS_POSITION_CM), (2, "z", MAX_ABS_POSITION_CM),
              (3, "alpha", MAX_ABS_ANGLE_DEG), (5, "gamma", MAX_ABS_ANGLE_DEG)]
    for j, name, limit in limits:
        over = np.abs(poses_deg[:, j]) > limit
        if over.any():
            k = int(np.argmax(over))
            raise refused(
                f"{where} {index_of(k)}, {what} {name}: |{name}| = {abs(poses_deg[k, j]):g} {_UNITS[name]} "
                f"exceeds the sanity bound of {limit:g} {_UNITS[name]}", index_of(k), name,
                float(poses_deg[k, j]), limit, _UNITS[name])
    over = ~(np.abs(poses_deg[:, 4]) < 90.0)
    if over.any():
        k = int(np.argmax(over))
        raise refused(
            f"{where} {index_of(k)}, {what} beta: |beta| must be below 90 deg (the Z-Y-X angles are "
            f"singular there), got {poses_deg[k, 4]:g} deg", index_of(k), "beta", float(poses_deg[k, 4]), 90.0,
            "deg")


def _from_rows(name: str, values: np.ndarray, index_of: Callable[[int], int], where: str, what: str,
               limits: TrajectoryLimits = _DEFAULT_LIMITS) -> Trajectory:
    """Build a Trajectory from rows (N, 7) = [t, x, y, z, alpha, beta, gamma] in s, cm, deg."""
    _validate_arrays(values[:, 0], values[:, 1:], index_of, where, what, limits)
    poses = values[:, 1:].copy()
    poses[:, 3:] = np.radians(poses[:, 3:])
    return Trajectory(name=name, t=values[:, 0], poses=poses)


def _number(value: Any, where: str, field: str, index: int) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrajectoryError(
            f"{where}, field {field}: must be a number in {_UNITS[field]}, got {type(value).__name__} "
            f"{_safe_repr(value, 40)}", index, field)
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise refused(f"{where}, field {field}: not a finite number ({_safe_repr(value, 40)})", index, field,
                      unit=_UNITS[field])
    return out


def check_name(name: Any, max_chars: int = MAX_NAME_CHARS) -> str:
    """A trajectory name: a string of 1 to max_chars characters matching :data:`NAME_PATTERN`
    (printable text, not starting with a space). Raises TrajectoryError (field "name")."""
    if not isinstance(name, str) or not name.strip():
        raise refused(f"name must be a non-empty string, got {_safe_repr(name)}", field="name",
                      unit="characters")
    if len(name) > max_chars:
        raise refused(f"name is {len(name)} characters, more than {max_chars}", field="name", value=len(name),
                      limit=max_chars, unit="characters")
    if not _NAME_RE.fullmatch(name):
        bad = _NAME_FORBIDDEN_RE.search(name)
        k = bad.start() if bad is not None else 0
        raise refused(f"name: character {k} (U+{ord(name[k]):04X}) is not allowed in a name (printable text, "
                      "not starting with a space)", field="name", value=f"U+{ord(name[k]):04X}",
                      limit=NAME_PATTERN, unit="characters")
    return name


def _safe_repr(value: Any, width: int = 60) -> str:
    """repr() of a value, shortened, with lone surrogates shown as escapes (printable as UTF-8)."""
    text = repr(value)[:width]
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _safe_text(value: Any, width: int = 60) -> str:
    """str() of a value, shortened, with lone surrogates shown as escapes."""
    return str(value)[:width].encode("utf-8", "backslashreplace").decode("utf-8")


_check_name = check_name


def parse_document(obj: Any, limits: TrajectoryLimits = _DEFAULT_LIMITS) -> Trajectory:
    """Parse a JSON trajectory document (already decoded): samples or ``{"preset": name}``.

    Samples form: ``{"name": str (optional, default "trajectory"), "samples": [...]}``, each
    sample an object with exactly the fields t (s), x, y, z (cm), alpha, beta, gamma (deg).
    Preset form: ``{"preset": "experiment1" | "experiment2"}`` (optionally with "name").
    ``limits``: samples, duration and name length (default: ``[limits.trajectory]``'s defaults).
    Raises TrajectoryError(message, index = sample index, field).
    """
    if not isinstance(obj, dict):
        raise TrajectoryError(
            f'a trajectory document is a JSON object {{"name", "samples"}} or {{"preset"}}, got {type(obj).__name__}')
    if "preset" in obj:
        unknown = sorted(set(obj) - {"preset", "name"})
        if unknown:
            raise TrajectoryError(f"preset document: unknown field {_safe_repr(unknown[0], 40)} (allowed: preset, name)",
                                  field=_safe_text(unknown[0], 40))
        traj = preset(obj["preset"])
        if "name" in obj:
            traj = Trajectory(name=check_name(obj["name"], limits.max_name_chars), t=traj.t, poses=traj.poses)
        return traj
    unknown = sorted(set(obj) - {"name", "samples"})
    if unknown:
        raise TrajectoryError(f"trajectory document: unknown field {_safe_repr(unknown[0], 40)} (allowed: name, samples)",
                              field=_safe_text(unknown[0], 40))
    if "samples" not in obj:
        raise TrajectoryError('trajectory document: missing field "samples" (or give "preset")', field="samples")
    name = check_name(obj.get("name", "trajectory"), limits.max_name_chars)
    samples = obj["samples"]
    if not isinstance(samples, list):
        raise TrajectoryError(f"samples must be a list, got {type(samples).__name__}", field="samples")
    if len(samples) > limits.max_samples:
        raise refused(f"a trajectory holds at most {limits.max_samples} samples, got {len(samples)}",
                      field="samples", value=len(samples), limit=limits.max_samples, unit="samples")
    values = np.empty((len(samples), 7))
    for k, sample in enumerate(samples):
        where = f"sample {k}"
        if not isinstance(sample, dict):
            raise TrajectoryError(f"{where}: must be an object with fields {', '.join(FIELDS)}, "
                                  f"got {type(sample).__name__}", k)
        for key in sample:
            if key not in _UNITS:
                raise TrajectoryError(f"{where}, field {_safe_repr(key, 40)}: unknown field (allowed: "
                                      f"{', '.join(FIELDS)})", k, _safe_text(key, 40))
        for j, field in enumerate(FIELDS):
            if field not in sample:
                raise TrajectoryError(f"{where}, field {field}: missing ({_UNITS[field]})", k, field)
            values[k, j] = _number(sample[field], where, field, k)
    return _from_rows(name, values, lambda k: k, "sample", "field", limits)


def csv_lines(text: str) -> list[str]:
    """The lines of CSV text: only ``\\n`` and ``\\r\\n`` end a line. Any other line break that
    str.splitlines() would honour (a lone ``\\r``, form feed, vertical tab, U+0085, U+2028,
    U+2029, U+001C-U+001E) is refused with its line number and column: it is not a CSV line end
    and, inside a line, not part of a number."""
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    for number, line in enumerate(lines, start=1):
        if line.endswith("\r"):
            line = line[:-1]
            lines[number - 1] = line
        bad = _OTHER_LINE_BREAKS.search(line)
        if bad is not None:
            raise refused(f"line {number}, column {bad.start() + 1}: character U+{ord(bad.group()):04X} is not a "
                          "CSV line end or part of a value (lines end with \\n or \\r\\n)", number, None,
                          f"U+{ord(bad.group()):04X}", "\\n or \\r\\n", "characters")
    return lines


def parse_csv(text: str, name: str = "csv", limits: TrajectoryLimits = _DEFAULT_LIMITS) -> Trajectory:
    """Parse CSV text with the header ``t,x,y,z,alpha,beta,gamma`` (s, cm, cm, cm, deg, deg, deg).

    Lines end with ``\\n`` or ``\\r\\n`` (:func:`csv_lines`). Blank lines are skipped (they keep
    their line numbers). Every data line has exactly seven decimal numbers written with ASCII
    digits (spaces and tabs around them allowed). Raises TrajectoryError whose index is the CSV
    line number (1-based; the header is line 1) and whose field is the column name.
    """
    return parse_csv_lines(text, name, limits)[0]


def parse_csv_lines(text: str, name: str = "csv",
                    limits: TrajectoryLimits = _DEFAULT_LIMITS) -> tuple[Trajectory, list[int]]:
    """:func:`parse_csv`, also returning the CSV line number (1-based) of every sample."""
    if not isinstance(text, str):
        raise TrajectoryError(f"CSV trajectory must be text, got {type(text).__name__}")
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = csv_lines(text)
    if not lines or [c.strip(_CELL_SPACE) for c in lines[0].split(",")] != list(FIELDS):
        got = _safe_repr(lines[0][:80], 90) if lines else "''"
        raise TrajectoryError(f"line 1: the header must be {','.join(FIELDS)}, got {got}", 1, None)
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip(_CELL_SPACE):
            continue
        if len(rows) >= limits.max_samples:
            raise refused(f"line {number}: a trajectory holds at most {limits.max_samples} samples", number, None,
                          len(rows) + 1, limits.max_samples, "samples")
        cells = line.split(",")
        if len(cells) != 7:
            field = FIELDS[len(cells)] if len(cells) < 7 else None
            raise TrajectoryError(f"line {number}: {len(cells)} columns, expected 7 ({','.join(FIELDS)})",
                                  number, field)
        row = []
        for field, cell in zip(FIELDS, cells):
            cell = cell.strip(_CELL_SPACE)
            if not _NUMBER.fullmatch(cell):
                raise refused(
                    f"line {number}, column {field}: not a decimal number (ASCII digits) in {_UNITS[field]}: "
                    f"{_safe_repr(cell, 40)}", number, field, unit=_UNITS[field])
            row.append(float(cell))
        rows.append(row)
        line_numbers.append(number)
    values = np.array(rows, dtype=float).reshape(-1, 7)
    if values.shape[0] < 2:
        raise refused(f"a trajectory needs at least 2 samples, the CSV has {values.shape[0]}", field="samples",
                      value=values.shape[0], limit=2, unit="samples")
    traj = _from_rows(check_name(name, limits.max_name_chars), values, lambda k: line_numbers[k], "line",
                      "column", limits)
    return traj, line_numbers


def load_file(path: str | Path) -> Trajectory:
    """Read a trajectory file: JSON when its first non-blank character is ``{``, else CSV.

    The name is the document's "name" (JSON) or the file's stem (CSV). Raises TrajectoryError
    for a document that is invalid, not UTF-8, not valid JSON or larger than
    :data:`MAX_FILE_BYTES`; OSError when the file cannot be read.
    """
    p = Path(path)
    with p.open("rb") as fh:
        data = fh.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise TrajectoryError(f"{p}: larger than the limit of {MAX_FILE_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{p}: not UTF-8 text (byte {exc.start})") from None
    if text.lstrip("\ufeff \t\r\n").startswith("{"):
        try:
            obj = json.loads(text.lstrip("\ufeff"))
        except json.JSONDecodeError as exc:
            raise TrajectoryError(f"{p}: not valid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})") from None
        if isinstance(obj, dict) and "samples" in obj and "name" not in obj:
            obj = {**obj, "name": p.stem or "trajectory"}
        return parse_document(obj)
    return parse_csv(text, name=p.stem or "csv")


def preset(name: str) -> Trajectory:
    """The paper's commands as trajectories (cm, rad inside; the equations are in degrees).

    - "experiment1", eq. (48): [0, 0, 65 + 6t, 0, 0, 0] for 0 <= t <= 5 s, then [0, 0, 95, 0, 0, 0]
      until t = 6 s. Samples at t = 0, 5, 6 s; linear interpolation reproduces (48) exactly.
    - "experiment2", eq. (51): [5t, 5t, 90, −2.5t, −5t, 5t] for 0 <= t <= 2 s (cm, deg), starting
      at rest at [0, 0, 90, 0, 0, 0]. Samples at t = 0 and 2 s; (51) is linear in t.

    Raises TrajectoryError (field "preset") for any other name.
    """
    if name == "experiment1":
        rows = np.array([[0.0, 0, 0, 65.0, 0, 0, 0],
                         [5.0, 0, 0, 95.0, 0, 0, 0],
                         [6.0, 0, 0, 95.0, 0, 0, 0]])
    elif name == "experiment2":
        rows = np.array([[0.0, 0.0, 0.0, 90.0, 0.0, 0.0, 0.0],
                         [2.0, 10.0, 10.0, 90.0, -5.0, -10.0, 10.0]])
    else:
        raise TrajectoryError(f"unknown preset {_safe_repr(name, 40)} (known: {', '.join(PRESETS)})", field="preset")
    return _from_rows(name, rows, lambda k: k, "sample", "field")
