"""Plants whose hydraulics differ from Table 1 the way real ones do, drawn for a seed: the tests'
"unknown platform" (docs/SPEC.md section 12b).

For a seed, each link's push and pull valve constants are c_w within ±15 %, its Coulomb friction
10-30 kgf, its deadband 0.2-0.5 V, its null offset within ±0.1 V, its viscous friction the
configured one within the configured spread; one effective supply pressure 10.5-12 kgf/cm² and
the configured spool lag. The same hidden values are given three ways: as a
:class:`~control_core.model.link_model.LinkModel` (the simulator driver in-process), as a
configuration whose ``[plant]`` holds them per link with no further spread (the emulators'
``--config``), and as a calibration document holding the TRUE values.
"""
from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np

from control_core.calibration.document import CalibrationDocument
from control_core.config import Config, config_from_dict
from control_core.hardware.sim.driver import SimulatorDriver
from control_core.model.link_model import LinkModel
from support import REPO
from support.emulators import EmulatorProcess

#: The ranges of the hidden values (relative ones as fractions of the nominal value).
VALVE_SPREAD = 0.15
COULOMB_KGF = (10.0, 30.0)
DEADBAND_V = (0.2, 0.5)
NULL_OFFSET_V = 0.1
SUPPLY_KGF_CM2 = (10.5, 12.0)


def hidden_values(cfg: Config, seed: int) -> dict[str, object]:
    """The hidden values for `seed` under their document names (lists of six per link)."""
    rng = np.random.default_rng(np.random.SeedSequence([20, int(seed)]))
    act, pc = cfg.actuator, cfg.plant
    spread = pc.spread_pct / 100.0
    viscous = np.array(pc.per_link("viscous_friction_kgf_s_cm"))
    return {
        "c_w_push": list(act.c_w * (1.0 + rng.uniform(-VALVE_SPREAD, VALVE_SPREAD, 6))),
        "c_w_pull": list(act.c_w * (1.0 + rng.uniform(-VALVE_SPREAD, VALVE_SPREAD, 6))),
        "coulomb_friction_kgf": list(rng.uniform(*COULOMB_KGF, 6)),
        "viscous_friction_kgf_s_cm": list(viscous * (1.0 + spread * rng.uniform(-1.0, 1.0, 6))),
        "deadband_v": list(rng.uniform(*DEADBAND_V, 6)),
        "null_offset_v": list(rng.uniform(-NULL_OFFSET_V, NULL_OFFSET_V, 6)),
        "p_s_kgf_cm2": float(rng.uniform(*SUPPLY_KGF_CM2)),
        "valve_lag_s": float(pc.valve_lag_s),
    }


def hidden_model(cfg: Config, seed: int) -> LinkModel:
    """The hidden values for `seed` as the plant's link model."""
    return LinkModel.from_values(cfg.actuator, hidden_values(cfg, seed))


def _plant_table(cfg: Config, seed: int) -> dict[str, object]:
    values = dict(hidden_values(cfg, seed))
    values.pop("valve_lag_s")
    return {**values, "spread_pct": 0.0, "seed": int(seed)}


def hidden_config(cfg: Config, seed: int) -> Config:
    """`cfg` with the hidden values of `seed` in ``[plant]`` (per link, no further spread)."""
    data = cfg.model_dump()
    data["plant"] = {**data["plant"], **_plant_table(cfg, seed)}
    return config_from_dict(data)


def _toml_value(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]" if isinstance(v, list) else repr(v)


