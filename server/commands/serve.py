"""`stewart-console serve`: the console (REST + websocket + dashboard, viser 3D view) on the
embedded simulator or, with --hardware, on the platform's I/O unit (docs/API.md, Command line)."""
from __future__ import annotations

import argparse
import logging
import os
import socket
from pathlib import Path

from pydantic import ValidationError

log = logging.getLogger("stewart.serve")


def _default(name: str):
    """The default of a `Settings` field: every default lives there, the options only show it."""
    from ..settings import Settings
    return Settings.model_fields[name].default


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the operator console",
        description="The operator console: REST + websocket + dashboard on HOST:PORT, the viser 3D view "
                    "on VISER_HOST:VISER_PORT, the control loop on the simulator (or --hardware). The bearer "
                    "token comes from STEWART_TOKEN, else --token-file, else one is generated and shown once (never logged).")
    _network_options(p)
    _platform_options(p)
    _limit_options(p)
    p.set_defaults(func=run)


def _network_options(p) -> None:
    """Where the console listens and whom it answers."""
    d = _default
    p.add_argument("--host", default=d("host"), help=f"address to bind (default {d('host')}, loopback only)")
    p.add_argument("--port", type=int, default=d("port"),
                   help=f"REST/websocket port (default {d('port')}; 0: a free one)")
    p.add_argument("--viser-port", type=int, default=d("viser_port"),
                   help=f"viser 3D view port (default {d('viser_port')})")
    p.add_argument("--halt-port", type=int, default=None, metavar="PORT",
                   help="the halt port: a listener process of its own on HOST:PORT answering POST /api/halt "
                        "(no token) whatever the main server is doing (default: --port + 1, or a free one when "
                        "that is taken or with --port 0: GET /api/config names it; 0: off)")
    p.add_argument("--viser-host", default=d("viser_host"),
                   help=f"address the viser 3D view binds (default {d('viser_host')} whatever --host is: the view "
                        "has no authentication, anyone who reaches it can watch and press its HALT)")
    p.add_argument("--allow-origin", dest="allowed_origins", action="append", default=[], metavar="ORIGIN",
                   help="a browser origin (http://name:port) allowed besides the console's own to send "
                        "commands, open websockets and the 3D view (CORS), e.g. its name on the network; repeatable")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a name the console answers to besides 127.0.0.1, localhost and --host "
                        "(Host header check; repeatable; *.domain allowed)")
    p.add_argument("--token-file", type=Path, default=None, metavar="FILE",
                   help="file holding the bearer token (STEWART_TOKEN wins over it)")
    p.add_argument("--stream-udp", type=int, default=d("stream_udp_port"), metavar="PORT",
                   help="listen for streamed pose targets on this UDP port of --host (text datagrams, [stream] format)")


def _platform_options(p) -> None:
    """The platform (or its simulator), its configuration, the loop and the data directory."""
    d = _default
    p.add_argument("--config", type=Path, default=d("config_file"), metavar="FILE",
                   help="platform TOML (default config/platform.toml)")
    p.add_argument("--plant", choices=("ideal", "realistic", "calibrated"), default=d("plant"),
                   help=f"simulated plant fidelity (default {d('plant')}; calibrated: the realistic plant "
                        "with the model of --calibration FILE)")
    p.add_argument("--calibration", dest="calibration_file", type=Path, default=d("calibration_file"),
                   metavar="FILE", help="a calibration document imported and put in force at start "
                                        "(docs/API.md \"Calibrations\")")
    p.add_argument("--hardware", default=d("hardware"), metavar="URL",
                   help="the platform's I/O unit instead of the simulator: udp://HOST:PORT (the console's "
                        "own protocol) or modbus-tcp://HOST:PORT?unit=N (a Modbus TCP analog I/O unit, "
                        "register map in config/platform.toml [hardware.modbus])")
    p.add_argument("--data", type=Path, default=d("data_dir"), metavar="DIR",
                   help=f"data directory: SQLite database and run logs (default ./{d('data_dir')})")
    p.add_argument("--no-viewer", dest="viewer", action="store_false", default=d("viewer"),
                   help="do not start the viser 3D view")
    p.add_argument("--speed", type=float, default=d("sim_speed"), metavar="N",
                   help="simulator only: run the control cycles N times faster than real time "
                        f"(tests, demonstrations; default {d('sim_speed'):g} = real time)")
    host = p.add_mutually_exclusive_group()
    host.add_argument("--loop-process", dest="loop_process", action="store_true", default=d("loop_process"),
                      help="run the control loop in its own process (the default: it keeps its deadlines "
                           "whatever the server and the 3D view do, bench/bench_server_load.py)")
    host.add_argument("--loop-thread", dest="loop_process", action="store_false",
                      help="run the control loop in a thread of the server process instead")
    p.add_argument("--rt-priority", type=int, default=d("rt_priority"), metavar="N",
                   help=f"SCHED_FIFO priority of the control loop thread, 1-99 (default {d('rt_priority')}; "
                        "0: normal scheduling)")
    p.add_argument("--seed", type=int, default=d("seed"), help="seed of the realistic plant (default: the config's)")


