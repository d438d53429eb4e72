"""Named stream sources through a real console on loopback (`serve --stream-udp`): a stream that
names its source (``"source": "udp:HOST:PORT"``) follows that sender only; a sender that was
there first never takes it; a foreign flood is dropped in the listener (counted, never a target);
without a source the first sender after the start is bound and named; ``POST
/api/stream/source/accept`` moves the stream to a restarted sender.

Sources: the datagram format of ``[stream]`` (config/platform.toml); the contract in
docs/API.md."""
from __future__ import annotations

import json
import math
import re
import socket
import threading
import time

import pytest
import websockets.sync.client as ws_client

from control_core.config import load_config
from support.modes import ensure_holding

CFG = load_config()


def sines(t: float) -> list[float]:
    amp = [2.0, 2.0, 3.0, 2.0, 2.0, 2.0]
    freq = [0.21, 0.17, 0.13, 0.19, 0.23, 0.11]
    return [b + a * math.sin(2 * math.pi * f * t) for b, a, f in zip(CFG.motion.neutral_pose, amp, freq)]


def datagram(values) -> bytes:
    return ",".join(f"{v:.4f}" for v in values).encode()


#: A target the foreign senders send: far from the operator's (if it were followed, it would show).
FOREIGN = datagram([6.0, -6.0, 100.0, 8.0, -8.0, 8.0])


@pytest.fixture(scope="module")
def sources_console(tmp_path_factory):
    from support.console import Console
    import secrets
    base = tmp_path_factory.mktemp("sources-console")
    c = Console(base / "data", secrets.token_urlsafe(24), ["--plant", "ideal", "--no-viewer", "--stream-udp", "0"],
                base / "console.log")
    deadline = time.monotonic() + 20
    m = None
    while m is None and time.monotonic() < deadline:
        m = re.search(r"pose stream listening on udp://127\.0\.0\.1:(\d+)", c.log())
        time.sleep(0.05)
    assert m, c.log()
    c.udp = ("127.0.0.1", int(m.group(1)))
    yield c
    c.stop()


def sender() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def name_of(s: socket.socket) -> str:
    return "udp:%s:%d" % s.getsockname()




def stream_counts(c) -> dict:
    state = c.get("/api/state").json()
    assert state["state"] != "halted", f"halted: {state['halt_reason']}"
    return state["stream"]


def send_sines(s: socket.socket, console, n: int, rate_hz: float = 60.0) -> int:
    t0 = time.monotonic()
    for k in range(n):
        s.sendto(datagram(sines(k / rate_hz)), console.udp)
        time.sleep(max(0.0, t0 + (k + 1) / rate_hz - time.monotonic()))
    return n


