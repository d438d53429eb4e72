"""`stewart-console calibrate`: the standard excitation on a simulator or on hardware, then the
identification of its link model (docs/SPEC.md section 12b), written to a directory.

On a simulator the loop steps as fast as the plant answers (simulated time); on hardware
(``--hardware URL``) it runs in real time at the control rate, in a thread of its own, and halts
like any run. The identification runs after the excitation, in this process (no loop is
running then). Writes ``excitation.csv`` (every cycle, the run log's columns),
``calibration.json`` (the calibration document; ``serve --calibration`` and the calibrated
simulator read it) and ``report.json`` (the excitation's safety summary, the fit % per link,
the undetermined values and the validation series).
"""
from __future__ import annotations

import csv
import json
import threading
import time
import uuid
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="run the standard excitation and identify the platform's link model")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--plant", choices=("ideal", "realistic"), default="realistic",
                       help="simulated plant to calibrate (default realistic)")
    where.add_argument("--hardware", default=None, metavar="URL",
                       help="calibrate the hardware at this driver URL (udp://host:port or modbus-tcp://host:port)")
    p.add_argument("--seed", type=int, default=None, help="seed of the realistic plant (default: the config's)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help="platform configuration TOML")
    p.add_argument("--payload", type=Path, default=None, metavar="FILE",
                   help="payload document (JSON, docs/API.md) the platform carries during the excitation")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="output directory (excitation.csv, calibration.json, report.json)")
    p.set_defaults(func=run)


def _excite(cfg, geom, driver, payload, traj, realtime: bool):
    """Run the excitation with the constant gain k*: (records, final state, halt reason)."""
    from control_core.runtime.loop import ControlLoop, RunSpec

    records = []
    loop = ControlLoop(cfg, driver, payload, record_sink=records.append)
    spec = RunSpec(run_id="calibration", trajectory=traj, controller="constant", gain=cfg.control.k_star, tau=None)
    limit = int((traj.duration + 60.0) / loop.dt)
    if not realtime:
        loop.step()
        loop.start_run(spec)
        for _ in range(limit):
            loop.step()
            if loop.state in ("done", "halted"):
                break
        return records, loop.state, loop.halt_reason
    stop = threading.Event()
    thread = threading.Thread(target=loop.run_realtime, args=(stop,), kwargs={"period": loop.dt}, daemon=True)
    thread.start()
    try:
        time.sleep(5 * loop.dt)
        loop.start_run(spec)
        deadline = time.monotonic() + limit * loop.dt
        while loop.state not in ("done", "halted") and time.monotonic() < deadline:
            time.sleep(0.05)
        if loop.state not in ("done", "halted"):
            loop.halt("calibration: the excitation did not end in time")
            time.sleep(5 * loop.dt)
    except KeyboardInterrupt:
        loop.halt("calibration interrupted (Ctrl-C)")
        time.sleep(5 * loop.dt)
    finally:
        stop.set()
        thread.join(2.0)
    return records, loop.state, loop.halt_reason


def run(args) -> int:
    from control_core.calibration.excitation import ExcitationRefused, standard_excitation
    from control_core.config import load_config
    from control_core.errors import ControlCoreError
    from control_core.hardware.registry import build_driver, simulator_url
    from control_core.model.kinematics import Geometry
    from control_core.model.statics import Payload
    from control_core.runtime.loop import LOG_COLUMNS

    try:
        cfg = load_config(args.config)
        payload = Payload.from_document(json.loads(args.payload.read_text())) if args.payload else Payload()
    except (ControlCoreError, OSError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    geom = Geometry.from_config(cfg)
    try:
        excitation = standard_excitation(cfg, geom, payload)
    except ExcitationRefused as exc:
        print(f"refused: {exc}")
        return 1
    url = args.hardware or simulator_url(args.plant, args.seed)
    try:
        driver = build_driver(url, cfg, payload=payload)
    except (ControlCoreError, OSError, ValueError) as exc:
        print(f"error: driver {url}: {exc}")
        return 2
    traj = excitation.trajectory
    print(f"Standard excitation at scale {excitation.scale:g}: {traj.duration:.1f} s on {url}")
    try:
        records, state, reason = _excite(cfg, geom, driver, payload, traj, realtime=args.hardware is not None)
    finally:
        driver.close()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "excitation.csv"
    with log_path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(LOG_COLUMNS)
        writer.writerows(r.row for r in records)
    if state != "done":
        print(f"the excitation ended {state}: {reason}; log in {log_path}")
        return 1
    return _identify_and_write(cfg, payload, excitation, log_path, out)


def _identify_and_write(cfg, payload, excitation, log_path: Path, out: Path) -> int:
    """Identify from the excitation's log; write calibration.json and report.json; the exit status."""
    from control_core.calibration.identify import IdentificationRefused, identify, read_log
    from control_core.calibration.loads import forces_from_lengths
    from control_core.model.geometry import Geometry

    from ..operation.calibrating import config_hash

    traj = excitation.trajectory
    cal_id = f"cal-{uuid.uuid4().hex[:12]}"
    meta = {"created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "config_hash": config_hash(cfg),
            "payload": payload.to_document()}
    try:
        log = forces_from_lengths(cfg, Geometry.from_config(cfg), payload, read_log(log_path, "excitation"))
        result = identify([log], cfg.actuator, cal_id, meta)
    except IdentificationRefused as exc:
        print(f"refused: {exc}")
        return 1
    doc = result.document.to_json()
    (out / "calibration.json").write_text(json.dumps(doc, indent=1, allow_nan=False))
    report = {"id": cal_id, "excitation": {"scale": excitation.scale, "duration_s": traj.duration,
                                           "cond_max": excitation.report.get("cond_max")},
              "fit": doc["fit"], "seconds": result.seconds, "series": result.series}
    (out / "report.json").write_text(json.dumps(report, allow_nan=False))
    print(f"identified in {result.seconds:.1f} s; fit % per link: "
          + ", ".join(f"{v:.1f}" for v in result.fit_pct))
    for note in result.notes:
        print(f"  {note}")
    print(f"  wrote {out / 'calibration.json'}, {out / 'report.json'}, {log_path}")
    return 0
