"""Identification of the link model (docs/SPEC.md section 12b) from the logs of runs.

From each run's log (t, ξ, the valve command sent, the static forces f; :func:`read_log`) a
grey-box fit of the model of :class:`~control_core.model.link_model.LinkModel`: per link c⁺, c⁻,
F_c, b, d, u0, shared p_s and T_v. The error is the output error of a *simulation*: the logged
valve commands drive the model (offset, deadband, saturation, the spool lag as a state carried
through the whole log, the speed law under the logged force) and its link velocities are
compared with the measured ones (the first difference of ξ), both through the same moving
average of :data:`SMOOTH_S`. Never a one-step prediction from measured states.

- Start: the closed form of section 12b per link ((ξ̇/u)² linear in f, push and pull), p_s the
  median over the links; nominal where the data does not allow it.
- Fit: ``scipy.optimize.least_squares`` with bounds (:data:`BOUNDS`) and a robust loss (soft L1)
  on the fitting part of the data; one command-to-motion delay of 0 to :data:`MAX_DELAY` control
  periods is chosen by the output error of the start.
- Intervals: 95 % from the Jacobian at the optimum, the residual variance inflated by the
  residuals' autocorrelation (the samples are not independent); a direction of the parameters
  the data does not see has an infinite interval.
- Determined: a value whose interval is wider than :data:`TOLERANCE`, or a direction of motion
  a link never made for :data:`MIN_DIRECTION_S` (no retraction: no c⁻, and then neither p_s nor
  the friction can be told apart), is reported ``determined: false`` with its wide interval;
  the document never uses it. Logs in which no link moved are refused
  (:class:`IdentificationRefused`).
- Validation: every :data:`HOLD_OUT_EVERY`-th block of :data:`BLOCK_S` of each log is held out
  of the fit; the fit % per link is NRMSE 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) on the link velocity there,
  in simulation mode.

Pure (numpy, scipy): run it in a worker process, never in the control loop.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from ..config import ActuatorConfig
from ..errors import ControlCoreError
from ..model.link_model import LINK_PARAMETERS, SHARED_PARAMETERS, LinkModel
from .document import CalibrationDocument, Estimate

__all__ = ["RunLog", "IdentificationRefused", "Identification", "read_log", "identify", "simulate",
           "BOUNDS", "TOLERANCE", "SMOOTH_S", "VALIDATION"]

#: Moving average applied to the measured and the simulated link velocity alike, s.
SMOOTH_S = 0.08
#: Blocks of the data (s); every HOLD_OUT_EVERY-th is held out of the fit for validation.
BLOCK_S = 4.0
HOLD_OUT_EVERY = 4
#: Largest command-to-motion delay tried, control periods.
MAX_DELAY = 0
#: Least time a link must move in a direction (|valve| beyond its deadband by MOVING_V) for
#: that direction's constant to be identified, s.
MIN_DIRECTION_S = 2.0
MOVING_V = 0.3
#: The robust loss's scale, cm/s.
LOSS_SCALE_CM_S = 0.5
VALIDATION = ("NRMSE fit % per link on link velocity (cm/s, moving average {smooth:g} s), the model simulated "
              "from the logged valve commands over held-out data (every {every}th block of {block:g} s)")

#: Bounds of the fit, per parameter (document names), as factors of c_w for the valve constants.
BOUNDS: dict[str, tuple[float, float]] = {
    "c_w_push": (0.3, 3.0), "c_w_pull": (0.3, 3.0), "coulomb_friction_kgf": (0.0, 80.0),
    "viscous_friction_kgf_s_cm": (0.0, 10.0), "deadband_v": (0.0, 2.0), "null_offset_v": (-1.0, 1.0),
    "p_s_kgf_cm2": (3.0, 30.0), "valve_lag_s": (0.0, 0.1)}
#: A value is determined when its 95 % half-interval is at most max(relative × |value|, absolute).
TOLERANCE: dict[str, tuple[float, float]] = {
    "c_w_push": (0.1, 0.0), "c_w_pull": (0.1, 0.0), "coulomb_friction_kgf": (0.3, 5.0),
    "viscous_friction_kgf_s_cm": (0.5, 0.5), "deadband_v": (0.3, 0.08), "null_offset_v": (0.0, 0.05),
    "p_s_kgf_cm2": (0.05, 0.0), "valve_lag_s": (0.5, 0.01)}
#: Typical sizes, for the fit's scaling.
_SCALE = {"c_w_push": 5.0, "c_w_pull": 5.0, "coulomb_friction_kgf": 10.0, "viscous_friction_kgf_s_cm": 0.5,
          "deadband_v": 0.2, "null_offset_v": 0.1, "p_s_kgf_cm2": 1.0, "valve_lag_s": 0.01}
LINK_NAMES = tuple(doc for _f, doc, _u, _l in LINK_PARAMETERS)
SHARED_NAMES = tuple(doc for _f, doc, _u in SHARED_PARAMETERS)
_N_LINK = len(LINK_NAMES)


class IdentificationRefused(ControlCoreError):
    """Logs from which nothing can be identified (the message says why)."""


@dataclass(frozen=True)
class RunLog:
    """One run's log as the fit needs it: t (N,) s, xi (N, 6) cm, u (N, 6) V (the valve command
    sent), f (N, 6) kgf (the static link force), and the run's id."""

    run_id: str
    t: np.ndarray
    xi: np.ndarray
    u: np.ndarray
    f: np.ndarray


