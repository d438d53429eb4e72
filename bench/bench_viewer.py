"""Benchmark of the viser 3D view (server/viewer/): `python bench/bench_viewer.py [seconds]`.

Prints
1. the cost of one scene update (update_once, one atomic batch), median and p99, ms;
2. the update rate achieved by the 30 Hz thread with 0 and with 2 headless websocket clients
   draining the stream on 127.0.0.1;
3. the jitter of a stand-in 100 Hz loop thread (absolute deadlines, sleeping only) without and
   with the view running beside it in the same process, p50/p99/max ms, and the ratio;
4. HALT through the view's client firewall: a websocket client's press to halt() called
   (median, p99, max over 50 presses, ms), the part inside the view (press reaching the view to
   halt() returning), and the time to drop 2000 hostile updates to the button.
Frames are precomputed from the core (statics with the unbalanced payload along a moving pose).
"""
from __future__ import annotations

import os
import sys
import threading
import time

import msgspec
import numpy as np
import viser
from websockets.sync.client import connect

sys.path.insert(0, ".")
from control_core.model import hydraulics, statics  # noqa: E402
from control_core.config import load_config  # noqa: E402
from control_core.model.kinematics import Geometry  # noqa: E402
from control_core.model.pose import pose_to_dict  # noqa: E402
from server.viewer import Viewer  # noqa: E402


def make_frames(cfg, geom, n=300):
    payload = statics.unbalanced_payload(geom)
    model = statics.StaticsModel.build(cfg, geom, payload)
    out = []
    for k in range(n):
        s = 2 * np.pi * k / n
        q = np.array([3 * np.sin(s), 2 * np.cos(s), 85 + 8 * np.sin(2 * s),
                      np.radians(5 * np.sin(s)), np.radians(3 * np.cos(s)), np.radians(2 * np.sin(3 * s))])
        res = statics.static_forces(model, q)
        push, pull = hydraulics.load_margins(res.f_p, cfg.actuator)
        pose = pose_to_dict(q)
        out.append({"t": k * 0.01, "state": "running", "f": res.f_p.tolist(), "cond": res.cond,
                    "pose": pose, "pose_cmd": pose, "margins": np.column_stack([push, pull]).tolist(),
                    "payload": payload.to_document(), "cond_halt": 1000.0, "warnings": []})
    return out


class Cycler:
    def __init__(self, frames):
        self.frames, self.k = frames, 0

    def __call__(self):
        self.k = (self.k + 1) % len(self.frames)
        return self.frames[self.k]


def drain(port, stop, counts, idx):
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                 max_size=None, open_timeout=5) as ws:
        while not stop.is_set():
            try:
                ws.recv(timeout=0.2)
                counts[idx] += 1
            except TimeoutError:
                pass


def loop_jitter(seconds, rate=100.0):
    period = 1.0 / rate
    lat = []
    deadline = time.perf_counter() + period
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        lat.append(time.perf_counter() - deadline)
        deadline += period
    lat = np.array(lat) * 1e3
    return np.percentile(lat, 50), np.percentile(lat, 99), lat.max()


def halt_figures(cfg, frames, presses=50):
    """Section 4: HALT through the client firewall, and hostile updates dropped."""
    called = []
    v = Viewer(cfg, Cycler(frames), lambda reason: called.append(time.perf_counter()), port=0, rate_hz=30.0)
    v.start()
    try:
        uuid = v.handles["halt_button"]._impl.uuid
        with connect(f"ws://127.0.0.1:{v.port}", subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=5) as ws:
            lat = []
            for k in range(presses):
                t0 = time.perf_counter()
                ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))
                deadline = t0 + 2.0
                while len(called) <= k and time.perf_counter() < deadline:
                    time.sleep(0.0002)
                if len(called) > k:
                    lat.append(called[k] - t0)
                time.sleep(0.02)
            hostile = msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid,
                                              "updates": {"update_cb": [], "disabled": True, "visible": False}})
            before = sum(v.firewall.refused.values())
            t0 = time.perf_counter()
            for _ in range(2000):
                ws.send(hostile)
            while sum(v.firewall.refused.values()) < before + 2000 and time.perf_counter() < t0 + 20:
                time.sleep(0.001)
            drop_s = time.perf_counter() - t0
        t = v.timing()
        restored = v.firewall.reasserted
    finally:
        v.stop()
    lat = np.array(lat) * 1e3
    print(f"HALT press → halt() called: median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, "
          f"max {lat.max():.2f} ms ({len(lat)}/{presses} presses); inside the view median "
          f"{t['halt_ms_p50']:.3f} ms, max {t['halt_ms_max']:.3f} ms")
    print(f"2000 hostile updates to HALT dropped in {drop_s * 1e3:.0f} ms "
          f"({drop_s / 2000 * 1e6:.0f} µs each, sent and dropped); HALT state restorations needed: {restored}")


def main():
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    cfg = load_config()
    geom = Geometry.from_config(cfg)
    frames = make_frames(cfg, geom)

    base = loop_jitter(seconds)

    cyc = Cycler(frames)
    v = Viewer(cfg, cyc, lambda reason: None, port=0, rate_hz=30.0)
    v.start()
    try:
        # 1. the cost of one update, measured here while the 30 Hz thread also runs
        cost, cpu = [], []
        for k in range(300):
            t0, c0 = time.perf_counter(), time.thread_time()
            v.update_once(frames[k % len(frames)])
            cost.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        cost, cpu = np.array(cost) * 1e3, np.array(cpu) * 1e3
        print(f"update_once: median {np.median(cost):.2f} ms, p99 {np.percentile(cost, 99):.2f} ms "
              f"(300 frames, 0 clients, thread also running); CPU time of the calling thread "
              f"median {np.median(cpu):.2f} ms, p99 {np.percentile(cpu, 99):.2f} ms")

        # 2. achieved rate, 0 clients
        f0 = v.timing()["frames"]
        time.sleep(seconds / 2)
        rate0 = (v.timing()["frames"] - f0) / (seconds / 2)
        # with 2 clients
        stop = threading.Event()
        counts = [0, 0]
        clients = [threading.Thread(target=drain, args=(v.port, stop, counts, i), daemon=True) for i in range(2)]
        for c in clients:
            c.start()
        time.sleep(1.0)
        f0, c0 = v.timing()["frames"], list(counts)
        j_view = loop_jitter(seconds)
        rate2 = (v.timing()["frames"] - f0) / seconds
        ws_rate = [(counts[i] - c0[i]) / seconds for i in range(2)]
        t = v.timing()
        stop.set()
        for c in clients:
            c.join(timeout=5)
        print(f"update rate: {rate0:.1f} Hz (0 clients), {rate2:.1f} Hz (2 clients; target 30); "
              f"websocket messages per client: {ws_rate[0]:.1f}/s, {ws_rate[1]:.1f}/s; "
              f"update p50 {t['update_ms_p50']:.2f} ms p99 {t['update_ms_p99']:.2f} ms")
    finally:
        v.stop()
    print(f"100 Hz stand-in loop jitter alone:      p50 {base[0]:.3f} ms  p99 {base[1]:.3f} ms  max {base[2]:.3f} ms")
    print(f"100 Hz stand-in loop jitter beside view: p50 {j_view[0]:.3f} ms  p99 {j_view[1]:.3f} ms  max {j_view[2]:.3f} ms")
    print(f"ratio p99 beside/alone: {j_view[1] / max(base[1], 1e-9):.2f}")
    if hasattr(Viewer, "firewall"):        # the same bench also runs against an older view
        halt_figures(cfg, frames)
    print(f"load average: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