def hidden_config_file(path: Path, cfg: Config, seed: int) -> Path:
    """config/platform.toml with the hidden values of `seed` in its ``[plant]`` table, written to
    `path` (for a process's ``--config``)."""
    table = _plant_table(cfg, seed)
    text = (REPO / "config" / "platform.toml").read_text()
    head, rest = text.split("\n[plant]\n", 1)
    lines = rest.split("\n")
    end = next(i for i, line in enumerate(lines) if line.startswith("["))
    kept = [line for line in lines[:end] if not re.match(rf"^({'|'.join(table)})\s*=", line)]
    new = [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    path.write_text(head + "\n[plant]\n" + "\n".join(new + kept + lines[end:]))
    return path


def hidden_sim_driver(cfg: Config, seed: int, *, payload=None, initial_pose=None) -> SimulatorDriver:
    """The simulator driver on the realistic plant with the hidden values of `seed`."""
    return SimulatorDriver(cfg, "realistic", payload=payload, initial_pose=initial_pose, seed=seed,
                           link_model=hidden_model(cfg, seed))


def hidden_emulator(directory: Path, cfg: Config, seed: int, protocol: str = "udp", *args: str) -> EmulatorProcess:
    """The `protocol` emulator ("udp" or "modbus") on the realistic plant with the hidden values of
    `seed` (its configuration file in `directory`)."""
    directory.mkdir(parents=True, exist_ok=True)
    path = hidden_config_file(directory / f"hidden-{seed}.toml", cfg, seed)
    return EmulatorProcess(directory, "--config", str(path), *args, protocol=protocol, plant="realistic",
                           log_name=f"emulator-{protocol}-{seed}.log")


def true_document(cfg: Config, seed: int, doc_id: str | None = None) -> dict:
    """A calibration document (JSON) holding the TRUE hidden values of `seed`."""
    doc = CalibrationDocument.from_model(doc_id or f"true-{seed}", hidden_model(cfg, seed),
                                         meta={"created": "2026-01-01T00:00:00Z", "run_ids": []})
    return doc.to_json()


def speed_ratios(identified: LinkModel, true: LinkModel, forces=(-45.0, -15.0), spool_v: float = 4.0) -> np.ndarray:
    """Identified over true link speed per link at a spool signal of ±`spool_v` V under each
    static force of `forces` (kgf): shape (len(forces), 2, 6), extending then retracting. What a
    run's data determines is c·sqrt(p_s a + f − F_c) of each direction (docs/SPEC.md section 12b,
    "What the data can tell apart"): these ratios test it whether or not p_s and F_c were told apart."""
    out = []
    for f in forces:
        force = np.full(6, float(f))
        out.append([identified.speed(np.full(6, s * spool_v), force)[0] / true.speed(np.full(6, s * spool_v), force)[0]
                    for s in (1.0, -1.0)])
    return np.array(out)


#: The transports an excitation can run over: in-process, the UDP I/O-unit emulator and the
#: Modbus TCP emulator, both in lockstep on loopback (one period per command: faster than real time).
TRANSPORTS = ("sim", "udp", "modbus")
_LINK_KEY = b"key of the calibration tests' I/O link"
#: In lockstep the platform waits for each command: the emulators' watchdogs and the drivers'
#: timeouts are this long (s), so that a loaded machine (a cycle taking seconds of wall time
#: while other processes run) is not mistaken for a lost link.
LOCKSTEP_PATIENCE_S = 20.0


def excitation_log(cfg: Config, seed: int, trajectory, *, transport: str = "sim", orientation: str = "gyro",
                   payload=None, run_id: str | None = None):
    """The log (a RunLog) of `trajectory` run by a ControlLoop in stepped time under the constant
    gain k* on the realistic plant with the hidden values of `seed`, over `transport` (TRANSPORTS)
    with the pose estimator's orientation from `orientation` ("gyro" or "fk"). AssertionError when
    the run halts."""
    from control_core.calibration.identify import read_log
    from control_core.model.statics import Payload
    from control_core.runtime.loop import LOG_COLUMNS, ControlLoop, RunSpec

    data = cfg.model_dump()
    data["control"]["orientation_source"] = orientation
    run_cfg = config_from_dict(data)
    payload = payload if payload is not None else Payload()
    plant = hidden_sim_driver(run_cfg, seed, payload=payload)
    emulator, driver = None, plant
    if transport == "udp":
        from control_core.hardware.udp import UdpHardwareDriver
        from control_core.hardware.udp.emulator import Emulator

        emulator = Emulator(run_cfg, plant, port=0, lockstep=True, key=_LINK_KEY,
                            watchdog_s=LOCKSTEP_PATIENCE_S).start()
        driver = UdpHardwareDriver.from_config(run_cfg, emulator.url, timeout=LOCKSTEP_PATIENCE_S, key=_LINK_KEY)
    elif transport == "modbus":
        from control_core.hardware.modbus.driver import ModbusTcpDriver
        from control_core.hardware.modbus.emulator import ModbusEmulator

        emulator = ModbusEmulator(run_cfg, plant, port=0, lockstep=True, watchdog_s=LOCKSTEP_PATIENCE_S).start()
        # the configured request timeout stops at 1 s (a real unit answers in ms); a lockstep
        # emulator on a loaded machine may take longer, which is not a lost link
        patient = run_cfg.hardware.modbus.model_copy(update={"timeout_ms": 1000.0 * LOCKSTEP_PATIENCE_S})
        driver = ModbusTcpDriver("127.0.0.1", emulator.port, mapping=patient, u_max_v=run_cfg.actuator.u_max_v)
    elif transport != "sim":
        raise ValueError(f"transport {transport!r}: expected one of {TRANSPORTS}")
    rows: list = []
    try:
        if emulator is not None:
            driver.__enter__()
        loop = ControlLoop(run_cfg, driver, payload, record_sink=lambda r: rows.append(r.row))
        loop.step()
        loop.start_run(RunSpec(run_id=run_id or f"excitation-{seed}", trajectory=trajectory, controller="constant",
                               gain=run_cfg.control.k_star, tau=None))
        for _ in range(int((trajectory.duration + 60.0) * run_cfg.control.rate_hz)):
            if loop.state in ("done", "halted"):
                break
            loop.step()
        assert loop.state == "done", f"the excitation ended {loop.state}: {loop.halt_reason}"
    finally:
        if emulator is not None:
            driver.__exit__(None, None, None)
            emulator.stop()
    text = ",".join(LOG_COLUMNS) + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"
    return read_log(text, run_id or f"excitation-{seed}")


#: The recovery targets: (relative, absolute) — a value meets its target when its error
#: is within max(relative × |true|, absolute).
TARGETS: dict[str, tuple[float, float]] = {
    "c_w_push": (0.05, 0.0), "c_w_pull": (0.05, 0.0), "p_s_kgf_cm2": (0.05, 0.0),
    "coulomb_friction_kgf": (0.20, 3.0), "deadband_v": (0.20, 0.05), "null_offset_v": (0.0, 0.03)}


def recovery(document, cfg: Config, seed: int) -> dict[str, dict]:
    """Each targeted value of a calibration document (a CalibrationDocument) against the hidden
    values of `seed`: per name the worst link's ``error`` (identified − true, in the value's unit),
    ``ratio`` (|error| over its target; <= 1 meets it), ``link`` (1-6, None for p_s) and
    ``determined`` (every link's value determined)."""
    true = hidden_values(cfg, seed)
    out = {}
    for name, (rel, absolute) in TARGETS.items():
        if name == "p_s_kgf_cm2":
            est = [document.shared[name]]
            values = [float(true[name])]
        else:
            est = [link[name] for link in document.links]
            values = [float(v) for v in true[name]]
        errors = [e.value - v for e, v in zip(est, values)]
        ratios = [abs(err) / max(rel * abs(v), absolute) for err, v in zip(errors, values)]
        k = int(np.argmax(ratios))
        out[name] = {"error": errors[k], "ratio": ratios[k], "link": None if name == "p_s_kgf_cm2" else k + 1,
                     "determined": all(e.determined for e in est)}
    return out


def experiment1_spreads(cfg: Config, seed: int, calibrated: LinkModel, calibration_file: Path) -> dict[str, float]:
    """Experiment 1 (48) on the hidden plant of `seed` with the unbalanced payload: its spread
    (max_t (max_i ξ_i − min_i ξ_i), cm) under the constant gain, the nominal computed-force gain
    and the computed-force gain with `calibrated` in force; and ``predicted``, the constant gain's
    spread on the calibrated simulator of `calibration_file` (sim:calibrated, another sensor seed)."""
    from control_core.hardware.registry import build_driver
    from control_core.model.kinematics import Geometry
    from control_core.model.statics import unbalanced_payload
    from control_core.paper_experiments import analyse, run_controller
    from control_core.planning.trajectory import preset
    from control_core.runtime.loop import default_tau

    geom = Geometry.from_config(cfg)
    traj = preset("experiment1")
    payload = unbalanced_payload(geom)
    out = {}
    for name, controller, lm in (("constant", "constant", None), ("nominal", "computed_force", None),
                                 ("calibrated", "computed_force", calibrated), ("predicted", "constant", None)):
        if name == "predicted":
            driver = build_driver(f"sim:calibrated?file={calibration_file}&seed={seed + 100}", cfg, payload=payload,
                                  initial_pose=traj.pose_at(0.0))
        else:
            driver = hidden_sim_driver(cfg, seed, payload=payload, initial_pose=traj.pose_at(0.0))
        tau = default_tau(cfg, geom, traj, payload, lm) if controller == "computed_force" else None
        run = run_controller(cfg, traj, payload, controller, "realistic", driver=driver, tau=tau, link_model=lm,
                             calibration_id=None if lm is None else "identified")
        assert run.status == "done", (name, run.halt_reason)
        out[name] = analyse(cfg, geom, traj, run, tau or 1.0)["spread_max_cm"]
    return out


def wait_calibration(c, cal_id: str, statuses: tuple[str, ...], timeout: float) -> dict:
    """GET /api/calibrations/{cal_id} (client `c`) every 0.5 s until its status is one of
    `statuses`: the record, with the statuses it went through in ``_seen``."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        r = c.get(f"/api/calibrations/{cal_id}")
        assert r.status_code == 200, r.text
        record = r.json()
        if not seen or seen[-1] != record["status"]:
            seen.append(record["status"])
        if record["status"] in statuses:
            record["_seen"] = seen
            return record
        time.sleep(0.5)
    raise AssertionError(f"calibration {cal_id} still {seen[-1]} after {timeout} s (seen {seen})")