# ------------------------------------------------------------------------------- reading logs

def _column(names: Mapping[str, int], where: str, *candidates: str) -> int:
    for name in candidates:
        if name in names:
            return names[name]
    raise IdentificationRefused(f"{where}: the log has no column {' or '.join(candidates)}")


def read_log(source: str | Path | Iterable[str], run_id: str = "") -> RunLog:
    """A run log (CSV text, a path, or lines) → RunLog. Takes both the column names of today's
    logs and unit-suffixed ones: ``t``/``t_s``, ``xi1``/``xi1_cm``, ``u1``/``u1_V`` (``u_cmd1_V``
    when present), ``f1``/``f1_kgf``. Rows with a non-numeric field (an incomplete last row) are
    skipped. IdentificationRefused naming the run and the column when one is missing."""
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source):
        text = Path(source).read_text(encoding="utf-8")
        run_id = run_id or Path(source).stem
    else:
        text = source if isinstance(source, str) else "\n".join(source)
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    where = f"run {run_id or '?'}"
    if not header:
        raise IdentificationRefused(f"{where}: the log is empty")
    names = {h.strip(): i for i, h in enumerate(header)}
    cols = [_column(names, where, "t", "t_s")]
    for prefix, alts in (("xi", ("xi{i}", "xi{i}_cm")), ("u", ("u_cmd{i}_V", "u{i}_V", "u{i}")),
                         ("f", ("f{i}", "f{i}_kgf"))):
        cols += [_column(names, where, *(a.format(i=i) for a in alts)) for i in range(1, 7)]
    rows = []
    for row in reader:
        try:
            rows.append([float(row[c]) for c in cols])
        except (ValueError, IndexError):
            continue
    data = np.array(rows, dtype=float).reshape(-1, 1 + 18)
    ok = np.all(np.isfinite(data), axis=1)
    data = data[ok]
    return RunLog(run_id, data[:, 0], data[:, 1:7], data[:, 7:13], data[:, 13:19])


# ------------------------------------------------------------------------------- the model

