"""Benchmark: a live pose stream followed by the console, over UDP and over the websocket.

    python bench/bench_stream.py [--seconds 60] [--hz 60] [--plant realistic|ideal] [--payload unbalanced|bare]
                                 [--sender-priority 1]

Starts `stewart-console serve --stream-udp 0` on 127.0.0.1, puts the paper's unbalanced payload
(150 kgf at P_1; PUT /api/payload, the simulated plant carries it) unless --payload bare, engages (neutral pose), starts
streaming with the computed-force gain, and sends a sum of sines in all six DOF (a few cm and
degrees, 0.11-0.23 Hz) at --hz for --seconds, first as UDP datagrams (the [stream] text format),
then as websocket messages on /ws/stream. For each transport it prints the received / limited /
dropped counts, the link tracking error |ξ_i − r_i| (p50, p99, max, cm) from the telemetry
frames, the link error against the pose sent |ξ_i − l_i(pose sent at the frame's arrival)| (p50,
p99, cm; includes the telemetry's own delay; and at the frame's own control cycle, without it),
the console's stream latency (arrival → the cycle
that uses it, p50/p99 ms, motion.stream), the bench's own spacing of its sends (p99, max ms: a
sender starved by a loaded host shows there, not in the console) and the loop's overruns and jitter p99 during the stream
(GET /api/timing), with the load average.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import secrets
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import websockets.sync.client as ws_client

REPO = Path(__file__).resolve().parent.parent
NEUTRAL = (0.0, 0.0, 92.65, 0.0, 0.0, 0.0)
AMP = (3.0, 3.0, 4.0, 3.0, 3.0, 3.0)
FREQ = (0.21, 0.17, 0.13, 0.19, 0.23, 0.11)
NAMES = ("x", "y", "z", "alpha", "beta", "gamma")


def sines(t: float) -> list[float]:
    return [b + a * math.sin(2 * math.pi * f * t) for b, a, f in zip(NEUTRAL, AMP, FREQ)]


def pct(values, q):
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))] if s else math.nan


class Telemetry(threading.Thread):
    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.frames, self.stop = url, [], threading.Event()

    def run(self):
        with ws_client.connect(self.url, open_timeout=10) as ws:
            while not self.stop.is_set():
                frame = json.loads(ws.recv(timeout=5))
                frame["_arrived"] = time.monotonic()
                self.frames.append(frame)


def sent_link_error(frames, t0: float, period_s: float | None = None) -> list[float]:
    """max_i |ξ_i − (l_i − retracted)| of the pose sent at each frame's arrival, cm; with
    ``period_s``, of the pose sent at the frame's own control cycle instead (its cycle number ×
    the period, on the bench's clock by the least delay any frame arrived with: the telemetry's
    own delay left out)."""
    sys.path.insert(0, str(REPO))
    from control_core.config import load_config
    from control_core.model.kinematics import Geometry, inverse_kinematics

    cfg = load_config()
    geom = Geometry.from_config(cfg)
    out = []
    offset = None
    if period_s is not None:
        offset = min(f["_arrived"] - f["cycle"] * period_s for f in frames if f.get("cycle") is not None)
    for f in frames:
        at = f["_arrived"] if offset is None or f.get("cycle") is None else offset + f["cycle"] * period_s
        pose = sines(at - t0)
        q = [*pose[:3], *(math.radians(v) for v in pose[3:])]
        ext = inverse_kinematics(geom, q) - cfg.links.retracted_length_cm
        out.append(max(abs(x - e) for x, e in zip(f["xi"], ext.tolist())))
    return out


def put_unbalanced_payload(base: str, token: str) -> None:
    """The paper's unbalanced payload, 150 kgf at P_1 (Fig. 6), put in force over HTTP."""
    sys.path.insert(0, str(REPO))
    from control_core.config import load_config
    from control_core.model.kinematics import Geometry

    p1 = [float(v) for v in Geometry.from_config(load_config()).P[0]]
    doc = {"masses": [{"weight_kgf": 150.0, "position_cm": p1}]}
    httpx.put(base + "/api/payload", json=doc, headers={"Authorization": f"Bearer {token}"},
              timeout=10).raise_for_status()