def _limit_options(p) -> None:
    """What the server serves at once, and what it logs."""
    d = _default
    p.add_argument("--telemetry-hz", type=float, default=d("telemetry_hz"),
                   help=f"websocket frame rate, 20..100 Hz (default {d('telemetry_hz'):g})")
    p.add_argument("--max-ws-clients", type=int, default=d("max_ws_clients"), metavar="N",
                   help=f"websocket clients served at once (default {d('max_ws_clients')}; more are refused "
                        "with the reason)")
    p.add_argument("--max-connections", type=int, default=d("max_connections"), metavar="N",
                   help=f"concurrent connections uvicorn serves (default {d('max_connections')}; beyond them 503)")
    p.add_argument("--control-idle", dest="control_idle_s", type=float, default=d("control_idle_s"), metavar="S",
                   help=f"release control after S seconds without a command from its holder while the platform "
                        f"is at rest (default {d('control_idle_s'):g})")
    p.add_argument("--arm-timeout", dest="arm_timeout_s", type=float, default=d("arm_timeout_s"), metavar="S",
                   help=f"on live hardware, an arm (POST /api/control/arm) expires after S s, 1 … 600 (default "
                        f"{d('arm_timeout_s'):g})")
    p.add_argument("--head-timeout", dest="head_timeout_s", type=float, default=d("head_timeout_s"), metavar="S",
                   help=f"close a connection whose request head is not complete within S s (default "
                        f"{d('head_timeout_s'):g})")
    p.add_argument("--max-connections-per-client", type=int, default=d("max_connections_per_client"), metavar="N",
                   help=f"connections one client address holds (default {d('max_connections_per_client')}; "
                        "a new one beyond them closes that client's oldest idle connection)")
    p.add_argument("--access-log", action="store_true", default=d("access_log"),
                   help="log every HTTP request and websocket connection (off by default: the event journal "
                        "records every state-changing request; a line per request is a log flood anyone can cause)")


class _ConnectionLines(logging.Filter):
    """Drops uvicorn's line per websocket connection ('"WebSocket /ws/telemetry" [accepted]',
    'connection open', 'connection closed') when the access log is off."""

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.msg
        return not (isinstance(msg, str) and (msg.startswith('%s - "WebSocket %s"')
                                              or msg in ("connection open", "connection closed")))


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def _halt_port(args: argparse.Namespace) -> int | None:
    """Settings.halt_port of the options: --port + 1 by default (a free one with --port 0), None
    (off) for --halt-port 0."""
    if args.halt_port is None:
        return args.port + 1 if args.port else 0
    return args.halt_port or None


def _show_generated_token(data_dir: Path) -> str:
    """A new token for this run, shown once and never logged: on the terminal when there is one,
    else in ``<data>/token`` (readable by its owner only), whose path is logged."""
    import secrets
    import sys

    token = secrets.token_urlsafe(24)
    if sys.stderr.isatty():
        sys.stderr.write(f"console token for this run (set STEWART_TOKEN to choose one): {token}\n")
        sys.stderr.flush()
        return token
    path = data_dir / "token"
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(token + "\n")
    except OSError as exc:
        log.warning("no STEWART_TOKEN set and %s cannot be written (%s): commands need a token that nobody "
                    "knows; restart with STEWART_TOKEN set", path, exc)
    else:
        log.warning("no STEWART_TOKEN set: generated a token for this run, written to %s", path)
    return token