def _unpack(theta: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    links = theta[:_N_LINK * 6].reshape(6, _N_LINK)
    per_link = {name: links[:, j] for j, name in enumerate(LINK_NAMES)}
    shared = {name: float(theta[_N_LINK * 6 + j]) for j, name in enumerate(SHARED_NAMES)}
    return per_link, shared


def _pack(per_link: Mapping[str, np.ndarray], shared: Mapping[str, float]) -> np.ndarray:
    links = np.column_stack([np.asarray(per_link[n], dtype=float) for n in LINK_NAMES])
    return np.concatenate([links.ravel(), [float(shared[n]) for n in SHARED_NAMES]])


def _model(act: ActuatorConfig, theta: np.ndarray) -> LinkModel:
    per_link, shared = _unpack(theta)
    return LinkModel.from_values(act, {**{n: v.tolist() for n, v in per_link.items()}, **shared})


def simulate(model: LinkModel, u: np.ndarray, f: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """The link velocities (N, 6) cm/s over each control period of the valve commands u (N, 6) V
    held for dt (N,) s under the forces f (N, 6) kgf: saturation, offset and deadband, the spool
    lag in closed form (its mean over the period; the spool state carried from period to
    period, zero at the start), then the speed law."""
    from scipy.signal import lfilter

    w = model.deadband(np.clip(u, -model.u_max_v, model.u_max_v))
    lag = model.valve_lag_s
    if lag <= 0:
        mean = w
    else:
        step = float(np.median(dt))
        a = math.exp(-step / lag)
        v0 = lfilter([0.0, 1.0 - a], [1.0, -a], w, axis=0)     # spool at the start of each period
        beta = (lag / step) * (1.0 - a)
        mean = w + (v0 - w) * beta
    speed, _ = model.speed(mean, f)
    return speed


def _smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples along axis 0 (shorter at the ends)."""
    if n <= 1:
        return y
    c = np.cumsum(np.vstack([np.zeros((1, y.shape[1])), y]), axis=0)
    k = np.arange(y.shape[0])
    lo = np.clip(k - n // 2, 0, y.shape[0])
    hi = np.clip(k - n // 2 + n, 0, y.shape[0])
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


@dataclass
class _Data:
    """The logs prepared for the fit: per log the commands, forces and periods of every period
    k (ξ_{k+1} − ξ_k over t_{k+1} − t_k, smoothed), and the fit / validation masks."""

    logs: list[RunLog]
    n_smooth: int
    delay: int = 0
    y: list[np.ndarray] = field(default_factory=list)
    fit_mask: list[np.ndarray] = field(default_factory=list)

    def prepare(self) -> None:
        self.y, self.fit_mask = [], []
        for log in self.logs:
            dt = np.diff(log.t)
            self.y.append(_smooth(np.diff(log.xi, axis=0) / dt[:, None], self.n_smooth))
            block = np.floor((log.t[:-1] - log.t[0]) / BLOCK_S).astype(int)
            mask = block % HOLD_OUT_EVERY != HOLD_OUT_EVERY - 1
            if mask.all():        # shorter than HOLD_OUT_EVERY blocks: its last part is held out
                mask = np.arange(len(mask)) < len(mask) * (HOLD_OUT_EVERY - 1) // HOLD_OUT_EVERY
            self.fit_mask.append(mask)

    def predicted(self, model: LinkModel, log: RunLog) -> np.ndarray:
        """Simulated velocities of one log, delayed by ``delay`` periods, smoothed like the measured."""
        dt = np.diff(log.t)
        u, f = log.u[:-1], log.f[:-1]
        if self.delay:
            u = np.vstack([np.zeros((self.delay, 6)), u[:-self.delay]])
            f = np.vstack([np.repeat(f[:1], self.delay, axis=0), f[:-self.delay]])
        return _smooth(simulate(model, u, f, dt), self.n_smooth)

    def residuals(self, model: LinkModel, part: str = "fit") -> np.ndarray:
        out = []
        for log, y, mask in zip(self.logs, self.y, self.fit_mask):
            keep = mask if part == "fit" else ~mask
            out.append((self.predicted(model, log) - y)[keep])
        return np.vstack(out)


# ------------------------------------------------------------------------------- the start

def _regression(q: np.ndarray, f: np.ndarray) -> tuple[float, float] | None:
    """Slope and intercept of q against f (least squares); None with too little data or spread."""
    if q.size < 50 or np.ptp(f) < 5.0:
        return None
    slope, intercept = np.polyfit(f, q, 1)
    return float(slope), float(intercept)


def _closed_form(act: ActuatorConfig, data: _Data) -> np.ndarray:
    """The start of the fit: per link the closed form of section 12b, (ξ̇/u)² linear in f for
    the push and the pull samples (|u| > 1.5 V, moving); p_s the median of the links' own
    estimates; nominal values where a side lacks data."""
    s = math.sqrt(act.a1_cm2 ** 3 + act.a2_cm2 ** 3)
    u = np.vstack([np.vstack([np.zeros((data.delay, 6)), log.u[:-1]])[:len(log.t) - 1] for log in data.logs])
    f = np.vstack([log.f[:-1] for log in data.logs])
    y = np.vstack(data.y)
    push, pull, ps = [None] * 6, [None] * 6, []
    for i in range(6):
        e = (u[:, i] > 1.5) & (y[:, i] > 0.3)
        r = (u[:, i] < -1.5) & (y[:, i] < -0.3)
        push[i] = _regression((y[e, i] / u[e, i]) ** 2, f[e, i])
        pull[i] = _regression((y[r, i] / u[r, i]) ** 2, f[r, i])
        if push[i] and pull[i] and push[i][0] > 0 and pull[i][0] < 0:
            i_push, i_pull = push[i][1] / push[i][0], -pull[i][1] / pull[i][0]
            ps.append((i_push - i_pull) / (act.a1_cm2 - act.a2_cm2))
    lo, hi = BOUNDS["p_s_kgf_cm2"]
    ps_ok = [p for p in ps if lo < p < hi]
    p_s = float(np.median(ps_ok)) if ps_ok else act.p_s_kgf_cm2
    per_link = {n: np.zeros(6) for n in LINK_NAMES}
    per_link["c_w_push"] = np.full(6, act.c_w)
    per_link["c_w_pull"] = np.full(6, act.c_w)
    for i in range(6):
        if push[i] and push[i][0] > 0:
            per_link["c_w_push"][i] = s * math.sqrt(push[i][0])
            per_link["coulomb_friction_kgf"][i] = p_s * act.a1_cm2 - push[i][1] / push[i][0]
        if pull[i] and pull[i][0] < 0:
            per_link["c_w_pull"][i] = s * math.sqrt(-pull[i][0])
    for name in LINK_NAMES:
        lo, hi = BOUNDS[name]
        if name.startswith("c_w"):
            lo, hi = lo * act.c_w, hi * act.c_w
        per_link[name] = np.clip(per_link[name], lo, hi)
    return _pack(per_link, {"p_s_kgf_cm2": p_s, "valve_lag_s": 0.005})


def _bounds(act: ActuatorConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    per_lo, per_hi, per_scale = {}, {}, {}
    for name in LINK_NAMES:
        lo, hi = BOUNDS[name]
        k = act.c_w if name.startswith("c_w") else 1.0
        per_lo[name], per_hi[name], per_scale[name] = np.full(6, lo * k), np.full(6, hi * k), np.full(6, _SCALE[name])
    shared = {n: BOUNDS[n] for n in SHARED_NAMES}
    return (_pack(per_lo, {n: b[0] for n, b in shared.items()}), _pack(per_hi, {n: b[1] for n, b in shared.items()}),
            _pack(per_scale, {n: _SCALE[n] for n in SHARED_NAMES}))


# ------------------------------------------------------------------------------- the fit

@dataclass(frozen=True)
class Identification:
    """The result: the document, the validation fit % per link, the measured and simulated
    validation velocities (for plots, decimated: t s, (M, 6) cm/s each), the delay chosen and
    the reasons of each undetermined value."""

    document: CalibrationDocument
    fit_pct: list[float]
    series: dict[str, Any]
    delay_periods: int
    notes: list[str]
    seconds: float


def _directions(data: _Data, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seconds each link's valve was open beyond its deadband (by MOVING_V), extending and retracting."""
    per_link, _ = _unpack(theta)
    ext, ret = np.zeros(6), np.zeros(6)
    for log in data.logs:
        dt = np.diff(log.t)[:, None]
        w = log.u[:-1] - per_link["null_offset_v"]
        band = per_link["deadband_v"] + MOVING_V
        ext += np.sum((w > band) * dt, axis=0)
        ret += np.sum((w < -band) * dt, axis=0)
    return ext, ret


def _free_mask(ext: np.ndarray, ret: np.ndarray) -> np.ndarray:
    """The parameters the fit moves: a valve constant only with data in its direction."""
    free = {n: np.ones(6, bool) for n in LINK_NAMES}
    free["c_w_push"] = ext >= MIN_DIRECTION_S
    free["c_w_pull"] = ret >= MIN_DIRECTION_S
    return _pack(free, {n: True for n in SHARED_NAMES}).astype(bool)


def _sparsity(rows: int, free: np.ndarray):
    """Which residual depends on which free parameter: link i's residuals (every 6th, from i) on
    link i's values and the shared ones. The finite-difference Jacobian then perturbs the six
    links' values together: 8 evaluations of the model per Jacobian instead of 38."""
    from scipy.sparse import lil_matrix

    owner = np.concatenate([np.repeat(np.arange(6), _N_LINK), np.full(len(SHARED_NAMES), -1)])[free]
    pattern = lil_matrix((rows * 6, int(free.sum())), dtype=np.int8)
    link_of_row = np.tile(np.arange(6), rows)
    for j, link in enumerate(owner):
        pattern[:, j] = 1 if link < 0 else (link_of_row == link).astype(np.int8)[:, None]
    return pattern.tocsr()


def _fit(act: ActuatorConfig, data: _Data, start: np.ndarray, free: np.ndarray, max_nfev: int = 200):
    from scipy.optimize import least_squares

    lo, hi, scale = _bounds(act)
    x0 = np.clip(start, lo + 1e-9 * scale, hi - 1e-9 * scale)

    def residuals(x: np.ndarray) -> np.ndarray:
        theta = x0.copy()
        theta[free] = x
        return data.residuals(_model(act, theta)).ravel()

    rows = data.residuals(_model(act, x0)).shape[0]
    # scipy's trf with bounds solves its subproblem in two dimensions: one free value needs dogbox
    method = "trf" if int(free.sum()) >= 2 else "dogbox"
    res = least_squares(residuals, x0[free], bounds=(lo[free], hi[free]), x_scale=scale[free], method=method,
                        loss="soft_l1", f_scale=LOSS_SCALE_CM_S, max_nfev=max_nfev, xtol=1e-8, ftol=1e-8,
                        jac_sparsity=_sparsity(rows, free))
    theta = x0.copy()
    theta[free] = res.x
    return theta, res


def _inflation(r: np.ndarray, max_lag: int = 200) -> float:
    """1 + 2 Σ ρ_k of the residuals (N, 6) up to the first lag with ρ <= 0: how many samples
    count as one independent one."""
    r = r - r.mean(axis=0)
    var = np.sum(r * r, axis=0)
    total = 0.0
    for k in range(1, min(max_lag, r.shape[0] - 1)):
        rho = float(np.mean(np.sum(r[k:] * r[:-k], axis=0) / np.maximum(var, 1e-300)))
        if rho <= 0:
            break
        total += rho
    return 1.0 + 2.0 * total


def _intervals(res, free: np.ndarray, scale: np.ndarray, r: np.ndarray) -> np.ndarray:
    """95 % half-widths of every parameter (inf for one the fit held or the data does not see)."""
    jac = (res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)) * scale[free]   # scaled units
    m, n = jac.shape
    sigma2 = float(np.sum(res.fun ** 2)) / max(m - n, 1) * _inflation(r)
    lam, vec = np.linalg.eigh(jac.T @ jac)
    lam = np.maximum(lam, max(float(lam.max()), 1e-300) * 1e-12)
    cov = (vec / lam) @ vec.T * sigma2
    half = np.full(free.shape, np.inf)
    half[free] = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0)) * scale[free]
    return half


