"""`stewart-console emulator`: the platform's I/O unit stand-in (docs/PROTOCOL.md), serving the
hardware driver's UDP protocol (or, with ``--protocol modbus``, Modbus TCP on the register map of
``[hardware.modbus]``) with the simulated plant behind it."""
from __future__ import annotations

import json
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(text)
        return value
    parse.__name__ = f"positive {kind.__name__}"
    return parse


def register(sub) -> None:
    from control_core.hardware.udp.emulator import DEFAULT_PORT
    from control_core.hardware.modbus.emulator import DEFAULT_PORT as MODBUS_PORT

    from ..settings import Settings

    p = sub.add_parser(
        "emulator", help="a stand-in for the platform's I/O unit: the hardware protocol over UDP, "
                         "with the simulated plant behind it",
        description="Serves the I/O unit protocol (docs/PROTOCOL.md) on UDP. Point the console at it "
                    "with `stewart-console serve --hardware udp://HOST:PORT`.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--protocol", choices=("udp", "modbus"), default="udp",
                   help="udp: the console's own protocol (the default); modbus: Modbus TCP, a commodity "
                        "analog I/O unit (connect with --hardware modbus-tcp://HOST:PORT?unit=N)")
    p.add_argument("--port", type=int, default=None,
                   help=f"port (default {DEFAULT_PORT} for udp, {MODBUS_PORT} for modbus; 0 picks a free one "
                        "and prints it)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic",
                   help="simulated plant fidelity (default realistic)")
    p.add_argument("--rate", type=_positive(float), default=None,
                   help="sampling rate in Hz (default: control.rate_hz of the configuration)")
    p.add_argument("--seed", type=int, default=None, help="seed of the realistic plant (default: config)")
    p.add_argument("--payload", type=Path, default=None,
                   help="payload document (JSON, docs/API.md) on the simulated platform (default: none)")
    p.add_argument("--duration", type=_positive(float), default=None,
                   help="stop after this many seconds (default: run until interrupted)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the plant one period per command instead of in real time")
    p.add_argument("--watchdog-ms", type=_positive(float), default=None,
                   help="valves zeroed when no valid command (modbus: no heartbeat change) arrives for this "
                        "long (default 50 ms; modbus: hardware.modbus.watchdog_ms of the configuration)")
    rt_priority = Settings.model_fields["rt_priority"].default
    p.add_argument("--rt-priority", type=int, default=rt_priority, metavar="N",
                   help=f"SCHED_FIFO priority of the I/O unit's thread, 1-99 (0: normal priority; "
                        f"default {rt_priority}, as serve's loop); needs CAP_SYS_NICE, else it says so and runs "
                        "at normal priority (UDP protocol)")
    p.add_argument("--config", type=Path, default=None, help="platform configuration TOML")
    p.set_defaults(func=run)


def _key(cfg) -> tuple[bytes, str]:
    """The link key as the console finds it (control_core.hardware.udp.link_key); when none is set
    anywhere, a new one in the default key file, which the console then reads. Never printed."""
    from control_core.hardware.udp import DEFAULT_KEY_FILE, KEY_ENV, create_key_file, key_file_path, link_key
    from control_core.errors import ConfigError

    udp = cfg.hardware.udp
    if os.environ.get(KEY_ENV):
        source = f"key from {KEY_ENV}"
    elif udp.key is not None:
        source = "key from [hardware.udp] key"
    else:
        path = key_file_path(cfg)
        source = f"key from {path}"
        if udp.key_file is None and not path.exists():
            try:
                create_key_file(DEFAULT_KEY_FILE)
                source = f"new key written to {path} (mode 0600)"
            except FileExistsError:
                pass   # another process created it just now: use it
            except OSError as exc:
                raise ConfigError(f"cannot create the I/O link key file {path}: {exc.strerror}") from None
    return link_key(cfg), source


def _default_port(protocol: str) -> int:
    from control_core.hardware.udp.emulator import DEFAULT_PORT
    from control_core.hardware.modbus.emulator import DEFAULT_PORT as MODBUS_PORT
    return MODBUS_PORT if protocol == "modbus" else DEFAULT_PORT


class _Refused(Exception):
    """An option or input the emulator cannot start with (printed as "error: ...", exit 2)."""


def run(args) -> int:
    """Serve the I/O unit until --duration, Ctrl-C or SIGTERM; print its final counters as JSON.
    Exit 2 on a bad option or input, 1 when the unit ended on a fault."""
    try:
        cfg, payload = _load_inputs(args)
        rate = _check_options(args, cfg)
        key, key_note = _link_key(args, cfg)
        emu = _build_emulator(args, cfg, payload, rate, key)
    except _Refused as exc:
        print(f"error: {exc}")
        return 2
    try:
        emu.start()
    except OSError as exc:
        print(f"error: cannot listen on {args.host}:{args.port}: {exc}")
        return 2
    mode = "lockstep" if args.lockstep else f"free-running at {rate:g} Hz"
    print(f"I/O unit emulator on {emu.url} ({args.plant} plant, {mode}, watchdog "
          f"{args.watchdog_ms:g} ms, {_priority_words(args, emu)}); {key_note}; connect with --hardware {emu.url}",
          flush=True)
    _serve_until_stopped(args, emu)
    stats = emu.stats()
    summary = {k: stats[k] for k in _FINAL_STATS[args.protocol]}
    if args.protocol != "modbus":
        summary["link"] = emu.link_stats()
    print(json.dumps(summary), flush=True)
    return 1 if stats["fault"] else 0


