"""`stewart-console serve`: the console (REST + websocket + dashboard, viser 3D view) on the
embedded simulator or, with --hardware, on the platform's I/O unit (API.md, Command line)."""
from __future__ import annotations

import argparse
import logging
import os
import socket
from pathlib import Path

from pydantic import ValidationError

log = logging.getLogger("stewart.serve")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="run the operator console",
        description="The operator console: REST + websocket + dashboard on HOST:PORT, the viser 3D view "
                    "on VISER_HOST:VISER_PORT, the control loop on the simulator (or --hardware). The bearer "
                    "token comes from STEWART_TOKEN, else --token-file, else one is generated and shown once (never logged).")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, loopback only)")
    p.add_argument("--port", type=int, default=8000, help="REST/websocket port (default 8000; 0: a free one)")
    p.add_argument("--viser-port", type=int, default=8080, help="viser 3D view port (default 8080)")
    p.add_argument("--viser-host", default="127.0.0.1",
                   help="address the viser 3D view binds (default 127.0.0.1 whatever --host is: the view "
                        "has no authentication, anyone who reaches it can watch and press its HALT)")
    p.add_argument("--allow-origin", dest="allowed_origins", action="append", default=[], metavar="ORIGIN",
                   help="a browser origin (http://name:port) allowed besides the console's own to send "
                        "commands, open websockets and the 3D view (CORS), e.g. its name on the network; repeatable")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="platform TOML (default config/platform.toml)")
    p.add_argument("--plant", choices=("ideal", "realistic"), default="realistic",
                   help="simulated plant fidelity (default realistic)")
    p.add_argument("--hardware", default=None, metavar="URL",
                   help="the platform's I/O unit instead of the simulator: udp://HOST:PORT (the console's "
                        "own protocol) or modbus-tcp://HOST:PORT?unit=N (a Modbus TCP analog I/O unit, "
                        "register map in config/platform.toml [hardware.modbus])")
    p.add_argument("--data", type=Path, default=Path("data"), metavar="DIR",
                   help="data directory: SQLite database and run logs (default ./data)")
    p.add_argument("--telemetry-hz", type=float, default=30.0, help="websocket frame rate, 20..100 Hz (default 30)")
    p.add_argument("--no-viewer", action="store_true", help="do not start the viser 3D view")
    p.add_argument("--token-file", type=Path, default=None, metavar="FILE",
                   help="file holding the bearer token (STEWART_TOKEN wins over it)")
    p.add_argument("--speed", type=float, default=1.0, metavar="N",
                   help="simulator only: run the control cycles N times faster than real time "
                        "(tests, demonstrations; default 1 = real time)")
    host = p.add_mutually_exclusive_group()
    host.add_argument("--loop-process", dest="loop_process", action="store_true", default=True,
                      help="run the control loop in its own process (the default: it keeps its deadlines "
                           "whatever the server and the 3D view do; measured jitter p99 0.60 ms vs 1.39 ms "
                           "in-thread with the view on, bench/bench_server_load.py)")
    host.add_argument("--loop-thread", dest="loop_process", action="store_false",
                      help="run the control loop in a thread of the server process instead")
    p.add_argument("--rt-priority", type=int, default=10, metavar="N",
                   help="SCHED_FIFO priority of the control loop thread, 1-99 (default 10; 0: normal scheduling)")
    p.add_argument("--stream-udp", type=int, default=None, metavar="PORT",
                   help="listen for streamed pose targets on this UDP port of --host (text datagrams, [stream] format)")
    p.add_argument("--seed", type=int, default=None, help="seed of the realistic plant (default: the config's)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a name the console answers to besides 127.0.0.1, localhost and --host "
                        "(Host header check; repeatable; *.domain allowed)")
    p.add_argument("--max-ws-clients", type=int, default=64, metavar="N",
                   help="websocket clients served at once (default 64; more are refused with the reason)")
    p.add_argument("--max-connections", type=int, default=256, metavar="N",
                   help="concurrent connections uvicorn serves (default 256; beyond them 503)")
    p.add_argument("--access-log", action="store_true",
                   help="log every HTTP request and websocket connection (off by default: the event journal "
                        "records every state-changing request; a line per request is a log flood anyone can cause)")
    p.set_defaults(func=run)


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
    import uvicorn

    from control_core.errors import ConfigError

    from ..app import create_app
    from ..settings import Settings, explicit_token, is_loopback
    from ..security import redact_logs
    from ..store import StorageError
    try:
        from ..ws_transport import ConsoleWebSocketProtocol as ws_protocol
    except ImportError:  # an uvicorn without its sans-I/O websockets protocol: its own, pings only
        ws_protocol = "auto"

    token = None
    if args.token_file is not None:
        try:
            token = args.token_file.read_text().strip()
        except OSError as exc:
            log.error("cannot read the token file: %s", exc)
            return 2
    try:
        settings = Settings(host=args.host, port=args.port, viser_port=args.viser_port, viser_host=args.viser_host,
                            allowed_origins=tuple(args.allowed_origins), config_file=args.config,
                            plant=args.plant, hardware=args.hardware, data_dir=args.data,
                            telemetry_hz=args.telemetry_hz, viewer=not args.no_viewer, token=token,
                            sim_speed=args.speed, seed=args.seed, loop_process=args.loop_process,
                            rt_priority=args.rt_priority, stream_udp_port=args.stream_udp,
                            allowed_hosts=tuple(args.allow_host),
                            max_ws_clients=args.max_ws_clients, max_connections=args.max_connections,
                            access_log=args.access_log)
    except ValidationError as exc:
        for err in exc.errors():
            log.error("invalid option %s: %s", ".".join(str(p) for p in err["loc"]) or "", err["msg"])
        return 2
    if not is_loopback(settings.host) and explicit_token(settings) is None:
        log.error("--host %s is reachable beyond this machine: set the token explicitly (STEWART_TOKEN or "
                  "--token-file); a generated one is refused there", settings.host)
        return 2
    for what, host in (("--host", settings.host), ("--viser-host", settings.viser_host)):
        if not is_loopback(host):
            log.warning("%s %s: reachable from the network%s", what, host,
                        " (the 3D view has no authentication: anyone who reaches it sees the platform and can "
                        "halt it)" if what == "--viser-host" else "; commands need the token")
    if explicit_token(settings) is None:
        settings = settings.model_copy(update={"token": _show_generated_token(settings.data_dir)})
    try:
        sock = _bind(settings.host, settings.port)
    except OSError as exc:
        log.error("cannot bind %s:%d: %s", settings.host, settings.port, exc)
        return 2
    try:
        app = create_app(settings)
    except (ConfigError, StorageError) as exc:
        log.error("%s", exc)
        sock.close()
        return 2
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
                                           limit_concurrency=settings.max_connections,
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
    return 0