def _estimates(act: ActuatorConfig, theta: np.ndarray, half: np.ndarray, ext: np.ndarray, ret: np.ndarray,
               notes: list[str]) -> tuple[dict[str, Estimate], tuple[dict[str, Estimate], ...]]:
    """Each value with its interval and whether it is determined (TOLERANCE, the directions)."""
    lo, hi, _scale = _bounds(act)
    per_link, shared = _unpack(theta)
    h_link, h_shared = _unpack(half)
    lo_link, lo_shared = _unpack(lo)
    hi_link, hi_shared = _unpack(hi)

    def estimate(name: str, value: float, h: float, low: float, high: float, where: str) -> Estimate:
        rel, absolute = TOLERANCE[name]
        ok = math.isfinite(h) and h <= max(rel * abs(value), absolute)
        ci = (max(value - h, low), min(value + h, high)) if math.isfinite(h) else (low, high)
        if not ok:
            notes.append(f"{where}{name} = {value:.4g} is undetermined: its 95 % half-interval "
                         f"{'is unbounded' if not math.isfinite(h) else f'{h:.3g}'} (determined needs <= "
                         f"{max(rel * abs(value), absolute):.3g})")
        return Estimate(float(value), (float(ci[0]), float(ci[1])), bool(ok))

    shared_est = {n: estimate(n, shared[n], h_shared[n], lo_shared[n], hi_shared[n], "") for n in SHARED_NAMES}
    links = []
    for i in range(6):
        link = {n: estimate(n, float(per_link[n][i]), float(h_link[n][i]), float(lo_link[n][i]),
                            float(hi_link[n][i]), f"link {i + 1} ") for n in LINK_NAMES}
        for name, seconds, what in (("c_w_push", ext[i], "extend"), ("c_w_pull", ret[i], "retract")):
            if seconds < MIN_DIRECTION_S:
                link[name] = Estimate(link[name].value, (float(lo_link[name][i]), float(hi_link[name][i])), False)
                notes.append(f"link {i + 1} {name}: the logs never make the link {what} beyond its deadband "
                             f"for {MIN_DIRECTION_S:g} s ({seconds:.2f} s): no {name}")
        links.append(link)
    return shared_est, tuple(links)


