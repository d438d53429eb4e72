"""The paper's experiments run from the console (the run history shows "the figures of an
experiment report where one exists").

`write_experiment` writes what `stewart-console experiment` writes (both use it): the two logs,
the PNG figures and report.json. `ExperimentRunner` runs one experiment at a time in a child
process (multiprocessing "spawn"): `control_core.paper_experiments.run_experiment` on a simulator of its
own, never the live platform or the live loop, then `write_experiment` into
``<data dir>/experiments/<id>/``. In its own process (at a lower priority) its seconds of numpy
and matplotlib never hold the server's GIL, and the control loop keeps its deadlines. Status
and report are kept in the store (computing → done | failed | interrupted).

Layout of an experiment's directory (every name is listed in the store; only those are served)::

    log_constant.csv, log_computed_force.csv     control_core.paper_experiments.LOG_COLUMNS
    fig_link_responses.png, fig_control_link6.png, fig_pose_errors.png   (cf. paper Figs. 7-12)
    report.json                                  docs/API.md's report, plus "files"
"""
from __future__ import annotations

import csv
import json
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path

from control_core.runtime.loop import StateError

from ..persistence import Store, to_jsonable

log = logging.getLogger(__name__)

REPORT_NAME = "report.json"
MEDIA_TYPES = {".png": "image/png", ".csv": "text/csv", ".json": "application/json"}
#: Niceness of the experiment process: its CPU goes to the loop and the server first.
EXPERIMENT_NICE = 10
STOP_TIMEOUT_S = 5.0


def write_experiment(result, cfg, out_dir: Path, *, figures: bool = True) -> list[str]:
    """Write an experiment's logs (``log_<controller>.csv``, LOG_COLUMNS), its PNG figures
    (server.api.figures, unless ``figures`` is False) and ``report.json`` (the report of
    `control_core.paper_experiments.run_experiment` with ``files``: the logs and figures) to `out_dir`.

    Returns the names of every file written, report.json last. Strict JSON: a non-finite number
    of the report is written as null.
    """
    from control_core.paper_experiments import LOG_COLUMNS, log_rows

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for ctrl, run in result.runs.items():
        path = out / f"log_{ctrl}.csv"
        with path.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(LOG_COLUMNS)
            w.writerows(log_rows(run))
        files.append(path.name)
    if figures:
        from ..api.figures import write_figures
        files += [p.name for p in write_figures(result, cfg, out)]
    report = dict(result.report)
    report["files"] = list(files)
    (out / REPORT_NAME).write_text(json.dumps(to_jsonable(report), indent=2, allow_nan=False))
    return files + [REPORT_NAME]


def media_type(name: str) -> str:
    """Content type of a file an experiment writes (PNG, CSV, JSON)."""
    return MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")


def key_numbers(report: dict | None) -> dict:
    """What the run history shows of a report: τ (s), the spread ratio (dimensionless) and, per
    controller, its status, largest link spread (cm), max |error| per pose variable (cm, deg) and
    the static/dynamic force difference (%)."""
    if not report:
        return {"tau_s": None, "spread_ratio_computed_over_constant": None, "controllers": None}
    controllers = {}
    for ctrl, m in (report.get("controllers") or {}).items():
        controllers[ctrl] = {
            "status": m.get("status"),
            "halt_reason": m.get("halt_reason"),
            "spread_max_cm": m.get("spread_max_cm"),
            "max_abs_error": m.get("max_abs_error"),
            "static_dynamic_force_diff_max_pct": m.get("static_dynamic_force_diff_max_pct"),
        }
    return {"tau_s": report.get("tau_s"),
            "spread_ratio_computed_over_constant": report.get("spread_ratio_computed_over_constant"),
            "controllers": controllers}


def _exit_with_parent() -> None:
    """In the experiment process: end it when the console process ends, however it ends (a
    SIGKILLed console must not leave an orphan writing into its data directory)."""
    parent = mp.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()
        os._exit(3)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def _experiment_main(cfg, number: int, plant: str, seed: int | None, out_dir: str, conn) -> None:
    """Entry point of the experiment process: run, write, send ("done", report, files) or
    ("failed", error text, None) to the console."""
    _exit_with_parent()
    try:
        os.nice(EXPERIMENT_NICE)
    except OSError:
        pass
    try:
        from control_core.paper_experiments import run_experiment

        result = run_experiment(cfg, number, plant=plant, seed=seed)
        files = write_experiment(result, cfg, Path(out_dir))
        report = json.loads((Path(out_dir) / REPORT_NAME).read_text())
        conn.send(("done", report, files))
    except Exception as exc:  # the console records why instead of a bare exit code
        log.exception("experiment %s on the %s plant failed", number, plant)
        conn.send(("failed", f"{type(exc).__name__}: {exc}", None))
    finally:
        conn.close()


