"""Making a calibration (docs/API.md "Calibrations", docs/SPEC.md section 12b): the console's
standard excitation run on the driver in use, or runs already logged, then the identification
of the link model in a worker process.

``POST /api/calibrations {"excitation": "standard"}``: the excitation is built for the payload
and the halt threshold in force (control_core/calibration/excitation.py), stored as a
trajectory, and run like any run (constant gain k*, initial test, homing, running; it halts like
any run). Status ``exciting`` until the run ends; a halted or interrupted run ends the
calibration ``failed`` with the halt's reason. ``{"run_ids": [...]}``: the named runs' logs.
Then ``identifying``: control_core/calibration/identify.py in a spawned process at a lower
priority (its seconds of scipy never hold the server's GIL, the loop keeps its deadlines), and
``done`` with the document, ``refused`` with the reason when the data cannot identify anything,
or ``failed`` when the worker itself failed.

Records are kept by server/persistence/calibrations.py; a calibration still exciting or
identifying when the console process ended is marked failed at the next start.
"""
from __future__ import annotations

import concurrent.futures
import hashlib
import json
import logging
import multiprocessing as mp
import os
import threading
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from control_core.calibration.excitation import EXCITATIONS, ExcitationRefused, standard_excitation
from control_core.runtime.loop import StateError

from ..persistence.calibrations import CalibrationStore
from .limits import Refusal, compact_report, item

log = logging.getLogger(__name__)

__all__ = ["Calibrator", "identify_logs", "MAX_RUNS", "IDENTIFY_NICE"]