def run(args: argparse.Namespace) -> int:
    """Check the options, bind, build the app and serve until Ctrl-C or SIGTERM; 2 on a bad option."""
    from control_core.calibration.use import CalibrationFileError
    from control_core.errors import ConfigError

    from ..app import create_app
    from ..persistence import StorageError

    _private_files(args.data)
    token, ok = _read_token_file(args.token_file)
    settings = _settings(args, token) if ok else None
    if settings is None or not _exposure_allowed(settings):
        return 2
    settings = _with_token(settings)
    try:
        sock = _bind(settings.host, settings.port)
    except OSError as exc:
        log.error("cannot bind %s:%d: %s", settings.host, settings.port, exc)
        return 2
    if settings.port == 0:  # a free one: the console's origins (CORS, the 3D view) name the port bound
        settings = settings.model_copy(update={"port": sock.getsockname()[1]})
    ok, halt_sock = _bind_halt_port(args, settings)
    if not ok:
        sock.close()
        return 2
    try:
        app = create_app(settings, halt_socket=halt_sock)
    except (ConfigError, StorageError, CalibrationFileError) as exc:
        log.error("%s", exc)
        sock.close()
        if halt_sock is not None:
            halt_sock.close()
        return 2
    _serve(app, sock, settings)
    return 0


def _bind_halt_port(args: argparse.Namespace, settings) -> tuple[bool, socket.socket | None]:
    """(False, None) when an explicit --halt-port cannot be bound (logged); else (True, the bound
    socket of the halt port, or None when it is off). The default (the console's port + 1) steps
    aside to a free port when it is taken or is the 3D view's."""
    if settings.halt_port is None:
        return True, None
    try:
        if args.halt_port is None and settings.viewer and settings.halt_port == settings.viser_port:
            raise OSError(f"it is the 3D view's port (--viser-port {settings.viser_port})")
        return True, _bind(settings.host, settings.halt_port)
    except OSError as exc:
        if args.halt_port is not None:  # asked for: that one or none
            log.error("cannot bind the halt port %s:%d: %s (choose another with --halt-port PORT, or run "
                      "without it with --halt-port 0)", settings.host, settings.halt_port, exc)
            return False, None
        # The default (the console's port + 1) is taken: a free one (GET /api/config names it).
        halt_sock = _bind(settings.host, 0)
        log.warning("halt port: %d (the console's port + 1) is not free (%s): listening on %d instead",
                    settings.halt_port, exc, halt_sock.getsockname()[1])
        return True, halt_sock


def _private_files(data_dir: Path) -> None:
    """Everything serve and its processes create is its owner's only (files 0600, directories
    0700: umask 077); what an older console left in the data directory is made so too."""
    os.umask(0o077)
    try:
        if not data_dir.is_dir():
            return
        for root, dirs, files in os.walk(data_dir):
            for name, mode in [(d, 0o700) for d in dirs] + [(f, 0o600) for f in files]:
                path = os.path.join(root, name)
                st = os.lstat(path)
                if st.st_mode & 0o077 and not os.path.islink(path):
                    os.chmod(path, mode)
        if data_dir.stat().st_mode & 0o077:
            data_dir.chmod(0o700)
    except OSError as exc:  # an unwritable data directory is reported by the store, with its reason
        log.warning("cannot make the data directory's files private: %s", exc)


def _read_token_file(path: Path | None) -> tuple[str | None, bool]:
    """(the token in --token-file or None, whether it could be read)."""
    if path is None:
        return None, True
    try:
        return path.read_text().strip(), True
    except OSError as exc:
        log.error("cannot read the token file: %s", exc)
        return None, False


#: `Settings` field ← serve option (argparse dest), where the names differ.
_OPTION_OF = {"config_file": "config", "data_dir": "data", "sim_speed": "speed", "stream_udp_port": "stream_udp",
              "allowed_hosts": "allow_host"}