def _load_inputs(args):
    """(the platform configuration, the payload on the simulated platform)."""
    from control_core.config import load_config
    from control_core.errors import ControlCoreError
    from control_core.model.statics import Payload

    try:
        cfg = load_config(args.config)
        payload = Payload()
        if args.payload is not None:
            payload = Payload.from_document(json.loads(args.payload.read_text()))
    except (ControlCoreError, OSError, json.JSONDecodeError) as exc:
        raise _Refused(exc) from None
    return cfg, payload


def _check_options(args, cfg) -> float:
    """The sampling rate, Hz; the port and the watchdog filled in from their defaults."""
    rate = args.rate if args.rate is not None else cfg.control.rate_hz
    if not 0 < rate <= 5000:
        raise _Refused(f"--rate {rate} Hz must be in (0, 5000]")
    args.port = _default_port(args.protocol) if args.port is None else args.port
    if not 1 <= args.port <= 65535 and args.port != 0:
        raise _Refused(f"--port {args.port} must be 0 or in 1..65535")
    if not 0 <= args.rt_priority <= 99:
        raise _Refused(f"--rt-priority {args.rt_priority} must be in 0..99")
    if args.watchdog_ms is None:
        args.watchdog_ms = cfg.hardware.modbus.watchdog_ms if args.protocol == "modbus" else 50.0
    return rate


def _link_key(args, cfg) -> tuple[bytes | None, str]:
    """(the UDP link key, where it comes from); Modbus TCP has none."""
    from control_core.errors import ControlCoreError

    if args.protocol == "modbus":
        return None, "no link key (Modbus TCP has none: use a dedicated link)"
    try:
        return _key(cfg)
    except ControlCoreError as exc:
        raise _Refused(exc) from None


def _build_emulator(args, cfg, payload, rate: float, key: bytes | None):
    """The I/O unit of ``args.protocol`` with the simulated plant of ``args.plant`` behind it."""
    try:
        from control_core.hardware.sim.driver import SimulatorDriver
    except ImportError as exc:
        raise _Refused(f"the simulator is not available: {exc}") from None
    from ..loop_host.realtime import set_realtime_priority

    plant = SimulatorDriver(cfg, plant=args.plant, payload=payload, seed=args.seed, dt=1.0 / rate)
    if args.protocol == "modbus":
        from control_core.hardware.modbus.emulator import ModbusEmulator
        return ModbusEmulator(cfg, plant, host=args.host, port=args.port, rate_hz=rate, lockstep=args.lockstep,
                              watchdog_s=args.watchdog_ms / 1000.0)
    from control_core.hardware.udp.emulator import Emulator
    return Emulator(cfg, plant, host=args.host, port=args.port, rate_hz=rate, lockstep=args.lockstep,
                    watchdog_s=args.watchdog_ms / 1000.0, key=key,
                    thread_init=lambda: set_realtime_priority(args.rt_priority))


def _priority_words(args, emu) -> str:
    if args.rt_priority == 0:
        return "normal priority (--rt-priority 0)"
    if args.protocol != "modbus" and emu.thread_init_result:
        return f"real-time priority SCHED_FIFO {args.rt_priority}"
    return (f"normal priority: SCHED_FIFO {args.rt_priority} refused (needs CAP_SYS_NICE), "
            "frames may come late on a busy machine")


def _serve_until_stopped(args, emu) -> None:
    """Log the counters every 10 s until --duration, Ctrl-C or SIGTERM; then stop the unit."""
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set():
            wait = 10.0 if deadline is None else min(10.0, deadline - time.monotonic())
            if wait <= 0 or stop.wait(wait):
                break
            _log_stats(args.protocol, emu.stats())
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        emu.stop()


_FINAL_STATS = {
    "udp": ("sensor_sent", "commands_received", "commands_rejected", "rejected_by_reason", "commands_stale",
            "watchdog_trips", "overruns", "steps", "fault"),
    "modbus": ("reads", "writes", "writes_refused", "heartbeat_changes", "watchdog_trips", "last_trip_after_s",
               "slips", "overruns", "steps", "fault"),
}


def _log_stats(protocol: str, s: dict) -> None:
    if protocol == "modbus":
        log.info("reads %d, writes %d (refused %d), watchdog trips %d, status 0x%04x",
                 s["reads"], s["writes"], s["writes_refused"], s["watchdog_trips"], s["status"])
    else:
        log.info("sent %d, commands %d (rejected %d), watchdog trips %d, status %s",
                 s["sensor_sent"], s["commands_received"], s["commands_rejected"],
                 s["watchdog_trips"], "|".join(s["status"]) or "-")
