"""`stewart-console stream --udp HOST:PORT FILE`: send the poses of a trajectory file as a pose
stream, one UDP datagram per sample at the sample's own timestamp (for tests and demonstrations
of `serve --stream-udp PORT`; motion-cueing software sends the same datagrams).

FILE is a trajectory document (CSV ``t,x,y,z,alpha,beta,gamma`` or JSON, control_core.planning.trajectory).
The datagram text follows the [stream] table of the configuration (default
``x,y,z,alpha,beta,gamma`` in cm and degrees). ``--speed N`` plays N times faster; ``--repeat K``
plays the file K times; ``--from-port P`` sends from local port P, so that ``POST
/api/stream/start {"source": "udp:HOST:P"}`` can name this sender before it starts (the sender's
address is printed either way). Exit status 0 when every datagram was sent, 2 for an invalid file or
address (with the reason).
"""
from __future__ import annotations

import argparse
import math
import socket
import sys
import time
from typing import Any

EXIT_OK, EXIT_INVALID = 0, 2


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {port!r}") from None
    if not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {number}")
    return host, number


def _port(text: str) -> int:
    try:
        number = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 0 <= number < 65536:
        raise argparse.ArgumentTypeError(f"port must be in 0..65535, got {number}")
    return number


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 1000):
        raise argparse.ArgumentTypeError(f"must be in (0, 1000], got {text!r}")
    return value


def register(subparsers: Any) -> None:
    """Add the `stream` subcommand."""
    p = subparsers.add_parser("stream", help="send a trajectory file as a UDP pose stream",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("file", metavar="FILE", help="trajectory document: CSV t,x,y,z,alpha,beta,gamma or JSON")
    p.add_argument("--udp", metavar="HOST:PORT", type=_address, required=True,
                   help="where the console listens (serve --stream-udp PORT)")
    p.add_argument("--speed", metavar="N", type=_speed, default=1.0, help="play N times faster (default 1)")
    p.add_argument("--repeat", metavar="K", type=int, default=1, help="play the file K times (default 1)")
    p.add_argument("--from-port", metavar="P", type=_port, default=0,
                   help="send from this local port (default: any), to name it as the stream's source")
    p.add_argument("--config", metavar="FILE", help="platform configuration TOML (its [stream] format)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from control_core.config import load_config
    from control_core.errors import ConfigError, TrajectoryError
    from control_core.planning.stream_format import StreamFormat
    from control_core.planning.trajectory import load_file

    try:
        fmt = StreamFormat.from_config(load_config(args.config).stream)
        traj = load_file(args.file)
    except (ConfigError, TrajectoryError, OSError) as exc:
        print(f"stewart-console stream: {exc}", file=sys.stderr)
        return EXIT_INVALID
    if args.repeat < 1:
        print(f"stewart-console stream: --repeat must be >= 1, got {args.repeat}", file=sys.stderr)
        return EXIT_INVALID
    poses = traj.poses.copy()
    poses[:, 3:] = [[math.degrees(a) for a in row] for row in poses[:, 3:]]
    datagrams = [fmt.format(p).encode("ascii") for p in poses]
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if args.from_port:
            sock.bind(("", args.from_port))
        sock.connect(args.udp)
    except OSError as exc:
        sock.close()
        print(f"stewart-console stream: cannot send from port {args.from_port} to {args.udp[0]}:{args.udp[1]}: "
              f"{exc}", file=sys.stderr)
        return EXIT_INVALID
    local = sock.getsockname()
    print(f"sending from udp:{local[0]}:{local[1]}", flush=True)
    sent = 0
    with sock:
        for _ in range(args.repeat):
            start = time.monotonic()
            for t, data in zip(traj.t.tolist(), datagrams):
                delay = start + t / args.speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                try:
                    sock.send(data)
                    sent += 1
                except ConnectionRefusedError:
                    pass  # nobody listening yet (ICMP port unreachable): keep the timing, count it
    print(f"sent {sent} of {len(datagrams) * args.repeat} poses to {args.udp[0]}:{args.udp[1]} "
          f"over {traj.t[-1] / args.speed * args.repeat:.2f} s")
    return EXIT_OK