_SERVE_FIELDS = ("host", "port", "viser_port", "viser_host", "allowed_origins", "config_file", "plant", "hardware",
                 "data_dir", "telemetry_hz", "viewer", "sim_speed", "seed", "calibration_file", "loop_process", "rt_priority",
                 "stream_udp_port", "allowed_hosts", "max_ws_clients", "max_connections", "access_log", "control_idle_s",
                 "arm_timeout_s", "head_timeout_s", "max_connections_per_client")


def _settings(args: argparse.Namespace, token: str | None):
    """The `Settings` of the options, or None (each invalid option logged with its reason)."""
    from ..settings import Settings

    values = {name: getattr(args, _OPTION_OF.get(name, name)) for name in _SERVE_FIELDS}
    for name in ("allowed_origins", "allowed_hosts"):
        values[name] = tuple(values[name])
    values["halt_port"] = _halt_port(args)
    try:
        return Settings(token=token, **values)
    except ValidationError as exc:
        for err in exc.errors():
            log.error("invalid option %s: %s", ".".join(str(p) for p in err["loc"]) or "", err["msg"])
        return None


def _exposure_allowed(settings) -> bool:
    """A console reachable beyond this machine needs a token set on purpose; say what is exposed."""
    from ..settings import explicit_token, is_loopback

    if not is_loopback(settings.host) and explicit_token(settings) is None:
        log.error("--host %s is reachable beyond this machine: set the token explicitly (STEWART_TOKEN or "
                  "--token-file); a generated one is refused there", settings.host)
        return False
    for what, host in (("--host", settings.host), ("--viser-host", settings.viser_host)):
        if not is_loopback(host):
            log.warning("%s %s: reachable from the network%s", what, host,
                        " (the 3D view has no authentication: anyone who reaches it sees the platform and can "
                        "halt it)" if what == "--viser-host" else "; commands need the token")
    return True


def _with_token(settings):
    """The settings with a generated token when none was set (shown once, never logged)."""
    from ..settings import explicit_token

    if explicit_token(settings) is not None:
        return settings
    return settings.model_copy(update={"token": _show_generated_token(settings.data_dir)})


def _serve(app, sock: socket.socket, settings) -> None:
    """uvicorn on the bound socket until Ctrl-C or SIGTERM (graceful shutdown)."""
    import uvicorn

    from ..api.security import redact_logs
    try:
        from ..api.ws_transport import WS_MAX_SIZE, ConsoleWebSocketProtocol as ws_protocol
    except ImportError:  # an uvicorn without its sans-I/O websockets protocol: its own, pings only
        ws_protocol, WS_MAX_SIZE = "auto", 4096   # every path at the telemetry's bound

    from ..api.http_guard import protocol_class

    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    log.info("console listening on http://%s:%d (API docs at /docs, data in %s)", shown, port, settings.data_dir)
    # No permessage-deflate: compressing every frame for every client costs more CPU than the
    # ~1.5 kB frames are worth on a LAN, and that CPU is shared with the control loop.
    # A websocket client that does not answer its pings within a few seconds is dropped and its
    # socket reset (ConsoleWebSocketProtocol); connections beyond max_connections get 503.
    server = uvicorn.Server(uvicorn.Config(app, log_level="info", lifespan="on", ws=ws_protocol,
                                           ws_ping_interval=settings.ws_ping_interval_s,
                                           ws_ping_timeout=settings.ws_ping_timeout_s,
                                           # every websocket message bounded before it is parsed:
                                           # per path in ConsoleWebSocketProtocol, this for the rest
                                           ws_max_size=WS_MAX_SIZE,
                                           limit_concurrency=settings.max_connections,
                                           # request-head timeout, connections per client, room for
                                           # a new connection (server/api/http_guard.py)
                                           http=protocol_class(settings.head_timeout_s,
                                                               settings.max_connections_per_client),
                                           ws_per_message_deflate=False, access_log=settings.access_log,
                                           # a stuck client must not hold up a shutdown
                                           timeout_graceful_shutdown=5))
    redact_logs(app.state.token)  # uvicorn's logging is configured now: no handler writes the token
    if not settings.access_log:
        logging.getLogger("uvicorn.error").addFilter(_ConnectionLines())
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises Ctrl-C after its graceful shutdown
        pass