def wait_state(c: httpx.Client, state: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while c.get("/api/state").json()["state"] != state:
        if time.monotonic() > end:
            raise SystemExit(f"console not {state} after {timeout} s: {c.get('/api/state').json()}")
        time.sleep(0.05)


def sender_realtime(priority: int) -> bool:
    """The sending thread under SCHED_FIFO ``priority`` (0: left as it is; refused without
    CAP_SYS_NICE): a motion-cueing sender has a machine of its own, and on a loaded host a
    starved sender's gaps would be counted against the console."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        return False
    return True


def stream_once(base: str, ws_base: str, token: str, udp_port: int, transport: str, seconds: float, hz: float,
                priority: int = 0) -> dict:
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=base, headers=headers, timeout=10) as c:
        state = c.get("/api/state").json()
        if state["state"] == "halted":      # said, then reset: the next transport is measured all the same
            print(f"  (halted before {transport}: {state.get('halt_reason')}; reset)")
            c.post("/api/halt/reset").raise_for_status()
        # Every transport starts from the neutral pose, where the sines start (a previous
        # stream leaves the platform where its last target was: a jump to catch up, not following).
        c.post("/api/engage").raise_for_status()
        wait_state(c, "holding", 60)
        c.post("/api/stream/start", json={"controller": "computed_force"}).raise_for_status()
        before = c.get("/api/timing").json()
        tel = Telemetry(ws_base + "/ws/telemetry")
        tel.start()
        t0 = time.monotonic()
        n = 0
        if transport == "udp":
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            send = lambda pose: sock.sendto(",".join(repr(v) for v in pose).encode(), ("127.0.0.1", udp_port))  # noqa: E731
        else:
            ws = ws_client.connect(ws_base + "/ws/stream", open_timeout=10)
            ws.send(json.dumps({"token": token}))
            send = lambda pose: ws.send(json.dumps({"pose": dict(zip(NAMES, pose))}))  # noqa: E731
        sent_at = []
        fifo = sender_realtime(priority)
        while (t := time.monotonic() - t0) < seconds:
            send(sines(t))
            sent_at.append(t)
            n += 1
            time.sleep(max(0.0, t0 + n / hz - time.monotonic()))
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        time.sleep(0.3)
        tel.stop.set()
        tel.join(6)
        after = c.get("/api/timing").json()
        frames = [f for f in tel.frames if f["state"] == "streaming"]
        stream = frames[-1]["motion"]["stream"] if frames else {}
        state = c.get("/api/state").json()
        if state["state"] != "streaming":
            raise SystemExit(f"{transport}: the console left streaming during the stream: {json.dumps(state)[:2000]}")
        c.post("/api/stream/stop").raise_for_status()
        if transport != "udp":
            ws.close()
    errors = [max(abs(x - r) for x, r in zip(f["xi"], f["r"])) for f in frames[int(len(frames) * 0.05):]]
    sent = sent_link_error(frames[int(len(frames) * 0.05):], t0)
    at_cycle = sent_link_error(frames[int(len(frames) * 0.05):], t0, before["period_ms"] / 1000)
    spacing = [(b - a) * 1e3 for a, b in zip(sent_at, sent_at[1:])]
    return {"sent": n, "stream": stream, "frames": len(frames), "err_p50": pct(errors, 50),
            "spacing_p99": pct(spacing, 99), "spacing_max": max(spacing, default=math.nan),
            "sent_p50": pct(sent, 50), "sent_p99": pct(sent, 99),
            "cycle_p50": pct(at_cycle, 50), "cycle_p99": pct(at_cycle, 99),
            "err_p99": pct(errors, 99), "err_max": max(errors) if errors else math.nan,
            "overruns": after["overruns"] - before["overruns"], "jitter_ms_p99": after["jitter_ms_p99"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hz", type=float, default=60.0)
    ap.add_argument("--plant", default="realistic", choices=("realistic", "ideal"))
    ap.add_argument("--payload", default="unbalanced", choices=("unbalanced", "bare"))
    ap.add_argument("--sender-priority", type=int, default=1,
                    help="SCHED_FIFO priority of the bench's sending thread while it sends (0: normal; default 1, "
                         "below the console's loop and its helpers)")
    args = ap.parse_args()
    token = secrets.token_urlsafe(24)
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "serve.log"
        log = open(log_path, "wb")
        proc = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1", "--port", "0",
                                 "--no-viewer", "--plant", args.plant, "--data", str(Path(tmp) / "data"),
                                 "--stream-udp", "0"], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, STEWART_TOKEN=token, PYTHONUNBUFFERED="1"))
        try:
            end = time.monotonic() + 60
            port = udp = None
            while port is None or udp is None:
                text = log_path.read_text(errors="replace")
                m = re.search(r"console listening on http://127\.0\.0\.1:(\d+)", text)
                u = re.search(r"pose stream listening on udp://127\.0\.0\.1:(\d+)", text)
                port, udp = (int(m.group(1)) if m else None), (int(u.group(1)) if u else None)
                if time.monotonic() > end or proc.poll() is not None:
                    print(text)
                    return 1
                time.sleep(0.05)
            base, ws_base = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}"
            while True:
                try:
                    httpx.get(base + "/api/health", timeout=2)
                    break
                except httpx.TransportError:
                    time.sleep(0.05)
            if args.payload == "unbalanced":
                put_unbalanced_payload(base, token)
            load = os.getloadavg()
            print(f"pose stream, {args.plant} plant, {args.payload} payload, {args.hz:g} Hz sum of sines in 6 DOF for {args.seconds:g} s "
                  f"per transport, the sender at SCHED_FIFO {args.sender_priority} (0: normal); load average "
                  f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
            for transport in ("udp", "ws"):
                r = stream_once(base, ws_base, token, udp, transport, args.seconds, args.hz, args.sender_priority)
                s = r["stream"]
                print(f"  {transport:3s}: sent {r['sent']} (the bench's own spacing p99 {r['spacing_p99']:.1f} ms, max "
                      f"{r['spacing_max']:.1f} ms), received {s.get('received')}, limited {s.get('limited')}, "
                      f"dropped {s.get('dropped')}, rate {s.get('rate_hz', 0):.1f} Hz; link tracking error "
                      f"p50 {r['err_p50']:.3f} cm, p99 {r['err_p99']:.3f} cm, max {r['err_max']:.3f} cm "
                      f"({r['frames']} frames); against the pose sent p50 {r['sent_p50']:.3f} cm, p99 "
                      f"{r['sent_p99']:.3f} cm (at the frame's cycle p50 {r['cycle_p50']:.3f} cm, p99 "
                      f"{r['cycle_p99']:.3f} cm); latency p50 {s.get('latency_ms_p50') or math.nan:.2f} ms, p99 "
                      f"{s.get('latency_ms_p99') or math.nan:.2f} ms; overruns {r['overruns']}, "
                      f"jitter p99 {r['jitter_ms_p99']:.2f} ms")
        finally:
            proc.terminate()
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
