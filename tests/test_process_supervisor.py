"""The one supervision helper (server/loop_host/supervisor.py) the loop process and the halt
port share: a process that reports an error, exits or never answers at start is killed with
the reason; the watch tells a death from a stall (after arming); restarts in a row back off."""
from __future__ import annotations

import multiprocessing as mp
import sys
import time

import pytest

from server.loop_host.shared_state import HaltChannel, ListenerBoard
from server.loop_host.supervisor import Backoff, ProcessWatch, StartFailed, queue_ready, start_process

CTX = mp.get_context("spawn")
pytestmark = pytest.mark.slow  # processes started and awaited


def _never(proc, budget):
    time.sleep(budget)
    return None


def test_a_process_that_exits_at_start_fails_with_its_exit_code():
    with pytest.raises(StartFailed, match=r"exited at start \(exit 3\)"):
        start_process(CTX, sys.exit, (3,), "probe-exit", _never, 30.0)


def test_a_process_that_reports_an_error_fails_with_it_and_is_killed():
    q = CTX.Queue()
    q.put("ValueError: no driver at udp://10.0.0.9:1")
    started = []

    def ready(proc, budget):
        started.append(proc)
        return queue_ready(q)(proc, budget)
    with pytest.raises(StartFailed, match="ValueError: no driver at udp://10.0.0.9:1"):
        start_process(CTX, time.sleep, (30,), "probe-error", ready, 30.0)
    assert not started[0].is_alive()


def test_a_process_that_never_answers_is_killed_after_the_timeout():
    t0 = time.monotonic()
    with pytest.raises(StartFailed, match="did not answer within 0.5 s"):
        start_process(CTX, time.sleep, (30,), "probe-silent", _never, 0.5)
    assert time.monotonic() - t0 < 10.0


def test_the_watch_tells_a_stall_once_armed_and_a_death():
    channel = HaltChannel(CTX)
    proc = start_process(CTX, time.sleep, (30,), "probe-watch", lambda p, b: "ok", 30.0)
    try:
        watch = ProcessWatch(proc, channel.heartbeat, 0.2, beats=channel.cycles, arm_after_beats=2, arm_after_s=60)
        channel.heartbeat.value = time.monotonic() - 5.0
        assert watch.check() is None, "a stall before the watch is armed"
        channel.beat()
        channel.beat()
        channel.heartbeat.value = time.monotonic() - 5.0
        failure = watch.check()
        assert failure.kind == "stalled" and failure.gap > 4.0 and failure.pid == proc.pid
        watch.kill()
        failure = watch.check()
        assert failure.kind == "died" and failure.exitcode == -9
    finally:
        if proc.is_alive():
            proc.kill()


def test_restarts_in_a_row_back_off_and_are_forgiven_after_the_window():
    b = Backoff(free=3, window_s=0.3, base_s=0.05, cap_s=1.0)
    assert [b.failed() for _ in range(3)] == [0.0, 0.0, 0.0]
    assert [b.failed() for _ in range(6)] == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
    time.sleep(0.35)
    assert b.failed() == 0.0


def test_a_halt_posted_keeps_the_reason_of_the_first_pending_one():
    channel = HaltChannel(CTX)
    for i in range(HaltChannel.SLOTS + 3):
        channel.post(f"halt {i + 1}")
    assert channel.halt_seq.value == HaltChannel.SLOTS + 3
    assert channel.reason(1) == "halt 1", "the first pending halt lost its reason"
    channel.acked.value = 1
    assert channel.post(b"from the halt port") == HaltChannel.SLOTS + 4
    assert channel.reason(2) == "halt 2"
    board = ListenerBoard(CTX)
    for i in range(ListenerBoard.RING + 1):
        board.record(7, f"127.0.0.1:{1000 + i}")
    assert board.posted.value == ListenerBoard.RING + 1 and board.client(ListenerBoard.RING) == "127.0.0.1:1032"