#: Most runs one identification reads.
MAX_RUNS = 20
#: Niceness of the identification process: its CPU goes to the loop and the server first.
IDENTIFY_NICE = 10
#: How often the end of the excitation run is looked for, s.
POLL_S = 0.2
ENDED = ("done", "halted", "interrupted")


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def config_hash(cfg) -> str:
    """sha256 of the configuration (its validated values), as a calibration document records it."""
    text = json.dumps(cfg.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _lower_priority() -> None:
    try:
        os.nice(IDENTIFY_NICE)
    except OSError:
        pass


def identify_logs(cfg, logs: list[tuple[str, str, dict | None]], cal_id: str, meta: dict) -> dict:
    """In the worker process: the identification of the logs [(run id, path, the payload document
    the run carried)] as the record's fields: ``status`` done with ``document``, ``parameters``,
    ``fit``, ``series``, ``seconds``; or ``refused`` with the ``reason``. The static forces are
    those at the poses of the logged lengths (control_core.calibration.loads), whatever the
    orientation mode the runs had."""
    from control_core.calibration.identify import IdentificationRefused, identify, read_log
    from control_core.calibration.loads import forces_from_lengths
    from control_core.model.geometry import Geometry
    from control_core.model.statics import Payload

    geom = Geometry.from_config(cfg)
    try:
        runs = [forces_from_lengths(cfg, geom, Payload.from_document(payload), read_log(Path(path), run_id))
                for run_id, path, payload in logs]
        result = identify(runs, cfg.actuator, cal_id, meta)
    except IdentificationRefused as exc:
        return {"status": "refused", "reason": str(exc)}
    doc = result.document.to_json()
    return {"status": "done", "reason": None, "document": doc, "parameters": doc["parameters"],
            "fit": doc["fit"], "config_hash": doc.get("config_hash"), "payload": doc.get("payload"),
            "series": result.series, "seconds": round(result.seconds, 2),
            "spreads": _spreads(cfg, result.document.model(cfg.actuator))}


def _spreads(cfg, model) -> dict:
    """Experiment 1 before and after on the calibrated simulator (control_core.calibration.spreads);
    when it cannot run, the reason instead (the calibration itself stands)."""
    from control_core.calibration.spreads import experiment1_spreads
    from control_core.errors import ControlCoreError

    try:
        return {"plant": "calibrated simulator", **experiment1_spreads(cfg, model)}
    except ControlCoreError as exc:
        return {"plant": "calibrated simulator", "error": str(exc)}


class Calibrator:
    """The calibrations one console makes: `runtime` gives the loop, the store, the safety checks
    and the configuration; records in ``<data>/calibrations/``."""

    def __init__(self, runtime) -> None:
        self.runtime = runtime
        kept = getattr(getattr(runtime, "calibrations", None), "store", None)
        self.records = kept if kept is not None else CalibrationStore(Path(runtime.store.data_dir) / "calibrations")
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()

    # -- life cycle -----------------------------------------------------------------------------

    def recover(self) -> None:
        """A calibration left exciting or identifying by a process that ended is failed."""
        for record in self.records.list():
            if record.get("status") in ("exciting", "identifying"):
                self.records.put({**record, "status": "failed",
                                  "reason": f"the console process ended while it was {record['status']}"})

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            if self._pool is not None:
                # An identification under way is ended, not awaited: the console's stop must not wait for it.
                for process in list(getattr(self._pool, "_processes", {}).values()):
                    process.terminate()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=1, mp_context=mp.get_context("spawn"), initializer=_lower_priority)
            return self._pool

    # -- starting ---------------------------------------------------------------------------------

    def start_excitation(self, name: str) -> str:
        """Build, check, store and start the excitation `name`; the calibration's id. StateError
        (409) unless a run may start; Refusal 422 when no excitation passes the safety check
        with the payload in force (detail: its violations)."""
        if name not in EXCITATIONS:
            raise Refusal(422, f"excitation: {name!r} is not one of {list(EXCITATIONS)}",
                          [item(f"excitation: {name!r} is not one of {list(EXCITATIONS)}", field="excitation", value=name)])
        rt = self.runtime
        rt._require_start_state()
        try:
            excitation = standard_excitation(rt.cfg, rt.geom, rt.loop.payload, rt.loop.thresholds()["cond_halt"])
        except ExcitationRefused as exc:
            errors = [item(v["detail"], field="excitation", value=v.get("value"), limit=v.get("limit"),
                           kind=v.get("kind"), link=v.get("link"), t=v.get("t"))
                      for v in exc.report.get("violations", [])[:20]]
            raise Refusal(422, str(exc), errors) from None
        from ..loop_host.workers import store_trajectory

        traj = excitation.trajectory
        traj_id = f"calibration-{uuid.uuid4().hex[:12]}"
        samples = store_trajectory(rt.store, traj_id, traj, compact_report(excitation.report, 0))
        cal_id = f"cal-{uuid.uuid4().hex[:12]}"
        run_id = rt.start_run(traj_id, "constant", rt.cfg.control.k_star, None)
        self.records.put({"id": cal_id, "status": "exciting", "reason": None, "run_ids": [run_id],
                          "created": _now(), "trajectory_id": traj_id,
                          "excitation": {"name": name, "scale": excitation.scale, "duration_s": round(traj.duration, 2),
                                         "samples": samples, "ok": True,
                                         "cond_max": excitation.report.get("cond_max"),
                                         "violation_count": excitation.report.get("violation_count", 0)}})
        threading.Thread(target=self._after_excitation, args=(cal_id, run_id), daemon=True,
                         name=f"calibration-{cal_id}").start()
        return cal_id

    def start_identification(self, run_ids: list[str]) -> str:
        """Identify from logged runs; the calibration's id. Refusal 422 for an empty or too long
        list, 404 for an unknown run, 409 for a run still active."""
        if not run_ids or len(run_ids) > MAX_RUNS:
            raise Refusal(422, f"run_ids: expected 1 to {MAX_RUNS} run ids, got {len(run_ids)}")
        if len(set(run_ids)) != len(run_ids):
            raise Refusal(422, "run_ids: a run is named twice")
        for i, run_id in enumerate(run_ids):
            run = self.runtime.store.get_run(run_id)
            if run is None:
                raise Refusal(404, f"run_ids[{i}]: no run {run_id!r}")
            if run["status"] not in ENDED:
                raise StateError(f"run_ids[{i}]: run {run_id!r} is still {run['status']}")
        cal_id = f"cal-{uuid.uuid4().hex[:12]}"
        self.records.put({"id": cal_id, "status": "identifying", "reason": None, "run_ids": list(run_ids),
                          "created": _now()})
        threading.Thread(target=self._identify, args=(cal_id,), daemon=True, name=f"calibration-{cal_id}").start()
        return cal_id

    # -- the rest, in a thread per calibration ----------------------------------------------------

    def _after_excitation(self, cal_id: str, run_id: str) -> None:
        store = self.runtime.store
        while not self._closed.is_set():
            run = store.get_run(run_id)
            if run is None or run["status"] in ENDED:
                break
            time.sleep(POLL_S)
        else:
            return
        if run is None or run["status"] != "done":
            why = "the run record is gone" if run is None else (run.get("halt_reason") or run["status"])
            self._update(cal_id, status="failed", reason=f"the excitation run {run_id} ended {run and run['status']}: {why}")
            return
        self._update(cal_id, status="identifying")
        self._identify(cal_id)

    def _identify(self, cal_id: str) -> None:
        record = self.records.get(cal_id)
        rt = self.runtime
        logs = [(run_id, str(rt.store.log_path(run_id)), (rt.store.get_run(run_id) or {}).get("payload"))
                for run_id in record["run_ids"]]
        meta = {"created": record["created"], "config_hash": config_hash(rt.cfg),
                "payload": rt.loop.payload.to_document()}
        try:
            fields = self._executor().submit(identify_logs, rt.cfg, logs, cal_id, meta).result()
        except Exception as exc:   # the worker died or raised: the calibration failed, the console goes on
            if self._closed.is_set():
                return
            log.exception("identification of %s failed", cal_id)
            if isinstance(exc, concurrent.futures.process.BrokenProcessPool):
                with self._lock:
                    self._pool = None         # a new worker for the next calibration
            fields = {"status": "failed", "reason": f"the identification failed: {type(exc).__name__}: {exc}"}
        self._update(cal_id, **fields)

    def _update(self, cal_id: str, **fields: Any) -> None:
        record = self.records.get(cal_id)
        self.records.put({**record, **fields})