@dataclass
class _Job:
    id: str
    process: mp.process.BaseProcess
    conn: mp.connection.Connection
    watcher: threading.Thread | None = None


class ExperimentRunner:
    """Runs the paper's experiments one at a time, each in a spawned child process.

    Parameters
    ----------
    store : the console's store (status, report and files of each experiment; its data
        directory holds ``experiments/<id>/``).
    cfg : the platform configuration the experiments use (the console's).
    """

    def __init__(self, store: Store, cfg):
        self.store = store
        self.cfg = cfg
        self._ctx = mp.get_context("spawn")
        self._lock = threading.Lock()
        self._job: _Job | None = None
        self._stopping = False

    def start(self) -> None:
        """At start: an experiment still marked computing was cut off by a dying process."""
        self._stopping = False
        self.store.recover_experiments()

    @property
    def computing(self) -> str | None:
        """Id of the experiment being computed, or None."""
        job = self._job
        return None if job is None else job.id

    def submit(self, number: int, plant: str, seed: int | None) -> str:
        """Start Experiment `number` (1 or 2) on the `plant` ("ideal" or "realistic"); `seed` of the
        realistic plant (None: the config's). Returns its id at once; StateError while another
        experiment is computing."""
        with self._lock:
            if self._stopping:
                raise StateError("the console is shutting down: no experiment can start")
            if self._job is not None:
                raise StateError(f"experiment {self._job.id} is computing: one experiment at a time")
            exp_id = uuid.uuid4().hex[:16]
            seed = self.cfg.plant.seed if seed is None else seed
            out_dir = self.store.experiment_dir(exp_id)
            self.store.add_experiment(exp_id, number, plant, seed)
            receive, send = self._ctx.Pipe(duplex=False)
            process = self._ctx.Process(target=_experiment_main, name=f"stewart-experiment-{exp_id}",
                                        args=(self.cfg, number, plant, seed, str(out_dir), send), daemon=True)
            try:
                process.start()
            except Exception as exc:
                receive.close()
                self.store.finish_experiment(exp_id, "failed", error=f"could not start its process: {exc}")
                raise
            finally:
                send.close()  # the child's end: EOF here once the child is gone
            job = _Job(exp_id, process, receive)
            job.watcher = threading.Thread(target=self._watch, args=(job,), name="experiment-watch", daemon=True)
            self._job = job
            job.watcher.start()
        log.info("experiment %s: Experiment %d on the %s plant (seed %s) computing", exp_id, number, plant, seed)
        return exp_id

    def _watch(self, job: _Job) -> None:
        """Wait for the child's answer or its end (blocking waits: no GIL held), store the outcome."""
        outcome = None
        try:
            mp.connection.wait([job.conn, job.process.sentinel])
            if job.conn.poll():
                outcome = job.conn.recv()
        except (EOFError, OSError):
            outcome = None
        finally:
            job.conn.close()
        job.process.join(STOP_TIMEOUT_S)
        try:
            if outcome is not None and outcome[0] == "done":
                _, report, files = outcome
                self.store.finish_experiment(job.id, "done", report=report, files=files)
                log.info("experiment %s done", job.id)
            elif outcome is not None:
                self.store.finish_experiment(job.id, "failed", error=outcome[1])
                log.warning("experiment %s failed: %s", job.id, outcome[1])
            elif self._stopping:
                self.store.finish_experiment(job.id, "interrupted",
                                             error="console shutdown during the experiment")
            else:
                self.store.finish_experiment(
                    job.id, "failed",
                    error=f"the experiment process ended with exit code {job.process.exitcode} and no result")
                log.warning("experiment %s: its process ended with exit code %s", job.id, job.process.exitcode)
        except Exception:
            log.exception("experiment %s: could not store its outcome", job.id)
        finally:
            with self._lock:
                if self._job is job:
                    self._job = None

    def stop(self) -> None:
        """End a computing experiment (it becomes interrupted) and wait until its outcome is stored."""
        with self._lock:
            self._stopping = True
            job = self._job
        if job is None:
            return
        if job.process.is_alive():
            job.process.terminate()
            job.process.join(STOP_TIMEOUT_S)
            if job.process.is_alive():
                job.process.kill()
                job.process.join(STOP_TIMEOUT_S)
        if job.watcher is not None:
            job.watcher.join(STOP_TIMEOUT_S)