def _fit_pct(y: np.ndarray, yhat: np.ndarray) -> list[float]:
    """100·(1 − ‖y − ŷ‖/‖y − ȳ‖) per link (columns); −inf clipped to −100 for a link that never moved."""
    num = np.linalg.norm(y - yhat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return [float(max(100.0 * (1.0 - a / b), -100.0)) if b > 0 else -100.0 for a, b in zip(num, den)]


def _validation(model: LinkModel, data: _Data, points: int = 600) -> tuple[list[float], dict[str, Any]]:
    ys, yh, ts = [], [], []
    for log, y, mask in zip(data.logs, data.y, data.fit_mask):
        yhat = data.predicted(model, log)
        ys.append(y[~mask])
        yh.append(yhat[~mask])
        ts.append(log.t[:-1][~mask])
    y, yhat, t = np.vstack(ys), np.vstack(yh), np.concatenate(ts)
    pick = np.unique(np.linspace(0, len(t) - 1, min(points, len(t))).round().astype(int)) if len(t) else []
    series = {"t": [round(float(v), 3) for v in t[pick]],
              "measured": np.round(y[pick], 3).tolist(), "predicted": np.round(yhat[pick], 3).tolist()}
    return _fit_pct(y, yhat), series


def _prepare(logs: list[RunLog], act: ActuatorConfig) -> tuple[_Data, np.ndarray]:
    """The data with the delay whose start (closed form) simulates best, and that start."""
    usable = [log for log in logs if len(log.t) > 2 * HOLD_OUT_EVERY * BLOCK_S / max(np.median(np.diff(log.t)), 1e-6) / 8]
    if not usable:
        raise IdentificationRefused("the logs hold too few control cycles to identify anything "
                                    f"(at least {2 * BLOCK_S:g} s of a run are needed)")
    step = float(np.median(np.concatenate([np.diff(log.t) for log in usable])))
    data = _Data(usable, max(1, int(round(SMOOTH_S / step))))
    data.prepare()
    if max(float(np.max(np.abs(y))) for y in data.y) < 0.2:
        raise IdentificationRefused("no link moved in the logs (|link speed| < 0.2 cm/s throughout): "
                                    "nothing to identify")
    best = None
    for delay in range(MAX_DELAY + 1):
        data.delay = delay
        start = _closed_form(act, data)
        cost = float(np.sum(data.residuals(_model(act, start)) ** 2))
        if best is None or cost < best[0]:
            best = (cost, delay, start)
    data.delay = best[1]
    return data, best[2]


def _refit(act: ActuatorConfig, data: _Data, first: CalibrationDocument, free: np.ndarray, ext: np.ndarray,
           ret: np.ndarray) -> tuple[dict[str, Estimate], tuple[dict[str, Estimate], ...], np.ndarray]:
    """The fit again with every undetermined value held at its nominal one (as the document's
    model holds it), so that the determined values are those of the model that is used and
    validated; the undetermined keep their first estimate and wide interval."""
    fixed = first.model(act)
    start = _pack({n: np.asarray(fixed.values()[n]) for n in LINK_NAMES}, {n: fixed.values()[n] for n in SHARED_NAMES})
    held = _pack({n: np.array([not first.links[i][n].determined for i in range(6)]) for n in LINK_NAMES},
                 {n: not first.shared[n].determined for n in SHARED_NAMES}).astype(bool)
    free = free & ~held
    if not free.any():                      # nothing determined: the document is the nominal model
        return first.shared, first.links, start
    theta, res = _fit(act, data, start, free, max_nfev=60)
    half = _intervals(res, free, _bounds(act)[2], data.residuals(_model(act, theta)))
    shared, links = _estimates(act, theta, half, ext, ret, [])
    shared = {n: first.shared[n] if not first.shared[n].determined else e for n, e in shared.items()}
    links = tuple({n: first.links[i][n] if not first.links[i][n].determined else e for n, e in link.items()}
                  for i, link in enumerate(links))
    return shared, links, theta


def identify(logs: list[RunLog], act: ActuatorConfig, doc_id: str, meta: Mapping[str, Any] | None = None) -> Identification:
    """The link model identified from `logs` (docs/SPEC.md section 12b, the method in this
    module's docstring) as a calibration document ``doc_id`` (``meta``: created, config_hash,
    payload; the run ids are the logs'). IdentificationRefused when nothing can be identified."""
    import time

    started = time.perf_counter()
    data, start = _prepare(list(logs), act)
    ext, ret = _directions(data, start)
    if not ((ext >= MIN_DIRECTION_S) | (ret >= MIN_DIRECTION_S)).any():
        raise IdentificationRefused(f"no link's valve opened beyond {MOVING_V:g} V for {MIN_DIRECTION_S:g} s "
                                    "in either direction: nothing to identify")
    free = _free_mask(ext, ret)
    theta, res = _fit(act, data, start, free)
    ext, ret = _directions(data, theta)
    notes: list[str] = []
    shared, links = _estimates(act, theta, _intervals(res, free, _bounds(act)[2], data.residuals(_model(act, theta))),
                               ext, ret, notes)
    first = CalibrationDocument(doc_id, shared, links, {})
    if first.undetermined:
        shared, links, theta = _refit(act, data, first, free, ext, ret)
    fit_pct, series = _validation(_model(act, theta), data)
    fit = {"fit_pct": [round(v, 2) for v in fit_pct],
           "validation": VALIDATION.format(smooth=SMOOTH_S, every=HOLD_OUT_EVERY, block=BLOCK_S),
           "delay_periods": data.delay, "undetermined": notes}
    doc_meta = {**dict(meta or {}), "run_ids": [log.run_id for log in data.logs], "fit": fit}
    document = CalibrationDocument(doc_id, shared, links, doc_meta)
    return Identification(document, fit_pct, series, data.delay, notes, time.perf_counter() - started)