def wait_counts(c, predicate, timeout: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        counts = stream_counts(c)
        if counts is not None and predicate(counts):
            return counts
        assert time.monotonic() < deadline, counts
        time.sleep(0.02)


class Background:
    """A sender thread: `burst` datagrams every `period` s until stopped; counts what it sent."""

    def __init__(self, console, burst: int, period: float, payload: bytes = FOREIGN):
        self.sock = sender()
        self.console, self.burst, self.period, self.payload = console, burst, period, payload
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            for _ in range(self.burst):
                try:
                    self.sock.sendto(self.payload, self.console.udp)
                    self.sent += 1
                except OSError:   # the kernel's buffer full: the flood goes on
                    pass
            next_t += self.period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def __enter__(self) -> "Background":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def test_a_pre_emptive_sender_never_takes_a_stream_that_names_its_source(sources_console):
    with sources_console.client() as c, sender() as mine:
        ensure_holding(sources_console, c)
        with Background(sources_console, 1, 0.01) as early:          # 100 Hz, from before the start
            time.sleep(0.2)
            r = c.post("/api/stream/start", json={"source": name_of(mine)})
            assert r.status_code == 200, r.text
            # The state's stream is the latest telemetry frame's: it follows the start within a frame.
            counts = wait_counts(c, lambda k: k["source"] is not None)
            assert counts["source"] == name_of(mine) and counts["named"] is True, counts
            sent = send_sines(mine, sources_console, 120)
            counts = wait_counts(c, lambda k: k["received"] >= 0.9 * sent)
        assert early.sent > 100
        assert counts["source"] == name_of(mine) and counts["received"] <= sent, counts
        assert counts["dropped"] > 0       # the early sender's datagrams, counted in the listener
        frames = []
        with ws_client.connect(sources_console.ws_url, open_timeout=10) as tel:
            for _ in range(5):
                frames.append(json.loads(tel.recv(timeout=5)))
        # The foreign target (z = 100 cm) was never followed: the target is one of the sines.
        target = frames[-1]["motion"]["target"]
        assert abs(target["z"] - CFG.motion.neutral_pose[2]) <= 3.01, target
        assert c.post("/api/stream/stop").status_code == 200


def test_a_foreign_flood_does_not_reach_the_loop(sources_console):
    """About 10,000 datagrams/s from a foreign port for the whole stream: every one is dropped in
    the listener, and the operator's 60 Hz stream arrives whole."""
    with sources_console.client() as c, sender() as mine:
        ensure_holding(sources_console, c)
        assert c.post("/api/stream/start", json={"source": name_of(mine)}).status_code == 200
        with Background(sources_console, 100, 0.01) as flood:
            time.sleep(0.2)
            sent = send_sines(mine, sources_console, 300)
        counts = wait_counts(c, lambda k: k["received"] >= 0.95 * sent, timeout=5)
        print(f"\nflood: {flood.sent} foreign datagrams in {300 / 60:.0f} s; the operator's {sent}: "
              f"{counts['received']} received, {counts['dropped']} dropped (foreign, counted in the listener)")
        assert flood.sent >= 20000, flood.sent
        assert counts["received"] <= sent and counts["limited"] == 0, counts
        assert c.get("/api/state").json()["state"] == "streaming"
        assert c.post("/api/stream/stop").status_code == 200


def test_the_first_sender_is_bound_and_named_and_a_new_source_can_be_accepted(sources_console):
    with sources_console.client() as c, sender() as first, sender() as restarted:
        ensure_holding(sources_console, c)
        assert c.post("/api/stream/start", json={}).status_code == 200
        assert wait_counts(c, lambda k: True)["source"] is None
        send_sines(first, sources_console, 30)
        counts = wait_counts(c, lambda k: k["received"] >= 25)
        assert counts["source"] == name_of(first) and counts["named"] is False, counts
        # The sender restarts on another port: not followed until accepted.
        send_sines(restarted, sources_console, 30)
        time.sleep(0.3)
        assert stream_counts(c)["received"] == counts["received"]
        r = c.post("/api/stream/source/accept", json={"source": name_of(restarted)})
        assert r.status_code == 200, r.text
        assert r.json() == {"state": "streaming", "source": name_of(restarted), "previous": name_of(first)}
        send_sines(restarted, sources_console, 30)
        after = wait_counts(c, lambda k: k["received"] >= counts["received"] + 25)
        assert after["source"] == name_of(restarted) and after["named"] is True
        # Accept with no body: the next sender is bound.
        r = c.post("/api/stream/source/accept")
        assert r.status_code == 200 and r.json()["source"] is None, r.text
        send_sines(first, sources_console, 10)
        wait_counts(c, lambda k: k["source"] == name_of(first) and k["named"] is False)
        assert c.post("/api/stream/stop").status_code == 200
        assert c.post("/api/stream/source/accept", json={}).status_code == 409
        with sources_console.client(auth=False) as anon:
            assert anon.post("/api/stream/source/accept", json={}).status_code == 401


@pytest.mark.parametrize("source", ["udp:localhost:5000", "udp:127.0.0.1:0", "udp:127.0.0.1:65536",
                                    "udp:127.0.0.1", "tcp:127.0.0.1:5000", "udp:::1:5000", "", "udp:1.2.3.4:5x",
                                    "udp:" + "1" * 60, "udp:127.0.0.1:+5000", "udp:127.0.0.1:٥٠٠٠"])
def test_a_bad_source_is_refused_naming_it_and_changes_nothing(sources_console, source):
    with sources_console.client() as c:
        ensure_holding(sources_console, c)
        r = c.post("/api/stream/start", json={"source": source})
        assert r.status_code == 422, r.text
        err = r.json()["errors"][0]
        assert err["field"] == "source", err
        assert c.get("/api/state").json()["state"] == "holding"


def ws_session(console):
    """An authenticated WS /ws/stream session (the console's token)."""
    ws = ws_client.connect(console.url.replace("http", "ws") + "/ws/stream", open_timeout=10)
    ws.send(json.dumps({"token": console.token}))
    return ws


def as_pose(values) -> str:
    return json.dumps({"pose": dict(zip(("x", "y", "z", "alpha", "beta", "gamma"), values))})


def send_ws(ws, n: int, rate_hz: float = 60.0, values=None) -> list:
    """n targets at rate_hz; the replies received meanwhile (only refusals are answered)."""
    replies = []
    t0 = time.monotonic()
    for k in range(n):
        ws.send(as_pose(values or sines(k / rate_hz)))
        time.sleep(max(0.0, t0 + (k + 1) / rate_hz - time.monotonic()))
        try:
            while True:
                replies.append(json.loads(ws.recv(timeout=0)))
        except TimeoutError:
            pass
    return replies


def test_a_ws_stream_follows_its_first_session_only_and_accept_binds_a_restarted_one(sources_console):
    """source "ws": the first websocket session that sends is followed; a second session's targets
    and UDP datagrams are dropped before the loop, counted per reason; an accept binds the next."""
    with sources_console.client() as c, sender() as udp:
        ensure_holding(sources_console, c)
        r = c.post("/api/stream/start", json={"source": "ws"})
        assert r.status_code == 200, r.text
        first, second = ws_session(sources_console), ws_session(sources_console)
        try:
            assert send_ws(first, 30) == []
            counts = wait_counts(c, lambda k: k["received"] >= 25)
            assert counts["source"].startswith("ws:") and counts["session_user"] == "console", counts
            bound = counts["source"]
            # A second session sending first-after-bind: refused, counted, never a target.
            replies = send_ws(second, 20, values=[6.0, -6.0, 100.0, 8.0, -8.0, 8.0])
            time.sleep(0.3)
            replies += send_ws(second, 1, values=[6.0, -6.0, 100.0, 8.0, -8.0, 8.0])
            assert len(replies) >= 15 and all(not m["followed"] and "another websocket session" in m["reason"]
                                              for m in replies), ([m for m in replies
                                                                   if "another websocket session" not in m["reason"]],
                                                                  c.get("/api/state").json()["halt_reason"])
            # A UDP sender: dropped in the listener, counted as udp.
            send_sines(udp, sources_console, 20)
            # (dropped is the loop's, of the latest frame; dropped_by the edge's, as of now)
            counts = wait_counts(c, lambda k: k["dropped_by"]["other_session"] == 21
                                 and k["dropped_by"]["udp"] == 20 and k["dropped"] >= 41)
            assert counts["received"] < 31 and counts["source"] == bound, counts
            state = c.get("/api/state").json()["state"]
            # The accept: the next session to send (the restarted one) is bound.
            r = c.post("/api/stream/source/accept")
            assert r.status_code == 200 and r.json()["previous"] == bound, r.text
            before = counts["received"]
            assert send_ws(second, 30) == []
            after = wait_counts(c, lambda k: k["received"] >= before + 25)
            assert after["source"] != bound and after["source"].startswith("ws:"), after
            assert send_ws(first, 5) != []    # the session given up is refused now
        finally:
            first.close()
            second.close()
        assert state == "streaming"
        assert c.post("/api/stream/stop").status_code == 200
        # The state's stream is the latest frame's: gone within a frame of the stop.
        deadline = time.monotonic() + 5
        while c.get("/api/state").json()["stream"] is not None:
            assert time.monotonic() < deadline
            time.sleep(0.02)


def test_the_stream_latency_is_measured_from_arrival_and_reported(sources_console):
    """Each target's arrival (listener, websocket) to the cycle that uses it: in motion.stream and
    GET /api/timing, over UDP and over the websocket; a single period (10 ms at 100 Hz) plus the
    hand-over to the loop process, far below the hold timeout."""
    with sources_console.client() as c, sender() as mine:
        ensure_holding(sources_console, c)
        assert c.post("/api/stream/start", json={"source": name_of(mine)}).status_code == 200
        before = c.get("/api/timing").json()["latency_n"]
        send_sines(mine, sources_console, 60)
        counts = wait_counts(c, lambda k: k["received"] >= 50 and k["latency_n"] >= 40)
        assert 0.0 <= counts["latency_ms_p50"] <= counts["latency_ms_p99"] < CFG.motion.stream_timeout_ms, counts
        timing = c.get("/api/timing").json()
        assert timing["latency_n"] >= before + 40 and timing["latency_ms_p99"] < CFG.motion.stream_timeout_ms
        assert timing["latency_ms_p50"] <= timing["latency_ms_p99"] <= timing["latency_ms_max"]
        assert c.post("/api/stream/stop").status_code == 200
        assert c.post("/api/stream/start", json={"source": "ws"}).status_code == 200
        ws = ws_session(sources_console)
        try:
            assert send_ws(ws, 60) == []
            counts = wait_counts(c, lambda k: k["received"] >= 50 and k["latency_n"] >= 40)
            assert counts["latency_ms_p99"] < CFG.motion.stream_timeout_ms, counts
        finally:
            ws.close()
        assert c.post("/api/stream/stop").status_code == 200


def _stream_alarm(c, cause: str, standing: bool = True) -> dict | None:
    for a in c.get("/api/alarms").json():
        if a["cause"] == cause and (a["cleared"] is None) == standing:
            return a
    return None


def _wait_alarm(c, cause: str, standing: bool = True, timeout: float = 5.0) -> dict:
    deadline = time.monotonic() + timeout
    while (a := _stream_alarm(c, cause, standing)) is None:
        assert time.monotonic() < deadline, (cause, standing, c.get("/api/alarms").json())
        time.sleep(0.05)
    return a


def test_a_restarted_sender_a_held_and_a_lost_stream_are_alarms(sources_console):
    """A restarted sender's targets are dropped with a standing alarm naming the source followed
    (cleared by accepting it); a stream without targets raises `stream:held` (the platform holds)
    and, after `motion.stream_park_s`, `stream:lost` (high) while it parks on its own, cleared when
    the park ends (docs/API.md, the stream's alarms)."""
    with sources_console.client() as c, sender() as first, sender() as restarted:
        ensure_holding(sources_console, c)
        assert c.post("/api/stream/start", json={}).status_code == 200
        send_sines(first, sources_console, 30)
        wait_counts(c, lambda k: k["received"] >= 25 and k["source"] == name_of(first))
        send_sines(restarted, sources_console, 30)
        dropped = _wait_alarm(c, "stream:dropped")
        assert dropped["priority"] == "medium" and dropped["kind"] == "stream", dropped
        assert name_of(first) in dropped["text"] and "dropped" in dropped["text"], dropped
        assert dropped["id"] in frame_alarms(sources_console)
        assert c.post("/api/stream/source/accept", json={"source": name_of(restarted)}).status_code == 200
        assert _wait_alarm(c, "stream:dropped", standing=False)["id"] == dropped["id"]
        send_sines(restarted, sources_console, 30)
        # The sender stops: held, then lost and parked.
        held = _wait_alarm(c, "stream:held", timeout=3.0)
        assert held["priority"] == "medium" and name_of(restarted) in held["text"], held
        assert f"{CFG.motion.stream_timeout_ms:g} ms" in held["text"], held
        lost = _wait_alarm(c, "stream:lost", timeout=CFG.motion.stream_park_s + 5)
        assert lost["priority"] == "high" and "parks" in lost["text"] and name_of(restarted) in lost["text"], lost
        assert _stream_alarm(c, "stream:held", standing=False) is not None, "the held alarm is cleared by the park"
        sources_console.wait_state(("parked",), 60)
        cleared = _wait_alarm(c, "stream:lost", standing=False)
        assert cleared["id"] == lost["id"] and cleared["acknowledged"] is None, "stands until acknowledged"
        events = c.get("/api/events", params={"kind": "alarm"}).json()
        texts = " ".join(e.get("message", "") for e in (events.get("events", events) if isinstance(events, dict) else events))
        assert lost["id"] in texts, "journaled"


def frame_alarms(console) -> list[str]:
    with ws_client.connect(console.ws_url, open_timeout=10) as ws:
        return json.loads(ws.recv(timeout=5))["alarms"]
